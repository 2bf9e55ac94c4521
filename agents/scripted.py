"""A scripted pick-and-place executor: an oracle option executor for the planner.

It reads the privileged state of the executor observation's "teacher" group (gripper, option
object, goal: states.TEACHER), not the OET, and moves the
option's object with a fixed top-down grasp: over the object, down, close, carry to above the goal,
down, open, back up. Batched over envs, stateless (each step's phase follows from the state).

Why it exists: the planner's learning can be tested, debugged and compared (against random options)
independently of how good a learned executor is yet; a CPU-trained executor cannot grasp, so on
CPU it is the only executor the planner can succeed with. `train.executor=scripted` selects it
(planner mode only). Not part of the paper's method.
"""

from __future__ import annotations

import torch

from tensordict import TensorDict

from o3f_maniskill.states import TEACHER

OPEN, CLOSE = 1.0, -1.0  # pd_ee_delta_pos gripper command


class ScriptedExecutor:
    """`actions = ScriptedExecutor(cfg)(obs)`: (B, 4) pd_ee_delta_pos actions from executor observations."""

    def __init__(self, cfg: dict):
        self.cfg = cfg

    def check(self, venv) -> "ScriptedExecutor":
        """Refuse envs it cannot drive: it writes a Panda's 4-D pd_ee_delta_pos actions."""
        robot = venv.env.task_cfg.get("robot_uids")
        if robot != "panda" or venv.num_actions != 4:
            raise ValueError(f"the scripted executor drives a Panda with pd_ee_delta_pos (4-D actions); "
                             f"{venv.env.env_id} has {robot!r} with {venv.num_actions}-D actions: use the learned executor")
        return self

    def __call__(self, obs: TensorDict) -> torch.Tensor:
        c = self.cfg
        teacher = dict(zip([name for name, _ in TEACHER], obs["teacher"].split([n for _, n in TEACHER], dim=1)))
        tcp, obj, goal = teacher["tcp"], teacher["object"], teacher["goal"]
        half, width = teacher["half_height"][:, 0], teacher["finger_width"][:, 0]  # Panda fingers: ~0.08 m open
        is_task = teacher["is_task"][:, 0].bool()

        xy_off = (tcp[:, :2] - obj[:, :2]).norm(dim=1)
        at_object = (tcp - obj).norm(dim=1) < c["grasp_radius"]
        held = at_object & (width < 2 * half + c["width_slack"]) & (width > c["width_empty"])
        over_goal = (obj[:, :2] - goal[:, :2]).norm(dim=1) < c["release_radius"]
        # let go once on the goal, or just above it (the arm cannot reach down everywhere near its base)
        # (never for the task's own move: the grasp task wants its target held up there)
        placed = over_goal & (obj[:, 2] - goal[:, 2] < c["release_drop"]) & ~is_task

        hover = obj.clone()
        hover[:, 2] = obj[:, 2] + half + c["hover"]
        # not holding: above the object (rising first if low and off to the side), then straight down
        low = tcp[:, 2] < obj[:, 2] + half + c["hover"] / 2
        rise = tcp.clone()
        rise[:, 2] = hover[:, 2]
        approach = torch.where(((xy_off > c["align"]) & low)[:, None], rise, hover)
        reach = torch.where((xy_off <= c["align"])[:, None], obj, approach)
        # holding: over the goal at carry height, then down onto it
        # the task's own move aims a little past its goal: position tracking stops short by ~1 cm
        goal = torch.where(is_task[:, None], goal + torch.tensor([0.0, 0.0, c["task_overshoot"]], device=goal.device), goal)
        carry = goal.clone()
        carry[:, 2] = torch.maximum(goal[:, 2], obj[:, 2]).clamp(min=c["carry_height"])
        to_goal = torch.where(((tcp[:, :2] - goal[:, :2]).norm(dim=1) <= c["align"])[:, None], goal, carry)
        target = torch.where(held[:, None], to_goal, reach)
        grip = torch.where(held | (at_object & (xy_off <= c["align"])), CLOSE, OPEN)
        # placed: let go and back off upwards
        up = tcp.clone()
        up[:, 2] = tcp[:, 2] + c["hover"]
        target = torch.where(placed[:, None], up, target)
        grip = torch.where(placed, OPEN, grip)
        move = ((target - tcp) * c["gain"] / c["action_scale"]).clamp(-c["max_action"], c["max_action"])
        return torch.cat([move, grip[:, None]], dim=1)
