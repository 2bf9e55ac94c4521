"""The held orientation (env.task.hold_orientation, ours after the authors' code; null by default: off, and in
eval.py as the run trained): the pd_ee_delta_pos action (delta xyz, gripper) with the hand brought back to the orientation it had at
the episode's reset, every control step.

Why: ManiSkill's pd_ee_delta_pos keeps the orientation the hand *has*: its target rotation is the
current one, so every knock against a cube tilts the hand for good. In hard scenes the learned
executor's hand was tilted 35-66 deg in every table collision traced (a finger on the table in 9 of
11, the hand and the forearm in one each; docs/results.md, "The hand tilts"), while the authors' executor has
a fixed top-down gripper (docs/sources.md "Executor"). This mode keeps the same 4-D action and turns
the hand back.

How: ManiSkill runs pd_ee_delta_pose underneath (tasks/table.py), whose action is the delta xyz, a
rotation, then the gripper. The rotation it composes on the left of the hand's current one, in the
robot's root frame, is the XYZ Euler angles e = rot_lower * r with |r| clipped to 1 (ManiSkill's
PDEEPoseController; the Panda's rot_lower = -0.1 rad). The step back to the home orientation h from
the current c is the rotation h c^-1, so

    r = euler_xyz(h c^-1) / rot_lower                 (ManiSkill clips |r| to 1: at most 0.1 rad a step)

and the action passed on is (xyz, r, gripper). Home is the hand's orientation in the root frame right
after each reset (envs reset apart keep theirs: `env_idx`). VPG's primitives.turn_towards steers with
the axis-angle instead, equal to second order at 0.1 rad a step; this is the composition ManiSkill
makes on physx_cpu (where it solves the IK for the target pose; on physx_cuda it takes one linearised
step, which reads these angles as a rotation vector), and the one docs/results.md's figures were
measured with.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from mani_skill.utils.geometry.rotation_conversions import (matrix_to_euler_angles, quaternion_invert,
                                                            quaternion_multiply, quaternion_to_matrix)

OUTER_MODE = "pd_ee_delta_pos"  # what the policy writes
INNER_MODE = "pd_ee_delta_pose"  # what ManiSkill runs


def check_hold_orientation(hold, control_mode: str, env_id: str, robot: str) -> bool:
    """env.task.hold_orientation checked: true, false or null (off here; eval.py reads null as the run trained),
    true only on the Panda with control_mode pd_ee_delta_pos."""
    if hold is None:
        return False
    if not isinstance(hold, bool):
        raise ValueError(f"{env_id}: hold_orientation={hold!r}; allowed: true, false or null (off; eval.py: as the "
                         "run trained)")
    if hold and robot != "panda":
        raise ValueError(f"{env_id}: hold_orientation=true is for the Panda (robot_uids=panda); got robot_uids={robot}")
    if hold and control_mode != OUTER_MODE:
        raise ValueError(f"{env_id}: hold_orientation=true needs control_mode={OUTER_MODE} (it turns the hand back "
                         f"under that action); got control_mode={control_mode}")
    return hold


def tilt_deg(tcp_quat: torch.Tensor) -> torch.Tensor:
    """(B,) degrees between each Panda tcp's z axis (its approach, straight down when the hand is level) and the
    world's -z, from (B, 4) wxyz quats: acos(-R[2, 2]), R[:, 2] being the tcp's z axis in the world."""
    down_z = quaternion_to_matrix(tcp_quat)[:, 2, 2]
    return torch.rad2deg(torch.acos((-down_z).clamp(-1.0, 1.0)))


def step_back(home: torch.Tensor, current: torch.Tensor, rot_lower: float) -> torch.Tensor:
    """(B, 3) pd_ee_delta_pose's normalised rotation action that turns wxyz quats `current` towards `home`
    (B, 4 each, the root frame), before ManiSkill's clip of its norm to 1 (module docstring)."""
    delta = quaternion_multiply(home, quaternion_invert(current))  # q and -q: one matrix, one answer
    return matrix_to_euler_angles(quaternion_to_matrix(delta), "XYZ") / rot_lower


class HeldOrientation(gym.ActionWrapper):
    """See the module docstring. `env`: an O3F task (gym.make's result) whose config says hold_orientation."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        u = env.unwrapped
        if u.control_mode != INNER_MODE:
            raise ValueError(f"{u.ENV_ID}: ManiSkill runs control_mode={u.control_mode!r} underneath; hold_orientation "
                             f"needs {INNER_MODE} there (tasks/table.py)")
        arm = self._arm.config
        self.rot_lower = float(np.broadcast_to(arm.rot_lower, 3)[0])
        if not (arm.normalize_action and arm.frame == "root_translation:root_aligned_body_rotation"
                and np.allclose(arm.rot_lower, self.rot_lower) and self.rot_lower < 0):
            raise ValueError(f"{u.ENV_ID}: hold_orientation needs a normalised {INNER_MODE} arm controller in the "
                             f"root_translation:root_aligned_body_rotation frame with one negative rot_lower; got "
                             f"frame={arm.frame}, rot_lower={arm.rot_lower}")
        inner = u.single_action_space  # the arm's xyz and rotation, then the gripper
        start = u.agent.controller.action_mapping["arm"][0]
        self.rot = slice(start + 3, start + 6)  # the arm's rotation columns in the inner action
        keep = np.delete(np.arange(inner.shape[0]), np.arange(start + 3, start + 6))
        self.single_action_space = gym.spaces.Box(inner.low[keep], inner.high[keep], dtype=np.float32)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, u.num_envs)
        self.home = self._arm.ee_pose_at_base.q.clone()
        u.held_orientation = True  # the task's step refuses to run with hold_orientation without this wrapper

    @property
    def _arm(self):
        return self.env.unwrapped.agent.controller.controllers["arm"]

    def reset(self, **kwargs):
        out = self.env.reset(**kwargs)
        now = self._arm.ee_pose_at_base.q
        idx = (kwargs.get("options") or {}).get("env_idx")
        if idx is None:
            self.home = now.clone()
        else:
            idx = torch.as_tensor(idx, device=now.device)
            self.home[idx] = now[idx]
        return out

    def action(self, action) -> torch.Tensor:
        """(B, 4) pd_ee_delta_pos actions -> (B, 7) pd_ee_delta_pose actions: the rotation put in after the arm's
        xyz (module docstring)."""
        action = torch.as_tensor(action, dtype=torch.float32, device=self.home.device)
        if action.ndim == 1:
            action = action[None]
        if action.shape[1] != self.single_action_space.shape[0]:
            raise ValueError(f"hold_orientation: actions have {self.single_action_space.shape[0]} columns (delta xyz, "
                             f"then the gripper); got shape {tuple(action.shape)}")
        rot = step_back(self.home, self._arm.ee_pose_at_base.q, self.rot_lower)
        return torch.cat([action[:, :self.rot.start], rot, action[:, self.rot.start:]], dim=1)


def for_task(env: gym.Env) -> gym.Env:
    """`env` with HeldOrientation on where its task's config says hold_orientation, else `env`."""
    cfg = getattr(env.unwrapped, "cfg", {})
    return HeldOrientation(env) if cfg.get("hold_orientation") else env
