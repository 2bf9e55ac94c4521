"""Probe: in how many random scenes can top-down grasps clear the way to the target, with fingers that
close along world y only, or along y or x (a teacher that turns its gripper)? Groundwork for the
Fetch teacher (issue 17); the Panda's hard level beside it for comparison.

No physics: each scene is reset and then solved on its geometry. An object can be taken when nothing
stands on it and a top-down grasp along one of the allowed axes is free (`states._finger_blocked`,
the test the teacher group's grasp_turn and push_direction use, with the task's `finger_clearance`
where it has one (the Fetch's), else the sampler's (the Panda's)). Taking an object only frees
others, so a greedy order (take any takeable blocker, until the target is takeable or nothing is)
finds a way whenever one exists. Pushes,
the arm's reach and the approach of a pitched gripper are not modelled: this is an upper bound for
teachers that only grasp from above.

    python scripts/probe_unblock_order.py [--env O3FMobileGrasp-v0] [--level hard | --scene 0] [--scenes 100]
    python scripts/probe_unblock_order.py --episodes <eval.py out dir> [--suite random]

Prints one JSON object: per axis set, the scenes where the target can be reached, where it is
takeable at once, and the mean number of objects taken first where it can. With `--episodes`, the
test episodes of an evaluation instead (its episodes.csv and episode_options.csv; each scene is
rebuilt from its episode seed and its suite's reset options): success against whether the target
was takeable at once (with the turn, y or x), and for the failed episodes how many obstacle (non-task)
options their planner gave. `--level`, `--scene` and `--scenes` do not apply there.
"""

from __future__ import annotations

import argparse
import collections
import csv
import json
from pathlib import Path

import gymnasium as gym
import torch

import o3f_maniskill  # noqa: F401  (registers the env IDs)
from o3f_maniskill.config import load_env_config, load_o3f_config
from o3f_maniskill.options import Option
from o3f_maniskill.states import _finger_blocked

AXES = {"y": (1,), "y_or_x": (1, 0)}  # world axes the fingers may close along (1: y, the start pose's)
STACK_SLACK = 0.005  # m: a resting contact's overlap in height is at most this
SEED_BASE = 10_000  # scenes apart from the tests' and the training's first seeds


def takeable(c: torch.Tensor, h: torch.Tensor, active: torch.Tensor, i: int, axes, clearance) -> bool:
    """Object i (of one scene: c, h (1, N, 3), active (1, N)) has nothing on it and a free grasp along an axis."""
    others = active[0].clone()
    others[i] = False
    overlap = ((c[0, :, :2] - c[0, i, :2]).abs() < h[0, :, :2] + h[0, i, :2]).all(dim=1)
    if (overlap & (c[0, :, 2] > c[0, i, 2]) & others).any():
        return False
    # what it stands on is not beside it: the finger test's plain height overlap would count a support
    # whose top sinks a hair into its bottom (settled contacts, float rounding)
    support = overlap & ((c[0, :, 2] - c[0, i, 2]).abs() > h[0, :, 2] + h[0, i, 2] - STACK_SLACK)
    obs = dict(object_centers=c, object_half_sizes=h, object_active=active & ~support[None])
    option = Option(torch.tensor([i]), c[:, i], torch.tensor([False]))
    return any(not bool(_finger_blocked(obs, option, c[:, i], clearance, axis=a)[0]) for a in axes)


def unblock_order(c, h, active, axes, clearance) -> list[int] | None:
    """The objects taken, in order, before the target (slot 0) is takeable; None if it never is."""
    active, taken = active.clone(), []
    while not takeable(c, h, active, 0, axes, clearance):
        free = [i for i in range(1, active.shape[1]) if active[0, i] and takeable(c, h, active, i, axes, clearance)]
        if not free:
            return None
        active[0, free[0]] = False
        taken.append(free[0])
    return taken


def probe(env_id: str, scenes: int, level: str | None = None, scene: int | None = None) -> dict:
    """`scene`: O3FMobileGrasp-v0's fixed Table I scene (0..2, with its offsets) instead of random ones."""
    kwargs = {} if level is None else dict(level=level)
    env = gym.make(env_id, num_envs=1, sim_backend="physx_cpu", render_backend="none", **kwargs)
    try:
        u = env.unwrapped
        # the robot's own fingers where its task names them (the Fetch's), else the O3F config's (the Panda's)
        clearance = u.cfg.get("finger_clearance", load_o3f_config()["sampler"]["finger_clearance"])
        rows = {name: dict(reachable=0, at_once=0, taken=0) for name in AXES}
        for k in range(scenes):
            env.reset(seed=SEED_BASE + k, options={} if scene is None else dict(scene=scene))
            c, _ = u.object_poses()
            h = u.object_half_sizes[None]
            for name, axes in AXES.items():
                order = unblock_order(c, h, u.object_active, axes, clearance)
                if order is not None:
                    rows[name]["reachable"] += 1
                    rows[name]["at_once"] += not order
                    rows[name]["taken"] += len(order)
        for row in rows.values():
            taken = row.pop("taken")
            row["mean_taken_first"] = taken / row["reachable"] if row["reachable"] else None
        return dict(env_id=env_id, level=level, scene=scene, scenes=scenes, finger_clearance=clearance, axes=rows)
    finally:
        env.close()


def _read_csv(path: Path, what: str) -> list[dict]:
    if not path.is_file():
        raise FileNotFoundError(f"{path}: not found; {what}")
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def by_outcome(env_id: str, out_dir: str, suite: str = "random") -> dict:
    """An evaluation's `suite` episodes (eval.py's episodes.csv, episode_options.csv in `out_dir`, of one
    checkpoint), grouped by whether the target was takeable at once (along y or x) in the scene each
    episode's seed and the suite's reset options build; the failures by how many obstacle (non-task)
    options their planner gave."""
    out = Path(out_dir)
    suites = load_env_config(env_id)["test_suites"]
    if suite not in suites:
        raise ValueError(f"suite={suite!r}: {env_id}'s test suites are {sorted(suites)}")
    rows = _read_csv(out / "episodes.csv", "give an eval.py out dir (eval.out_dir)")
    checkpoints = sorted({(r["method"], r["checkpoint"]) for r in rows})
    if len(checkpoints) != 1:
        raise ValueError(f"{out / 'episodes.csv'}: {len(checkpoints)} checkpoints ({checkpoints}); this probe "
                         "reads one: evaluate one checkpoint per out dir")
    episodes = [e for e in rows if e["suite"] == suite]
    if not episodes:
        raise ValueError(f"{out / 'episodes.csv'}: no episodes of suite {suite!r}; it has "
                         f"{sorted({e['suite'] for e in rows})}")
    obstacle_options = collections.Counter(
        int(r["index"]) for r in _read_csv(out / "episode_options.csv", "only option policies' evaluations write it")
        if r["suite"] == suite and r["task"] == "False")
    env = gym.make(env_id, num_envs=1, sim_backend="physx_cpu", render_backend="none")
    try:
        u = env.unwrapped
        clearance = u.cfg.get("finger_clearance", load_o3f_config()["sampler"]["finger_clearance"])
        groups = {k: dict(episodes=0, success=0, failures_by_obstacle_options={}) for k in ("at_once", "not_at_once")}
        for e in episodes:
            env.reset(seed=int(e["seed"]), options=dict(suites[suite]["reset"]))  # as eval.py plans the episode
            c, _ = u.object_poses()
            free = takeable(c, u.object_half_sizes[None], u.object_active, 0, AXES["y_or_x"], clearance)
            row = groups["at_once" if free else "not_at_once"]
            row["episodes"] += 1
            if e["success"] == "True":
                row["success"] += 1
            else:
                n = str(obstacle_options[int(e["index"])])
                row["failures_by_obstacle_options"][n] = row["failures_by_obstacle_options"].get(n, 0) + 1
        return dict(env_id=env_id, out_dir=str(out), suite=suite, method=checkpoints[0][0],
                    checkpoint=checkpoints[0][1], takeable=groups)
    finally:
        env.close()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="O3FMobileGrasp-v0")
    p.add_argument("--level", default=None, help="the task's level (O3FGrasp-v0: easy, medium, hard)")
    p.add_argument("--scene", type=int, default=None, help="O3FMobileGrasp-v0's Table I scene 0..2 (default: random)")
    p.add_argument("--scenes", type=int, default=100)
    p.add_argument("--episodes", default=None, help="an eval.py out dir: its test episodes instead of fresh scenes")
    p.add_argument("--suite", default="random", help="with --episodes: the suite read")
    args = p.parse_args()
    if args.episodes:
        print(json.dumps(by_outcome(args.env, args.episodes, args.suite), indent=2))
    else:
        print(json.dumps(probe(args.env, args.scenes, args.level, args.scene), indent=2))


if __name__ == "__main__":
    main()
