"""Evidence that O3F learns, on the 2 CPU cores of a dev machine, in under 45 minutes.

    python benchmarks/learning_smoke.py            # ~40 min: both phases, JSON + PNG in benchmarks/results/

(a) executor: train.py's executor mode on an easy option distribution (one cube on the table,
    table targets 8-15 cm away from it, within 35 degrees of straight away from the robot: sampler
    mode "nearby"); its deterministic option success rate is
    measured on held-out seeds before training and after.
(b) planner: train.py's planner mode over that executor, frozen, on easy O3FGrasp-v0 scenes; its
    deterministic options are compared with uniformly random options over the same seeds by the
    paper's planner reward per decision, task failures and option success.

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
# PPO as the authors' released code (official-code-notes "PPO settings"), fewer epochs for 2 cores
PPO = [f"++agent.{lv}.algorithm.{k}={v}" for lv in ("executor", "planner") for k, v in
       (("entropy_coef", 0.0), ("value_loss_coef", 0.5), ("max_grad_norm", 0.5), ("num_learning_epochs", 4),
        ("schedule", "adaptive"), ("desired_kl", 0.01))]
COMMON = ["agent=o3f_cpu", "train.num_envs=2", "train.backend=cpu", "train.torch_threads=1", *PPO]
EXECUTOR = [*COMMON, *ONE_CUBE, "env.task.level=easy", "train.mode=executor", "agent.num_steps_per_env=256",
            "++o3f.sampler.modes=[nearby]", "++o3f.sampler.in_air_probability=0.0",
            "++o3f.sampler.nearby_angle=[-0.6,0.6]",  # pushes away from the robot, as ManiSkill's PushCube
            "++o3f.options.tolerance_train=0.05",  # the authors' deployment tolerance (train: 0.02)
            "++o3f.rewards.executor.variant=authors"]
PLANNER = [*COMMON, "env.task.level=easy", "train.mode=planner", "agent.num_steps_per_env=64",
           "agent.planner.decisions_per_update=32", "++o3f.options.tolerance_train=0.05"]
EVAL_SEED = 10_000  # training runs use seed 0 (envs 0, 1); evaluation scenes and options come from these


def config(overrides: list[str]) -> dict:
    with initialize_config_module(config_module="o3f_maniskill.configs", version_base=None):
        return OmegaConf.to_container(compose("train", overrides=overrides), resolve=True)


def measure(run_dir: Path, checkpoint: str, steps: int, options: str) -> dict:
    """Deterministic policy of `checkpoint` for `steps` env steps per env on held-out seeds;
    options from the sampler ("sampled"), the planner ("planner") or uniform ("random")."""
    from o3f_maniskill.agents.policy import OptionPolicy
    from o3f_maniskill.agents.runner import RandomOptions
    from o3f_maniskill.rewards import planner_reward
    from o3f_maniskill.vec_env import ExecutorVecEnv, make_vec_env

    cfg = yaml.safe_load((run_dir / "config.yaml").read_text())
    env_kwargs = dict(cfg["env"]["task"])
    env_kwargs["report_object_grasps"] = cfg["o3f"]["rewards"]["executor"]["variant"] == "authors"
    env = make_vec_env(cfg["env"]["env_id"], cfg["train"]["num_envs"], backend="cpu", **env_kwargs)
    try:
        venv = ExecutorVecEnv(env, cfg["o3f"], seed=EVAL_SEED)
        policy = OptionPolicy.load(checkpoint, venv)
        if options == "planner":
            venv.restart(policy.options(venv))
        elif options == "random":
            venv.restart(RandomOptions(venv.max_options, venv.num_envs, venv.device, seed=EVAL_SEED))
        counts = dict(options=0, reached=0, failed=0, timeout=0, task_failed=0, episodes=0, task_success=0)
        decision_rewards = []
        obs = venv.get_observations()
        for _ in range(steps):
            obs, _, over, extras = venv.step(policy.act(obs))
            o = extras["options"]
            counts["options"] += int(over.sum())
            counts["reached"] += int((o["reached"] & over).sum())
            counts["failed"] += int((o["failed"] & over).sum())
            counts["timeout"] += int((o["out_of_time"] & over).sum())
            counts["task_failed"] += int(o["task_failed"].sum())
            counts["episodes"] += int(o["episode_over"].sum())
            counts["task_success"] += int(o["task_success"].sum())
            if over.any():
                r = planner_reward(cfg["o3f"]["rewards"]["planner"], o["task_success"], o["task_failed"],
                                   o["decision_limit"] | o["truncated"], o["task_progress"])
                decision_rewards += r[over].tolist()
    finally:
        env.close()
    n = max(counts["options"], 1)
    return dict(counts, option_success_rate=counts["reached"] / n, option_failure_rate=counts["failed"] / n,
                task_failures_per_decision=counts["task_failed"] / n,
                mean_planner_reward_per_decision=sum(decision_rewards) / max(len(decision_rewards), 1),
                env_steps=steps * venv.num_envs, options_from=options)


def plot(histories: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(histories), figsize=(6 * len(histories), 4))
    for ax, (title, (hist, key, label)) in zip(axes, histories.items()):
        xs = [h["env_steps"] for h in hist if h.get(key) is not None]
        ys = [h[key] for h in hist if h.get(key) is not None]
        ax.plot(xs, ys)
        ax.set_xlabel("env steps (this phase)")
        ax.set_ylabel(label)
        ax.set_title(title)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main():
    from o3f_maniskill.agents.launch import train

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--executor-minutes", type=float, default=24.0)
    ap.add_argument("--planner-minutes", type=float, default=10.0)
    ap.add_argument("--eval-steps", type=int, default=500, help="env steps per env for each measurement")
    ap.add_argument("--out", default="benchmarks/results")
    ap.add_argument("--runs", default="runs/learning_smoke")
    args = ap.parse_args()
    out, runs = Path(args.out), Path(args.runs) / time.strftime("%Y%m%d-%H%M%S")
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    result = dict(command="python benchmarks/learning_smoke.py " + " ".join(
        f"--{k.replace('_', '-')}={v}" for k, v in vars(args).items() if k not in ("out", "runs")))

    # (a) executor: untrained checkpoint (0 steps), then a timed run from the same seed
    ex_dir = runs / "executor"
    untrained = train(config([*EXECUTOR, "train.total_steps=0", f"run_dir={runs / 'untrained'}",
                              "train.progress=false"]))
    ex = train(config([*EXECUTOR, "train.total_steps=100000000", f"train.time_limit_s={args.executor_minutes * 60}",
                       f"run_dir={ex_dir}"]))
    before = measure(ex_dir, untrained["checkpoint"], args.eval_steps, "sampled")
    after = measure(ex_dir, ex["checkpoint"], args.eval_steps, "sampled")
    result["executor"] = dict(overrides=EXECUTOR, train=ex, untrained=before, trained=after)

    # (b) planner over the frozen executor, against random options
    pl_dir = runs / "planner"
    pl = train(config([*PLANNER, "train.total_steps=100000000", f"train.time_limit_s={args.planner_minutes * 60}",
                       f"train.executor_checkpoint={ex['checkpoint']}", f"run_dir={pl_dir}"]))
    trained_planner = measure(pl_dir, pl["checkpoint"], args.eval_steps, "planner")
    random_options = measure(pl_dir, pl["checkpoint"], args.eval_steps, "random")
    result["planner"] = dict(overrides=PLANNER, train=pl, trained=trained_planner, random=random_options)
    result["minutes"] = (time.time() - t0) / 60

    hist_ex = json.loads((ex_dir / "history.json").read_text())
    hist_pl = json.loads((pl_dir / "history.json").read_text())
    base = hist_pl[0]["env_steps"] if hist_pl else 0
    for h in hist_pl:
        h["env_steps"] -= base
    plot({"(a) executor, one cube, nearby table targets": (hist_ex, "option_success", "option success (last 200)"),
          "(b) planner over the frozen executor, easy scenes": (hist_pl, "planner_decision_reward",
                                                                "mean planner reward per decision")},
         out / "learning_smoke.png")
    result["curves"] = str(out / "learning_smoke.png")
    (out / "learning_smoke.json").write_text(json.dumps(result, indent=2))
    print(json.dumps({k: result[k] for k in ("minutes", "curves")}, indent=2))
    print("executor option success: untrained %.3f -> trained %.3f" % (before["option_success_rate"],
                                                                        after["option_success_rate"]))
    print("planner reward per decision: random %.3f vs trained %.3f" % (
        random_options["mean_planner_reward_per_decision"], trained_planner["mean_planner_reward_per_decision"]))


if __name__ == "__main__":
    main()
