"""Plots: learning curves from training runs' TensorBoard logs, and pictures of an OET.

    python -m o3f_maniskill.plot RUN_DIR [RUN_DIR ...] [-o curves.png] [--tag O3F/task_success]
    python -m o3f_maniskill.plot --oet [--env O3FGrasp-v0] [--level hard | --layout 3] [--seed 0] [-o oet.png]

Curves: one line per method (the run's agent `method`, e.g. O3F; or --labels), the mean over its
runs (training seeds) on a common env-step grid, with a +-1 std band; the grid ends where the
shortest run of the method ends, so every point averages all of its seeds.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: no display on training machines
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import yaml  # noqa: E402
from matplotlib.colors import ListedColormap  # noqa: E402

from o3f_maniskill.oet import Code  # noqa: E402

DEFAULT_TAG = "O3F/task_success"  # every runner (agents/ppo_runner.py, agents/vpg.py) logs it against env steps
# One colour per voxel code (index = code): air, table, arm, finger, option goal, option object, other object
CODE_COLORS = ["#ffffff", "#c8b89a", "#5b7fa3", "#1f3b57", "#ff00ff", "#00b8b8", "#8c8c8c"]


def read_scalars(run_dir: str | Path, tag: str = DEFAULT_TAG) -> tuple[np.ndarray, np.ndarray]:
    """(steps, values) of one scalar in a run folder's TensorBoard event files."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    run_dir = Path(run_dir)
    if not any(run_dir.glob("events.out.tfevents.*")):
        raise ValueError(f"{str(run_dir)!r} holds no TensorBoard event files (events.out.tfevents.*): not a run folder")
    acc = EventAccumulator(str(run_dir), size_guidance={"scalars": 0})
    acc.Reload()
    tags = acc.Tags().get("scalars", [])
    if tag not in tags:
        raise ValueError(f"{str(run_dir)!r} has no scalar {tag!r}; it has: {', '.join(sorted(tags)) or 'none'}")
    events = acc.Scalars(tag)
    return np.array([e.step for e in events], dtype=float), np.array([e.value for e in events], dtype=float)


def method_of(run_dir: Path) -> str:
    cfg = Path(run_dir) / "config.yaml"
    if cfg.is_file():
        agent = (yaml.safe_load(cfg.read_text()) or {}).get("agent", {})
        return agent.get("method") or agent.get("name") or Path(run_dir).name
    return Path(run_dir).name


def learning_curves(run_dirs: list, out: str | Path, tag: str = DEFAULT_TAG, labels: list | None = None,
                    points: int = 200) -> dict:
    """Mean +- std over the runs of each method against env steps, as a PNG; returns the curves."""
    if not run_dirs:
        raise ValueError("learning_curves: give at least one run folder")
    if labels is not None and len(labels) != len(run_dirs):
        raise ValueError(f"--labels: {len(labels)} labels for {len(run_dirs)} run folders")
    groups: dict[str, list] = {}
    for i, run in enumerate(run_dirs):
        groups.setdefault(labels[i] if labels else method_of(run), []).append(read_scalars(run, tag))
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    curves = {}
    for name, runs in groups.items():
        end = min(steps[-1] for steps, _ in runs)
        start = max(steps[0] for steps, _ in runs)
        grid = np.linspace(start, end, points) if end > start else np.array([end])
        ys = np.stack([np.interp(grid, steps, values) for steps, values in runs])
        mean, std = ys.mean(axis=0), ys.std(axis=0, ddof=1) if len(runs) > 1 else np.zeros(len(grid))
        line, = ax.plot(grid, mean, label=f"{name} ({len(runs)} run{'s' * (len(runs) > 1)})")
        if len(runs) > 1:
            ax.fill_between(grid, mean - std, mean + std, color=line.get_color(), alpha=0.25, linewidth=0)
        curves[name] = dict(steps=grid.tolist(), mean=mean.tolist(), std=std.tolist(), runs=len(runs))
    ax.set_xlabel("env steps")
    ax.set_ylabel(tag.split("/")[-1].replace("_", " "))
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return curves


def oet_figure(oet, voxel_size: float, out: str | Path, title: str = "") -> Path:
    """A (X, Y, Z) uint8 OET as a 3-D scatter of its occupied voxels (table left out) and three
    max-code projections (top, front, side), one colour per code."""
    oet = np.asarray(oet.cpu() if hasattr(oet, "cpu") else oet)
    if oet.ndim != 3:
        raise ValueError(f"oet_figure: an (X, Y, Z) grid, got shape {oet.shape}")
    cmap = ListedColormap(CODE_COLORS)
    fig = plt.figure(figsize=(11, 7.5))
    ax = fig.add_subplot(2, 2, 1, projection="3d")
    idx = np.argwhere(oet > Code.TABLE)
    if len(idx):
        ax.scatter(*((idx + 0.5) * voxel_size).T, c=[CODE_COLORS[c] for c in oet[tuple(idx.T)]], marker="s", s=8,
                   depthshade=False)
    ax.set(xlabel="x (m)", ylabel="y (m)", zlabel="z (m)", xlim=(0, oet.shape[0] * voxel_size),
           ylim=(0, oet.shape[1] * voxel_size), zlim=(0, oet.shape[2] * voxel_size))
    ax.set_box_aspect(oet.shape)
    views = (("top (max over z)", oet.max(axis=2), "x", "y"), ("front (max over y)", oet.max(axis=1), "x", "z"),
             ("side (max over x)", oet.max(axis=0), "y", "z"))
    for k, (name, img, a, b) in enumerate(views, start=2):
        axk = fig.add_subplot(2, 2, k)
        axk.imshow(img.T, origin="lower", cmap=cmap, vmin=-0.5, vmax=len(CODE_COLORS) - 0.5, interpolation="nearest")
        axk.set(title=name, xlabel=f"{a} (voxels)", ylabel=f"{b} (voxels)")
    handles = [plt.Rectangle((0, 0), 1, 1, color=CODE_COLORS[c], ec="k") for c in Code if c != Code.AIR]
    fig.legend(handles, [c.name.lower().replace("_", " ") for c in Code if c != Code.AIR], loc="lower center",
               ncol=len(handles), frameon=False)
    fig.suptitle(title or f"OET {oet.shape}, {voxel_size * 100:g} cm voxels")
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return Path(out)


def scene_oet(env_id: str, seed: int = 0, level: str | None = None, layout: int | None = None, preset: str = "cpu"):
    """The planner's OET (X, Y, Z) of one reset of env_id, and the voxel size (physics only, one CPU env)."""
    from o3f_maniskill.config import load_o3f_config
    from o3f_maniskill.batched_env import make_vec_env
    from o3f_maniskill.executor_env import ExecutorVecEnv

    options = {k: v for k, v in (("level", level), ("layout", layout)) if v is not None}
    env = make_vec_env(env_id, 1, backend="cpu")
    try:
        env.plan_episodes([(seed, options)])
        venv = ExecutorVecEnv(env, load_o3f_config(preset))
        return venv.states.planner_obs(venv.scene())["oet"][0, 0].cpu(), venv.states.grid.voxel_size
    finally:
        env.close()


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m o3f_maniskill.plot", description=__doc__.split("\n\n")[0])
    p.add_argument("runs", nargs="*", help="training run folders (runs/<env>/<agent>/<time>/)")
    p.add_argument("-o", "--out", default=None, help="PNG path (default: curves.png / oet.png)")
    p.add_argument("--tag", default=DEFAULT_TAG, help=f"TensorBoard scalar (default {DEFAULT_TAG})")
    p.add_argument("--labels", nargs="*", default=None, help="one method label per run folder")
    p.add_argument("--oet", action="store_true", help="draw the OET of one scene instead of curves")
    p.add_argument("--env", default="O3FGrasp-v0")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--level", default=None)
    p.add_argument("--layout", type=int, default=None)
    p.add_argument("--preset", default="cpu", help="O3F preset: cpu (2 cm voxels) or default (1 cm)")
    a = p.parse_args(argv)
    if a.oet:
        oet, voxel = scene_oet(a.env, a.seed, a.level, a.layout, a.preset)
        scene = f"layout {a.layout}" if a.layout is not None else f"level {a.level or 'as configured'}"
        path = oet_figure(oet, voxel, a.out or "oet.png", f"{a.env}, {scene}, seed {a.seed}: the planner's OET")
    else:
        if not a.runs:
            p.error("give run folders to plot, or --oet")
        path = a.out or "curves.png"
        learning_curves(a.runs, path, a.tag, a.labels)
    print(path)


if __name__ == "__main__":
    main()
