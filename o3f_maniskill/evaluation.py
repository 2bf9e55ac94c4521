"""Evaluation (what `python eval.py` runs): a seeded test set kept apart from training, batched
episodes, the paper's tables (Tables I-III) with mean +- std over training seeds.

Test set. `env/<ID>.yaml` names the task's test suites (for O3FGrasp-v0 the levels easy / medium /
hard, random scenes, and the authors' six fixed layouts) as reset options. Episode k of suite s
(its position in that list) under test-set seed `seed` starts from episode seed

    2**31 + seed * 100_000 + s * 10_000 + k

ManiSkill draws every training episode seed from [0, 2**31) (each env's main RNG; train.py seeds
env i with seed + i, checked to stay below 2**31), so no training episode can be a test episode.
Every episode is its own seeded reset (`BatchedEnv.plan_episodes`), whichever env runs it, so its
scene is the same for any number of envs. Same checkpoint + same test-set seed + same num_envs and
backend = the same numbers, exactly. With another num_envs an episode follows another history in
its env, and PhysX carries solver state over resets (measured: 2e-5 apart after 60 steps of the
same actions from the same reset), so lengths can differ by a few steps and, rarely, outcomes.
Episodes are handed to envs as they free up and each planned episode is counted once, so short
episodes are not over-represented.

The policies act deterministically (the planner's Beta mean or a select map's most likely column,
the executor's Gaussian mean) with the deployment tolerance of the option layer
(options.tolerance_deploy). `eval.planner_stochastic` samples the planner's options instead, as
training does (the authors' figures are training episodes'), and `eval.stochastic` the executor's
actions; the samples come from torch's generator seeded with the test-set seed before each checkpoint
(and each video suite: videos draw their own samples, not the table episodes'). `eval.free_goals`
turns free goals (ours, scripted geometry: free_goals.py) on or off for a run's planner, whatever it
trained with; a row whose goals go through them says "(free goals)". The no-repeat rule (ours, a
scripted rule) keeps the planner from choosing again, right away, the object whose option just
missed: a run that trained under it (agent.planner.no_repeat) is evaluated under it, and
`eval.planner_no_repeat` turns it on or off whatever the run trained with; its rows say
"(no-repeat rule, scripted)". The counts table's "Same object after a miss" says how often a
planner does that without it. The skip-reached rule (ours, scripted; agent.planner.skip_reached,
`eval.planner_skip_reached` likewise) gives no option whose object already lies at its goal: the
planner's choice goes to the next nearest object; its rows say "(skip-reached rule, scripted)".
A run whose planner's goals rest (options.rest_goals, ours, as it trained) says "(rest goals)".
"""

from __future__ import annotations

import datetime
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import torch
import yaml

from o3f_maniskill.agents.proposers import PLANNER_RULES
from o3f_maniskill.arm_twist import TWIST_MODE
from o3f_maniskill.batched_env import WorkerDied
from o3f_maniskill.options import gather_slot, last_option_missed
from o3f_maniskill.tables import aggregate, markdown, summarize, to_csv, write_results

TEST_SEED_BASE = 2**31  # ManiSkill's training episode seeds are < 2**31
SUITE_STRIDE = 10_000  # episodes per suite at most
SET_STRIDE = 100_000  # one test-set seed spans up to 10 suites
MAX_TEST_SEED = (2**32 - 1 - TEST_SEED_BASE) // SET_STRIDE - 1  # numpy seeds must stay below 2**32
SPARE_SEED = 2**32 - 1  # envs with no test episode left run this one (minus the env index), uncounted
RULE_SWITCHES = tuple(f"planner_{rule}" for rule in PLANNER_RULES)  # eval.planner_<rule>: one a planner rule


@dataclass(frozen=True)
class EvalEpisode:
    suite: str  # e.g. "hard" or "layout3"
    level: str
    index: int  # within its suite
    seed: int
    reset: dict = field(compare=False)  # the gym reset options, e.g. {"level": "hard"}


def build_test_set(env_cfg: dict, seed: int, episodes: int, fixed_episodes: int, suites: list | None = None
                  ) -> list[EvalEpisode]:
    """The test set: `episodes` per random suite, `fixed_episodes` per fixed scene, in suite order."""
    all_suites = env_cfg["test_suites"]
    names = list(all_suites) if suites is None else list(suites)
    unknown = [s for s in names if s not in all_suites]
    if unknown:
        raise ValueError(f"eval.suites: unknown {unknown}; allowed: {list(all_suites)}")
    if not isinstance(seed, int) or not 0 <= seed <= MAX_TEST_SEED:
        raise ValueError(f"seed={seed!r}: the test-set seed must be an int in 0..{MAX_TEST_SEED}")
    for key, n in (("eval.episodes", episodes), ("eval.fixed_episodes", fixed_episodes)):
        if not isinstance(n, int) or not 0 <= n <= SUITE_STRIDE:
            raise ValueError(f"{key}={n!r}: an int in 0..{SUITE_STRIDE}")
    out = []
    for name in names:
        s = list(all_suites).index(name)
        spec = all_suites[name]
        count = fixed_episodes if spec.get("fixed") else episodes
        out += [EvalEpisode(name, spec["level"], k, TEST_SEED_BASE + seed * SET_STRIDE + s * SUITE_STRIDE + k,
                            dict(spec["reset"])) for k in range(count)]
    if not out:
        raise ValueError("the test set is empty: raise eval.episodes / eval.fixed_episodes or list eval.suites")
    return out


# ---------------------------------------------------------------------- running episodes
class O3FAgent:
    """An option policy for `run_episodes`: the checkpoint's planner picks options; its executor (or
    the scripted one it was trained over) moves the robot. A flat policy (agent=ppo, on a FlatVecEnv)
    has no planner: its one level acts every control step. VPG's agent (agents/vpg.py) answers the
    same two calls."""

    def __init__(self, policy, scripted=None, stochastic: bool = False, planner_stochastic: bool = False,
                 no_repeat: bool = False, skip_reached: bool = False):
        self.policy, self.scripted, self.stochastic = policy, scripted, stochastic
        self.planner_stochastic, self.no_repeat, self.skip_reached = planner_stochastic, no_repeat, skip_reached

    def begin(self, venv):
        """New episodes in every env; the observations to act on."""
        return self.policy.begin(venv, self.planner_stochastic, self.no_repeat, self.skip_reached)

    def step(self, venv, obs):
        """One step of every env: (observations, extras)."""
        actions = self.scripted(obs) if self.scripted is not None else self.policy.act(obs, self.stochastic)
        obs, _, _, extras = self.policy.step(venv, obs, actions)
        return obs, extras


# an option's own ends (Outcome flags) and an episode's ends, in the order a row names the first one set
OPTION_ENDS = (("reached", "option_reached"), ("failed", "option_failed"), ("timed_out", "option_out_of_time"))
EPISODE_ENDS = ("success", "fail_dropped", "fail_table_collision", "decision_limit")


class OptionLog:
    """One row per option of an option policy's test episodes (episode_options.csv): the object, where
    it was, the goal it was given, and how the option ended (`episode_ended`: its episode ended first,
    e.g. truncated). An option is read when it begins (the planner's proposal and the scene then) and
    written when it ends. Flat and VPG policies have no options (`current_options()` is None): no log."""

    def __init__(self, venv):
        """The envs' first options, given at their episodes' start."""
        self.rows, self.venv = [], venv
        self.begun = self._now(venv)

    @staticmethod
    def _now(venv) -> dict:
        option = venv.current_options()
        return dict(object=option.object_index, task=option.is_task, goal=option.goal,
                    start=gather_slot(venv.scene()["object_centers"], option.object_index))

    def begin(self, mask: torch.Tensor) -> None:
        """The envs in `mask` began new options in this step: keep what they were given."""
        for k, v in self._now(self.venv).items():
            self.begun[k] = torch.where(mask.view(-1, *[1] * (v.dim() - 1)), v, self.begun[k])

    def end(self, o, running: list, number: torch.Tensor) -> None:
        """Rows for the options that ended in this step (Outcome `o`, on the CPU) of counted episodes;
        `number`: each env's options so far in its episode, this one included."""
        b = {k: v.cpu() for k, v in self.begun.items()}
        for i in o.option_over.nonzero().flatten().tolist():
            if running[i] is not None:
                self.rows.append(self._row(o, i, running[i], int(number[i]), b))

    @staticmethod
    def _row(o, i: int, episode: "EvalEpisode", number: int, b: dict) -> dict:
        own = next((name for name, flag in OPTION_ENDS if getattr(o, flag)[i]), "episode_ended")
        ended = next((k for k in EPISODE_ENDS if getattr(o, k)[i]), "") if o.episode_over[i] else ""
        xyz = {f"{part}_{a}": round(float(b[part][i, j]), 4) for part in ("start", "goal") for j, a in enumerate("xyz")}
        return dict(suite=episode.suite, index=episode.index, option=number, object=int(b["object"][i]),
                    task=bool(b["task"][i]), **xyz, outcome=own, steps=int(o.option_length[i]), episode_end=ended)


def run_episodes(venv, agent, episodes: list[EvalEpisode], progress=None, before_step=None,
                 records: list | None = None, option_rows: list | None = None) -> list[dict]:
    """Run every test episode once on `venv` (an ExecutorVecEnv, FlatVecEnv or PrimitiveVecEnv) with
    `agent`; one record each, in test-set order. `before_step(venv, running)` is called before each
    step (videos). `records`: a list the records are appended to as episodes end (kept by a caller
    whose run fails midway). `option_rows`: a list that gets one row per option (OptionLog), in
    test-set order too."""
    env, n = venv.env, venv.num_envs
    queue = iter(episodes)
    running = [next(queue, None) for _ in range(n)]
    upcoming = [next(queue, None) for _ in range(n)]

    def plan(eps):
        return [(e.seed, dict(e.reset)) if e is not None else (SPARE_SEED - i, {}) for i, e in enumerate(eps)]

    # A PhysX scene that has never stepped steps differently (2e-5 after 60 steps, measured) from one
    # that has: one step first, so that no test episode is the odd one out for running first.
    env.step(torch.zeros(n, env.action_dim, device=venv.device))
    env.plan_episodes(plan(running))
    obs = agent.begin(venv)
    env.plan_episodes(plan(upcoming))
    counts = {k: torch.zeros(n, dtype=torch.long, device=venv.device)
              for k in ("reached", "failed", "timed_out", "ended", "after_unreached", "repeated")}
    records = [] if records is None else records
    log = OptionLog(venv) if option_rows is not None and venv.current_options() is not None else None
    while any(e is not None for e in running):
        if before_step is not None:
            before_step(venv, running)
        obs, extras = agent.step(venv, obs)
        o = extras["outcome"]
        for key, flag in (*OPTION_ENDS, ("ended", "option_over")):
            counts[key] = counts[key] + getattr(o, flag).long()
        if venv.current_options() is not None and o.option_over.any():  # an option policy (not flat PPO, VPG)
            after, again = _repeats(venv, o.option_over)
            counts["after_unreached"], counts["repeated"] = counts["after_unreached"] + after, counts["repeated"] + again
        if log is not None and o.option_over.any():
            log.end(o.to("cpu"), running, counts["ended"].cpu())
            log.begin(o.option_over)  # the options the planner gave in this step
        if not o.episode_over.any():
            continue
        o, c = o.to("cpu"), {k: v.cpu() for k, v in counts.items()}
        for i in o.episode_over.nonzero().flatten().tolist():
            if running[i] is not None:
                records.append(dict(suite=running[i].suite, level=running[i].level, index=running[i].index,
                                    seed=running[i].seed, success=bool(o.success[i]),
                                    fail_dropped=bool(o.fail_dropped[i]),
                                    fail_table_collision=bool(o.fail_table_collision[i]),
                                    decision_limit=bool(o.decision_limit[i]), options=int(o.episode_options[i]),
                                    length=int(o.episode_length[i]), options_reached=int(c["reached"][i]),
                                    options_failed=int(c["failed"][i]), options_timed_out=int(c["timed_out"][i]),
                                    options_ended=int(c["ended"][i]), options_after_unreached=int(c["after_unreached"][i]),
                                    options_repeated=int(c["repeated"][i])))
                if progress is not None:
                    progress.update(1)
            running[i], upcoming[i] = upcoming[i], next(queue, None)
        ended = extras["outcome"].episode_over
        counts = {k: torch.where(ended, 0, v) for k, v in counts.items()}
        env.plan_episodes(plan(upcoming))
    order = {(e.suite, e.index): j for j, e in enumerate(episodes)}
    if log is not None:
        option_rows += sorted(log.rows, key=lambda r: (order[(r["suite"], r["index"])], r["option"]))
    return sorted(records, key=lambda r: order[(r["suite"], r["index"])])


def _repeats(venv, began: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(B,) long each, for the envs that began an option in this step (`began`, after the planner gave it):
    1 where the episode's last option (the scene's `last_option_object`) did not reach its goal, and 1
    where the new option is for that same object again (a planner that sees only the scene asks again)."""
    scene = venv.scene()
    after = began & last_option_missed(scene)
    again = after & (venv.current_options().object_index == scene["last_option_object"])
    return after.long(), again.long()


@dataclass
class Run:
    """One checkpoint and what its run folder says about how it was trained."""

    path: Path
    method: str
    o3f: dict
    executor: str  # learned | scripted
    agent: dict
    control_mode: str | None = None  # the env's control mode the run trained with (its config.yaml)
    arm_twist: dict | None = None  # with pd_ee_twist, the env's arm_twist block it trained with (its IK, its scale)
    actions: dict = field(default_factory=dict)  # the env's hold_orientation / gripper_floor it trained with (absent: off)
    free_goals: bool = False  # its planner's goals go through free goals (as trained, or eval.free_goals)
    no_repeat: bool = False  # its planner's options go through the no-repeat rule (as trained, or
    # eval.planner_no_repeat)
    skip_reached: bool = False  # ... and the skip-reached rule (as trained, or eval.planner_skip_reached)


def newest_run_checkpoint(env_id: str, root: str | Path = "runs") -> Path:
    """checkpoint=newest: the most recently written model_<i>.pt of any run under runs/<env_id>/."""
    from o3f_maniskill.agents.checkpoint import CheckpointError

    found = sorted(Path(root, env_id).glob("**/model_*.pt"), key=lambda p: p.stat().st_mtime)
    if not found:
        raise CheckpointError(f"checkpoint=newest: no run with a checkpoint under {str(Path(root, env_id))!r}; train "
                              f"one (make train) or pass checkpoint=PATH (e.g. pretrained/{env_id})")
    return found[-1]


def resolve_checkpoints(spec, env_id: str | None = None) -> list[Path]:
    """checkpoint=PATH or [PATH, ...]; a run folder stands for its newest model_<i>.pt; `newest` for the
    newest checkpoint of any run of `env_id`."""
    from o3f_maniskill.agents.checkpoint import CheckpointError, newest_checkpoint

    if spec is None or spec == "???" or spec == []:
        raise ValueError("checkpoint=PATH is required: a model_<i>.pt, a run folder, or a list [a,b,...] "
                         "(one per training seed)")
    if spec == "newest" and env_id is not None:
        return [newest_run_checkpoint(env_id)]
    paths = []
    for item in spec if isinstance(spec, (list, tuple)) else [spec]:
        p = Path(str(item))
        if p.is_dir():
            newest = newest_checkpoint(p)
            if newest is None:
                raise CheckpointError(f"checkpoint={str(item)!r}: a folder without any model_<i>.pt")
            p = newest
        elif not p.is_file():
            raise CheckpointError(f"checkpoint={str(item)!r}: no such file or folder")
        paths.append(p)
    return paths


# env.task settings that change what an action does (ours), and their off values: eval.py applies env.task's, and
# says where they differ from the run's; hold_orientation null (the env configs' default): as the run trained, gripper_floor null: off
ACTION_SETTINGS = {"hold_orientation": False, "gripper_floor": None}


def trained_actions(run_cfg: dict) -> dict:
    """A run's config.yaml (parsed) -> the action settings it trained with, {hold_orientation, gripper_floor}
    (null or absent: off). eval.py and train.py's executor check both read them here."""
    task = run_cfg["env"].get("task", {})
    return {k: off if task.get(k) is None else task[k] for k, off in ACTION_SETTINGS.items()}


def load_run(path: Path, env_id: str, method: str | None = None, executor: str = "auto") -> Run:
    """`executor`: auto (as the run trained: train.executor), learned or scripted."""
    from o3f_maniskill.agents.checkpoint import CheckpointError

    if executor not in ("auto", "learned", "scripted"):
        raise ValueError(f"eval.executor={executor!r}; allowed: auto, learned, scripted")
    cfg_path = path.parent / "config.yaml"
    if not cfg_path.is_file():
        raise CheckpointError(f"checkpoint {str(path)!r}: its run folder has no config.yaml (train.py writes one); "
                              "eval needs it for the O3F state layer the policy was trained with")
    cfg = yaml.safe_load(cfg_path.read_text())
    if cfg["env"]["env_id"] != env_id:
        raise CheckpointError(f"checkpoint {str(path)!r} was trained on {cfg['env']['env_id']}, not env={env_id}")
    agent = cfg["agent"]
    if executor == "auto":
        executor = cfg["train"].get("executor", "learned")
    if method is None:  # evaluate() adds what the row must say: a scripted executor, free goals, sampled options
        method = agent.get("method", agent["name"])
    task = cfg["env"].get("task", {})
    actions = trained_actions(cfg)
    return Run(path, method, cfg["o3f"], executor, agent, task.get("control_mode"), arm_twist=task.get("arm_twist"),
               actions=actions)


def rule_tags(run: Run) -> list[str]:
    """The row's words for the planner's scripted rules: "no-repeat rule, scripted", "no-repeat and
    skip-reached rules, scripted", or none."""
    names = ["no-repeat"] * run.no_repeat + ["skip-reached"] * run.skip_reached
    return [f"{' and '.join(names)} rule{'s' * (len(names) > 1)}, scripted"] if names else []


def check_switches(ev: dict) -> None:
    """eval.stochastic and eval.planner_stochastic are booleans, eval.planner_no_repeat,
    eval.planner_skip_reached and eval.free_goals null (as the run trained) or one."""
    for key in ("stochastic", "planner_stochastic"):
        if not isinstance(ev[key], bool):
            raise ValueError(f"eval.{key}={ev[key]!r}: true or false")
    for key in (*RULE_SWITCHES, "free_goals"):
        null_or_bool(ev, key)


def null_or_bool(ev: dict, key: str) -> bool | None:
    """eval.<key>, a switch whose null means "as the run trained": null, true or false."""
    want = ev.get(key)
    if want is not None and not isinstance(want, bool):
        raise ValueError(f"eval.{key}={want!r}: null (as the run trained), true or false")
    return want


def check_sampling(ev: dict, run: Run) -> None:
    """The switches' types (check_switches); only an option policy has a planner to sample."""
    check_switches(ev)
    if ev["stochastic"] and run.agent["mode"] == "vpg":
        raise ValueError(f"eval.stochastic=true: {run.path} is a VPG policy, which acts greedily on its Q maps, with "
                         f"no action distribution to sample")
    if ev["stochastic"] and run.executor == "scripted":
        raise ValueError(f"eval.stochastic=true: {run.path}'s planner is evaluated over the scripted executor (eval."
                         f"executor={ev.get('executor', 'auto')}), which has no action distribution to sample; leave it "
                         f"false, or set eval.executor=learned")
    if ev["planner_stochastic"] and run.agent["mode"] in ("vpg", "flat"):
        raise ValueError(f"eval.planner_stochastic=true: {run.path} is a {run.agent['mode']} policy, with no option "
                         f"planner")
    for key in RULE_SWITCHES:
        if ev.get(key) is not None and run.agent["mode"] in ("vpg", "flat"):
            raise ValueError(f"eval.{key}={spelled(ev[key])}: {run.path} is a {run.agent['mode']} policy, with "
                             "no option planner; leave it null")


def apply_free_goals(ev: dict, run: Run) -> bool:
    """eval.free_goals (null, true or false): null keeps the option space the run trained in; true or
    false turns free goals (ours, scripted geometry: free_goals.py) on or off for this evaluation, with
    the run's own free_goals block or, for a run from before it existed, configs/o3f/default.yaml's.
    -> whether the run's episodes map goals through free goals (as trained or turned on here). A
    VPG or flat policy has no option space to change."""
    from o3f_maniskill.config import load_o3f_config
    from o3f_maniskill.free_goals import FreeGoals

    want = null_or_bool(ev, "free_goals")
    if run.agent["mode"] in ("vpg", "flat"):
        if want is not None:
            raise ValueError(f"eval.free_goals={spelled(want)}: {run.path} is a {run.agent['mode']} policy, with no "
                             f"option space to project goals in; leave it null")
        return False
    options = run.o3f["options"]
    if want is not None:
        block = options.get("free_goals") or load_o3f_config()["options"]["free_goals"]
        options["free_goals"] = dict(block, enabled=want)
    try:  # the block as the env will read it, checked before any env is built
        return FreeGoals.from_config(options.get("free_goals")) is not None
    except ValueError as err:
        raise ValueError(f"{run.path} with eval.free_goals={spelled(want)}: {err}") from None


def apply_rule(ev: dict, run: Run, rule: str) -> bool:
    """eval.planner_<rule> (null, true or false; its type checked by check_switches), for a scripted rule of
    the planner's (proposers.PLANNER_RULES: no_repeat, skip_reached): null keeps the rule as the run's planner
    trained (agent.planner.<rule>, false for a run from before it); true or false turns it on or off. -> whether
    the run's planner options go through it. A VPG or flat policy has no planner: false."""
    from o3f_maniskill.agents.proposers import trained_rule

    if run.agent["mode"] in ("vpg", "flat"):
        return False
    if ev.get(f"planner_{rule}") is not None:
        return ev[f"planner_{rule}"]
    try:
        return trained_rule(run.agent.get("planner", {}), rule)
    except ValueError as err:
        raise ValueError(f"{run.path}'s config: {err}") from None


@contextmanager
def sampling_seed(seed: int):
    """Sampled actions or options (eval.stochastic, eval.planner_stochastic) drawn from torch's generator
    seeded with `seed`, the same stream for every checkpoint (and video suite); the caller's generator
    state is restored after."""
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        yield


def make_agent(run: Run, venv, ev: dict, env_id: str):
    """The agent that runs `run`'s episodes on `venv` (`ev` checked by `check_sampling` in evaluate, the one entry)."""
    from o3f_maniskill.agents.policy import OptionPolicy
    from o3f_maniskill.agents.scripted import scripted_executor_for
    from o3f_maniskill.agents.vpg import VPGAgent

    if run.agent["mode"] == "vpg":
        return VPGAgent.load(run.path, venv, run.agent, env_id)

    scripted = scripted_executor_for(run.agent, venv) if run.executor == "scripted" else None
    if scripted is not None:
        mode = venv.env.task_cfg.get("control_mode")
        if run.control_mode and mode != run.control_mode:  # said, not silent: another teacher than in training
            print(f"[o3f] {run.path}: the scripted executor drives {mode} ({venv.num_actions}-D actions, env.task."
                  f"control_mode); the run trained with {run.control_mode}", flush=True)
    # over the scripted executor the planner alone, whatever actions the run's executor had
    policy = OptionPolicy.load(run.path, venv, planner_only=scripted is not None)  # venv: make_venv's
    return O3FAgent(policy, scripted, ev["stochastic"], ev["planner_stochastic"], run.no_repeat, run.skip_reached)


def make_venv(run: Run, env, seed: int):
    """The MDP the run's policy acts on: an ExecutorVecEnv (O3F), a FlatVecEnv (flat PPO), a
    PrimitiveVecEnv (VPG)."""
    from o3f_maniskill.flat_env import FlatVecEnv
    from o3f_maniskill.primitives import PrimitiveVecEnv
    from o3f_maniskill.executor_env import ExecutorVecEnv

    if run.agent["mode"] == "vpg":
        return PrimitiveVecEnv(env, run.o3f, run.agent["primitives"], seed=seed)
    if run.agent["mode"] == "flat":
        return FlatVecEnv(env, run.o3f, seed=seed, reward=run.agent.get("flat_reward", "planner"))
    # the teacher's privileged group only for the scripted executor, the one reader
    return ExecutorVecEnv(env, run.o3f, seed=seed, deploy=True, teacher_state=run.executor == "scripted")


def env_kwargs(env_cfg: dict, run: Run, report_grasps: bool) -> dict:
    """The task's settings for evaluating `run`: env.task, with the controller the run's policy needs.
    A learned policy (a learned executor, flat PPO) acts in the control mode it trained with, whatever
    env.task.control_mode says (its action size is fixed; a line says so where they differ); a
    scripted executor drives the one asked for (make_agent says where that is not the run's); VPG's
    primitives their own (agent control_mode)."""
    kwargs = dict(env_cfg["task"], report_object_grasps=report_grasps)
    if run.agent.get("control_mode"):
        kwargs["control_mode"] = run.agent["control_mode"]
    elif run.executor != "scripted" and run.control_mode and kwargs.get("control_mode") != run.control_mode:
        print(f"[o3f] {run.path}: its learned policy acts with {run.control_mode}, the control mode it trained with "
              f"(not env.task.control_mode={kwargs.get('control_mode')})", flush=True)
        kwargs["control_mode"] = run.control_mode
    if run.executor != "scripted" and run.control_mode == TWIST_MODE and run.arm_twist is not None:
        if kwargs.get("arm_twist") != run.arm_twist:  # its actions mean that IK and scale, whatever env.task says now
            print(f"[o3f] {run.path}: its twist actions go through the arm_twist it trained with", flush=True)
        kwargs["arm_twist"] = run.arm_twist
    inherited = kwargs.get("hold_orientation") is None
    if inherited:  # as the run trained (a shipped policy evaluates as it was trained)
        kwargs["hold_orientation"] = run.actions.get("hold_orientation", False)
    for key, off in ACTION_SETTINGS.items():  # applied as env.task says (rows and folders name them), but not silently
        now, trained = kwargs.get(key, off), run.actions.get(key, off)
        if now != trained:
            print(f"[o3f] {run.path}: env.task.{key}={spelled(now)} here; its run trained with {spelled(trained)}",
                  flush=True)
    where = f"{env_cfg.get('env_id', 'env')} ({run.path}'s {kwargs.get('control_mode')})"
    hint = " (hold_orientation as the run trained: env.task.hold_orientation=false turns it off)" if (
        inherited and kwargs["hold_orientation"]) else ""
    check_action_settings(kwargs, where, hold_hint=hint)
    if run.agent["mode"] == "flat" and run.agent.get("flat_reward") == "dense":
        kwargs["reward_mode"] = "normalized_dense"  # FlatVecEnv reads it (its episode returns)
    return kwargs


def spelled(value) -> str:
    """A setting as the command line spells it: true / false / null, numbers as they are."""
    return "null" if value is None else str(value).lower() if isinstance(value, bool) else str(value)


def check_action_settings(task: dict, env_id: str, hold_hint: str = "") -> None:
    """env.task's hold_orientation and gripper_floor against the controller and robot the run acts with
    (`task`: env_kwargs' settings), before any env is built or any folder named. `hold_hint`: added to the
    hold's error where the setting came from the run, not the command line."""
    from o3f_maniskill.gripper_floor import check_gripper_floor
    from o3f_maniskill.held_orientation import check_hold_orientation

    robot, mode = task.get("robot_uids"), task.get("control_mode")
    check_gripper_floor(task.get("gripper_floor"), task.get("gripper_links"), mode, None, env_id, robot)
    check_hold_orientation(task.get("hold_orientation", False), mode, env_id + hold_hint, robot)


def _out_dir(ev: dict, runs: list[Run], env_id: str, seed: int, gripper_floor: float | None = None,
             held: bool = False) -> Path:
    """`held`: the one run's hand held (env_kwargs' hold_orientation)."""
    if ev["out_dir"]:
        return Path(ev["out_dir"])
    if len(runs) == 1:  # sampled evaluations apart from the deterministic one
        suffix = "-sampled" * ev["planner_stochastic"] + "-stochastic" * ev["stochastic"]
        if ev["planner_no_repeat"] is not None:  # the rule turned on or off here
            suffix += "-no_repeat" if ev["planner_no_repeat"] else "-repeats"
        if ev.get("planner_skip_reached") is not None:
            suffix += "-skip_reached" if ev["planner_skip_reached"] else "-no_skip_reached"
        if ev.get("free_goals") is not None:  # the option space changed here
            suffix += "-free_goals" if ev["free_goals"] else "-no_free_goals"
        if held:  # the hand held (env.task.hold_orientation, or as the run trained): the controller changed
            suffix += "-held"
        elif runs[0].actions.get("hold_orientation"):  # a run trained with it, evaluated without
            suffix += "-not_held"
        if gripper_floor is not None:  # env.task.gripper_floor: the task's actions changed
            suffix += f"-gripper_floor{gripper_floor:g}"
        return runs[0].path.parent / "eval" / f"{runs[0].path.stem}-seed{seed}{suffix}"
    return Path("runs") / env_id / "eval" / datetime.datetime.now().strftime("%Y%m%d-%H%M%S")


def evaluate(cfg: dict) -> dict:
    """eval.py: every checkpoint on the same test set; tables, JSON and CSV (and videos, OET pictures)."""
    from tqdm import tqdm

    from o3f_maniskill.agents.launch import resolve_backend
    from o3f_maniskill.batched_env import make_vec_env
    from o3f_maniskill.video import record_videos

    env_cfg, ev, seed = cfg["env"], cfg["eval"], cfg["seed"]
    if ev.get("options") is not None:  # the executor alone, on sampled options
        from o3f_maniskill.option_eval import evaluate_options
        return evaluate_options(cfg)
    if cfg["checkpoint"] == "scripted":
        raise ValueError("checkpoint=scripted (the scripted teacher) evaluates the executor alone: add eval.options=N")
    env_id = env_cfg["env_id"]
    runs = [load_run(p, env_id, ev.get("method"), ev["executor"]) for p in resolve_checkpoints(cfg["checkpoint"], env_id)]
    floor = env_cfg["task"].get("gripper_floor")  # ours, a safety limit the task applies (o3f_maniskill/gripper_floor.py)
    report_grasps = any(r.o3f["rewards"]["executor"]["variant"] == "authors" for r in runs)
    run_kwargs = [env_kwargs(env_cfg, run, report_grasps) for run in runs]  # checked, before any env, row or folder
    row_settings: dict[str, tuple] = {}  # row label -> (its first checkpoint, what its evaluation adds)
    for run, kwargs in zip(runs, run_kwargs):  # before any env is built
        held = kwargs["hold_orientation"]  # ours: the hand turned back (o3f_maniskill/held_orientation.py)
        check_sampling(ev, run)
        run.free_goals = apply_free_goals(ev, run)
        run.no_repeat, run.skip_reached = apply_rule(ev, run, "no_repeat"), apply_rule(ev, run, "skip_reached")
        # an oracle executor, scripted geometry or sampled options: said in the row (its planner's numbers
        # over a scripted executor say nothing about a learned one)
        tags = (["scripted executor"] * (run.executor == "scripted") + ["free goals"] * run.free_goals
                + ["rest goals"] * bool(run.o3f["options"].get("rest_goals", False))
                + ["sampled options"] * ev["planner_stochastic"]
                + rule_tags(run)
                + ["held orientation"] * held
                + ([f"gripper floor {floor:g} m, scripted"] if floor is not None else []))
        if tags and ev.get("method") is None:
            run.method += f" ({', '.join(tags)})"
        row_settings.setdefault(run.method, (run.path, tags))
        first, first_tags = row_settings[run.method]
        if first_tags != tags:  # a row is one setting's mean over training seeds
            label = f"eval.method={ev['method']}" if ev.get("method") is not None else f"row label {run.method!r}"
            raise ValueError(f"{label} puts {first} ({', '.join(first_tags) or 'no additions'}) and {run.path} "
                             f"({', '.join(tags) or 'no additions'}) in one row; a row averages checkpoints "
                             "evaluated alike: evaluate them apart" + (", or leave eval.method out" if
                                                                      ev.get("method") is not None else ""))
    episodes = build_test_set(env_cfg, seed, ev["episodes"], ev["fixed_episodes"], ev.get("suites"))
    backend, num_envs, device = resolve_backend(ev)
    num_envs = min(num_envs, len(episodes))
    out_dir = _out_dir(ev, runs, env_id, seed, floor, run_kwargs[0]["hold_orientation"])
    print(f"[o3f] eval {env_id}: {len(runs)} checkpoint(s), {len(episodes)} test episodes each, backend {backend}, "
          f"{num_envs} envs; out {out_dir}")
    suite_names = list(dict.fromkeys(e.suite for e in episodes))
    methods: dict[str, dict] = {}
    env, made_with = None, None
    try:
        for run, kwargs in zip(runs, run_kwargs):
            if kwargs != made_with:  # VPG's primitives need another controller than O3F's executor
                if env is not None:
                    env.close()
                env, made_with = make_vec_env(env_id, num_envs, backend=backend, device=device, **kwargs), kwargs
            venv = make_venv(run, env, seed)
            agent = make_agent(run, venv, ev, env_id)
            with tqdm(total=len(episodes), desc=f"eval {run.path.parent.name}/{run.path.name}", unit="ep",
                      disable=not ev.get("progress", True)) as bar:
                records, option_rows = [], []
                try:
                    with sampling_seed(seed):
                        records[:] = run_episodes(venv, agent, episodes, progress=bar, records=records,
                                                  option_rows=option_rows)  # in test-set order, as option_rows
                except WorkerDied as err:
                    raise _partial(err, out_dir, methods, run, records, episodes) from None
            per_suite = {s: summarize([r for r in records if r["suite"] == s]) for s in suite_names}
            methods.setdefault(run.method, dict(checkpoints=[]))["checkpoints"].append(
                dict(path=str(run.path), executor=run.executor, free_goals=run.free_goals, no_repeat=run.no_repeat,
                     skip_reached=run.skip_reached,
                     **{k: kwargs.get(k, off) for k, off in ACTION_SETTINGS.items()},
                     suites=per_suite,
                     episodes=records, options=option_rows))
            if ev.get("oet_pictures") and run is runs[0]:
                _oet_pictures(venv, episodes, out_dir)
    finally:
        if env is not None:
            env.close()
    columns = list(env_cfg.get("table_columns", []))
    fixed = [s for s in suite_names if env_cfg["test_suites"][s].get("fixed")]
    for v in methods.values():
        v["aggregate"] = aggregate([ck["suites"] for ck in v["checkpoints"]], columns, fixed)
    results = dict(env_id=env_id, seed=seed, backend=backend, num_envs=num_envs, methods=methods,
                   test_set=dict(suites=suite_names, columns=columns,
                                 fixed={s: bool(env_cfg["test_suites"][s].get("fixed")) for s in suite_names},
                                 levels={s: env_cfg["test_suites"][s]["level"] for s in suite_names},
                                 counts={s: sum(e.suite == s for e in episodes) for s in suite_names},
                                 seed_formula=f"{TEST_SEED_BASE} + seed * {SET_STRIDE} + suite * {SUITE_STRIDE} + k"),
                   paper=env_cfg.get("paper_results") if ev.get("paper_rows", True) else None,
                   config=dict(eval=ev, task=env_cfg["task"]))
    if ev.get("video"):
        results["videos"] = record_videos(cfg, runs[0], out_dir / "videos", backend, device, num_envs)
    paths = write_results(results, out_dir)
    print(markdown(results))
    print(f"[o3f] wrote {', '.join(str(p) for p in paths.values())}")
    return dict(results=results, out_dir=str(out_dir), paths={k: str(p) for k, p in paths.items()})


def _partial(err: WorkerDied, out_dir: Path, methods: dict, run: Run, records: list, episodes: list) -> WorkerDied:
    """A sim worker died mid-evaluation: the finished episodes (of every checkpoint so far) go to
    episodes_partial.csv; the error names the ones lost."""
    rows = [dict(method=m, checkpoint=ck["path"], **r) for m, v in methods.items() for ck in v["checkpoints"]
            for r in ck["episodes"]] + [dict(method=run.method, checkpoint=str(run.path), **r) for r in records]
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "episodes_partial.csv"
    path.write_text(to_csv(rows))
    done = {(r["suite"], r["index"]) for r in records}
    lost = [f"{e.suite}/{e.index}" for e in episodes if (e.suite, e.index) not in done]
    shown = ", ".join(lost[:12]) + (f" and {len(lost) - 12} more" if len(lost) > 12 else "")
    return WorkerDied(f"{err}, evaluating {run.path}: wrote the {len(rows)} finished episode(s) to {path}; "
                      f"lost {len(lost)} of this checkpoint's (suite/index): {shown}")


def _oet_pictures(venv, episodes: list[EvalEpisode], out_dir: Path) -> None:
    """oet_<suite>.png: the planner's OET of each suite's first test scene (what the policy sees)."""
    from o3f_maniskill.plot import oet_figure

    firsts = list({e.suite: e for e in reversed(episodes)}.values())[::-1]
    voxel = venv.states.grid.voxel_size
    for start in range(0, len(firsts), venv.num_envs):
        batch = firsts[start:start + venv.num_envs]
        plan = [(e.seed, dict(e.reset)) for e in batch] + [(SPARE_SEED - i, {}) for i in range(venv.num_envs - len(batch))]
        venv.env.plan_episodes(plan)
        venv.reset()
        oet = venv.states.planner_obs(venv.scene())["oet"][:, 0].cpu()
        for i, e in enumerate(batch):
            oet_figure(oet[i], voxel, out_dir / f"oet_{e.suite}.png", f"{e.suite}: test episode 0 (seed {e.seed})")
    venv.env.plan_episodes(None)
