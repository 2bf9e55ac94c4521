"""The batched env over CPU workers and the executor-level rsl-rl VecEnv (real simulator)."""

import math
import os
import signal
import time

import pytest
import torch
from rsl_rl.env import VecEnv

from o3f_maniskill.batched_env import WorkerDied, make_vec_env
from o3f_maniskill.agents.proposers import SampledOptions, give_options, start_options
from o3f_maniskill.executor_env import ExecutorVecEnv
from o3f_maniskill.options import Option
from o3f_maniskill.states import LAST_OPTION_DIM


@pytest.fixture(scope="module")
def two_workers():
    env = make_vec_env("O3FGrasp-v0", 2, backend="cpu")
    yield env
    env.close()


def test_first_observations_match_for_one_and_two_workers(two_workers):
    one = make_vec_env("O3FGrasp-v0", 1, backend="cpu")
    try:
        a = one.reset(seed=7)
        b = two_workers.reset(seed=7)
        for key in ("object_centers", "object_active", "link_centers", "qpos", "task_info"):
            assert torch.equal(a[key][0], b[key][0]), key
        assert not torch.equal(b["object_centers"][0], b["object_centers"][1])  # env 1 has seed 8
        assert b["object_active"].dtype == torch.bool and b["object_centers"].shape[:1] == (2,)
    finally:
        one.close()


def test_auto_reset_returns_the_true_final_observation():
    env = make_vec_env("O3FGrasp-v0", 2, backend="cpu", max_episode_steps=3)
    try:
        start = env.reset(seed=0)
        zero = torch.zeros(2, env.action_dim)
        for _ in range(2):
            obs, _, term, trunc, _, final = env.step(zero)
            assert not (term | trunc).any() and torch.equal(obs["object_centers"], final["object_centers"])
        obs, _, term, trunc, info, final = env.step(zero)
        assert trunc.all() and not term.any()
        # the final observation is the old scene, the returned one a fresh episode's
        assert torch.allclose(final["object_centers"], start["object_centers"], atol=2e-3)
        assert not torch.allclose(obs["object_centers"], final["object_centers"], atol=1e-3)
        assert info["success"].shape == (2,)
    finally:
        env.close()


def test_one_env_in_process_steps_as_a_worker_does():
    """in_process=True (one physx_cpu scene in this process, as the benchmarks use) gives the worker
    path's episodes: same seeded scene, same trajectory, the same auto-reset."""
    worker = make_vec_env("O3FGrasp-v0", 1, backend="cpu", max_episode_steps=5)
    local = make_vec_env("O3FGrasp-v0", 1, backend="cpu", in_process=True, max_episode_steps=5)
    try:
        assert local.workers is False and worker.workers is True
        a, b = worker.reset(seed=3), local.reset(seed=3)
        assert torch.equal(a["object_centers"], b["object_centers"])
        actions = torch.rand(5, 1, local.action_dim, generator=torch.Generator().manual_seed(0)) * 2 - 1
        for t in range(5):
            a, _, _, trunc_a, _, final_a = worker.step(actions[t])
            b, _, _, trunc_b, _, final_b = local.step(actions[t])
            assert torch.allclose(final_a["tcp_pos"], final_b["tcp_pos"], atol=1e-5)
        assert bool(trunc_a[0]) and bool(trunc_b[0])  # both hit the 5-step limit and reset
        assert torch.allclose(a["object_centers"], b["object_centers"], atol=1e-5)
        with pytest.raises(ValueError, match="in_process=True on physx_cpu runs one env"):
            make_vec_env("O3FGrasp-v0", 2, backend="cpu", in_process=True)
        # reset options for every later unplanned reset, auto-resets included: a fixed layout on both paths
        random_scene = a["object_centers"].clone()
        for env in (worker, local):
            env.set_reset_options({"layout": 3})
        for t in range(5):
            a, *_ = worker.step(actions[t])
            b, *_ = local.step(actions[t])
        assert torch.allclose(a["object_centers"], b["object_centers"], atol=1e-5)
        assert not torch.allclose(a["object_centers"], random_scene, atol=0.01)
        assert torch.allclose(worker.reset(seed=11)["object_centers"], a["object_centers"], atol=1e-3)
        with pytest.raises(ValueError, match="must be a dict of gym reset options"):
            local.set_reset_options("easy")
    finally:
        worker.close()
        local.close()


def test_an_in_process_env_takes_calls_in_and_out_of_inference_mode():
    """ManiSkill's controllers write in place the tensors their first steps made; in this process a
    rollout in inference mode, then an eval or a stage switch outside it (or the reverse), used to
    raise "Inplace update to inference tensor outside InferenceMode"."""
    env = make_vec_env("O3FGrasp-v0", 1, backend="cpu", in_process=True, max_episode_steps=3)
    try:
        act = torch.full((1, env.action_dim), 0.5)
        env.reset(seed=0)
        with torch.inference_mode():  # a rollout: its steps replace the controllers' targets
            env.step(act)
        env.reset(seed=1)  # a stage switch or an eval: raised here
        for _ in range(4):  # an auto-reset among them
            env.step(act)
        env.remove_objects(torch.arange(env.reset(seed=2)["object_centers"].shape[1])[None] == 1)
        with torch.inference_mode():
            obs, *_ = env.step(act)
        assert not bool(obs["object_active"][0, 1])
    finally:
        env.close()


def test_partial_reset_touches_only_the_masked_envs(two_workers):
    before = two_workers.reset(seed=3)
    after = two_workers.reset(mask=torch.tensor([False, True]))
    assert torch.equal(after["object_centers"][0], before["object_centers"][0])
    assert not torch.equal(after["object_centers"][1], before["object_centers"][1])


def test_executor_vec_env_follows_rsl_rl_and_ends_options(two_workers):
    ex = ExecutorVecEnv(two_workers, seed=0)
    proposer = SampledOptions.for_env(ex, seed=0)
    start_options(ex, proposer)
    assert isinstance(ex, VecEnv) and ex.num_envs == 2 and ex.num_actions == 4 and ex.max_episode_length == 100
    obs = ex.get_observations()
    grid = tuple(ex.states.grid.shape)
    assert obs["oet"].shape == (2, 1, *grid) and obs["oet"].dtype == torch.uint8
    assert obs["joints"].shape == (2, 9) and obs["option"].shape == (2, 7) and obs["gripper"].shape == (2, 6)
    assert obs["joints"].abs().max() <= 1.0 + 1e-5
    ended = torch.zeros(2, dtype=torch.bool)
    for step in range(101):  # a do-nothing executor: every option runs out of time at T_max
        obs, rew, dones, extras = ex.step(torch.zeros(2, 4))
        give_options(ex, proposer, dones, extras["outcome"].episode_over)
        assert rew.shape == (2,) and dones.dtype == torch.bool and extras["time_outs"].shape == (2,)
        assert torch.isfinite(rew).all()
        ended |= dones
        if step == 99:
            assert dones.all() and extras["time_outs"].all()
            assert math.isclose(float(extras["log"]["/option/length"]), 100.0)
    assert ended.all() and (ex.episode_length_buf <= 1).all()  # fresh options started


def test_the_scene_carries_the_last_option_until_its_episode_ends(two_workers):
    """Env 0's first option asks an obstacle to stay where it stands (reached at once), env 1's to rise
    0.1 m (a do-nothing executor times out at T_max = 100): each env's scene then names its last option,
    the planner's last_option group says so in hand-computed numbers, and an episode's end forgets it."""
    ex = ExecutorVecEnv(two_workers, seed=5)
    scene = ex.scene()
    assert (scene["last_option_object"] == -1).all() and not scene["last_option_reached"].any()
    assert torch.equal(ex.planner_observations()["last_option"], torch.zeros(2, LAST_OPTION_DIM))
    active = scene["object_active"] & (torch.arange(scene["object_active"].shape[1]) != scene["target_index"][:, None])
    slot = active.long().argmax(dim=1)  # each env's first active obstacle
    centre = scene["object_centers"][torch.arange(2), slot]
    goal = centre + torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, 0.1]])
    no = torch.zeros(2, dtype=torch.bool)
    ex.restart(Option(slot, goal, no), options_per_episode=2)
    zeros = torch.zeros(2, 4)
    _, _, over, extras = ex.step(zeros)
    assert over.tolist() == [True, False] and bool(extras["outcome"].option_reached[0])
    assert ex.scene()["last_option_object"].tolist() == [int(slot[0]), -1]
    grid = ex.states.grid
    lower, upper = torch.tensor(grid.lower), torch.tensor(grid.upper)
    now = ex.scene()["object_centers"][0, slot[0]]
    row0 = ex.planner_observations()["last_option"][0]
    assert torch.allclose(row0, torch.cat([torch.tensor([1.0, 1.0, 0.0]), (now - lower) / (upper - lower)]))
    ex.set_options(over, Option(slot, centre + torch.tensor([0.0, 0.0, 0.1]), no))  # env 0's second: it rises
    for step in range(1, 101):
        _, _, over, extras = ex.step(zeros)
        if over.any():
            break
    assert step == 99 and over.tolist() == [False, True]  # env 1's first option ran its 100 steps
    assert ex.scene()["last_option_object"].tolist() == [int(slot[0]), int(slot[1])]
    assert ex.scene()["last_option_reached"].tolist() == [True, False]
    assert ex.planner_observations()["last_option"][1, :3].tolist() == [1.0, 0.0, 0.0]
    ex.set_options(over, Option(slot, goal, no))
    _, _, over, extras = ex.step(zeros)  # env 0's second option (began one step after env 1's first) times out
    assert over.tolist() == [True, False] and bool(extras["outcome"].episode_over[0])
    assert ex.scene()["last_option_object"].tolist() == [-1, int(slot[1])]  # env 0's new episode: none yet
    assert torch.equal(ex.planner_observations()["last_option"][0], torch.zeros(LAST_OPTION_DIM))
    ex.reset()
    assert (ex.scene()["last_option_object"] == -1).all()


def test_teacher_group_only_when_asked_for_and_the_scripted_executor_refuses_without_it(two_workers):
    from o3f_maniskill.agents.scripted import ScriptedExecutor
    from o3f_maniskill.config import load_agent_config

    with_teacher, without = (ExecutorVecEnv(two_workers, seed=2, teacher_state=t) for t in (True, False))
    obs, stepped = {}, {}
    for name, ex in (("with", with_teacher), ("without", without)):
        ex.reset()
        obs[name] = start_options(ex, SampledOptions.for_env(ex, seed=2))
        stepped[name] = ex.step(torch.zeros(2, 4))[0]
    for o in (obs, stepped):
        assert "teacher" in o["with"].keys() and "teacher" not in o["without"].keys()
    # everything else the same on the same seeded scenes and options (compared before any physics
    # step: PhysX on a reused scene need not repeat a step to the last bit)
    for key in obs["without"].keys():
        assert torch.equal(obs["with"][key], obs["without"][key]), key
    scripted = ScriptedExecutor(load_agent_config("o3f")["scripted_executor"])
    assert scripted.check(with_teacher) is scripted
    with pytest.raises(ValueError, match="teacher_state=True"):
        scripted.check(without)
    with pytest.raises(ValueError, match="teacher_state='yes'"):
        ExecutorVecEnv(two_workers, seed=2, teacher_state="yes")


def test_bad_actions_raise_clear_errors(two_workers):
    ex = ExecutorVecEnv(two_workers, seed=1)
    start_options(ex, SampledOptions.for_env(ex, seed=1))
    with pytest.raises(ValueError, match=r"shape \(2, 4\)"):
        ex.step(torch.zeros(2, 3))
    bad = torch.zeros(2, 4)
    bad[1, 0] = math.nan
    with pytest.raises(ValueError, match=r"NaN or inf in envs \[1\]"):
        ex.step(bad)


def test_bad_backend_and_env_id_are_named():
    with pytest.raises(ValueError, match="backend='tpu'"):
        make_vec_env("O3FGrasp-v0", 1, backend="tpu")
    with pytest.raises(ValueError, match="Nope-v0"):
        make_vec_env("Nope-v0", 1, backend="cpu")


def test_authors_reward_needs_and_uses_per_object_grasp_flags():
    from o3f_maniskill.config import load_o3f_config

    cfg = load_o3f_config("cpu")
    cfg["rewards"]["executor"]["variant"] = "authors"
    plain = make_vec_env("O3FGrasp-v0", 1, backend="cpu")
    try:
        with pytest.raises(ValueError, match="report_object_grasps=True"):
            ex = ExecutorVecEnv(plain, cfg)
            start_options(ex, SampledOptions.for_env(ex))
            ex.step(torch.zeros(1, 4))
    finally:
        plain.close()
    flagged = make_vec_env("O3FGrasp-v0", 1, backend="cpu", report_object_grasps=True)
    try:
        ex = ExecutorVecEnv(flagged, cfg)
        start_options(ex, SampledOptions.for_env(ex))
        _, rew, _, _ = ex.step(torch.zeros(1, 4))
        assert rew.abs().item() <= cfg["rewards"]["executor_authors"]["clip"]
        assert ex.env.reset(seed=0)["object_grasped"].shape == (1, flagged.task_cfg["max_objects"])
    finally:
        flagged.close()


def _kill_worker(env, i):
    pid = env.worker_pids()[i]
    os.kill(pid, signal.SIGKILL)
    psutil = pytest.importorskip("psutil")
    deadline = time.time() + 10  # dead (a zombie) but left for multiprocessing to reap: it reads the exit status
    while time.time() < deadline and psutil.Process(pid).status() != psutil.STATUS_ZOMBIE:
        time.sleep(0.05)


def _ignored_signals(pid: int) -> int:
    """The process's ignored-signal mask (Linux /proc): bit n - 1 set where signal n is ignored."""
    with open(f"/proc/{pid}/status") as f:
        return int(next(line for line in f if line.startswith("SigIgn:")).split()[1], 16)


@pytest.mark.skipif(not os.path.exists("/proc/self/status"), reason="reads /proc")
def test_starting_workers_leaves_this_process_signal_handlers_and_the_workers_ignore_them():
    """gymnasium's AsyncVectorEnv builds one env in this process with the workers' own function, which
    ignores SIGINT and SIGTERM (the main process saves, then closes the workers): this process keeps
    its handlers (an eval.py once ignored `kill`), the workers still ignore both."""
    def mine(signum, frame):
        pass

    old_term, old_int = signal.signal(signal.SIGTERM, mine), signal.getsignal(signal.SIGINT)
    try:
        env = make_vec_env("O3FGrasp-v0", 1, backend="cpu")
        try:
            assert signal.getsignal(signal.SIGTERM) is mine and signal.getsignal(signal.SIGINT) is old_int
            assert not _ignored_signals(os.getpid()) & (1 << (signal.SIGTERM - 1))
            worker = _ignored_signals(env.worker_pids()[0])
            assert worker & (1 << (signal.SIGTERM - 1)) and worker & (1 << (signal.SIGINT - 1))
        finally:
            env.close()
    finally:
        signal.signal(signal.SIGTERM, old_term)


def test_a_dead_worker_is_restarted_then_the_env_stops_with_a_clear_error():
    # with ManiSkill's reward on (BatchedEnv's default is reward_mode none), so that "nothing gained" can fail
    env = make_vec_env("O3FGrasp-v0", 2, backend="cpu", max_worker_restarts=1, reward_mode="normalized_dense")
    try:
        env.reset(seed=0)
        zero = torch.zeros(2, env.action_dim)
        env.step(zero)
        before = env.worker_pids()
        _kill_worker(env, 1)
        obs, reward, term, trunc, info, _ = env.step(zero)
        # every env's running episode ends in that step, truncated (bootstrapped), nothing gained
        assert trunc.all() and not term.any() and info["worker_restart"].all() and not info["success"].any()
        assert (reward == 0).all() and env.worker_restarts == 1 and env.worker_pids() != before
        obs, _, term, trunc, _, _ = env.step(zero)  # the fresh workers go on
        assert not (term | trunc).any() and obs["object_centers"].shape[0] == 2
        _kill_worker(env, 0)
        with pytest.raises(WorkerDied, match=r"worker 0 \(killed by SIGKILL\) died; 1 restart\(s\) done of the 1 "
                                             r"allowed \(train.max_worker_restarts\)"):
            env.step(zero)
    finally:
        env.close()  # the rest is taken down, whatever state the pool is in


def test_evaluates_poses_reach_the_scene_state_but_leave_the_info():
    """evaluate() reads the object poses into info for get_scene_state; BatchedEnv's info no longer
    carries them (they would go through every worker pipe again, and after an autoreset they would
    be the final step's beside the post-reset observation)."""
    from o3f_maniskill.batched_env import READ_ONCE_INFO_KEYS

    env = make_vec_env("O3FGrasp-v0", 1, backend="cpu", in_process=True)
    try:
        env.reset(seed=0)
        obs, _, _, _, info, _ = env.step(torch.zeros(1, env.action_dim))
        assert not set(READ_ONCE_INFO_KEYS) & set(info)
        assert torch.equal(obs["object_centers"], env._env.unwrapped.object_poses()[0])
    finally:
        env.close()
