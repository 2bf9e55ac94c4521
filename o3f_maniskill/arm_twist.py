"""`pd_ee_twist` (ours): a Fetch's arm commanded by an end-effector twist, turned into ManiSkill's
`pd_joint_delta_pos` targets by the differential IK of o3f_maniskill/arm_ik.py.

Why: the Fetch teacher plans a twist (a move and a turn of its tcp) and its own IK turns that into
joint deltas. A student imitating the joint deltas has to learn that IK too, the Jacobian's
pseudo-inverse at every posture; distilled on joint deltas it explained 63-72 % of their variance on
the big arm joints and reached 1.2 % of held-out options (docs/results.md, "O3FMobileGrasp-v0: the
learned O3F through `make train`"); on the teacher's own states the twist was easier to fit than the
joint deltas (scripts/probe_fetch_imitation.py; docs/results.md, "O3FMobileGrasp-v0: the arm's
twist"). With this mode the IK sits in the env: teacher and student both write the twist, and the
joint deltas the arm gets are those the joint-mode teacher would send (tests/test_arm_twist.py).

The action (B, 12): the twist (linear xyz, then a rotation vector) in the IK chain's root frame (the
Fetch's torso, which turns with the base), one unit = `scale` [m, rad] a control step, then the other
controllers' actions as pd_joint_delta_pos has them (gripper, head pan, head tilt, torso, base forward,
base turn). The arm's part becomes

    dq = DifferentialIK(q_arm, twist * scale)          (<= joint_step rad a joint: arm_ik.py)
    arm action = dq / joint_step                        (pd_joint_delta_pos: one unit = joint_step rad)

The task runs ManiSkill's pd_joint_delta_pos underneath and says `pd_ee_twist` in its config
(tasks/table.py); `make_vec_env` puts this wrapper on every env whose config says so (`for_task`).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch

TWIST_MODE = "pd_ee_twist"
JOINT_MODE = "pd_joint_delta_pos"  # what ManiSkill runs underneath
TWIST_DIMS = 6
ARM_TWIST_KEYS = ("arm_joints", "ik_links", "rest", "damping", "null_gain", "joint_step", "scale")


def check_arm_twist(cfg, env_id: str) -> dict:
    """The task config's `arm_twist` block, checked: its keys and the scales' signs."""
    if not isinstance(cfg, dict):
        raise ValueError(f"{env_id}: control_mode={TWIST_MODE} needs the task config's arm_twist block (the Fetch's IK: "
                         f"configs/env/O3FMobileGrasp-v0.yaml); got arm_twist={cfg!r}")
    missing = [k for k in ARM_TWIST_KEYS if k not in cfg]
    if missing:
        raise ValueError(f"{env_id}: the arm_twist block lacks {missing}; it needs {list(ARM_TWIST_KEYS)}")
    scale = cfg["scale"]
    if not isinstance(scale, (list, tuple)) or len(scale) != 2 or not all(isinstance(s, (int, float)) and s > 0 for s in scale):
        raise ValueError(f"{env_id}: arm_twist.scale={scale!r}: two positive numbers [m, rad] a control step at action 1")
    if not (isinstance(cfg["joint_step"], (int, float)) and cfg["joint_step"] > 0):
        raise ValueError(f"{env_id}: arm_twist.joint_step={cfg['joint_step']!r}: a positive angle (rad): "
                         "ManiSkill's Fetch arm_pd_joint_delta_pos limit, 0.1")
    return cfg


class ArmTwistActions(gym.ActionWrapper):
    """See the module docstring. `env`: an O3F task (gym.make's result) whose config says pd_ee_twist."""

    def __init__(self, env: gym.Env):
        # imported here: arm_ik -> primitives -> tasks.table, which imports this module for its mode names
        from o3f_maniskill.arm_ik import DifferentialIK

        super().__init__(env)
        u = env.unwrapped
        cfg = check_arm_twist(u.cfg.get("arm_twist"), u.ENV_ID)
        agent = u.agent
        if list(agent.arm_joint_names) != list(cfg["arm_joints"]):
            raise ValueError(f"{u.ENV_ID}: arm_twist.arm_joints={cfg['arm_joints']!r}; the robot's arm joints are "
                             f"{list(agent.arm_joint_names)}")
        root, ee = cfg["ik_links"]
        self.ik = DifferentialIK(agent.urdf_arm_ik_path, ee, root, cfg["arm_joints"], cfg["rest"], cfg["damping"],
                                 cfg["null_gain"], cfg["joint_step"], device=u.device)
        names = [j.name for j in agent.robot.get_active_joints()]
        self.arm_index = torch.tensor([names.index(n) for n in cfg["arm_joints"]], device=u.device)
        self.joint_step = float(cfg["joint_step"])
        lin, ang = cfg["scale"]
        self.scale = torch.tensor([lin] * 3 + [ang] * 3, dtype=torch.float32, device=u.device)
        if u.control_mode != JOINT_MODE:
            raise ValueError(f"{u.ENV_ID}: ManiSkill runs control_mode={u.control_mode!r} underneath; pd_ee_twist needs "
                             f"{JOINT_MODE} there (the task's config says pd_ee_twist: tasks/table.py)")
        arm = agent.controller.controllers["arm"].config
        if not (np.allclose(arm.upper, cfg["joint_step"]) and np.allclose(arm.lower, -cfg["joint_step"])):
            raise ValueError(f"{u.ENV_ID}: arm_twist.joint_step={cfg['joint_step']} but the arm's {JOINT_MODE} "
                             f"controller spans {arm.lower} .. {arm.upper} rad an action: they must agree")
        inner = u.single_action_space
        self.others = inner.shape[0] - len(cfg["arm_joints"])  # gripper, body, base
        low = np.concatenate([-np.ones(TWIST_DIMS, np.float32), inner.low[-self.others:]])
        high = np.concatenate([np.ones(TWIST_DIMS, np.float32), inner.high[-self.others:]])
        self.single_action_space = gym.spaces.Box(low, high, dtype=np.float32)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, u.num_envs)
        u.twist_actions = True  # the task's step refuses to run in pd_ee_twist without this wrapper

    def action(self, action) -> torch.Tensor:
        """(B, 12) twist actions -> (B, 13) pd_joint_delta_pos actions (module docstring)."""
        action = torch.as_tensor(action, dtype=torch.float32, device=self.scale.device)
        if action.ndim == 1:
            action = action[None]
        if action.shape[1] != TWIST_DIMS + self.others:
            raise ValueError(f"pd_ee_twist actions have {TWIST_DIMS + self.others} columns (twist, then the rest); "
                             f"got shape {tuple(action.shape)}")
        q = self.env.unwrapped.agent.robot.get_qpos()[:, self.arm_index]
        twist = action[:, :TWIST_DIMS].clamp(-1, 1) * self.scale
        arm = self.ik(q, twist) / self.joint_step
        return torch.cat([arm, action[:, TWIST_DIMS:]], dim=1)


def for_task(env: gym.Env) -> gym.Env:
    """`env` with ArmTwistActions on where its task's config says pd_ee_twist, else `env`."""
    cfg = getattr(env.unwrapped, "cfg", {})
    return ArmTwistActions(env) if cfg.get("control_mode") == TWIST_MODE else env
