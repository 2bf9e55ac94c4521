"""The scripted executor on O3FMobileGrasp-v0's Fetch: the Panda teacher's pick-and-place (agents/
scripted.py: the same funnel, grasp, carry and release, from the same privileged teacher group) with
a base that drives and an arm whose commands turn with it.

- **Base** (forward and turning velocity): it drives along x until it stands `base_reach` from the
  point the arm works at (the option's object, or its goal once the object is held) in the plane
  (sqrt(base_reach^2 - y offset^2) behind it in x, at least `base_reach_x_min`: nearer the table for
  the basket, 0.3-0.4 m to the side), never nearer the table than `base_max_x`, and steers its yaw
  back to 0 (facing the table). The base cannot move sideways: the arm covers the y offset. While
  the tcp is below the plan's height it waits (driving off with a just-grasped object still low
  pushed it into its neighbours).
- **Arm** (in the torso's frame, which turns with the base: world deltas are rotated by -yaw): while
  the base is more than `base_tol` from where it should stand, the arm first rises where it is to
  the Panda plan's height, then holds the tcp `arm_ready` straight ahead of the base (behind the
  objects: at its start pose the tcp is ~0.88 m ahead, and riding along it would run into them);
  then it follows the plan. Between base_tol and base_tol + `base_blend` off the stand it aims between
  the two, in proportion, so that its action changes continuously with the state.
- **`pd_ee_delta_pos`** (9-D actions: arm xyz, gripper, head pan, head tilt, torso, base forward, base
  turn; the task's default): the orientation is left to the controller's IK, and below ~0.11-0.13 m
  over the table the gripper turns from pointing down towards horizontal and the arm meets the table
  (scripts/probe_fetch_reach.py). So the fingers close `grasp_below_top` under the object's top, or
  at its centre where that is higher. Head and torso stay where they are.
- **`pd_joint_delta_pos`** (13-D actions: the arm's seven joint deltas in place of its xyz; the
  paper's executor commands joint angles; the config block's `joints` keys over the others): the
  gripper points straight down and, as the Panda's turning teacher, turns its fingers to close along
  whichever world axis leaves them more room beside the object (the teacher group's grasp_room:
  along x where x has more, else along y; along x where neither leaves room), rising while it
  turns, and opens them only `open_margin` wider than the object. The tcp closes `grasp_below_top`
  (2.5 cm) under the top. The joint deltas come from the teacher's own differential IK
  (o3f_maniskill/arm_ik.py: one damped step a control step from the arm's joints, a rest posture in
  the null space), which stays on one arm
  configuration where ManiSkill's `pd_ee_delta_pose` on physx_cpu solves each target afresh,
  wanders between configurations and stops at joint limits. The torso goes to its top, where the
  arm reaches lowest (scripts/probe_fetch_reach.py). A push (the Panda's, `push: true`) happens
  where push_dir is set and grasp_turn is not: both axes blocked, along the fingers' current axis.
- **`pd_ee_twist`** (12-D actions, ours: o3f_maniskill/arm_twist.py): the joint mode's plan, its twist
  (before the IK) written as the arm's action in units of the env's `arm_twist.scale`; the env's IK, set
  up as this one, turns it into the same joint deltas.

Stateless and batched like the Panda's, so it labels any state a student visits. Not the paper's
method: the paper's executor learns from its reward alone.
"""

from __future__ import annotations

import torch
from mani_skill.agents.robots.fetch.fetch import Fetch
from mani_skill.utils.geometry.rotation_conversions import matrix_to_quaternion

from o3f_maniskill.agents.scripted import ScriptedExecutor
from o3f_maniskill.arm_ik import DifferentialIK
from o3f_maniskill.primitives import closing_angle, turn_towards


class FetchScriptedExecutor(ScriptedExecutor):
    """`actions = FetchScriptedExecutor(cfg, action_dim[, twist_scale])(obs)`: (B, 9) Fetch pd_ee_delta_pos
    actions (arm xyz, gripper, head pan, head tilt, torso, base forward, base turn), (B, 13)
    pd_joint_delta_pos ones (the arm's seven joints in place of its xyz) or (B, 12) pd_ee_twist ones (the
    arm's twist in place of its xyz) from executor observations."""

    FETCH_KEYS = ("grasp_below_top", "base_reach", "base_reach_x_min", "base_max_x", "base_tol", "base_blend", "base_gain",
                  "yaw_gain", "arm_ready")
    JOINT_KEYS = ("arm_joints", "ik_links", "ik_rest", "ik_damping", "ik_null_gain", "ik_lead", "joint_scale", "rot_gain",
                  "max_turn", "torso_up", "open_margin", "finger_range")  # the turning modes' (the block's `joints`; the IK's
    # own keys drive the teacher's IK with pd_joint_delta_pos and, with pd_ee_twist, must match the env's arm_twist)
    # ... and the joint mode's own values of keys the other modes have: all in the block's `joints`
    JOINT_BLOCK_KEYS = JOINT_KEYS + ("closing_angles", "grasp_below_top", "align", "funnel_slope", "max_action")
    ACTION_DIMS = {9: "pd_ee_delta_pos", 12: "pd_ee_twist", 13: "pd_joint_delta_pos"}
    JOINT_ACTIONS = 13
    TWIST_ACTIONS = 12  # the joint mode's plan, its twist written as the action (the env's IK: o3f_maniskill/arm_twist.py)

    def __init__(self, cfg: dict, action_dim: int = 9, twist_scale: list | None = None):
        if action_dim not in self.ACTION_DIMS:
            raise ValueError(f"the Fetch's scripted executor writes {list(self.ACTION_DIMS)}-D actions "
                             f"({', '.join(self.ACTION_DIMS.values())}); asked for {action_dim}-D")
        joints = action_dim in (self.JOINT_ACTIONS, self.TWIST_ACTIONS)
        if (action_dim == self.TWIST_ACTIONS) != (twist_scale is not None):
            raise ValueError(f"the Fetch's scripted executor writes a twist (12-D) with the env's arm_twist.scale, and "
                             f"only then: action_dim={action_dim}, twist_scale={twist_scale!r}")
        missing = [k for k in self.FETCH_KEYS + (self.JOINT_KEYS if joints else ()) if k not in cfg]
        if missing:
            raise ValueError(f"the Fetch's scripted executor config lacks {missing}: they are in configs/agent/o3f.yaml's "
                             "scripted_executor_fetch block (the joint keys in its `joints`)")
        if not cfg["base_blend"] >= 0:
            raise ValueError(f"base_blend={cfg['base_blend']!r}: a length >= 0 (m; 0: a hard switch at base_tol)")
        super().__init__(cfg, 7 if joints else 4)  # the Panda's plan, with its turn for the joints' mode
        self.action_dim = action_dim
        if twist_scale is not None:
            lin, ang = twist_scale
            self.twist_scale = torch.tensor([lin] * 3 + [ang] * 3)
        elif joints:
            self.ik = DifferentialIK(Fetch.urdf_arm_ik_path, cfg["ik_links"][1], cfg["ik_links"][0], cfg["arm_joints"],
                                     cfg["ik_rest"], cfg["ik_damping"], cfg["ik_null_gain"], cfg["joint_scale"])

    def check(self, venv) -> "FetchScriptedExecutor":
        robot, mode = venv.env.task_cfg.get("robot_uids"), venv.env.task_cfg.get("control_mode")
        want = self.ACTION_DIMS[self.action_dim]
        if robot != "fetch" or venv.num_actions != self.action_dim or mode != want:
            raise ValueError(f"the Fetch's scripted executor was made for a Fetch with {want} ({self.action_dim}-D "
                             f"actions); {venv.env.env_id} has {robot!r} with {mode!r} ({venv.num_actions}-D actions); "
                             f"it drives {', '.join(f'{m} ({d}-D)' for d, m in self.ACTION_DIMS.items())}")
        if not venv.teacher_state:
            raise ValueError("the scripted executor reads the executor observations' privileged \"teacher\" group: "
                             "make its ExecutorVecEnv with teacher_state=True (it was made with False)")
        return self

    def closing_goal(self, s: dict, keep: torch.Tensor) -> torch.Tensor:
        """As the Panda's, except that the fingers close along whichever axis has more room beside the
        object (the teacher group's grasp_room; along y where they tie with room on both): the Fetch's
        scenes put neighbours at the finger test's edge, where grasp_turn flips as they move a millimetre and the
        fingers turned back half way down (the room still jumps where a neighbour enters a finger's band).
        Where neither axis leaves them room, along x: such neighbours often stood as near on both axes,
        their rooms a fraction of a millimetre apart and flipping order as the arm moved, and the fingers
        turned to and fro above the object until the option timed out; along x, 60-64 % of such options
        were reached against 47-55 % (docs/results.md, "Goals out of the basket's walls")."""
        along_y, along_x = self.cfg["closing_angles"]
        room = s["grasp_room"]
        neither = (room[:, 0] < 0) & (room[:, 1] < 0)
        want = torch.where((room[:, 0] > room[:, 1]) | neither, along_x, along_y)
        return torch.where(keep, closing_angle(s["tcp_quat"]), want)

    def grasped_half(self, s: dict) -> torch.Tensor:
        """(B,) the object's half size along the axis the fingers close along now (world x or y,
        whichever the closing axis is nearer; the objects stand unturned)."""
        if not self.turns:
            return super().grasped_half(s)
        angle = closing_angle(s["tcp_quat"])
        along_x = torch.cos(angle).abs() > torch.sin(angle).abs()
        return torch.where(along_x, s["half_length"][:, 0], s["half_width"][:, 0])

    def open_width(self, s: dict):
        """With the joints' mode the fingers open only `open_margin` a side wider than the object
        (`open_width` at most): the Fetch's open pads stand 6.4 cm off their centre, and a neighbour
        a centimetre away leaves no room for them."""
        if not self.turns:
            return super().open_width(s)
        return (2 * (self.grasped_half(s) + self.cfg["open_margin"])).clamp(max=self.cfg["open_width"])

    def grasp_point(self, obj: torch.Tensor, half: torch.Tensor) -> torch.Tensor:
        """`grasp_below_top` under the object's top, or its centre where that is higher."""
        point = obj.clone()
        point[:, 2] = obj[:, 2] + (half - self.cfg["grasp_below_top"]).clamp(min=0)
        return point

    def action(self, s: dict, target: torch.Tensor, grip: torch.Tensor, held: torch.Tensor) -> torch.Tensor:
        c = self.cfg
        if "base" not in s:
            raise ValueError("the Fetch's scripted executor needs the teacher group's base fields (states.TEACHER_BASE): "
                             "the env's scene state has no base_pose")
        tcp, base = s["tcp"], s["base"]
        yaw = base[:, 2]
        work = torch.where(held[:, None], s["goal"], s["object"])  # where the arm has to work
        # base_reach from the work point in the plane: nearer in x the further it lies to the side (the
        # basket is 0.3-0.4 m to the side of the objects: 0.65 m in x from there put it out of the arm's reach)
        side = (work[:, 1] - base[:, 1]).abs()
        stand = (work[:, 0] - (c["base_reach"] ** 2 - side ** 2).clamp(min=c["base_reach_x_min"] ** 2).sqrt())
        stand = stand.clamp(max=c["base_max_x"])
        gap = stand - base[:, 0]
        # one tolerance throughout: a larger one once the fingers are near the object (so that a push
        # or a nudge, which moves the stand, does not pull them away) reached 5.0 % of 40 options
        # against 20.0 % (docs/results.md): the arm then works from a stand it reaches badly
        # how far off its stand, 0 within base_tol .. 1 past base_tol + base_blend: the arm's aim moves from the
        # plan to the ready point across that band. A switch at base_tol gave a student two labels for one state
        # where its base crept along the edge (it stood still, the arm between two aims: docs/results.md,
        # "O3FMobileGrasp-v0: the arm's twist")
        over = gap.abs() - c["base_tol"]
        far = (over / c["base_blend"]).clamp(0, 1) if c["base_blend"] > 0 else (over > 0).float()  # 0: the switch
        driving = far > 0
        forward = (c["base_gain"] * gap).clamp(-1, 1)
        turn = (-c["yaw_gain"] * yaw).clamp(-1, 1)
        # driving: the tcp `arm_ready` straight ahead of the base at the plan's height, clear of the
        # objects; below that height it first rises where it is (as the funnel does), so it never drags
        # open fingers or a held object sideways through the neighbours
        cos, sin = torch.cos(yaw), torch.sin(yaw)
        ready = torch.stack([base[:, 0] + c["arm_ready"] * cos, base[:, 1] + c["arm_ready"] * sin, target[:, 2]], 1)
        low = tcp[:, 2] < target[:, 2] - c["below"]
        ready = torch.where(low[:, None], torch.cat([tcp[:, :2], target[:, 2:]], dim=1), ready)
        # and the base waits while the tcp rises: driving off with a just-grasped object still low pushed it
        # into its neighbours (the stand moves from behind the object to behind the goal)
        forward = torch.where(low & driving, 0.0, forward)
        local = _to_base(target + far[:, None] * (ready - target) - tcp, yaw)
        limit = torch.where(held, c["max_action_held"], c["max_action"])[:, None]
        move = (local * c["gain"] / c["action_scale"]).clamp(-limit, limit)  # pd_ee_delta_pos action units
        body = torch.zeros_like(move)  # head pan, head tilt, torso
        if not self.turns:
            return torch.cat([move, grip[:, None], body, forward[:, None], turn[:, None]], dim=1)
        body[:, 2] = c["torso_up"]  # the arm reaches lowest with the torso at its top (probe_fetch_reach)
        # the same move as a twist for the IK: metres, and the turn, in the torso's frame (the IK chain's root)
        # (times ik_lead: a joint-delta target is only partly reached in a step, as an end-effector one is)
        twist = c["ik_lead"] * torch.cat([move * c["action_scale"], _to_base(self._rotation(s), yaw)], dim=1)
        if self.action_dim == self.TWIST_ACTIONS:  # the env's IK does the rest (the same IK as below)
            arm = twist / self.twist_scale.to(twist.device)
        else:
            arm = self.ik(s["arm_qpos"], twist) / c["joint_scale"]
        lo, hi = c["finger_range"]  # the gripper's pd_joint_pos: -1 .. 1 puts each finger at lo .. hi (m)
        opening = 2 * (self.open_width(s) / 2 - lo) / (hi - lo) - 1
        grip = torch.where(grip > 0, opening, grip)
        return torch.cat([arm, grip[:, None], body, forward[:, None], turn[:, None]], dim=1)

    def _rotation(self, s: dict) -> torch.Tensor:
        """(B, 3) this step's turn (a world rotation vector, rad): `rot_gain` of the way from the gripper's
        orientation to pointing straight down with its fingers closing along the closing goal `plan`
        left in s, at most `max_turn` rad."""
        top = self.cfg["max_turn"]  # turn_towards: the rotation over its scale, at most one unit
        return top * turn_towards(s["tcp_quat"], fetch_down_quat(s["closing_goal"]), top / self.cfg["rot_gain"])


def fetch_down_quat(closing: torch.Tensor) -> torch.Tensor:
    """(B, 4) wxyz: the Fetch's gripper (its approach axis local x, its fingers closing along local y)
    pointing straight down (x = world -z) with its closing axis at world angle `closing` in the xy
    plane (y = (cos, sin, 0)); z = x cross y = (sin, -cos, 0)."""
    c, s, zero = torch.cos(closing), torch.sin(closing), torch.zeros_like(closing)
    x_axis = torch.stack([zero, zero, -torch.ones_like(closing)], dim=1)
    y_axis = torch.stack([c, s, zero], dim=1)
    z_axis = torch.stack([s, -c, zero], dim=1)
    return matrix_to_quaternion(torch.stack([x_axis, y_axis, z_axis], dim=2))


def _to_base(v: torch.Tensor, yaw: torch.Tensor) -> torch.Tensor:
    """(B, 3) world vectors in the frame of a base turned by `yaw` about z (the torso's and the arm
    controller's: rotated by -yaw)."""
    cos, sin = torch.cos(yaw), torch.sin(yaw)
    return torch.stack([cos * v[:, 0] + sin * v[:, 1], -sin * v[:, 0] + cos * v[:, 1], v[:, 2]], 1)
