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

With `--control-mode pd_ee_delta_pose` the arm's orientation is commanded too: the gripper is held
at its start orientation (after the drive) turned by `--roll` rad about its approach axis (pi/2:
the fingers close along world x, tilted up by the pitch), each step's rotation from
`primitives.turn_towards` with ManiSkill's rot_lower (-0.1 rad an action unit: the command's sign is
flipped), turned into the torso's frame like the position delta; a cell's figure is then the last
height reached with that orientation kept within `--max-tilt` degrees.

`python scripts/probe_fetch_reach.py [--seed 0] [--min-down 0.6] [--control-mode pd_ee_delta_pose
--roll 1.5708]`; prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import math

import gymnasium as gym
import torch
from mani_skill.utils.geometry.rotation_conversions import axis_angle_to_quaternion, quaternion_multiply

import o3f_maniskill  # noqa: F401  (registers the env IDs)
from o3f_maniskill.config import load_agent_config
from o3f_maniskill.primitives import turn_towards
from o3f_maniskill.tasks.table import rotate

ARM_SCALE = 0.1  # Fetch's arm_pd_ee_delta_pos: an action of 1 moves the target 0.1 m
TORSO_SCALE = 0.1  # body_pd_joint_delta_pos: 1 = 0.1 (m for the torso joint)
# arm_pd_ee_delta_pose: rotation = action x rot_lower (-0.1 rad, the Fetch's as the Panda's): the teacher's rot_scale
ROT_SCALE = load_agent_config("o3f")["scripted_executor"]["rot_scale"]


def step(env, world_delta: torch.Tensor, torso_delta: float = 0.0, forward: float = 0.0, goal_quat=None):
    """One step: the arm's delta given in the world frame (the controller's frame turns with the
    base: rotated by -yaw), the gripper open, the head still, the base's yaw steered back to 0.
    `goal_quat` (pd_ee_delta_pose only): the tcp's orientation to turn towards (world, wxyz)."""
    u = env.unwrapped
    yaw = float(u.agent.robot.get_qpos()[0, 2])
    c, s = math.cos(yaw), math.sin(yaw)

    def local(v):
        return torch.tensor([c * v[0] + s * v[1], -s * v[0] + c * v[1], v[2]])

    size = env.action_space.shape[-1]  # 9: pd_ee_delta_pos; 12: pd_ee_delta_pose (3 rotation after xyz)
    arm = 3 if size == 9 else 6
    a = torch.zeros(1, size)  # arm xyz (+ rotation), gripper, head pan, head tilt, torso, base forward, base turn
    a[0, :3] = (local(world_delta) / ARM_SCALE).clamp(-1, 1)
    if goal_quat is not None:
        a[0, 3:6] = local(turn_towards(u.agent.tcp.pose.q, goal_quat, ROT_SCALE)[0])
    a[0, arm] = 1.0
    a[0, arm + 3] = torso_delta
    a[0, arm + 4] = forward
    a[0, arm + 5] = max(-1.0, min(1.0, -2 * yaw))
    return env.step(a)


def tilt_deg(q: torch.Tensor, goal: torch.Tensor) -> float:
    """The angle (degrees) between two orientations (wxyz, one each)."""
    w = float((q * goal).sum().abs().clamp(max=1.0))  # |cos(angle / 2)|
    return math.degrees(2 * math.acos(w))


def lowest_reach(env, seed: int, reach: float, torso: float, min_down: float, roll: float | None = None,
                 max_tilt: float = 10.0):
    """`roll` (pd_ee_delta_pose): hold the start orientation turned by it about the approach axis."""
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
    goal = None
    if roll is not None:
        goal = quaternion_multiply(u.agent.tcp.pose.q, axis_angle_to_quaternion(torch.tensor([[roll, 0.0, 0.0]])))
    target = torch.tensor([float(bottle[0]), float(bottle[1]) + 0.25, 0.25])
    lowest = None
    while target[2] > 0:
        for _ in range(40 if goal is None else 150):  # the first target takes the turn too
            d = target - u.agent.tcp.pose.p[0]
            _, _, _, _, info = step(env, d, goal_quat=goal)
            if d.norm() < 0.005 and (goal is None or tilt_deg(u.agent.tcp.pose.q[0], goal[0]) < 2):
                break
        approach = rotate(u.agent.tcp.pose.q, torch.tensor([[1.0, 0.0, 0.0]]))[0]  # the gripper's x axis
        tcp = u.agent.tcp.pose.p[0]
        kept = approach[2] <= -min_down if goal is None else tilt_deg(u.agent.tcp.pose.q[0], goal[0]) <= max_tilt
        if (tcp - target).norm() > 0.01 or not kept or bool(info["fail_table_collision"]):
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
    p.add_argument("--control-mode", default="pd_ee_delta_pos", choices=["pd_ee_delta_pos", "pd_ee_delta_pose"])
    p.add_argument("--roll", type=float, default=0.0, help="pd_ee_delta_pose: the turn about the approach axis (rad)")
    p.add_argument("--max-tilt", type=float, default=10.0, help="pd_ee_delta_pose: the orientation kept within (deg)")
    args = p.parse_args()
    env = gym.make("O3FMobileGrasp-v0", num_envs=1, sim_backend="physx_cpu", obs_mode="none", render_backend="none",
                   control_mode=args.control_mode)
    roll = args.roll if args.control_mode == "pd_ee_delta_pose" else None
    try:
        half = env.unwrapped.object_half_sizes
        rows = [dict(reach=r, torso=t, lowest_tcp_z=lowest_reach(env, args.seed, r, t, args.min_down, roll, args.max_tilt))
                for r in args.reach for t in args.torso]
        tops = (2 * half[:, 2]).tolist()  # slot heights: the bottle first (their tops, standing on the table)
    finally:
        env.close()
    print(json.dumps(dict(seed=args.seed, control_mode=args.control_mode, roll=roll, min_down=args.min_down,
                          max_tilt=args.max_tilt, object_tops=[round(t, 3) for t in tops],
                          cells=rows), indent=1))


if __name__ == "__main__":
    main()
