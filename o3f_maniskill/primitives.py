"""VPG's MDP (Zeng et al. 2018, the paper's Table II baseline) on a Panda O3F task: one step is one
push or grasp primitive per env, chosen at a pixel of a top-down heightmap and one of R rotations.

- Observation: (B, 2, X, Y) uint8 heightmap from the OET's columns (no renderer needed): channel 0
  is the number of voxels up to each column's top occupied voxel (0: bare table; height = that
  times the voxel size, within half a voxel), channel 1 marks the columns holding the target. The
  target channel sees through occluding cubes (the OET is a privileged state, as O3F's).
- Action: (B, 4) long (primitive, rotation, i, j); rotation r is the world angle 2*pi*r/R.
  push: start above pixel (i, j), go down to `push_height` over its surface, move `push_length` in
  the rotation's direction, back up. grasp: rotate the closing axis to the angle (mod pi), go
  down to `grasp_depth` under the column's top, close, lift to `lift_height`.
- Primitives run as scripted end-effector motion with ManiSkill's pd_ee_delta_pose controller, in
  lock-step over all envs: every phase has a fixed number of control steps.
- Rewards (VPG's): `grasp` for grasping and lifting the target (the task's success, which ends the
  episode), `push` for a push that moved an object more than `change_threshold`. A grasp that lifts
  an obstacle takes it out of the scene (parked, as VPG's grasped objects left the bin) for
  `obstacle_grasp`: the target-grasping task's "clear obstacles" behaviour. Failures (a dropped
  object, a table collision) end the episode with 0.
- Episodes also end after `max_options` decisions (the O3F planner's limit): truncated, not terminal.

An env whose episode ends inside a primitive (success, failure) resets there and holds still for the
rest of it, so its next episode starts at rest.
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDict

from mani_skill.utils.geometry.rotation_conversions import (matrix_to_quaternion, quaternion_multiply,
                                                              quaternion_to_axis_angle)

from o3f_maniskill.oet import Code, OETGrid, voxelize
from o3f_maniskill.states import StateBuilder, closing_axis
from o3f_maniskill.tasks.table import PANDA_BASE_POSE
from o3f_maniskill.batched_env import BatchedEnv
from o3f_maniskill.outcome import Outcome

PUSH, GRASP = 0, 1
PRIMITIVES = ("push", "grasp")
PHASES = ("rise", "over", "down", "act", "lift", "settle")
OPEN, CLOSE = 1.0, -1.0


class HeightmapBuilder:
    """Scene obs -> (B, 2, X, Y) uint8 heightmap over the table footprint (module docstring)."""

    def __init__(self, grid: OETGrid):
        self.grid = grid
        x, y, _ = grid.shape
        self.shape = (x, y)
        self.voxel_size = grid.voxel_size

    def __call__(self, obs: dict) -> torch.Tensor:
        b, n = obs["object_active"].shape
        slots = torch.arange(n, device=obs["object_active"].device)[None, :]
        codes = torch.where(slots == obs["target_index"][:, None], Code.OPTION_OBJECT, Code.OTHER_OBJECT)
        codes = torch.where(obs["object_active"], codes, Code.AIR)
        oet = voxelize(obs["object_centers"], obs["object_quats"], obs["object_half_sizes"], codes, self.grid)
        levels = torch.arange(1, oet.shape[-1] + 1, device=oet.device, dtype=torch.uint8)
        top = torch.where(oet > 0, levels, torch.zeros_like(levels)).amax(dim=-1)
        target = (oet == Code.OPTION_OBJECT).any(dim=-1).to(torch.uint8)
        return torch.stack([top, target], dim=1)

    def pixel_xy(self, i: torch.Tensor, j: torch.Tensor) -> torch.Tensor:
        """(B, 2) world xy of pixel centres."""
        lo = self.grid.lower
        return torch.stack([lo[0] + (i.float() + 0.5) * self.voxel_size, lo[1] + (j.float() + 0.5) * self.voxel_size],
                           dim=1)


def closing_angle(quat: torch.Tensor) -> torch.Tensor:
    """(B,) world angle of the Panda TCP's closing axis (its local y) in the xy plane."""
    y = closing_axis(quat)
    return torch.atan2(y[:, 1], y[:, 0])


def top_down_quat(angle: torch.Tensor) -> torch.Tensor:
    """(B, 4) wxyz: the TCP pointing down (local z = world -z), closing axis at `angle`."""
    c, s, zero = torch.cos(angle), torch.sin(angle), torch.zeros_like(angle)
    x_axis = torch.stack([-s, c, zero], dim=1)  # y x z, so that x, y, z is right-handed
    y_axis = torch.stack([c, s, zero], dim=1)
    z_axis = torch.stack([zero, zero, -torch.ones_like(angle)], dim=1)
    return matrix_to_quaternion(torch.stack([x_axis, y_axis, z_axis], dim=2))


def turn_towards(quat: torch.Tensor, goal: torch.Tensor, rot_scale: float) -> torch.Tensor:
    """(B, 3) pd_ee_delta_pose's rotation command taking the TCP from `quat` towards `goal` (wxyz): the
    shortest rotation between them as a world-frame axis-angle (the controller's root-aligned
    rotation, the Panda's root unturned), over `rot_scale` rad per action unit, at most one unit.
    ManiSkill reads the command as XYZ Euler angles; at <= 0.1 rad a step the two agree to second order."""
    err = quaternion_multiply(goal, _conjugate(quat))
    turn = quaternion_to_axis_angle(torch.where(err[:, :1] < 0, -err, err)) / rot_scale
    return turn / turn.norm(dim=1, keepdim=True).clamp(min=1.0)


def wrap_angle(a: torch.Tensor) -> torch.Tensor:
    """Angles into [-pi, pi)."""
    return torch.remainder(a + math.pi, 2 * math.pi) - math.pi


class PrimitiveVecEnv:
    """VPG's decision-level env over a BatchedEnv (module docstring). `step(actions)` returns
    (obs, reward, done, extras) as an rsl-rl VecEnv, one decision per call; extras["outcome"] counts
    each decision as one option (reached: an effective primitive), extras["final_obs"] the heightmaps
    the decision ended on (before a reset), for bootstrapping truncated episodes."""

    def __init__(self, env: BatchedEnv, o3f_cfg: dict, cfg: dict, seed: int = 0):
        robot, mode = env.task_cfg.get("robot_uids"), env.task_cfg.get("control_mode")
        if robot != "panda" or mode != "pd_ee_delta_pose" or env.action_dim != 7:
            raise ValueError(f"VPG's primitives drive a Panda with pd_ee_delta_pose (7-D actions); {env.env_id} has "
                             f"{robot!r} with {mode!r} ({env.action_dim}-D): make the env with control_mode=pd_ee_delta_pose")
        if not env.task_cfg.get("lift_height"):
            raise ValueError(f"VPG grasps a target: {env.env_id} has no target to lift (allowed: O3FGrasp-v0)")
        self.env, self.cfg, self.seed = env, cfg, seed
        task = env.task_cfg
        self.num_envs, self.device = env.num_envs, env.device
        self.num_rotations = int(cfg["rotations"])
        self.steps = [int(cfg["phase_steps"][p]) for p in PHASES]
        self.steps_per_decision = sum(self.steps)
        self.max_decisions = int(task["max_options"])
        # an episode: its decisions, plus up to a decision's held steps carried over from the last one's
        # (so the env's own step limit never cuts a decision, whose final heightmap bootstraps it)
        longest = self.steps_per_decision * (self.max_decisions + 1) - 1
        if longest > (env.max_episode_steps or math.inf):
            raise ValueError(f"phase_steps add up to {self.steps_per_decision} control steps a decision: "
                             f"{self.max_decisions} decisions (+ held steps) can take {longest}, over the env's "
                             f"limit of {env.max_episode_steps} steps")
        oet = o3f_cfg["oet"]
        self.heightmaps = HeightmapBuilder(OETGrid.above_table(task["table_center"], task["table_size"], oet["height"],
                                                               oet["voxel_size"]))
        self.map_shape = self.heightmaps.shape
        # O3F's state layer over the same grid, for what eval.py draws (the planner's OET of a scene)
        self.states = StateBuilder.from_config(o3f_cfg, task, env.joint_limits, env.link_names, self.device)
        self.num_actions = 4  # (primitive, rotation, i, j)
        self.max_episode_length = self.max_decisions
        wrist = env.joint_limits[6]  # panda_joint7 turns the closing axis (one-to-one, opposite sign)
        self.wrist_mid = float(wrist.mean())
        self.base_xy = PANDA_BASE_POSE.p[:2].tolist()
        self.rot_scale = float(cfg["controller_rot_scale"])
        self._heightmap_of = None
        self.reset()

    # ------------------------------------------------------------------ episodes
    def reset(self) -> TensorDict:
        self._obs = self.env.reset(seed=self.seed)
        self.decisions = torch.zeros(self.num_envs, dtype=torch.long, device=self.device)
        self.episode_steps = torch.zeros_like(self.decisions)
        return self.get_observations()

    def _heightmap(self) -> torch.Tensor:
        """The current scene's heightmap, voxelised once per scene (the agent's and the plan's)."""
        if self._heightmap_of is not self._obs:
            self._heightmap_cache, self._heightmap_of = self.heightmaps(self._obs), self._obs
        return self._heightmap_cache

    def scene(self) -> dict:
        """The task's scene state now (post-reset where an episode just ended)."""
        return self._obs

    def current_options(self) -> None:
        """VPG chooses primitives, not options."""
        return None

    def episode_progress(self) -> tuple[str, torch.Tensor, int]:
        """(unit, (B,) count in the running episode, its limit): the decision each env is on."""
        return "decision", self.decisions + 1, self.max_decisions

    def get_observations(self) -> TensorDict:
        return TensorDict(heightmap=self._heightmap(), batch_size=[self.num_envs])

    # ------------------------------------------------------------------ one decision
    def check_actions(self, actions: torch.Tensor) -> None:
        x, y = self.map_shape
        if actions.shape != (self.num_envs, 4) or actions.dtype.is_floating_point:
            raise ValueError(f"VPG actions must be ({self.num_envs}, 4) integers (primitive, rotation, i, j), got "
                             f"{tuple(actions.shape)} {actions.dtype}")
        high = torch.tensor([2, self.num_rotations, x, y], device=actions.device)
        bad = ((actions < 0) | (actions >= high)).any(dim=1)
        if bad.any():
            raise ValueError(f"VPG actions out of range in envs {bad.nonzero().flatten().tolist()}: primitive in 0..1, "
                             f"rotation in 0..{self.num_rotations - 1}, i in 0..{x - 1}, j in 0..{y - 1}")

    def _plan(self, actions: torch.Tensor) -> dict:
        """Where this decision's primitive goes, per env, from the heightmap it was chosen on."""
        c, obs = self.cfg, self._obs
        prim, rot, i, j = actions.to(self.device).unbind(dim=1)
        hm = self._heightmap()
        rows = torch.arange(self.num_envs, device=self.device)
        surface = hm[rows, 0, i, j].float() * self.heightmaps.voxel_size  # column top above the table (m)
        xy = self.heightmaps.pixel_xy(i, j)
        angle = 2 * math.pi * rot.float() / self.num_rotations
        grasp = prim == GRASP
        z = torch.where(grasp, (surface - c["grasp_depth"]).clamp(min=c["grasp_min_height"]),
                        surface + c["push_height"])
        # The closing axis is symmetric: of angle and angle + pi take the one that leaves the wrist
        # nearest the middle of its range. A top-down Panda's closing angle is q1 - q7 + const, and q1
        # (the shoulder's yaw) points at the gripper: predict q7 at the pixel from both.
        now, q = closing_angle(obs["tcp_quat"]), obs["qpos"]
        shoulder_now = torch.atan2(obs["tcp_pos"][:, 1] - self.base_xy[1], obs["tcp_pos"][:, 0] - self.base_xy[0])
        shoulder_then = torch.atan2(xy[:, 1] - self.base_xy[1], xy[:, 0] - self.base_xy[0])
        turns = torch.stack([wrap_angle(angle - now), wrap_angle(angle + math.pi - now)], dim=1)
        wrist = q[:, 6] + (shoulder_then - shoulder_now)
        pick = (wrist[:, None] - turns - self.wrist_mid).abs().argmin(dim=1)
        grasp_angle = now + turns[rows, pick]
        direction = torch.stack([torch.cos(angle), torch.sin(angle)], dim=1)
        return dict(grasp=grasp, start=torch.cat([xy, z[:, None]], dim=1), direction=direction,
                    orientation=top_down_quat(torch.where(grasp, grasp_angle, now)), tcp0=obs["tcp_pos"].clone(),
                    centers0=obs["object_centers"].clone(), active0=obs["object_active"].clone())

    def _action(self, plan: dict, phase: str, t: int) -> torch.Tensor:
        """(B, 7) pd_ee_delta_pose actions for step t of `phase`."""
        c, obs = self.cfg, self._obs
        tcp, start, grasp = obs["tcp_pos"], plan["start"], plan["grasp"]
        hover = torch.full_like(start[:, 2], c["hover_height"])
        goal = start.clone()
        if phase == "rise":
            goal = torch.cat([plan["tcp0"][:, :2], torch.maximum(hover, plan["tcp0"][:, 2])[:, None]], dim=1)
        elif phase == "over":
            goal[:, 2] = hover
        elif phase == "act":  # push: along the direction at push_speed; grasp: stay and close
            along = min(c["push_length"], c["push_speed"] * (t + 1))
            push_goal = start.clone()
            push_goal[:, :2] = start[:, :2] + along * plan["direction"]
            goal = torch.where(grasp[:, None], start, push_goal)
        elif phase in ("lift", "settle"):
            end = start.clone()
            end[:, :2] = torch.where(grasp[:, None], start[:, :2], start[:, :2] + c["push_length"] * plan["direction"])
            end[:, 2] = torch.where(grasp, torch.full_like(hover, c["lift_height"]), hover)
            goal = end
        move = ((goal - tcp) * c["gain"] / c["action_scale"]).clamp(-c["max_action"], c["max_action"])
        # orientation: the rotation taking the TCP to top-down at the planned yaw (world frame, as the
        # controller's root-aligned rotation), at most one action unit a step
        turn = turn_towards(obs["tcp_quat"], plan["orientation"], self.rot_scale)
        # grasp: open on the way down, closed from the grasp through the lift, open again to settle;
        # push: the fingers stay closed
        grip_grasp = CLOSE if phase in ("act", "lift") else OPEN
        grip = torch.where(grasp, grip_grasp, CLOSE)
        return torch.cat([move, turn, grip[:, None]], dim=1)

    def _held_obstacles(self, plan: dict) -> torch.Tensor:
        """(B, N) bool: obstacles the lift raised, next to the fingers (the target's lift is success)."""
        c, obs = self.cfg, self._obs
        centers = obs["object_centers"]
        slots = torch.arange(centers.shape[1], device=self.device)[None, :]
        rise = centers[..., 2] - plan["centers0"][..., 2]
        near = (centers[..., :2] - obs["tcp_pos"][:, None, :2]).norm(dim=-1) < c["held_radius"]
        return (plan["grasp"][:, None] & obs["object_active"] & (slots != obs["target_index"][:, None])
                & (rise > c["held_rise"]) & near)

    def _moved(self, plan: dict) -> torch.Tensor:
        """(B,) bool: some object moved more than `change_threshold` (VPG's "the push changed the scene")."""
        shift = (self._obs["object_centers"] - plan["centers0"]).norm(dim=-1)
        return ((shift > self.cfg["change_threshold"]) & plan["active0"]).any(dim=1)

    def step(self, actions: torch.Tensor):
        """Run one primitive per env: (obs, reward, done, extras)."""
        self.check_actions(actions)
        n = self.num_envs
        plan = self._plan(actions)
        zeros = torch.zeros(n, dtype=torch.bool, device=self.device)
        ended = zeros.clone()  # the episode ended during this primitive
        flags = {k: zeros.clone() for k in ("success", "fail", "fail_dropped", "fail_table_collision", "truncated")}
        length, after = self.episode_steps.clone(), torch.zeros_like(self.episode_steps)
        removed = zeros
        hold = torch.zeros(n, 7, device=self.device)
        hold[:, 6] = OPEN
        for phase, steps in zip(PHASES, self.steps):
            if phase == "settle":  # a lifted obstacle leaves the scene (module docstring)
                slots = self._held_obstacles(plan) & ~ended[:, None]
                removed = slots.any(dim=1)
                self.env.remove_objects(slots)
            for t in range(steps):
                action = torch.where(ended[:, None], hold, self._action(plan, phase, t))
                obs, _, term, trunc, info, _ = self.env.step(action)
                length = torch.where(ended, length, length + 1)
                after = torch.where(ended, after + 1, after)
                now = (term | trunc) & ~ended
                for k in ("success", "fail", "fail_dropped", "fail_table_collision"):
                    flags[k] |= now & info.get(k, zeros).bool()
                flags["truncated"] |= now & trunc & ~term
                ended |= now
                self._obs = obs
        final = self.get_observations()["heightmap"]
        moved = self._moved(plan) & ~plan["grasp"] & ~ended  # before a reset replaces the scene
        count = self.decisions + 1  # decisions in the episode so far, this one included
        limit = (count >= self.max_decisions) & ~ended
        if limit.any():
            self._obs = self.env.reset(mask=limit)
        done = ended | limit
        w = self.cfg["rewards"]
        reward = w["grasp"] * flags["success"].float() + w["push"] * moved.float() + w["obstacle_grasp"] * removed.float()
        time_outs = limit | flags["truncated"]
        self.decisions = torch.where(done, 0, count)
        self.episode_steps = torch.where(ended, after, torch.where(limit, 0, length))
        primitive = actions[:, 0].to(self.device)
        effective = (reward > 0) & ~flags["fail"]
        outcome = Outcome(option_over=~zeros, option_reached=effective, option_failed=flags["fail"],
                          option_out_of_time=zeros, option_length=torch.full_like(length, self.steps_per_decision),
                          option_progress=torch.zeros_like(reward), episode_over=done, success=flags["success"],
                          failure=flags["fail"], fail_dropped=flags["fail_dropped"],
                          fail_table_collision=flags["fail_table_collision"], decision_limit=time_outs,
                          episode_length=length, episode_options=count)
        log = outcome.log(options=False)
        for p, name in enumerate(PRIMITIVES):
            used = primitive == p
            if used.any():
                log[f"/primitive/{name}_share"] = used.float().mean()
                log[f"/primitive/{name}_effective"] = effective[used].float().mean()
        extras = dict(time_outs=time_outs, log=log, outcome=outcome, final_obs=final,
                      terminal=ended & ~flags["truncated"], obstacle_removed=removed, pushed_moved=moved)
        return self.get_observations(), reward, done, extras


def _conjugate(q: torch.Tensor) -> torch.Tensor:
    return q * torch.tensor([1.0, -1.0, -1.0, -1.0], device=q.device)
