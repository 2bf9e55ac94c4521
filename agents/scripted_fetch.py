"""The scripted executor on O3FMobileGrasp-v0's Fetch: the Panda teacher's pick-and-place (agents/
scripted.py: the same funnel, grasp, carry and release, from the same privileged teacher group) with
a base that drives and an arm whose commands turn with it.

- **Base** (forward and turning velocity): it drives along x until it stands `base_reach` behind
  the point the arm works at (the option's object, or its goal once the object is held), never
  nearer the table than `base_max_x`, and steers its yaw back to 0 (facing the table). The base
  cannot move sideways: the arm covers the y offset.
- **Arm** (`pd_ee_delta_pos`, in the torso's frame, which turns with the base: world deltas are
  rotated by -yaw): while the base is more than `base_tol` from where it should stand, the arm
  first rises where it is to the Panda plan's height, then holds the tcp `arm_ready` straight ahead
  of the base (behind the objects: at its start pose the tcp is ~0.88 m ahead, and riding along it
  would run into them); then it follows the plan.
- **Grasp height**: with `pd_ee_delta_pos` (the orientation left to the IK), below ~0.11-0.13 m over
  the table the Fetch's gripper turns from pointing down towards horizontal and the arm meets the
  table (scripts/probe_fetch_reach.py). So the fingers close `grasp_below_top` under the object's
  top, or at its centre where that is higher, not at its centre as the Panda's do. (The probe's
  `pd_ee_delta_pose` mode holds a gripper turned 90 degrees about its approach axis down to 0.06 m:
  what a turning version of this teacher would use; docs/results.md.)
- Head and torso stay where they are.

Stateless and batched like the Panda's, so it labels any state a student visits. Not the paper's
method: the paper's executor learns from its reward alone.
"""

from __future__ import annotations

import torch

from o3f_maniskill.agents.scripted import ScriptedExecutor


class FetchScriptedExecutor(ScriptedExecutor):
    """`actions = FetchScriptedExecutor(cfg)(obs)`: (B, 9) Fetch pd_ee_delta_pos actions (arm xyz,
    gripper, head pan, head tilt, torso, base forward, base turn) from executor observations."""

    FETCH_KEYS = ("grasp_below_top", "base_reach", "base_max_x", "base_tol", "base_gain", "yaw_gain", "arm_ready")
    ACTION_DIM = 9

    def __init__(self, cfg: dict):
        super().__init__(cfg)
        missing = [k for k in self.FETCH_KEYS if k not in cfg]
        if missing:
            raise ValueError(f"the Fetch's scripted executor config lacks {missing}: they are in configs/agent/o3f.yaml's "
                             "scripted_executor_fetch block")

    def check(self, venv) -> "FetchScriptedExecutor":
        robot = venv.env.task_cfg.get("robot_uids")
        if robot != "fetch" or venv.num_actions != self.ACTION_DIM:
            raise ValueError(f"the Fetch's scripted executor drives a Fetch with pd_ee_delta_pos ({self.ACTION_DIM}-D "
                             f"actions); {venv.env.env_id} has {robot!r} with {venv.num_actions}-D actions")
        if not venv.teacher_state:
            raise ValueError("the scripted executor reads the executor observations' privileged \"teacher\" group: "
                             "make its ExecutorVecEnv with teacher_state=True (it was made with False)")
        return self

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
        stand = (work[:, 0] - c["base_reach"]).clamp(max=c["base_max_x"])
        gap = stand - base[:, 0]
        # one tolerance throughout: a larger one once the fingers are near the object (so that a push
        # or a nudge, which moves the stand, does not pull them away) reached 5.0 % of 40 options
        # against 20.0 % (docs/results.md): the arm then works from a stand it reaches badly
        driving = gap.abs() > c["base_tol"]
        forward = (c["base_gain"] * gap).clamp(-1, 1)
        turn = (-c["yaw_gain"] * yaw).clamp(-1, 1)
        cos, sin = torch.cos(yaw), torch.sin(yaw)
        # driving: the tcp `arm_ready` straight ahead of the base at the plan's height, clear of the
        # objects; below that height it first rises where it is (as the funnel does), so it never drags
        # open fingers or a held object sideways through the neighbours
        ready = torch.stack([base[:, 0] + c["arm_ready"] * cos, base[:, 1] + c["arm_ready"] * sin, target[:, 2]], 1)
        low = tcp[:, 2] < target[:, 2] - c["below"]
        ready = torch.where(low[:, None], torch.cat([tcp[:, :2], target[:, 2:]], dim=1), ready)
        world = torch.where(driving[:, None], ready, target) - tcp
        local = torch.stack([cos * world[:, 0] + sin * world[:, 1], -sin * world[:, 0] + cos * world[:, 1], world[:, 2]], 1)
        limit = torch.where(held, c["max_action_held"], c["max_action"])[:, None]
        move = (local * c["gain"] / c["action_scale"]).clamp(-limit, limit)
        still = torch.zeros_like(move)  # head pan, head tilt, torso
        return torch.cat([move, grip[:, None], still, forward[:, None], turn[:, None]], dim=1)
