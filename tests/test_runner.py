"""O3FRunner on the real simulator at tiny sizes: every mode, checkpoints, resume, bad checkpoints,
and OptionPolicy (load, act, ONNX export matching torch)."""

import json

import numpy as np
import pytest
import torch

from o3f_maniskill.agents.checkpoint import CheckpointError, list_checkpoints, load_checkpoint
from o3f_maniskill.agents.policy import OptionPolicy
from o3f_maniskill.agents.modes import MODES
from o3f_maniskill.agents.o3f_runner import O3FRunner
from o3f_maniskill.agents.scripted import ScriptedExecutor
from o3f_maniskill.agents.proposers import RandomOptions, give_options, start_options
from o3f_maniskill.config import load_agent_config, load_o3f_config
from o3f_maniskill.batched_env import make_vec_env
from o3f_maniskill.executor_env import ExecutorVecEnv
from o3f_maniskill.options import last_option_missed

STEPS = 8  # executor steps per env per iteration
TINY_ENCODER = dict(channels=[2, 2, 2], kernels=[3, 3, 3], strides=[2, 2, 1], pools=[1, 1, 2], batch_norm=False,
                    latent_dim=8)


def tiny_agent(mode: str, channels=(2, 2, 2)) -> dict:
    cfg = load_agent_config("o3f_cpu")
    cfg.update(mode=mode, num_steps_per_env=STEPS, save_interval=1, stages=[["executor", 0.5], ["planner", 0.5]],
               keep_checkpoints=0)
    for level in ("executor", "planner"):
        lv = cfg[level]
        lv["algorithm"].update(num_learning_epochs=1, num_mini_batches=2)
        for part in ("actor", "critic"):
            lv[part].update(hidden_dims=[16], vector_latent_dim=8, encoder_cfg=dict(TINY_ENCODER, channels=list(channels)))
    cfg["planner"].update(decisions_per_update=2, buffer_rows_per_env=4)
    cfg["distill"]["algorithm"]["dataset_size"] = 1000
    return cfg


@pytest.fixture(scope="module")
def env():
    # options end within 4 steps, episodes within 3 decisions: every level sees its events quickly
    e = make_vec_env("O3FGrasp-v0", 2, backend="cpu", option_steps=4, max_options=3, level="easy")
    yield e
    e.close()


def make_runner(env, mode, tmp_path, **kw):
    venv = ExecutorVecEnv(env, load_o3f_config("cpu"), seed=0)
    agent = tiny_agent(mode, **kw)
    teacher = ScriptedExecutor(agent["scripted_executor"]) if mode == "distill" else None  # distill's teacher
    return O3FRunner(venv, agent, log_dir=tmp_path, env_id="O3FGrasp-v0", scripted_executor=teacher)


def params(alg):
    return torch.cat([p.detach().flatten().clone() for p in alg.actor.parameters()])


@pytest.mark.parametrize("mode", [m for m, kind in MODES.items() if kind == "o3f"])  # flat, vpg: their own tests
def test_each_mode_trains_two_iterations_and_writes_logs_and_checkpoints(env, tmp_path, mode):
    runner = make_runner(env, mode, tmp_path)
    ex0, pl0 = params(runner.executor), params(runner.planner)
    summary = runner.learn(total_steps=2 * STEPS * env.num_envs, progress=False)
    assert runner.counters["iteration"] == 2 and runner.counters["env_steps"] == 2 * STEPS * 2
    executor_learns = mode in ("executor", "joint", "sequential", "distill")
    planner_learns = mode in ("planner", "joint", "sequential")
    assert (not torch.equal(params(runner.executor), ex0)) == executor_learns
    assert (not torch.equal(params(runner.planner), pl0)) == planner_learns
    assert (runner.counters["planner_updates"] > 0) == planner_learns
    if mode == "sequential":  # half the budget each: executor first, then the planner
        assert [h["stage"] for h in runner.history] == ["executor", "planner"]
    assert [p.name for p in list_checkpoints(tmp_path)] == ["model_1.pt", "model_2.pt"]
    assert list(tmp_path.glob("events.out.tfevents.*"))
    saved = json.loads((tmp_path / "summary.json").read_text())
    assert saved["env_steps"] == 32 and saved["mode"] == mode and summary["checkpoint"].endswith("model_2.pt")
    assert len(json.loads((tmp_path / "history.json").read_text())) == 2


def test_sequential_stages_distill_then_fine_tune_with_a_critic_warm_up_then_the_planner(env, tmp_path):
    venv = ExecutorVecEnv(env, load_o3f_config("cpu"), seed=0)
    agent = tiny_agent("sequential")
    agent.update(stages=[["distill", 0.25], ["executor", 0.5], ["planner", 0.25]])  # 1, 2, 1 iterations
    runner = O3FRunner(venv, agent, log_dir=tmp_path, env_id="O3FGrasp-v0",
                       scripted_executor=ScriptedExecutor(agent["scripted_executor"]))
    total = 4 * STEPS * env.num_envs
    snapshots = [(params(runner.executor), params(runner.planner))]
    dropouts = []
    for i in range(4):
        runner.history.append(runner.iteration(total))
        dropouts.append(runner.executor.actor.latent_dropout.p)
        snapshots.append((params(runner.executor), params(runner.planner)))
        if i == 0:  # the DAgger dataset rides along with checkpoints while distilling
            runner.save(tmp_path / "distilled.pt")
            assert load_checkpoint(tmp_path / "dagger_dataset.pt")["dataset"]["size"] == STEPS * env.num_envs
    assert [h["stage"] for h in runner.history] == ["distill", "executor", "executor", "planner"]
    (ex0, pl0), (ex1, pl1), (ex2, pl2), (ex3, pl3), (ex4, pl4) = snapshots
    assert not torch.equal(ex0, ex1) and torch.equal(pl0, pl1)  # distill: the student is the executor's actor
    # fine-tuning right after distillation: the critic warms up first, the actor it was given is held
    assert torch.equal(ex1, ex2) and torch.equal(ex2, ex3) and torch.equal(pl1, pl3)
    assert runner.counters["critic_warmup_left"] == agent["finetune"]["critic_warmup_iterations"] - 2
    ft, ppo = agent["finetune"], runner.executor  # fine-tuning's own PPO settings, not the from-scratch ones
    assert ppo.entropy_coef == ft["entropy_coef"] != agent["executor"]["algorithm"].get("entropy_coef", 0.01)
    assert ppo.learning_rate == ppo.optimizer.param_groups[0]["lr"] == ft["learning_rate"]
    # the student's dropout was the distill stage's only: PPO updates the policy that acted
    assert dropouts[0] == agent["distill"]["latent_dropout"] > 0 and dropouts[1:] == [0.0, 0.0, 0.0]
    assert not torch.equal(pl3, pl4) and torch.equal(ex3, ex4)  # the planner learns over the frozen executor
    assert "student_option_success" in runner.history[0] and "student_option_success" not in runner.history[1]
    runner.save(tmp_path / "planner.pt")
    assert not (tmp_path / "dagger_dataset.pt").exists()  # past the distill stage: deleted at the next save


def test_fine_tuning_a_loaded_executor_adds_the_teachers_decaying_behaviour_term_after_the_warm_up(env, tmp_path):
    venv = ExecutorVecEnv(env, load_o3f_config("cpu"), seed=0)
    agent = tiny_agent("executor")
    agent["finetune"].update(critic_warmup_iterations=1, behavior_weight=[1.0, 0.0], behavior_until=0.5)
    agent["distill"]["algorithm"].update(mini_batch_size=16, replay_ratio=4)  # 4 steps per 16 new states
    teacher = ScriptedExecutor(agent["scripted_executor"])
    runner = O3FRunner(venv, agent, log_dir=tmp_path, env_id="O3FGrasp-v0", scripted_executor=teacher)
    runner.begin_fine_tuning()  # as load_executor does for train.mode=executor
    fits = []
    fit = runner.distill.alg.fit
    runner.distill.alg.fit = lambda n: (fits.append(n), fit(n))[1]
    total, per_rollout = 4 * STEPS * env.num_envs, STEPS * env.num_envs
    rows, snapshots, stored = [], [params(runner.executor)], []
    for i in range(4):
        rows.append(runner.iteration(total))
        snapshots.append(params(runner.executor))
        stored.append(runner.executor.storage.observations.flatten(0, 1).clone())
        runner.save(tmp_path / f"it{i}.pt")
        assert (tmp_path / "dagger_dataset.pt").exists() == (i < 2)  # kept while the term is on
    # it 1: the critic's warm-up, the actor held, its states labelled but earning no steps (else they
    # would all come due after it); it 2 (weight 1 - 0.25 / 0.5 = 0.5): 0.5 x 4 x 16 / 16 = 2 steps;
    # from it 3 on (progress 0.5) the weight is 0: PPO alone
    assert torch.equal(snapshots[0], snapshots[1]) and fits == [2]
    assert [r.get("behavior_weight") for r in rows] == [1.0, 0.5, None, None]
    assert [("executor_behavior" in r) for r in rows] == [False, True, False, False]
    alg = runner.distill.alg
    # the dataset keeps the states without the teacher's group (no model reads it), labelled by the teacher
    assert alg.size == 2 * per_rollout and "teacher" not in alg.observations.keys()
    assert torch.equal(alg.observations[:per_rollout]["oet"], stored[0]["oet"])
    assert torch.equal(alg.labels[per_rollout:2 * per_rollout], teacher(stored[1]))
    assert runner.executor.actor.latent_dropout.p == 0.0  # PPO's ratios: no dropout in fine-tuning


def test_the_cpu_recipe_as_shipped_distills_then_trains_the_planner_over_the_frozen_student(env, tmp_path):
    o3f = load_o3f_config("cpu")
    venv = ExecutorVecEnv(env, o3f, seed=0)
    agent = tiny_agent("sequential")
    shipped = load_agent_config("o3f_cpu")
    agent["stages"] = shipped["stages"]  # the recipe's own stages and shares
    assert shipped["planner"]["option_ends"] == "deploy"
    # the planner stage's own scenes: a fixed layout here (env, as built: random easy scenes), so that
    # every env's scene after the switch is the same
    agent["planner"]["train_scenes"] = {"O3FGrasp-v0": {"layout": 3}, "O3FCollect-v0": {"cubes": 1}}  # not this env's
    runner = O3FRunner(venv, agent, log_dir=tmp_path, env_id="O3FGrasp-v0",
                       scripted_executor=ScriptedExecutor(agent["scripted_executor"]))
    total = 5 * STEPS * env.num_envs
    want = [name for name, share in agent["stages"] for _ in range(round(share * 5))]
    snapshots = [(params(runner.executor), params(runner.planner))]
    ends, same_scene = [], []
    try:
        for _ in range(5):
            runner.history.append(runner.iteration(total))
            snapshots.append((params(runner.executor), params(runner.planner)))
            ends.append((venv.tolerance, venv.displaced))
            c = venv.scene()["object_centers"]
            same_scene.append(torch.allclose(c[0], c[1], atol=0.01))
    finally:
        env.set_reset_options({})  # the module's env, as built, for the other tests
    assert [h["stage"] for h in runner.history] == want == ["distill"] * 3 + ["planner"] * 2
    (ex0, pl0), (ex3, pl3), (ex5, pl5) = snapshots[0], snapshots[3], snapshots[5]
    assert not torch.equal(ex0, ex3) and torch.equal(pl0, pl3)  # distilling: only the student learns
    assert torch.equal(ex3, ex5) and not torch.equal(pl3, pl5)  # then the planner, over it frozen
    assert runner.executor.actor.latent_dropout.p == 0.0  # the planner's executor acts without dropout
    # the planner trains where it is deployed: eval.py's option ends, on the stage's scenes from its start
    opt = o3f["options"]
    train, deploy = (opt["tolerance_train"], opt["displaced_train"]), (opt["tolerance_deploy"], opt["displaced_deploy"])
    assert train != deploy and ends == [train] * 3 + [deploy] * 2
    assert same_scene == [False] * 3 + [True] * 2


def test_a_stage_switch_to_new_scenes_resets_an_in_process_env_in_inference_mode(tmp_path):
    """With the envs in this process (physx_cuda's layout; here one physx_cpu env), ManiSkill's
    controllers keep tensors made in the rollout's inference mode: the reset at a stage switch that
    changes the scenes writes them, so it runs in inference mode too (outside it, the write raises)."""
    env = make_vec_env("O3FGrasp-v0", 1, backend="cpu", in_process=True, option_steps=4, max_options=3, level="easy")
    try:
        agent = tiny_agent("sequential")
        agent["planner"]["train_scenes"] = {"O3FGrasp-v0": {"level": "medium"}}
        runner = O3FRunner(ExecutorVecEnv(env, load_o3f_config("cpu"), seed=0), agent, log_dir=tmp_path,
                           env_id="O3FGrasp-v0")
        runner.learn(total_steps=2 * STEPS, progress=False)  # one executor iteration, then one of the planner
        assert [h["stage"] for h in runner.history] == ["executor", "planner"]
        assert env.reset_options == {"level": "medium"}
    finally:
        env.close()


def test_stage_scene_and_option_end_settings_are_checked(env, tmp_path):
    for key, value, allowed in (("option_ends", "loose", "allowed: train, deploy"),
                                ("train_scenes", {"level": "easy"}, "a mapping of env id to gym reset options"),
                                ("train_scenes", {"O3FGrasp-V0": {"level": "easy"}}, "names .'O3FGrasp-V0'.; env ids are")):
        agent = tiny_agent("planner")
        agent["planner"][key] = value
        with pytest.raises(ValueError, match=allowed):
            O3FRunner(ExecutorVecEnv(env, load_o3f_config("cpu"), seed=0), agent, log_dir=tmp_path, env_id="O3FGrasp-v0")
    # o3f_cpu's: the planner stage on easy scenes at the deployment option ends; joint trains the
    # executor too, so its episodes stay the env's own
    for mode, want in (("planner", ({"level": "easy"}, True)), ("joint", ({}, False))):
        runner = O3FRunner(ExecutorVecEnv(env, load_o3f_config("cpu"), seed=0), tiny_agent(mode), log_dir=tmp_path)
        assert runner.stage_envs == {mode: want}  # the env id from the venv when none is given


def test_a_planner_trained_under_the_no_repeat_rule_never_asks_again_for_a_missed_object(env, tmp_path):
    """agent.planner.no_repeat (ours, scripted): the planner stage's options go through the rule, so an option
    right after one that missed (options of 4 steps nearly always miss) is for another object (easy scenes
    always have another active one); without it the untrained planner's sampled select points land on the
    missed object again now and then."""
    torch.manual_seed(0)
    for no_repeat in (True, False):
        agent = tiny_agent("planner")
        agent["planner"]["no_repeat"] = no_repeat
        runner = O3FRunner(ExecutorVecEnv(env, load_o3f_config("cpu"), seed=0), agent, log_dir=tmp_path / str(no_repeat),
                           env_id="O3FGrasp-v0")
        asked, propose = [], runner.planned.propose

        def record(scene, mask, new_episode):
            option = propose(scene, mask, new_episode)
            missed = last_option_missed(scene) & mask
            asked.append((option.object_index == scene["last_option_object"])[missed])
            return option

        runner.planned.propose = record
        runner.learn(total_steps=10 * STEPS * env.num_envs, progress=False)
        repeats = torch.cat(asked)
        assert repeats.numel() >= 10  # the rule had options to act on
        assert repeats.any() != no_repeat
        assert not runner.planned.skip_reached  # the other rule stays off unless asked for
    agent["planner"]["skip_reached"] = True  # the skip-reached rule: its tolerance read from the env at each decision
    venv = ExecutorVecEnv(env, load_o3f_config("cpu"), seed=0)
    runner = O3FRunner(venv, agent, log_dir=tmp_path / "skip", env_id="O3FGrasp-v0")
    assert runner.planned.skip_reached and runner.planned.reached_within() == venv.tolerance
    train = venv.tolerance
    # a stage's option ends change the tolerance (train <-> deploy): the rule reads it at each decision
    venv.train_on({}, train == venv.cfg["options"]["tolerance_train"])
    assert venv.tolerance != train and runner.planned.reached_within() == venv.tolerance
    agent["planner"]["no_repeat"] = "yes"
    with pytest.raises(ValueError, match="agent.planner.no_repeat='yes': true or false"):
        O3FRunner(ExecutorVecEnv(env, load_o3f_config("cpu"), seed=0), agent, log_dir=tmp_path / "bad", env_id="O3FGrasp-v0")


def test_updates_run_on_update_threads_and_acting_keeps_its_own(env, tmp_path, monkeypatch):
    runner = make_runner(env, "joint", tmp_path)
    seen, acting = {}, set()
    for name in ("executor", "planner"):
        alg = getattr(runner, name)
        monkeypatch.setattr(alg, "update", lambda f=alg.update, n=name: (seen.setdefault(n, torch.get_num_threads()), f())[1])
    monkeypatch.setattr(runner, "act", lambda obs, learn, f=runner.act: (acting.add(torch.get_num_threads()), f(obs, learn))[1])
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        runner.learn(total_steps=STEPS * 2 * 2, progress=False, update_threads=3)
        after = torch.get_num_threads()
    finally:
        torch.set_num_threads(before)
    assert seen == dict(executor=3, planner=3) and acting == {1} and after == 1


def test_updates_train_channels_last_conv_weights_and_acting_gets_the_default_layout_back(env, tmp_path, monkeypatch):
    torch.manual_seed(0)  # the tiny encoders' initial weights: not whatever earlier tests left in the global RNG
    runner = make_runner(env, "joint", tmp_path)

    def conv_weights():
        return [m.weight for net in runner.updated_modules() for m in net.modules() if isinstance(m, torch.nn.Conv3d)]

    convs = conv_weights()
    assert len(convs) == 4 * 3  # executor and planner, actor and critic, 3 Conv3d blocks each
    before = [w.detach().clone() for w in convs]
    inside, acting = [], []
    for name in ("executor", "planner"):  # (a 1-channel input's weight is both layouts at once)
        alg = getattr(runner, name)
        monkeypatch.setattr(alg, "update", lambda f=alg.update, n=name: (inside.append((n, all(
            w.is_contiguous(memory_format=torch.channels_last_3d) and not w.is_contiguous()
            for w in conv_weights() if w.shape[1] > 1))), f())[1])
    monkeypatch.setattr(runner, "act", lambda obs, learn, f=runner.act: (acting.append(all(w.is_contiguous() for w in conv_weights())),
                                                                         f(obs, learn))[1])
    runner.learn(total_steps=STEPS * 2 * 2, progress=False)
    assert ("executor", True) in inside and ("planner", True) in inside and all(ok for _, ok in inside)
    assert all(acting) and all(w.is_contiguous() for w in conv_weights())
    # the optimisers' own Parameter objects, trained: a Conv3d weight stays put only where its gradient was zero
    # (a 2-channel encoder's last ReLU layer can be dead on the sparse OET: no gradient reaches its convs)
    optimised = [p for alg in (runner.executor, runner.planner) for g in alg.optimizer.param_groups for p in g["params"]]
    after = conv_weights()
    assert all(any(w is p for p in optimised) for w in after)
    moved = [not torch.equal(a, b) for a, b in zip(after, before)]
    assert all(m or w.grad is None or not w.grad.any() for m, w in zip(moved, after))
    assert any(moved[:6]) and any(moved[6:]), moved  # executor (actor, critic) and planner (actor, critic) trained


def test_resume_continues_counters_and_weights(env, tmp_path):
    first = make_runner(env, "joint", tmp_path)
    first.learn(total_steps=STEPS * 2, progress=False)
    weights = params(first.executor), params(first.planner)
    counters = dict(first.counters)
    second = make_runner(env, "joint", tmp_path)
    assert second.resume_from(tmp_path).name == "model_1.pt"
    assert second.counters == counters
    assert torch.equal(params(second.executor), weights[0]) and torch.equal(params(second.planner), weights[1])
    second.learn(total_steps=STEPS * 2 * 2, progress=False)
    assert second.counters["iteration"] == 2 and second.counters["env_steps"] == 32


def test_corrupt_and_mismatched_checkpoints_are_refused_clearly(env, tmp_path):
    runner = make_runner(env, "executor", tmp_path)
    bad = tmp_path / "model_9.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="cannot be read"):
        runner.load(bad)
    torch.save({"something": 1}, bad)
    with pytest.raises(CheckpointError, match="not an o3f-maniskill option-policy checkpoint"):
        runner.load(bad)
    good = runner.save(tmp_path / "model_1.pt")
    other = make_runner(env, "executor", tmp_path / "other", channels=(3, 3, 3))
    with pytest.raises(CheckpointError, match="executor_model") as err:
        other.load(good)
    assert "channels" in str(err.value)


def test_option_policy_acts_asks_the_planner_and_exports_matching_onnx(env, tmp_path):
    ort = pytest.importorskip("onnxruntime")
    runner = make_runner(env, "joint", tmp_path)
    ckpt = runner.save(tmp_path / "model_0.pt")
    venv = ExecutorVecEnv(env, load_o3f_config("cpu"), seed=5)
    policy = OptionPolicy.load(tmp_path, venv)  # a run folder: its newest checkpoint
    obs = policy.begin(venv)
    first = venv.current_options()
    everyone = torch.ones(2, dtype=torch.bool)
    again = policy.proposer(venv).propose(venv.scene(), everyone, ~everyone)
    assert torch.equal(first.goal, again.goal)  # deterministic planner: same scene, same option
    actions = policy.act(obs)
    assert actions.shape == (2, venv.num_actions)
    ended = 0
    for _ in range(6):  # options last at most 4 steps here, so the planner is asked again
        obs, _, over, _ = policy.step(venv, obs)
        ended += int(over.sum())
    assert ended > 0

    paths = policy.export(tmp_path / "onnx", venv)
    p_obs = venv.states.planner_obs(venv.scene())
    for name, model, td in (("executor", policy.executor, obs), ("planner", policy.planner, p_obs)):
        sess = ort.InferenceSession(str(paths[name]))
        flat = torch.cat([td[g] for g in model.obs_groups], dim=-1)
        feeds = {"obs": flat.numpy(), **{g: td[g].numpy() for g in model.obs_groups_3d}}
        got = sess.run(None, feeds)[0]
        with torch.inference_mode():
            want = model(td).numpy()
        np.testing.assert_allclose(got, want, atol=1e-5)
        if name == "planner":
            assert (got >= 0).all() and (got <= 1).all()  # Beta means, scaled to the workspace by the env


def test_random_options_stay_in_the_workspace(env):
    venv = ExecutorVecEnv(env, load_o3f_config("cpu"), seed=0)
    start_options(venv, RandomOptions(venv.option_space, venv.max_options, venv.device, seed=1))
    goal = venv.current_options().goal
    assert ((goal >= venv.option_space.lower) & (goal <= venv.option_space.upper)).all()


def test_free_goals_from_the_config_move_exactly_the_relocations_that_land_in_the_scenes_cubes(env):
    paper_venv = ExecutorVecEnv(env, load_o3f_config("cpu"), seed=0)
    assert paper_venv.option_space.free_goals is None  # the paper's option space by default
    cfg = load_o3f_config("cpu")
    cfg["options"]["free_goals"]["enabled"] = True
    venv = ExecutorVecEnv(env, cfg, seed=0)
    free = venv.option_space.free_goals
    # the same draws through both spaces, on the real scene of the sim's reset
    paper = RandomOptions(paper_venv.option_space, 16, "cpu", seed=3)
    ours = RandomOptions(venv.option_space, 16, "cpu", seed=3)
    everyone = torch.ones(venv.num_envs, dtype=torch.bool)
    scene = venv.scene()
    moved = kept = 0
    for _ in range(20):
        a, b = paper.propose(scene, everyone, everyone), ours.propose(scene, everyone, everyone)
        assert torch.equal(a.object_index, b.object_index) and torch.equal(a.is_task, b.is_task)
        relocation = ~a.is_task
        was_inside = free.occupied(a.goal[:, None], a.object_index, scene)[:, 0] & relocation
        assert not (free.occupied(b.goal[:, None], b.object_index, scene)[:, 0] & relocation).any()
        assert torch.equal(a.goal[~was_inside], b.goal[~was_inside])  # free goals (and the task's) unchanged
        moved, kept = moved + int(was_inside.sum()), kept + int((relocation & ~was_inside).sum())
    assert moved > 0 and kept > 0, (moved, kept)


class CountingOptions(RandomOptions):
    """Random options that record which envs asked, call by call."""

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.asked = []

    def propose(self, scene, mask, new_episode):
        self.asked.append(mask.clone())
        option = super().propose(scene, mask, new_episode)
        if len(self.asked) == 1:  # env 0's first option: its object where it already is (ends at once)
            option.goal[0] = scene["object_centers"][0, option.object_index[0]]
            option.is_task[0] = False
        return option


def test_only_envs_whose_option_ended_get_a_new_one_after_that_step(env):
    proposer = CountingOptions(None, 3, "cpu", seed=2)
    venv = ExecutorVecEnv(env, load_o3f_config("cpu"), seed=0)
    proposer.space = venv.option_space
    start_options(venv, proposer)
    seen_split = False
    for _ in range(12):  # options last at most 4 steps here; env 0's first one ends at once
        before = venv.current_options()
        asked = len(proposer.asked)
        _, _, over, extras = venv.step(torch.rand(2, venv.num_actions) * 2 - 1)
        if over.any():
            with pytest.raises(RuntimeError, match="set_options"):  # the env waits for the caller's options
                venv.step(torch.zeros(2, venv.num_actions))
        give_options(venv, proposer, over, extras["outcome"].episode_over)
        assert len(proposer.asked) == asked + int(bool(over.any()))
        if over.any():
            assert torch.equal(proposer.asked[-1], over)  # asked for exactly those envs
        kept = ~over
        now = venv.current_options()
        assert torch.equal(now.goal[kept], before.goal[kept])
        assert torch.equal(now.object_index[kept], before.object_index[kept])
        seen_split |= bool(over.any() and kept.any())
    assert seen_split, "no step where one env's option ended and the other's went on"


def test_set_options_recomputes_exactly_the_rows_of_a_full_observation(env):
    venv = ExecutorVecEnv(env, load_o3f_config("cpu"), seed=0)
    proposer = RandomOptions(venv.option_space, 3, "cpu", seed=4)
    start_options(venv, proposer)
    one = torch.tensor([True, False])
    options = proposer.propose(venv.scene(), one, one)
    partial = venv.set_options(one, options)
    full = venv.states.executor_obs(venv.scene(), venv.current_options())
    for k in full.keys():
        assert torch.equal(partial[k], full[k]), k


def test_resuming_in_another_mode_follows_the_new_mode(env, tmp_path):
    first = make_runner(env, "executor", tmp_path)
    first.learn(total_steps=STEPS * 2, progress=False)
    second = make_runner(env, "joint", tmp_path)
    second.resume_from(tmp_path)
    second.learn(total_steps=STEPS * 2 * 2, progress=False)
    assert second.counters["stage"] == "joint" and second.counters["planner_updates"] > 0


def test_training_survives_a_dead_sim_worker_and_logs_the_restart(tmp_path, capfd):
    import os
    import signal
    import time

    from o3f_maniskill.batched_env import WorkerDied

    env = make_vec_env("O3FGrasp-v0", 2, backend="cpu", option_steps=4, max_options=3, level="easy",
                       max_worker_restarts=1)
    try:
        runner = O3FRunner(ExecutorVecEnv(env, load_o3f_config("cpu"), seed=0), tiny_agent("joint"), log_dir=tmp_path,
                           env_id="O3FGrasp-v0")
        runner.learn(total_steps=STEPS * 2, progress=False)

        def kill(i):
            pid = env.worker_pids()[i]
            os.kill(pid, signal.SIGKILL)
            psutil = pytest.importorskip("psutil")  # dead but unreaped: multiprocessing reads its exit status
            while psutil.Process(pid).status() != psutil.STATUS_ZOMBIE:
                time.sleep(0.05)

        kill(0)
        summary = runner.learn(total_steps=STEPS * 2 * 3, progress=False)
        assert runner.counters["iteration"] == 3 and summary["worker_restarts"] == 1
        assert "sim worker 0 (killed by SIGKILL) died: restarting the 2 workers" in capfd.readouterr().err
        kill(1)
        with pytest.raises(WorkerDied, match=r"worker 1 \(killed by SIGKILL\)") as err:
            runner.learn(total_steps=STEPS * 2 * 6, progress=False)
        assert os.path.isfile(err.value.saved_checkpoint)  # the weights of the interval are kept
    finally:
        env.close()


def test_load_planner_takes_only_the_trained_planners_networks_and_refuses_others(env, tmp_path):
    trained = make_runner(env, "planner", tmp_path / "a")
    untrained = trained.save(tmp_path / "a" / "model_0.pt")
    with pytest.raises(CheckpointError, match="its planner never trained"):
        make_runner(env, "planner", tmp_path / "u").load_planner(untrained)
    for _ in range(6):  # until the planner has updated (2 decisions an update)
        trained.iteration(10 ** 6)
        if trained.counters["planner_updates"]:
            break
    assert trained.counters["planner_updates"] > 0 and len(trained.planner.optimizer.state) > 0
    saved = trained.save(tmp_path / "a" / "model_9.pt")
    torch.manual_seed(123)  # another init: equal weights below come from the file
    fresh = make_runner(env, "planner", tmp_path / "b")
    executor_before, lr = params(fresh.executor), fresh.planner.learning_rate
    assert not torch.equal(params(fresh.planner), params(trained.planner))
    fresh.load_planner(tmp_path / "a")  # a run folder stands for its newest checkpoint
    assert torch.equal(params(fresh.planner), params(trained.planner))
    assert torch.equal(params(fresh.executor), executor_before)  # the executor is not the file's
    # the optimiser afresh, at this run's rate: the file's moments belong to another run
    assert len(fresh.planner.optimizer.state) == 0 and fresh.planner.learning_rate == lr
    other = make_runner(env, "planner", tmp_path / "c", channels=(2, 2, 4))
    with pytest.raises(CheckpointError, match="planner_model"):
        other.load_planner(saved)
    (tmp_path / "empty").mkdir()
    with pytest.raises(CheckpointError, match="a folder without any model_"):
        other.load_planner(tmp_path / "empty")


def test_a_planner_with_a_select_head_trains_it_and_its_columns_are_the_option_boxs(env, tmp_path):
    from o3f_maniskill.agents.select_head import column_units
    venv = ExecutorVecEnv(env, load_o3f_config("cpu"), seed=0)
    grid = venv.planner_observations()["oet"].shape[2:]
    assert torch.allclose(venv.oet_column_units(), column_units(grid), atol=1e-6)  # margin 0: the same unit box
    agent = tiny_agent("planner")
    agent["planner"]["actor"]["select_head"] = {"group": "oet", "channels": [4, 4]}
    runner = O3FRunner(venv, agent, log_dir=tmp_path, env_id="O3FGrasp-v0")
    head0 = torch.cat([p.detach().flatten().clone() for p in runner.planner.actor.select_head.parameters()])
    runner.learn(total_steps=2 * STEPS * env.num_envs, progress=False)
    assert runner.counters["planner_updates"] > 0
    assert not torch.equal(torch.cat([p.detach().flatten() for p in runner.planner.actor.select_head.parameters()]),
                           head0)
    o3f = load_o3f_config("cpu")
    o3f["options"]["workspace_margin"] = 0.02
    with pytest.raises(ValueError, match="workspace_margin=0.02"):
        O3FRunner(ExecutorVecEnv(env, o3f, seed=0), agent, log_dir=tmp_path / "m", env_id="O3FGrasp-v0")
