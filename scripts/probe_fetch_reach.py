"""Probe: how low can the Fetch of O3FMobileGrasp-v0 reach over the table with `pd_ee_delta_pos`?

Groundwork for a scripted Fetch teacher (issue 17). `pd_ee_delta_pos` commands the end effector's
position only; the arm's IK leaves the gripper's orientation free, so as the tcp goes down the
gripper turns from its start pitch (about 58 degrees below horizontal) towards horizontal, and the
arm ends up on the table. This probe measures, for a grid of base distances and torso heights, the
lowest tcp height at which the gripper still points down steeply enough for a top-down-ish grasp.

Per (reach, torso) cell, on scene `--seed` (physx_cpu, one env):
1. drive the base along x (yaw held at 0) until it stands `reach` m behind the bottle, and move
   the torso to `torso` m (its joint range is 0 .. 0.386);
2. put the tcp 25 cm beside the bottle (in +y, clear of every object) at z = 0.25 m;
3. lower the target 1 cm at a time; the cell's figure is the last height the tcp reached (within
   5 mm) with the gripper's approach axis still pointing down by more than `--min-down` (its world
   z component below -min_down) and no table contact.

`python scripts/probe_fetch_reach.py [--seed 0] [--min-down 0.6]`; prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import math

import gymnasium as gym
import torch

import o3f_maniskill  # noqa: F401  (registers the env IDs)
from o3f_maniskill.tasks.table import rotate

ARM_SCALE = 0.1  # Fetch's arm_pd_ee_delta_pos: an action of 1 moves the target 0.1 m
TORSO_SCALE = 0.1  # body_pd_joint_delta_pos: 1 = 0.1 (m for the torso joint)


def step(env, world_delta: torch.Tensor, torso_delta: float = 0.0, forward: float = 0.0):
    """One step: the arm's delta given in the world frame (the controller's frame turns with the
    base: rotated by -yaw), the gripper open, the head still, the base's yaw steered back to 0."""
    u = env.unwrapped
    yaw = float(u.agent.robot.get_qpos()[0, 2])
    c, s = math.cos(yaw), math.sin(yaw)
    local = torch.tensor([c * world_delta[0] + s * world_delta[1], -s * world_delta[0] + c * world_delta[1],
                          world_delta[2]])
    a = torch.zeros(1, 9)  # arm xyz, gripper, head pan, head tilt, torso, base forward, base turn
    a[0, :3] = (local / ARM_SCALE).clamp(-1, 1)
    a[0, 3] = 1.0
    a[0, 6] = torso_delta
    a[0, 7] = forward
    a[0, 8] = max(-1.0, min(1.0, -2 * yaw))
    return env.step(a)


def lowest_reach(env, seed: int, reach: float, torso: float, min_down: float):
    u = env.unwrapped
    env.reset(seed=seed)
    bottle = u.object_poses()[0][0, 0].clone()
    for _ in range(150):  # drive and set the torso
        q = u.agent.robot.get_qpos()[0]
        dx = float(bottle[0] - reach - u.agent.base_link.pose.p[0, 0])
        dt = torso - float(q[3])
        if abs(dx) < 0.01 and abs(dt) < 0.01:
            break
        step(env, torch.zeros(3), max(-1.0, min(1.0, dt / TORSO_SCALE)), max(-1.0, min(1.0, 3 * dx)))
    target = torch.tensor([float(bottle[0]), float(bottle[1]) + 0.25, 0.25])
    lowest = None
    while target[2] > 0:
        for _ in range(40):
            d = target - u.agent.tcp.pose.p[0]
            _, _, _, _, info = step(env, d)
            if d.norm() < 0.005:
                break
        approach = rotate(u.agent.tcp.pose.q, torch.tensor([[1.0, 0.0, 0.0]]))[0]  # the gripper's x axis
        tcp = u.agent.tcp.pose.p[0]
        if (tcp - target).norm() > 0.01 or approach[2] > -min_down or bool(info["fail_table_collision"]):
            break
        lowest = round(float(tcp[2]), 3)
        target[2] -= 0.01
    return lowest


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--min-down", type=float, default=0.6, help="the approach axis' world z must stay below -this")
    p.add_argument("--reach", type=float, nargs="+", default=[0.45, 0.55, 0.65, 0.75], help="base behind the bottle (m)")
    p.add_argument("--torso", type=float, nargs="+", default=[0.0, 0.2, 0.386], help="torso joint (m, 0 .. 0.386)")
    args = p.parse_args()
    env = gym.make("O3FMobileGrasp-v0", num_envs=1, sim_backend="physx_cpu", obs_mode="none", render_backend="none")
    try:
        half = env.unwrapped.object_half_sizes
        rows = [dict(reach=r, torso=t, lowest_tcp_z=lowest_reach(env, args.seed, r, t, args.min_down))
                for r in args.reach for t in args.torso]
        tops = (2 * half[:, 2]).tolist()  # slot heights: the bottle first (their tops, standing on the table)
    finally:
        env.close()
    print(json.dumps(dict(seed=args.seed, min_down=args.min_down, object_tops=[round(t, 3) for t in tops],
                          cells=rows), indent=1))


if __name__ == "__main__":
    main()
