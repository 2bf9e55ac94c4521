"""What `python train.py` does, as a function of the resolved config dict (train.py is Hydra only).

Picks the backend and the O3F preset, builds the batched env and the runner, handles resume and
a reused executor, writes the run folder (config.yaml, TensorBoard logs, checkpoints, summary.json).
"""

from __future__ import annotations

import contextlib
import copy
import datetime
import json
import os
import shlex
import sys
from pathlib import Path

import torch
import yaml

from o3f_maniskill.agents import distributed
from o3f_maniskill.agents.checkpoint import CheckpointError, load_checkpoint, newest_checkpoint
from o3f_maniskill.agents.distill import check_behavior
from o3f_maniskill.agents.flat_runner import FlatRunner
from o3f_maniskill.agents.modes import planner_proposes, resolve_mode, resolve_stages
from o3f_maniskill.agents.o3f_runner import O3FRunner
from o3f_maniskill.agents.proposers import PLANNER_RULES, trained_rule
from o3f_maniskill.agents.run_lock import RunLock
from o3f_maniskill.agents.scripted import scripted_executor_for
from o3f_maniskill.batched_env import make_vec_env
from o3f_maniskill.config import deep_update, load_o3f_config
from o3f_maniskill.evaluation import spelled, trained_actions
from o3f_maniskill.executor_env import ExecutorVecEnv
from o3f_maniskill.flat_env import FlatVecEnv
from o3f_maniskill.primitives import PrimitiveVecEnv

GPU_DEFAULT_ENVS = 2048  # ours: thousands of sub-scenes in one physx_cuda process (docs/design.md "Hardware")


def resolve_backend(train: dict) -> tuple[str, int, str]:
    """(backend, num_envs, policy device) from the train block."""
    backend = train["backend"]
    if backend not in ("auto", "gpu", "cpu"):
        raise ValueError(f"train.backend={backend!r}; allowed: auto, gpu, cpu")
    if backend == "auto":
        backend = "gpu" if torch.cuda.is_available() else "cpu"
    num_envs = train["num_envs"] or (GPU_DEFAULT_ENVS if backend == "gpu" else (os.cpu_count() or 1))
    if not isinstance(num_envs, int) or num_envs < 1:
        raise ValueError(f"train.num_envs={num_envs!r}: a positive int (or null for the backend's default)")
    device = train["device"] or ("cuda" if backend == "gpu" else "cpu")
    return backend, num_envs, device


def resumes(resume) -> bool:
    """Whether the `resume` setting continues a run (true, a run folder or a checkpoint) or starts one."""
    return resume not in (False, None, "false")


def resolve_run_dir(cfg: dict, env_id: str) -> tuple[Path, Path | None]:
    """(run folder, checkpoint to resume from or None)."""
    base = Path("runs") / env_id / cfg["agent"]["name"]
    resume = cfg["resume"]
    if not resumes(resume):
        stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
        run_dir = Path(cfg["run_dir"] or base / stamp)
        if newest_checkpoint(run_dir) is not None:  # a fresh run would mix (and prune) the old one's files
            raise CheckpointError(f"run_dir={str(run_dir)!r} already holds checkpoints: pass resume=true to "
                                  "continue that run, or another run_dir")
        return run_dir, None
    if resume in (True, "true"):
        if cfg["run_dir"]:
            run_dir = Path(cfg["run_dir"])
        else:
            runs = sorted(p for p in base.glob("*") if newest_checkpoint(p) is not None) if base.is_dir() else []
            if not runs:
                raise CheckpointError(f"resume=true: no run with a checkpoint under {str(base)!r}")
            run_dir = runs[-1]
        ckpt = newest_checkpoint(run_dir)
        if ckpt is None:
            raise CheckpointError(f"resume=true: no checkpoint (model_<i>.pt) in {str(run_dir)!r}")
        return run_dir, ckpt
    path = Path(resume)  # a run folder or a checkpoint file
    if path.is_dir():
        ckpt = newest_checkpoint(path)
        if ckpt is None:
            raise CheckpointError(f"resume={resume!r}: no checkpoint (model_<i>.pt) in that folder")
        return path, ckpt
    if path.is_file():
        return path.parent, path
    raise CheckpointError(f"resume={resume!r}: allowed are true, false, a run folder or a checkpoint file")


def _prepare(cfg: dict, env_id: str, ranks=None) -> dict:
    """What every agent's training needs first: backend, envs, device, the O3F preset, the run folder."""
    train_cfg = cfg["train"]
    backend, num_envs, device = resolve_backend(train_cfg)
    world, rank = (ranks.world_size, ranks.rank) if ranks is not None else (1, 0)
    if ranks is not None and backend == "gpu":
        device = f"cuda:{ranks.local_rank}"  # one GPU per rank, its sim and its policy
    # rank r's envs start from seed + r * num_envs (+ i): distinct episodes on every rank
    _check_seed(cfg["seed"], num_envs * world)
    preset = cfg["o3f_preset"]
    if preset == "auto":
        preset = "cpu" if backend == "cpu" else "default"
    # the preset, then what the agent's recipe trains with (agent.o3f), then the command line's o3f.*
    o3f_cfg = deep_update(deep_update(load_o3f_config(preset), cfg["agent"].get("o3f") or {}), cfg.get("o3f") or {})
    if train_cfg.get("torch_threads"):
        torch.set_num_threads(int(train_cfg["torch_threads"]))
    threads = update_threads(train_cfg, backend, ranks)
    if ranks is None:
        run_dir, resume_ckpt = resolve_run_dir(cfg, env_id)
    else:  # rank 0 names the folder (a timestamp), every rank resumes from the same checkpoint
        found = resolve_run_dir(cfg, env_id) if ranks.is_main else (None, None)
        found = distributed.broadcast([None if p is None else str(p) for p in found])
        run_dir, resume_ckpt = (None if p is None else Path(p) for p in found)
    torch.manual_seed(cfg["seed"] + rank)  # each rank its own action noise (the weights come from rank 0)
    return dict(backend=backend, num_envs=num_envs, device=device, preset=preset, o3f_cfg=o3f_cfg, run_dir=run_dir,
                resume_ckpt=resume_ckpt, env_seed=cfg["seed"] + rank * num_envs, main=rank == 0,
                update_threads=threads)


def _write_config(cfg: dict, setup: dict, mode: str) -> None:
    run_dir = setup["run_dir"]
    run_dir.mkdir(parents=True, exist_ok=True)
    resolved = dict(cfg, o3f=setup["o3f_cfg"], o3f_preset=setup["preset"],
                    train=dict(cfg["train"], backend=setup["backend"], num_envs=setup["num_envs"], device=setup["device"],
                               mode=mode))
    (run_dir / "config.yaml").write_text(yaml.safe_dump(json.loads(json.dumps(resolved)), sort_keys=False))
    if Path(sys.argv[0]).name == "train.py":  # the command line of each start (a resume adds one), to reproduce it
        args = sys.argv[1:]
        if not any(a.startswith("agent=") for a in args):  # agent=auto's pick depends on the machine: name it
            args.append(f"agent={cfg['agent']['name']}")
        with open(run_dir / "command.txt", "a") as f:
            f.write(shlex.join(["python", "train.py", *args]) + "\n")


def _finish(summary: dict, env_id: str, setup: dict) -> dict:
    summary.update(env_id=env_id, backend=setup["backend"], num_envs=setup["num_envs"], run_dir=str(setup["run_dir"]))
    if setup["main"]:
        (setup["run_dir"] / "summary.json").write_text(json.dumps(summary, indent=2))
        print("[o3f] " + ", ".join(f"{k}={_short(v)}" for k, v in summary.items()))
    return summary


def train(cfg: dict) -> dict:
    """Train as configured; returns the summary (also written to <run>/summary.json)."""
    cfg = copy.deepcopy(cfg)
    env_id, train_cfg, agent = cfg["env"]["env_id"], cfg["train"], cfg["agent"]
    if agent.get("name") == "auto":
        raise ValueError("agent 'auto' picks o3f, or the env's cpu_agent, in train.py (by CUDA); called directly, pass "
                         "agent=<name>")
    train_cfg["total_steps"] = resolve_total_steps(train_cfg, agent)
    train_cfg["executor_checkpoint"] = recipe_executor(train_cfg, agent, cfg["resume"])
    mode = resolve_mode(train_cfg, agent)  # every mode rule lives there
    for rule in PLANNER_RULES if mode == "flat" else ():  # ppo.yaml inherits o3f.yaml's planner block
        if trained_rule(agent.get("planner") or {}, rule):
            raise ValueError(f"agent.planner.{rule}=true: the flat PPO baseline has no planner for the rule to act on; "
                             "allowed: false")
    if mode == "vpg":
        return train_vpg(cfg)
    executor_kind = train_cfg.get("executor", "learned")
    agent["mode"] = mode
    ranks = None
    if train_cfg.get("distributed"):
        ranks = distributed.init(gpu=resolve_backend(train_cfg)[0] == "gpu")
    setup = _prepare(cfg, env_id, ranks)
    if setup["resume_ckpt"] is not None:
        resume_held(cfg["env"]["task"], setup["run_dir"])
        resume_rules(agent.get("planner") or {}, setup["run_dir"])
    if planner_proposes(agent, mode) and setup["resume_ckpt"] is None and not train_cfg.get("planner_checkpoint"):
        raise ValueError("agent.distill.options=planner: a trained planner proposes the distill stage's options; "
                         "give it with train.planner_checkpoint=<run folder or model_<i>.pt>")
    backend, num_envs, device, o3f_cfg = setup["backend"], setup["num_envs"], setup["device"], setup["o3f_cfg"]
    run_dir = setup["run_dir"]

    stages = resolve_stages(agent, mode)
    expected_cfg = deep_update(copy.deepcopy(cfg.get("expected_steps_per_s") or {}), agent.get("expected_steps_per_s") or {})
    expected = expected_text(expected_cfg, backend, num_envs, stages, train_cfg["total_steps"],
                             ranks.world_size if ranks is not None else 1)
    sim = "physx_cuda, one process" if backend == "gpu" else f"physx_cpu, {num_envs} worker processes"
    if ranks is not None:
        sim += f" per rank, {ranks.world_size} ranks"
    if setup["main"]:
        print(f"[o3f] {env_id}: backend {backend} ({sim}), {num_envs} envs, policy on {device}, "
              f"O3F preset {setup['preset']!r} ({o3f_cfg['oet']['voxel_size'] * 100:g} cm voxels), agent "
              f"{agent['name']!r}, mode {mode}{_stages_text(agent, mode, train_cfg['total_steps'])}; {expected}; run folder {run_dir}")
    if backend == "cpu" and agent["executor"]["actor"]["encoder_cfg"].get("channels", [32])[0] >= 32 and setup["main"]:
        print("[o3f] hint: the authors' Conv3d encoder is slow to train on CPU; agent=o3f_cpu is ~20x cheaper")

    env_kwargs = dict(cfg["env"]["task"])
    if o3f_cfg["rewards"]["executor"]["variant"] == "authors" and mode != "flat":
        env_kwargs["report_object_grasps"] = True  # the authors' first-grasp bonus needs per-object grasp flags
    flat_reward = agent.get("flat_reward", "planner")
    if mode == "flat" and flat_reward == "dense":
        env_kwargs["reward_mode"] = "normalized_dense"  # the task's ManiSkill dense reward
    lock = RunLock(run_dir) if setup["main"] else contextlib.nullcontext()
    with lock:
        return _train_locked(cfg, setup, mode, env_id, env_kwargs, flat_reward, executor_kind, ranks)


def _train_locked(cfg, setup, mode, env_id, env_kwargs, flat_reward, executor_kind, ranks) -> dict:
    """train()'s part that runs while the run folder is locked (RunLock): envs, runner, learning."""
    train_cfg, agent = cfg["train"], cfg["agent"]
    backend, num_envs, device, o3f_cfg = setup["backend"], setup["num_envs"], setup["device"], setup["o3f_cfg"]
    run_dir = setup["run_dir"]
    env = make_vec_env(env_id, num_envs, backend=backend, device=device,
                       max_worker_restarts=_worker_restarts(train_cfg), **env_kwargs)
    try:
        seed = setup["env_seed"]
        log_dir = run_dir if setup["main"] else None
        if mode == "flat":
            venv = FlatVecEnv(env, o3f_cfg, seed=seed, reward=flat_reward)
            runner = FlatRunner(venv, agent, log_dir=log_dir, device=device, env_id=env_id, ranks=ranks)
        else:
            # the scripted executor acts (train.executor=scripted), teaches (train.mode=distill), or
            # labels PPO fine-tuning's states for its behaviour term (mode executor from a checkpoint);
            # only then do the executor observations carry its privileged group
            teaches = "distill" in [name for name, _ in resolve_stages(agent, mode)]
            guides = (mode == "executor" and max(check_behavior(agent["finetune"])["behavior_weight"]) > 0 and
                      _fine_tunes(train_cfg, setup["resume_ckpt"]))
            uses_teacher = executor_kind == "scripted" or teaches or guides
            venv = ExecutorVecEnv(env, o3f_cfg, seed=seed, teacher_state=uses_teacher)
            scripted = scripted_executor_for(agent, venv) if uses_teacher else None
            runner = O3FRunner(venv, agent, log_dir=log_dir, device=device, env_id=env_id, scripted_executor=scripted,
                               ranks=ranks, seed=seed)
        resume_ckpt = setup["resume_ckpt"]
        if resume_ckpt is not None:
            runner.load(resume_ckpt)
            if setup["main"]:
                print(f"[o3f] resumed from {resume_ckpt} at {runner.counters['env_steps']} env steps")
        elif train_cfg["executor_checkpoint"]:
            runner.load_executor(train_cfg["executor_checkpoint"])
            if setup["main"]:
                role = {"executor": "PPO fine-tunes it, the critic warming up first" +
                        (", with the teacher's behaviour term" if scripted is not None else ""), "joint": "it learns on",
                        "distill": "the student starts from it"}
                print(f"[o3f] executor from {train_cfg['executor_checkpoint']} ({role.get(mode, 'frozen')})")
                trained, here = executor_held(train_cfg["executor_checkpoint"]), bool(env_kwargs.get("hold_orientation"))
                if trained is not None and trained != here:  # the same 4-D actions, another controller under them
                    print(f"[o3f] that executor trained with env.task.hold_orientation={str(trained).lower()}; this "
                          f"run: {str(here).lower()} (pass env.task.hold_orientation={str(trained).lower()} to match)")
        if resume_ckpt is None and train_cfg.get("planner_checkpoint"):
            runner.load_planner(train_cfg["planner_checkpoint"])
            if setup["main"]:
                learns = bool({"planner", "joint"} & {name for name, _ in resolve_stages(agent, mode)})
                role = " (it proposes the distill stage's options, frozen there)" if planner_proposes(agent, mode) else ""
                print(f"[o3f] planner {'starts' if learns else 'comes'} from {train_cfg['planner_checkpoint']}{role}")
        if setup["main"]:
            _write_config(cfg, setup, mode)
        summary = runner.learn(int(train_cfg["total_steps"]), progress=bool(train_cfg.get("progress", True)) and
                               setup["main"], time_limit_s=train_cfg.get("time_limit_s"),
                               update_threads=setup["update_threads"])
    finally:
        env.close()
    return _finish(summary, env_id, setup)


def executor_held(path) -> bool | None:
    """Whether the run of executor checkpoint `path` (a model_<i>.pt or its run folder) trained with
    env.task.hold_orientation (null there: off); None where its folder has no config.yaml."""
    folder = Path(path) if Path(path).is_dir() else Path(path).parent
    if not (folder / "config.yaml").is_file():
        return None
    return bool(trained_actions(yaml.safe_load((folder / "config.yaml").read_text()))["hold_orientation"])


def resume_held(task: dict, run_dir) -> None:
    """A resumed run goes on with the held orientation it trained with: env.task.hold_orientation null takes
    the run's (its config.yaml), another explicit value is refused (eval.py reads the run's config)."""
    trained = executor_held(run_dir)
    now = task.get("hold_orientation")
    if trained is None or now == trained:
        return
    if now is None:
        task["hold_orientation"] = trained
        return
    raise ValueError(f"env.task.hold_orientation={spelled(now)}: run {run_dir} trained with {spelled(trained)}; "
                     "resume it as it trained (leave the setting out) or start a new run")


def resume_rules(planner_cfg: dict, run_dir) -> None:
    """A resumed run goes on under the planner's scripted rules it trained with (its config.yaml's
    agent.planner.<rule>, PLANNER_RULES): another value is refused. Both default to false, so a rule left off
    the resume's command line would otherwise turn off silently, and eval.py then read it as never trained."""
    path = Path(run_dir) / "config.yaml"
    if not path.is_file():
        return
    trained = yaml.safe_load(path.read_text()).get("agent", {}).get("planner") or {}
    for rule in PLANNER_RULES:
        was, now = trained_rule(trained, rule), trained_rule(planner_cfg, rule)
        if was != now:
            raise ValueError(f"agent.planner.{rule}={spelled(now)}: run {run_dir} trained with {spelled(was)}; "
                             f"resume it with agent.planner.{rule}={spelled(was)} or start a new run")


def _fine_tunes(train_cfg: dict, resume_ckpt) -> bool:
    """Mode executor fine-tunes a loaded executor: one given now, or, on resume, the run's (its counters
    say so, whether or not the resume repeats train.executor_checkpoint)."""
    if resume_ckpt is not None:
        return bool(load_checkpoint(resume_ckpt, "cpu").get("counters", {}).get("fine_tuning"))
    return bool(train_cfg["executor_checkpoint"])


def recipe_executor(train_cfg: dict, agent: dict, resume) -> str | None:
    """The executor a fresh run loads: train.executor_checkpoint, or, where that is null in mode planner
    with a learned executor, the agent's own (`agent.executor_checkpoint`: o3f_cpu_collect's grasping
    executor). A resume loads its executor from its checkpoint, so it takes none from the agent.

    The agent's path is read from where train.py runs (the repo's root under make); one that is not
    there is refused here, naming both keys, before any env starts."""
    given = train_cfg.get("executor_checkpoint")
    own = agent.get("executor_checkpoint")
    if given or not own or resumes(resume) or train_cfg.get("executor", "learned") != "learned" or train_cfg["mode"] != "planner":
        return given
    if not Path(own).exists():
        raise CheckpointError(f"agent {agent['name']!r} trains a planner over agent.executor_checkpoint={own!r}, "
                              f"which is not there from {os.getcwd()}: run from the repo's root, or give an executor "
                              "with train.executor_checkpoint=<run folder or model_<i>.pt>")
    return own


def resolve_total_steps(train_cfg: dict, agent: dict) -> int:
    """train.total_steps, or the agent's own budget (its `total_steps`) when that is null."""
    steps = train_cfg.get("total_steps")
    if steps is None:
        steps = agent.get("total_steps")
    if not isinstance(steps, int) or isinstance(steps, bool) or steps < 0:
        raise ValueError(f"train.total_steps={train_cfg.get('total_steps')!r} (agent {agent['name']!r} total_steps="
                         f"{agent.get('total_steps')!r}): an int >= 0 of env steps (0: save the untrained policy)")
    return steps


def update_threads(train_cfg: dict, backend: str, ranks=None) -> int | None:
    """torch threads for the policy updates: train.update_threads, or null: on CPU sim workers (which
    wait while the main process updates) every core, shared among torchrun's ranks; on the GPU
    backend torch's setting is left alone (None)."""
    n = train_cfg.get("update_threads")
    if n is None:
        if backend != "cpu":
            return None
        world = ranks.world_size if ranks is not None else 1
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
        return max(1, cores // world)  # the cores this process may use (a cluster job's share, not the host's)
    if not isinstance(n, int) or isinstance(n, bool) or n < 1:
        raise ValueError(f"train.update_threads={n!r}: a positive int of torch threads, or null (every core on CPU)")
    return n


def _check_seed(seed, num_envs: int) -> None:
    if not isinstance(seed, int) or not 0 <= seed <= 2**31 - 1 - num_envs:
        # env i starts from seed + i; eval.py's test episodes use seeds from 2**31 up (evaluation.py)
        raise ValueError(f"seed={seed!r}: training seeds must be ints in 0..{2**31 - 1 - num_envs} "
                         "(with this many envs), below eval.py's test-set seeds")


def train_vpg(cfg: dict) -> dict:
    """agent=vpg: VPG's DQN over push and grasp primitives (agents/vpg.py) on the same task and budget."""
    from o3f_maniskill.agents.vpg import VPGRunner

    env_id, train_cfg, agent = cfg["env"]["env_id"], cfg["train"], cfg["agent"]
    setup = _prepare(cfg, env_id)
    backend, num_envs, device, o3f_cfg = setup["backend"], setup["num_envs"], setup["device"], setup["o3f_cfg"]
    print(f"[o3f] {env_id}: VPG, backend {backend}, {num_envs} envs, Q-nets on {device}, "
          f"{o3f_cfg['oet']['voxel_size'] * 100:g} cm heightmap pixels; run folder {setup['run_dir']}")
    env_kwargs = dict(cfg["env"]["task"], control_mode=agent["control_mode"])
    with RunLock(setup["run_dir"]):
        env = make_vec_env(env_id, num_envs, backend=backend, device=device,
                           max_worker_restarts=_worker_restarts(train_cfg), **env_kwargs)
        try:
            venv = PrimitiveVecEnv(env, o3f_cfg, agent["primitives"], seed=cfg["seed"])
            runner = VPGRunner(venv, agent, log_dir=setup["run_dir"], device=device, env_id=env_id, seed=cfg["seed"])
            if setup["resume_ckpt"] is not None:
                runner.load(setup["resume_ckpt"])
                print(f"[o3f] resumed from {setup['resume_ckpt']} at {runner.counters['env_steps']} env steps")
            _write_config(cfg, setup, "vpg")
            summary = runner.learn(int(train_cfg["total_steps"]), progress=bool(train_cfg.get("progress", True)),
                                   time_limit_s=train_cfg.get("time_limit_s"),
                                   update_threads=setup["update_threads"])
        finally:
            env.close()
    return _finish(summary, env_id, setup)


def _worker_restarts(train_cfg: dict) -> int:
    n = train_cfg.get("max_worker_restarts", 3)
    if not isinstance(n, int) or n < 0:
        raise ValueError(f"train.max_worker_restarts={n!r}: an int >= 0")
    return n


def expected_text(expected: dict, backend: str, num_envs: int, stages: list, total_steps: int, world: int = 1) -> str:
    """'expected ~25 env steps/s (distill), ~46 env steps/s (planner): ~2.0 h' from train.yaml's
    `expected_steps_per_s` (per mode, or one figure for all; null or 0: not measured): per CPU
    worker (`num_envs` a rank) or per GPU process, times the `world` ranks."""
    def rate(name):
        v = expected.get("gpu") if backend == "gpu" else expected.get("cpu_per_worker")
        v = v.get(name) if isinstance(v, dict) else v
        if not v or v <= 0:
            return None
        return v * world * (num_envs if backend != "gpu" else 1)

    rates = [(name, share, rate(name)) for name, share in stages]
    if any(r is None for _, _, r in rates):
        return "expected env steps/s: unmeasured"
    hours = sum(share * total_steps / r for _, share, r in rates) / 3600
    return "expected " + ", ".join(f"~{r:.0f} env steps/s ({name})" for name, _, r in rates) + f": ~{hours:.1f} h"


def _stages_text(agent: dict, mode: str, total_steps: int) -> str:
    """' (distill 100,000 -> planner 150,000 env steps)' for a sequential run."""
    if mode != "sequential":
        return f" ({total_steps:,} env steps)"
    return " (" + " -> ".join(f"{name} {round(share * total_steps):,}" for name, share in resolve_stages(agent, mode)) + \
        " env steps)"


def _short(v):
    return f"{v:.3f}" if isinstance(v, float) else v
