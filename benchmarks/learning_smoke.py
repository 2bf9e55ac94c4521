"""Evidence that O3F learns, on the 2 CPU cores of a dev machine, in under 45 minutes.

    python benchmarks/learning_smoke.py            # ~43 min: all three phases, JSON + PNG in benchmarks/results/

(a) executor: train.py's executor mode on an easy option distribution (one cube on the table
    near the gripper's rest position, table targets 8-15 cm from it towards the robot, within 35
    degrees: sampler mode "nearby"); its deterministic option success rate is
    measured on held-out seeds before training and after.
(b) planner: train.py's planner mode over that executor, frozen, on easy O3FGrasp-v0 scenes; its
    deterministic options are compared with uniformly random options over the same seeds by the
    paper's planner reward per decision, task success and failures, and option success.
(c) as (b), over the scripted pick-and-place executor (train.executor=scripted): a CPU-trained
    executor cannot grasp yet, so only this one lets the planner's task succeed at all.

Both phases go through o3f_maniskill.agents.launch.train with the same Hydra config as train.py;
the overrides are listed below and saved in the JSON. Learning curves come from the runs' history.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch
import yaml
from hydra import compose, initialize_config_module
from omegaconf import OmegaConf

ONE_CUBE = [f"env.task.levels.{lv}.{k}=[0,0]" for lv in ("easy", "medium", "hard")
            for k in ("on_top", "sides", "under", "free")]
# PPO as the authors' released code (docs/sources.md "PPO settings"), fewer epochs for 2 cores
PPO = [f"++agent.{lv}.algorithm.{k}={v}" for lv in ("executor", "planner") for k, v in
       (("entropy_coef", 0.0), ("value_loss_coef", 0.5), ("max_grad_norm", 0.5), ("num_learning_epochs", 4),
        ("schedule", "adaptive"), ("desired_kl", 0.01))]
COMMON = ["agent=o3f_cpu", "train.num_envs=2", "train.backend=cpu", "train.torch_threads=1", *PPO]
EXECUTOR = [*COMMON, *ONE_CUBE, "env.task.level=easy", "train.mode=executor", "agent.num_steps_per_env=256",
            "++o3f.sampler.modes=[nearby]", "++o3f.sampler.in_air_probability=0.0",
            # cubes start under the gripper's rest position (x ~ 0); goals lie 8-15 cm towards the
            # robot (-x, within 35 degrees): the gripper drops behind the cube and pulls it back
            "env.task.target_region=[[-0.10,-0.15],[0.05,0.15]]", "++o3f.sampler.nearby_angle=[2.54,3.74]",
            "++o3f.options.tolerance_train=0.05",  # the authors' deployment tolerance (train: 0.02)
            "++o3f.rewards.executor.variant=authors"]
PLANNER = [*COMMON, "env.task.level=easy", "train.mode=planner", "agent.num_steps_per_env=64",
           "agent.planner.decisions_per_update=32", "++o3f.options.tolerance_train=0.05",
           "agent.planner.option_ends=train", "agent.planner.train_scenes=null"]  # as measured: the level and tolerance above
EVAL_SEED = 10_000  # training runs use seed 0 (envs 0, 1); evaluation scenes and options come from these


def config(overrides: list[str]) -> dict:
    with initialize_config_module(config_module="o3f_maniskill.configs", version_base=None):
        return OmegaConf.to_container(compose("train", overrides=overrides), resolve=True)


def measure(run_dir: Path, checkpoint: str, steps: int, options: str, scripted: bool = False,
            stochastic: bool = False) -> dict:
    """The policy of `checkpoint` for `steps` env steps per env on held-out seeds; options from the
    sampler ("sampled"), the planner ("planner", deterministic) or uniform ("random"); the executor is
    the checkpoint's (its mean action, or sampled with `stochastic`) or the scripted one."""
    from o3f_maniskill.agents.policy import OptionPolicy
    from o3f_maniskill.agents.proposers import RandomOptions, SampledOptions, give_options, start_options
    from o3f_maniskill.agents.scripted import scripted_executor_for
    from o3f_maniskill.rewards import decision_reward
    from o3f_maniskill.batched_env import make_vec_env
    from o3f_maniskill.executor_env import ExecutorVecEnv

    cfg = yaml.safe_load((run_dir / "config.yaml").read_text())
    env_kwargs = dict(cfg["env"]["task"])
    env_kwargs["report_object_grasps"] = cfg["o3f"]["rewards"]["executor"]["variant"] == "authors"
    env = make_vec_env(cfg["env"]["env_id"], cfg["train"]["num_envs"], backend="cpu", **env_kwargs)
    try:
        venv = ExecutorVecEnv(env, cfg["o3f"], seed=EVAL_SEED)
        policy = OptionPolicy.load(checkpoint, venv)
        proposer = (policy.proposer(venv) if options == "planner" else
                    RandomOptions(venv.option_space, venv.max_options, venv.device, seed=EVAL_SEED) if options == "random"
                    else SampledOptions.for_env(venv, seed=EVAL_SEED))
        obs = start_options(venv, proposer)
        if scripted:
            act = scripted_executor_for(cfg["agent"], venv)
        else:
            torch.manual_seed(EVAL_SEED)  # the sampled actions, too, are the same every run
            act = lambda obs: policy.act(obs, stochastic=stochastic)  # noqa: E731
        counts = dict(options=0, reached=0, failed=0, timeout=0, task_failed=0, episodes=0, task_success=0)
        decision_rewards = []
        for _ in range(steps):
            _, _, over, extras = venv.step(act(obs))
            o = extras["outcome"]
            obs = give_options(venv, proposer, over, o.episode_over)
            counts["options"] += int(over.sum())
            counts["reached"] += int((o.option_reached & over).sum())
            counts["failed"] += int((o.option_failed & over).sum())
            counts["timeout"] += int((o.option_out_of_time & over).sum())
            counts["task_failed"] += int(o.failure.sum())
            counts["episodes"] += int(o.episode_over.sum())
            counts["task_success"] += int(o.success.sum())
            if over.any():
                decision_rewards += decision_reward(cfg["o3f"]["rewards"]["planner"], o)[over].tolist()
    finally:
        env.close()
    n = max(counts["options"], 1)
    return dict(counts, option_success_rate=counts["reached"] / n, option_failure_rate=counts["failed"] / n,
                task_success_per_episode=counts["task_success"] / max(counts["episodes"], 1),
                decisions_per_episode=counts["options"] / max(counts["episodes"], 1),
                task_failures_per_decision=counts["task_failed"] / n,
                mean_planner_reward_per_decision=sum(decision_rewards) / max(len(decision_rewards), 1),
                env_steps=steps * venv.num_envs, options_from=options,
                executor="scripted" if scripted else ("sampled actions" if stochastic else "mean action"))


def measure_executor(run_dir: Path, untrained: str, trained: str, steps: int) -> dict:
    """Option success before and after training: with the mean action (deterministic) and with
    actions sampled from the policy (as in training)."""
    return {f"{name}{suffix}": measure(run_dir, ckpt, steps, "sampled", stochastic=stochastic)
            for name, ckpt in (("untrained", untrained), ("trained", trained))
            for suffix, stochastic in (("", False), ("_sampled", True))}


def remeasure(run_root: Path, steps: int, out: Path) -> dict:
    """Measure a finished smoke run's checkpoints again (e.g. with more steps), without training."""
    from o3f_maniskill.agents.checkpoint import newest_checkpoint

    result = dict(command=f"python benchmarks/learning_smoke.py --remeasure {run_root} --eval-steps {steps}")
    if (run_root / "executor").is_dir():
        train_summary = json.loads((run_root / "executor" / "summary.json").read_text())
        result["executor"] = dict(overrides=EXECUTOR, train=train_summary, **measure_executor(
            run_root / "executor", str(newest_checkpoint(run_root / "untrained")),
            str(newest_checkpoint(run_root / "executor")), steps))
    for phase in ("planner", "scripted"):
        run_dir = run_root / phase
        if run_dir.is_dir():
            ckpt, scripted = str(newest_checkpoint(run_dir)), phase == "scripted"
            result[phase] = dict(train=json.loads((run_dir / "summary.json").read_text()),
                                 trained=measure(run_dir, ckpt, steps, "planner", scripted),
                                 random=measure(run_dir, ckpt, steps, "random", scripted))
    (out / "learning_smoke_remeasured.json").write_text(json.dumps(result, indent=2))
    return result


def plot(histories: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(histories), figsize=(6 * len(histories), 4), squeeze=False)
    for ax, (title, (hist, key, label)) in zip(axes[0], histories.items()):
        xs = [h["env_steps"] for h in hist if h.get(key) is not None]
        ys = [h[key] for h in hist if h.get(key) is not None]
        ax.plot(xs, ys)
        ax.set_xlabel("env steps (this phase)")
        ax.set_ylabel(label)
        ax.set_title(title)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


PHASES = ("executor", "planner", "scripted")


def main():
    from o3f_maniskill.agents.launch import train

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--phases", default=",".join(PHASES), help=f"comma-separated, of {PHASES}")
    ap.add_argument("--executor-minutes", type=float, default=19.0)
    ap.add_argument("--planner-minutes", type=float, default=5.0)
    ap.add_argument("--scripted-minutes", type=float, default=12.0)
    ap.add_argument("--eval-steps", type=int, default=1000, help="env steps per env for each measurement")
    ap.add_argument("--out", default="benchmarks/results")
    ap.add_argument("--runs", default="runs/learning_smoke")
    ap.add_argument("--remeasure", metavar="RUN", help="only measure the checkpoints of a finished run folder")
    args = ap.parse_args()
    if args.remeasure:
        Path(args.out).mkdir(parents=True, exist_ok=True)
        print(json.dumps(remeasure(Path(args.remeasure), args.eval_steps, Path(args.out)), indent=2))
        return
    phases = [p for p in args.phases.split(",") if p]
    unknown = sorted(set(phases) - set(PHASES))
    if unknown or ("planner" in phases and "executor" not in phases):
        ap.error(f"--phases={args.phases!r}: allowed {PHASES}; 'planner' needs 'executor' (it reuses that executor)")
    out, runs = Path(args.out), Path(args.runs) / time.strftime("%Y%m%d-%H%M%S")
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    result = dict(command="python benchmarks/learning_smoke.py " + " ".join(
        f"--{k.replace('_', '-')}={v}" for k, v in vars(args).items() if k not in ("out", "runs")))
    curves = {}
    budget = "train.total_steps=100000000"  # the time limit ends each phase

    if "executor" in phases:  # (a) untrained checkpoint (0 steps), then a timed run from the same seed
        ex_dir = runs / "executor"
        untrained = train(config([*EXECUTOR, "train.total_steps=0", f"run_dir={runs / 'untrained'}",
                                  "train.progress=false"]))
        ex = train(config([*EXECUTOR, budget, f"train.time_limit_s={args.executor_minutes * 60}", f"run_dir={ex_dir}"]))
        result["executor"] = dict(overrides=EXECUTOR, train=ex, **measure_executor(ex_dir, untrained["checkpoint"],
                                                                                     ex["checkpoint"], args.eval_steps))
        curves["(a) executor: option success in training (stochastic)"] = (
            _history(ex_dir), "option_success", "option success (last 200 options)")
        (out / "learning_smoke.json").write_text(json.dumps(result, indent=2))  # kept if a later phase fails

    for phase in ("planner", "scripted"):  # (b) over the learned executor, (c) over the scripted one
        if phase not in phases:
            continue
        run_dir = runs / phase
        minutes = args.planner_minutes if phase == "planner" else args.scripted_minutes
        executor = ([f"train.executor_checkpoint={result['executor']['train']['checkpoint']}"] if phase == "planner"
                    else ["train.executor=scripted"])
        overrides = [*PLANNER, *executor]
        pl = train(config([*overrides, budget, f"train.time_limit_s={minutes * 60}", f"run_dir={run_dir}"]))
        scripted = phase == "scripted"
        result[phase] = dict(overrides=overrides, train=pl,
                             trained=measure(run_dir, pl["checkpoint"], args.eval_steps, "planner", scripted),
                             random=measure(run_dir, pl["checkpoint"], args.eval_steps, "random", scripted))
        label = "learned" if phase == "planner" else "scripted"
        curves[f"({'b' if phase == 'planner' else 'c'}) planner over the {label} executor: reward per decision"] = (
            _history(run_dir), "planner_decision_reward", "mean planner reward per decision (update batches)")
        (out / "learning_smoke.json").write_text(json.dumps(result, indent=2))
    result["minutes"] = (time.time() - t0) / 60

    plot(curves, out / "learning_smoke.png")
    result["curves"] = str(out / "learning_smoke.png")
    (out / "learning_smoke.json").write_text(json.dumps(result, indent=2))
    print(f"{result['minutes']:.1f} minutes; {out / 'learning_smoke.json'}, {result['curves']}")
    if "executor" in result:
        r = result["executor"]
        for suffix, how in (("", "mean action"), ("_sampled", "sampled actions")):
            print(f"(a) executor option success ({how}): untrained {r['untrained' + suffix]['option_success_rate']:.3f}"
                  f" -> trained {r['trained' + suffix]['option_success_rate']:.3f}")
    for phase in ("planner", "scripted"):
        if phase in result:
            r = result[phase]
            print(f"({phase}) planner reward per decision: random options {r['random']['mean_planner_reward_per_decision']:.3f}"
                  f", trained planner {r['trained']['mean_planner_reward_per_decision']:.3f}; task success per episode: "
                  f"{r['random']['task_success_per_episode']:.3f} vs {r['trained']['task_success_per_episode']:.3f}")


def _history(run_dir: Path) -> list[dict]:
    """The run's per-iteration rows, env steps counted from the phase's start."""
    hist = json.loads((run_dir / "history.json").read_text())
    base = hist[0]["env_steps"] if hist else 0
    return [dict(h, env_steps=h["env_steps"] - base) for h in hist]


if __name__ == "__main__":
    main()
