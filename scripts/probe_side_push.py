"""Probe: can a cube that touches the target on the fingers' axis be freed by a push along the other axis?

docs/results.md ("Free goals ..."): on hard O3FGrasp-v0 scenes the top-down teacher moved 0 of 154
such cubes (a finger would have to go down in the 2 mm gap to the target). This probe scripts the
push a better teacher would make, on the first N hard test-like scenes (seeds 0..N-1, physx_cpu):

1. the cubes stacked on the target are taken out of the scene (`remove_objects`: as if the planner
   had moved them, which the free-goal planner does first);
2. one cube beside the target on the y axis (the fingers close along world y) is pushed along x by
   the closed fingers from its free x side, `--push` m, at `--height` m above the table;
3. then an ordinary top-down grasp of it: open above it, go down, close, lift 10 cm.

Prints per scene how far the cube and the target moved, whether the robot touched the table, and
whether the grasp lifted the cube; then the counts. `python scripts/probe_side_push.py --scenes 30`,
and `--push 0` for the control (the grasp without the push).
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import torch

import o3f_maniskill  # noqa: F401  (registers the env IDs)

HALF = 0.025  # the task's cubes (configs/env/O3FGrasp-v0.yaml: 5 cm)


def drive(env, goal, gripper, steps, tol=0.004):
    """The tcp toward `goal` with pd_ee_delta_pos (at most 0.5 of an action unit a step)."""
    u = env.unwrapped
    goal = torch.as_tensor(goal, dtype=torch.float32)
    touched = False
    for _ in range(steps):
        delta = goal - u.agent.tcp.pose.p[0]
        a = torch.zeros(env.action_space.shape)
        a[..., :3] = (delta / 0.1).clamp(-0.5, 0.5)
        a[..., 3] = gripper
        env.step(a)
        touched |= bool((u.robot_table_contact_force() > 1e-3).any())
        if delta.norm() < tol:
            break
    return touched


def probe(env, seed: int, push: float, height: float) -> dict | None:
    env.reset(seed=seed, options=dict(level="hard"))
    u = env.unwrapped
    p, active = (t[0] for t in (u.object_poses()[0], u.object_active))
    target = p[0]
    stacked = active & (p[:, 2] > target[2] + HALF) & ((p[:, :2] - target[:2]).norm(dim=1) < 0.03)
    u.remove_objects(stacked[None])
    for _ in range(10):
        drive(env, u.agent.tcp.pose.p[0], 1.0, 1)
    p, active = (t[0] for t in (u.object_poses()[0], u.object_active))
    d = p - p[0]
    side = active & (d[:, 0].abs() < 0.015) & (d[:, 1].abs() > 0.04) & (d[:, 1].abs() < 0.065) & (p[:, 2] < 0.04)
    side[0] = False
    if not side.any():
        return None
    s = int(side.nonzero()[0])
    start_s, start_t = p[s].clone(), p[0].clone()
    # push from the x side whose approach point (the fingers' column behind the cube) is clear
    sx = None
    others = active.clone()
    others[s] = False
    for sign in (1.0, -1.0):
        behind = start_s.clone()
        behind[0] -= sign * (HALF + 0.02)
        clear = ((p[others, :2] - behind[:2]).norm(dim=1) > HALF * 2 ** 0.5 + 0.012).all()
        if clear:
            sx = sign
            break
    if sx is None:
        return dict(seed=seed, skipped="no clear x side")
    behind = start_s.clone()
    behind[0] -= sx * (HALF + 0.02)
    touched = False
    if push > 0:  # --push 0: the grasp alone, the control
        touched |= drive(env, [behind[0], behind[1], 0.15], -1.0, 40)
        touched |= drive(env, [behind[0], behind[1], height], -1.0, 40)
        end = behind.clone()
        end[0] += sx * push
        end[2] = height
        touched |= drive(env, end, -1.0, 60)
        touched |= drive(env, [end[0], end[1], 0.15], -1.0, 30)
    p = u.object_poses()[0][0]
    moved_s, moved_t = (p[s] - start_s).norm().item(), (p[0] - start_t).norm().item()
    # the ordinary top-down grasp of the pushed cube
    c = p[s]
    touched |= drive(env, [c[0], c[1], 0.15], 1.0, 40)
    touched |= drive(env, [c[0], c[1], c[2]], 1.0, 40)
    for _ in range(10):
        drive(env, [c[0], c[1], c[2]], -1.0, 1)
    touched |= drive(env, [c[0], c[1], c[2] + 0.10], -1.0, 40)
    lifted = (u.object_poses()[0][0, s, 2] - c[2]).item() > 0.07
    return dict(seed=seed, side_dy=round(float(d[s, 1]), 3), push_dir=sx, cube_moved=round(moved_s, 3),
                target_moved=round(moved_t, 3), table_contact=touched, lifted=lifted)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenes", type=int, default=10)
    ap.add_argument("--push", type=float, default=0.10, help="m the fingers travel from behind the cube (0: no push, the control)")
    ap.add_argument("--height", type=float, default=0.02, help="fingertip height above the table while pushing (m)")
    a = ap.parse_args()
    env = gym.make("O3FGrasp-v0", num_envs=1, sim_backend="physx_cpu", obs_mode="state", render_backend="none")
    rows = [r for r in (probe(env, seed, a.push, a.height) for seed in range(a.scenes)) if r is not None]
    for r in rows:
        print(r)
    done = [r for r in rows if "skipped" not in r]
    print(f"scenes with a y-side cube: {len(rows)}; tried: {len(done)}; lifted (after the push, if any): "
          f"{sum(r['lifted'] for r in done)}; target moved > 0.10 m: {sum(r['target_moved'] > 0.10 for r in done)}; "
          f"table contact: {sum(r['table_contact'] for r in done)}")
    env.close()


if __name__ == "__main__":
    main()
