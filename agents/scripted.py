"""A scripted pick-and-place executor: the teacher the learned executor is distilled from, and an
oracle executor for the planner.

It reads the privileged state of the executor observation's "teacher" group (gripper, option
object, goal, the heights around them: states.TEACHER), not the OET, and moves the option's
object with a top-down grasp. Batched over envs and stateless: each step's phase follows from
the state, so it can label any state a student visits (DAgger).

Not holding the object (fingers apart, or on another object):
  1. fingers still closed (on the last option's object, or empty): open them, rising straight up;
  2. otherwise follow a funnel over the object: the tcp's height above the grasp point may be
     at most `funnel_slope` x (its xy distance - `align`), capped at the travel height (above
     every other object's top). Far away it travels high; it comes down as it centres, so open
     fingers never sweep sideways through the neighbours. Below the funnel it first rises
     straight up;
  3. within `grasp_radius` of the object's centre: close.
  A cube a top-down grasp cannot take (a finger's column beside it taken: the teacher group's
  push_dir, states.push_direction) is first pushed along x: closed fingers down behind it, then
  on past it until push_dir turns 0 (`push: true`; older configs have no push keys: no push).
Holding it: the same funnel over the goal for the object (carried above every other object's top),
then, for a goal resting on something (the table, a stack top), open once the object is within
`release_radius` of the goal and back off upwards; an in-air goal (nothing under it) and the task's
own move (lift) are held there. (Release: within `release_xy` of the goal in xy and at most
`release_dz` above it.)

With `pd_ee_delta_pose` (7-D actions; ours, the paper's executor turns every joint), the teacher
also turns the gripper: it keeps it pointing down, and, not holding anything, turns the fingers to
close along world x where a grasp along y is blocked and one along x is not (the teacher group's
grasp_turn, states.grasp_turn: a cube touching the target on the y axis is taken from its free x
faces), else back along y (`closing_angles`); while more than `turn_tol` is left to turn it rises
towards travel height (all the way from twice that) with open fingers: it closes only once
turned. Holding the object, or releasing it on a resting goal, it keeps the turn it has. Where it
can turn, it pushes only what neither grasp takes (with the fingers along y, as the 4-D teacher).

The commands are continuous in the state except at the grasp / release switches and, turning, at
grasp_turn's switch (where a neighbour enters a finger's column), so a student's small errors
change its behaviour only a little. `train.executor=scripted` selects it as the
planner's executor; `train.mode=distill` distils it. Not part of the paper's method.
"""

from __future__ import annotations

import torch

from tensordict import TensorDict

from o3f_maniskill.arm_twist import TWIST_MODE, check_arm_twist
from o3f_maniskill.config import load_agent_config
from o3f_maniskill.primitives import closing_angle, top_down_quat, turn_towards, wrap_angle
from o3f_maniskill.states import teacher_fields

OPEN, CLOSE = 1.0, -1.0  # the gripper command (pd_ee_delta_pos and pd_ee_delta_pose)
ACTION_DIMS = {4: "pd_ee_delta_pos", 7: "pd_ee_delta_pose"}  # the Panda's action sizes the teacher writes


class ScriptedExecutor:
    """`actions = ScriptedExecutor(cfg, action_dim)(obs)`: (B, 4) pd_ee_delta_pos or (B, 7)
    pd_ee_delta_pose actions from executor observations."""

    KEYS = ("grasp_radius", "hold_xy", "hold_dz", "open_width", "closing", "width_slack", "width_empty",
            "release_xy", "release_dz", "support_gap", "align", "funnel_slope", "below", "side_rise", "side",
            "clearance", "hover", "task_overshoot", "gain", "max_action", "max_action_held", "action_scale")

    PUSH_KEYS = ("push_gap", "push_height", "push_radius", "push_ahead", "push_close")
    TURN_KEYS = ("closing_angles", "turn_tol", "rot_scale")  # pd_ee_delta_pose only

    def __init__(self, cfg: dict, action_dim: int = 4):
        if action_dim not in ACTION_DIMS:
            raise ValueError(f"the scripted executor writes {list(ACTION_DIMS)}-D Panda actions "
                             f"({', '.join(ACTION_DIMS.values())}); asked for {action_dim}-D")
        missing = ([k for k in self.KEYS if k not in cfg] + [k for k in self.PUSH_KEYS if cfg.get("push") and k not in cfg]
                   + [k for k in self.TURN_KEYS if action_dim == 7 and k not in cfg])
        if missing:
            raise ValueError(f"scripted_executor config lacks {missing} (an older run's config.yaml?); the keys are "
                             "in configs/agent/o3f.yaml: evaluate that run with eval.executor=learned, or retrain")
        self.cfg, self.turns = cfg, action_dim == 7

    def check(self, venv) -> "ScriptedExecutor":
        """Refuse envs it cannot drive: it writes a Panda's 4-D pd_ee_delta_pos or 7-D pd_ee_delta_pose
        actions, the size it was made for."""
        robot = venv.env.task_cfg.get("robot_uids")
        size = 7 if self.turns else 4
        if robot != "panda" or venv.num_actions != size:
            raise ValueError(f"the scripted executor (the planner's oracle, train.mode=distill's teacher, PPO fine-tuning's "
                             f"behaviour term) was made for a Panda with {ACTION_DIMS[size]} ({size}-D actions); "
                             f"{venv.env.env_id} has {robot!r} with {venv.num_actions}-D actions (fine-tune without it: "
                             "agent.finetune.behavior_weight=[0,0])")
        if not venv.teacher_state:
            raise ValueError("the scripted executor reads the executor observations' privileged \"teacher\" group: "
                             "make its ExecutorVecEnv with teacher_state=True (it was made with False)")
        return self

    def __call__(self, obs: TensorDict) -> torch.Tensor:
        s = teacher_fields(obs["teacher"])
        target, grip, held = self.plan(s)
        return self.action(s, target, grip, held)

    def action(self, s: dict, target: torch.Tensor, grip: torch.Tensor, held: torch.Tensor) -> torch.Tensor:
        """The Panda's (B, 4) pd_ee_delta_pos action towards the world `target` of the tcp; (B, 7)
        pd_ee_delta_pose with the turn (`_turn`) between."""
        c = self.cfg
        limit = torch.where(held, c["max_action_held"], c["max_action"])[:, None]
        move = ((target - s["tcp"]) * c["gain"] / c["action_scale"]).clamp(-limit, limit)
        if not self.turns:
            return torch.cat([move, grip[:, None]], dim=1)
        return torch.cat([move, self._turn(s), grip[:, None]], dim=1)

    def closing_goal(self, s: dict, keep: torch.Tensor) -> torch.Tensor:
        """(B,) the world angle the fingers should close along: `closing_angles` [along y, along x] by
        the teacher group's grasp_turn (a push goes along y: it happens only where grasp_turn is 0),
        except where `keep` (holding the object, or releasing it at a resting goal: `plan`'s) they
        keep the one they have."""
        along_y, along_x = (torch.full_like(s["grasp_turn"][:, 0], a) for a in self.cfg["closing_angles"])
        want = torch.where(s["grasp_turn"][:, 0] > 0.5, along_x, along_y)
        return torch.where(keep, closing_angle(s["tcp_quat"]), want)

    def _turn(self, s: dict) -> torch.Tensor:
        """(B, 3) pd_ee_delta_pose's rotation: towards the tcp pointing down with its fingers closing
        along the closing goal `plan` left in s (primitives.turn_towards: computed once a step). The
        goal angles are absolute, not taken mod pi (the grasp's symmetry): a student's state far off
        them is turned the short way back, without regard to the wrist's range (VPG's primitives
        weigh it; the teacher itself never goes there)."""
        return turn_towards(s["tcp_quat"], top_down_quat(s["closing_goal"]), self.cfg["rot_scale"])

    def plan(self, s: dict) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """-> (B, 3) where the tcp should head (world), (B,) the gripper command, (B,) holding the object."""
        c = self.cfg
        tcp, obj, goal = s["tcp"], s["object"], s["goal"]
        half, width = s["half_height"][:, 0], s["finger_width"][:, 0]  # Panda fingers: ~0.08 m open
        is_task, clear_top = s["is_task"][:, 0].bool(), s["clear_top"][:, 0]
        # Every switch below reads only what the student sees too (its joints give the finger opening,
        # its option and gripper groups the object and the tcp): a switch on a hidden quantity (say,
        # fingers pre-shaped to the object's yaw) labels states the student cannot tell apart
        # differently, and the student hovers between them.
        grasp = self.grasp_point(obj, half)
        near = (tcp - grasp).norm(dim=1) < c["grasp_radius"]
        # closed on it: the object between the fingertips (a grasp a little off its centre, say a
        # student's, holds it too), and the fingers came together from fully open, not all the way
        enclosed = ((tcp[:, :2] - grasp[:, :2]).norm(dim=1) < c["hold_xy"]) & ((tcp[:, 2] - grasp[:, 2]).abs() < c["hold_dz"])
        open_width = self.open_width(s)
        held = enclosed & (width < open_width - c["closing"]) & (width > c["width_empty"])
        # open enough to go down around it, or as open as the fingers go
        opened = width > torch.clamp(2 * self.grasped_half(s) + c["width_slack"], max=open_width - c["closing"])
        in_air = is_task | (goal[:, 2] - half > s["goal_support"][:, 0] + c["support_gap"])
        at_goal = ((obj[:, :2] - goal[:, :2]).norm(dim=1) < c["release_xy"]) & (obj[:, 2] - goal[:, 2] < c["release_dz"])
        placed = ~held & ~in_air & at_goal

        # not holding: a funnel down onto the object, travelling above everything else
        travel = torch.maximum(clear_top, obj[:, 2] + half) + c["clearance"]
        reach = self._funnel(tcp, grasp, travel - grasp[:, 2])
        reach = torch.where((~opened & ~near)[:, None], _above(tcp, tcp[:, 2] + c["hover"]), reach)
        grip = torch.where(near & ~placed, CLOSE, OPEN)

        # holding: the object down a funnel onto its goal, carried with its bottom above every other top
        aim = goal + torch.where(is_task, c["task_overshoot"], 0.0)[:, None] * _up(goal)
        carry = torch.maximum(clear_top + half + c["clearance"], aim[:, 2])
        offset = obj - tcp  # the object hangs in the hand: steer its centre, not the tcp
        bring = self._funnel(obj, aim, carry - aim[:, 2]) - offset
        release = held & ~in_air & at_goal

        target = torch.where(held[:, None], bring, reach)
        grip = torch.where(held, torch.where(release, OPEN, CLOSE), grip)
        # released: back off upwards with open fingers until the option ends
        target = torch.where((placed | release)[:, None], _above(tcp, tcp[:, 2] + c["hover"]), target)
        if c.get("push", False):  # configs from before the push have no push keys: eval.py drives them as they trained
            target, grip = self._push(s, tcp, obj, half, travel, held | placed, target, grip)
        if self.turns:  # reaching (a grasp or a push): up towards travel height, open, while the fingers still turn
            reaching = ~(held | placed)  # release is held at a resting goal
            s["closing_goal"] = self.closing_goal(s, ~reaching)  # for `action`'s turn
            left = wrap_angle(s["closing_goal"] - closing_angle(s["tcp_quat"])).abs()
            target = torch.where(reaching[:, None], self._up_while_turning(left, target, travel), target)
            grip = torch.where(reaching & (left > c["turn_tol"]), OPEN, grip)
        return target, grip, held

    def _up_while_turning(self, left: torch.Tensor, target: torch.Tensor, travel: torch.Tensor) -> torch.Tensor:
        """`target` raised towards `travel` height by up = clamp((left - turn_tol) / turn_tol, 0, 1)
        (`left`: how far the fingers are from their closing goal, rad): all the way from twice
        turn_tol, not at all within turn_tol, so open fingers never turn low among the cubes and the
        command stays continuous in the turn."""
        tol = self.cfg["turn_tol"]
        up = ((left - tol) / tol).clamp(0, 1)
        z = target[:, 2] + up * (travel - target[:, 2]).clamp(min=0)
        return _above(target, z)

    def grasp_point(self, obj: torch.Tensor, half: torch.Tensor) -> torch.Tensor:
        """Where the tcp closes on the object: the Panda's at its centre."""
        return obj

    def open_width(self, s: dict):
        """How far apart the open fingers are (m): the Panda's all the way (`open_width`)."""
        return self.cfg["open_width"]

    def grasped_half(self, s: dict) -> torch.Tensor:
        """(B,) the object's half size between the fingers: its half width along y where the teacher
        group has one (a mobile robot's), else its half height (a cube: the same)."""
        return s.get("half_width", s["half_height"])[:, 0]

    def _push(self, s, tcp, obj, half, travel, busy, target, grip):
        """Where the object cannot be grasped top-down (states.push_direction: a finger's column beside
        it is taken) and the option is not holding or done (`busy`): push it along x first, closed
        fingers `push_height` above its bottom, from `push_gap` behind its back face. Down the funnel
        to that point; once within `push_radius` of it, aim `push_ahead` past it, so the fingers keep
        pushing as the object slides (the point moves with it); the fingers close within `push_close`
        of it in xy. Stateless: when the object is clear,
        push_dir turns 0 and the grasp above takes over."""
        c = self.cfg
        side = s["push_dir"][:, 0]
        if self.turns:  # what a grasp along x takes is not pushed
            side = torch.where(s["grasp_turn"][:, 0] > 0.5, 0.0, side)
        pushing = (side != 0) & ~busy
        behind = obj.clone()
        behind[:, 0] = obj[:, 0] - side * (half + c["push_gap"])
        behind[:, 2] = obj[:, 2] - half + c["push_height"]
        at = ((tcp - behind).abs() < c["push_radius"]).all(dim=1)
        ahead = behind.clone()
        ahead[:, 0] += side * c["push_ahead"]
        approach = self._funnel(tcp, behind, travel - behind[:, 2])
        push_to = torch.where(at[:, None], ahead, approach)
        # the fingers close only over the push point: closing at once would grab what the last
        # option just released under them
        close = pushing & ((tcp[:, :2] - behind[:, :2]).norm(dim=1) < c["push_close"])
        return torch.where(pushing[:, None], push_to, target), torch.where(close, CLOSE, grip)

    def _funnel(self, point: torch.Tensor, dest: torch.Tensor, ceiling: torch.Tensor) -> torch.Tensor:
        """Where `point` should head for `dest`: above it at a height (over dest) of slope x (xy distance
        - align), within [0, ceiling]. Below that height and off to the side it rises first: its xy
        step is scaled by 1 - low x aside, low = clamp((deficit - below) / side_rise, 0, 1) (0 at
        most `below` under the funnel, 1 from `below + side_rise` under it), aside = clamp((xy -
        side) / side, 0, 1) (0 within `side` in xy, 1 from twice that); so the commands stay
        continuous in the state (a student's small errors change them only a little), open fingers
        never sweep sideways low through neighbours, and near the object it centres while it rises
        (the arm drifts sideways when it only rises)."""
        c = self.cfg
        xy = (point[:, :2] - dest[:, :2]).norm(dim=1)
        height = ((xy - c["align"]) * c["funnel_slope"]).clamp(min=0)
        height = torch.minimum(height, ceiling.clamp(min=0))
        deficit = dest[:, 2] + height - point[:, 2]  # how far below the funnel
        low = ((deficit - c["below"]) / c["side_rise"]).clamp(0, 1)
        aside = ((xy - c["side"]) / c["side"]).clamp(0, 1)
        keep = (low * aside)[:, None]  # 1: hold the xy and only rise
        xy_to = point[:, :2] + (1 - keep) * (dest[:, :2] - point[:, :2])
        return torch.cat([xy_to, (dest[:, 2] + height)[:, None]], dim=1)


def scripted_executor_for(agent_cfg: dict, venv) -> ScriptedExecutor:
    """The scripted executor for `venv`'s robot, checked against it: the Panda's from the agent config's
    `scripted_executor` block, the Fetch's (agents/scripted_fetch.py) from that block updated with
    `scripted_executor_fetch` (and, for its 13-D pd_joint_delta_pos actions and 12-D pd_ee_twist ones, with
    that block's `joints`; the twist's scale from the env's arm_twist block); the Panda's for its 4-D or
    7-D actions (pd_ee_delta_pos or _pose) as the env has them (7-D with an older block that has no turn
    keys: configs/agent/o3f.yaml's)."""
    if venv.env.task_cfg.get("robot_uids") == "fetch":
        return _fetch_teacher(agent_cfg, venv)
    cfg = agent_cfg["scripted_executor"]
    if venv.num_actions == 7:  # a run from before the turn never turned: today's turn keys, the only ones there are
        today = load_agent_config("o3f")["scripted_executor"]
        cfg = {**{k: today[k] for k in ScriptedExecutor.TURN_KEYS}, **cfg}
    return ScriptedExecutor(cfg, venv.num_actions).check(venv)


def _fetch_teacher(agent_cfg: dict, venv):
    """scripted_executor_for's Fetch: its block over the Panda's, the `joints` block for the turning modes
    (pd_joint_delta_pos, pd_ee_twist), the twist's scale from the env (checked against the teacher's own IK)."""
    from o3f_maniskill.agents.scripted_fetch import FetchScriptedExecutor

    if "scripted_executor_fetch" not in agent_cfg:
        raise ValueError("the agent config has no scripted_executor_fetch block (an older run's config.yaml?): "
                         "the Fetch's teacher keys are in configs/agent/o3f.yaml")
    fetch = dict(agent_cfg["scripted_executor_fetch"])
    if "joints" not in fetch and "ik_rest" in fetch:
        raise ValueError("this scripted_executor_fetch block keeps the joint mode's keys at its top (a run from "
                         "2026-12-21 before the `joints` block): its teacher differs from today's; evaluate the run "
                         "with eval.executor=learned, or retrain")
    joints = fetch.pop("joints", {})
    if "base_blend" not in fetch:  # said, not silent: that run's teacher switched at base_tol
        print("[o3f] scripted_executor_fetch has no base_blend (a run from before 2026-12-24): its teacher's hard "
              "switch at base_tol, base_blend 0", flush=True)
        fetch["base_blend"] = 0.0
    mode = venv.env.task_cfg.get("control_mode")
    dims = {m: d for d, m in FetchScriptedExecutor.ACTION_DIMS.items()}
    if mode not in dims:
        raise ValueError(f"the Fetch's scripted executor drives {list(dims)}; {venv.env.env_id} has control_mode={mode!r}")
    if mode == "pd_ee_delta_pos":
        joints = {}  # the joint block's keys only for the turning modes
    else:
        missing = [k for k in FetchScriptedExecutor.JOINT_BLOCK_KEYS if k not in joints]
        if missing:  # checked in the block itself: the Panda's or the 9-D values would stand in for them silently
            raise ValueError(f"scripted_executor_fetch.joints lacks {missing}: they are in configs/agent/o3f.yaml")
    cfg = {**agent_cfg["scripted_executor"], **fetch, **joints}
    scale = _twist_scale(cfg, venv.env.task_cfg, venv.env.env_id) if mode == TWIST_MODE else None
    return FetchScriptedExecutor(cfg, dims[mode], scale).check(venv)


# the teacher's IK keys (its `joints` block) and the env's arm_twist keys that must agree
_SAME_IK = (("arm_joints", "arm_joints"), ("ik_links", "ik_links"), ("ik_rest", "rest"), ("ik_damping", "damping"),
            ("ik_null_gain", "null_gain"), ("joint_scale", "joint_step"))


def _twist_scale(cfg: dict, task_cfg: dict, env_id: str) -> list:
    """The env's arm_twist.scale, once its IK is the teacher's own and its largest twist fits the scale (so
    that the twist mode sends the joint mode's deltas, never clipped)."""
    twist = check_arm_twist(task_cfg.get("arm_twist"), env_id)
    differ = [f"joints.{t}={cfg[t]!r} against arm_twist.{e}={twist[e]!r}" for t, e in _SAME_IK if cfg[t] != twist[e]]
    if differ:
        raise ValueError(f"{env_id}: the env's arm_twist IK must be the Fetch teacher's own: {'; '.join(differ)}")
    lin = cfg["ik_lead"] * max(cfg["max_action"], cfg["max_action_held"]) * cfg["action_scale"]
    ang = cfg["ik_lead"] * cfg["max_turn"]
    scale = twist["scale"]
    if lin > scale[0] * (1 + 1e-6) or ang > scale[1] * (1 + 1e-6):
        raise ValueError(f"{env_id}: the Fetch teacher asks up to {lin:.4g} m and {ang:.4g} rad a step (ik_lead x "
                         f"max_action(_held) x action_scale, ik_lead x max_turn); arm_twist.scale={scale} would clip them")
    return scale


def _above(xy_from: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
    """(B, 3): the xy of `xy_from` at height z."""
    return torch.cat([xy_from[:, :2], z[:, None]], dim=1)


def _up(v: torch.Tensor) -> torch.Tensor:
    up = torch.zeros_like(v)
    up[:, 2] = 1
    return up
