"""Differential inverse kinematics for a redundant arm, batched: the joint step that moves its end
effector by a small twist, with a preferred posture in the arm's null space.

Why not the controller's: ManiSkill's `pd_ee_delta_pose` on physx_cpu solves each step's target pose
from scratch (pinocchio, up to 100 iterations from the current joints) and, where that fails, keeps
the step's start joints as the target. On the Fetch's 7-DoF arm such solves wander between the arm's
configurations and stop at its joint limits (docs/results.md, "O3FMobileGrasp-v0: a Fetch teacher on joint deltas"). One damped
least-squares step from the current joints, with the redundancy spent on a posture, stays on one
configuration: the teacher that uses it commands joint deltas (`pd_joint_delta_pos`, the paper's
"joint angle of all controllable joints").

The step, for joints q (B, n), the end effector's 6 x n Jacobian J (linear rows first, in the arm's
root frame: pytorch_kinematics', the library ManiSkill's GPU IK uses) and a wanted twist e (B, 6):

    J# = J^T (J J^T + d^2 I)^-1                       damped pseudo-inverse (d: `damping`)
    dq = J# e + (I - J# J) k d(q_rest, q)              the task, then the posture in what is left

scaled as a whole (its direction kept) so that no joint moves more than `max_step` rad.
(I - J# J) projects onto the motions that leave the end effector where it is (exactly so for d = 0),
so the pull towards `rest` (gain k: `null_gain`) does not fight the twist. d is q_rest - q, taken into
[-pi, pi) for the continuous joints (the Fetch's rolls: no limits in the URDF), so they are pulled
back the short way; a limited joint is pulled straight, away from its limits.
"""

from __future__ import annotations

import pytorch_kinematics as pk
import torch

from o3f_maniskill.primitives import wrap_angle


class DifferentialIK:
    """`dq = DifferentialIK(urdf, ee_link, root_link, joint_names, rest, ...)(q, twist)`."""

    def __init__(self, urdf_path: str, ee_link: str, root_link: str, joint_names: list[str], rest: list[float],
                 damping: float, null_gain: float, max_step: float, device="cpu"):
        with open(urdf_path, "rb") as f:
            self.chain = pk.build_serial_chain_from_urdf(f.read(), ee_link, root_link).to(device=device)
        chain_joints = self.chain.get_joint_parameter_names()
        if list(chain_joints) != list(joint_names):
            raise ValueError(f"the chain {root_link} -> {ee_link} of {urdf_path} moves the joints {chain_joints}; the "
                             f"arm's joints in its qpos order are {list(joint_names)}: they must be the same, in order")
        if len(rest) != len(joint_names):
            raise ValueError(f"rest posture {rest!r}: one angle per arm joint, {len(joint_names)} ({list(joint_names)})")
        if damping < 0 or null_gain < 0 or max_step <= 0:
            raise ValueError(f"damping={damping}, null_gain={null_gain}, max_step={max_step}: damping and null_gain "
                             ">= 0, max_step > 0")
        self.rest = torch.tensor(rest, dtype=torch.float32, device=device)
        low, high = self.chain.get_joint_limits()
        self.continuous = torch.tensor([lo == hi for lo, hi in zip(low, high)], device=device)  # pk: 0, 0 for no limits
        self.damping, self.null_gain, self.max_step = damping, null_gain, max_step
        self.eye6 = torch.eye(6, device=device)
        self.eye_n = torch.eye(len(joint_names), device=device)

    def to(self, device) -> "DifferentialIK":
        """Move the chain and the constants to `device` (the joints' device: cpu or cuda)."""
        self.chain = self.chain.to(device=device)
        self.rest, self.eye6, self.eye_n = self.rest.to(device), self.eye6.to(device), self.eye_n.to(device)
        self.continuous = self.continuous.to(device)
        return self

    def jacobian(self, q: torch.Tensor) -> torch.Tensor:
        """(B, 6, n): linear then angular velocity of the end effector (its origin) per joint, root frame."""
        return self.chain.jacobian(q)

    def posture_pull(self, q: torch.Tensor) -> torch.Tensor:
        """(B, n) k d(q_rest, q): the pull towards the rest posture before its projection (module docstring)."""
        return self.null_gain * torch.where(self.continuous, wrap_angle(self.rest - q), self.rest - q)

    def __call__(self, q: torch.Tensor, twist: torch.Tensor) -> torch.Tensor:
        """(B, n) joint step for joints q (B, n) and the wanted end-effector motion `twist` (B, 6: m, then
        rad as a rotation vector, both in the root frame): the module docstring's dq, on q's device."""
        if q.device != self.rest.device:
            self.to(q.device)
        j = self.jacobian(q)
        jt = j.transpose(1, 2)
        damped = j @ jt + self.damping ** 2 * self.eye6  # (B, 6, 6), J# = J^T damped^-1: solved, not inverted
        task = (jt @ torch.linalg.solve(damped, twist[..., None]))[..., 0]
        null = self.eye_n - jt @ torch.linalg.solve(damped, j)
        dq = task + (null @ self.posture_pull(q)[..., None])[..., 0]
        over = (dq.abs().amax(dim=1, keepdim=True) / self.max_step).clamp(min=1.0)
        return dq / over
