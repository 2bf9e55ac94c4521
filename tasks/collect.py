"""O3FCollect-v0: bring every object on the table into a goal area (the paper's Fig. 4c)."""

from __future__ import annotations

import math

import sapien
import torch

from mani_skill.utils.registration import register_env

from o3f_maniskill.config import task_defaults
from o3f_maniskill.tasks.table import ClutterTableEnv, Layout, SlotSpec, place_clear, table_candidates

# One colour per slot, so that videos tell the cubes apart (the area itself is yellow).
PALETTE = ((0.0, 0.85, 0.85, 1.0), (0.85, 0.25, 0.25, 1.0), (0.25, 0.6, 0.25, 1.0), (0.3, 0.4, 0.9, 1.0),
           (0.85, 0.5, 0.1, 1.0), (0.6, 0.3, 0.8, 1.0))
AREA_COLOR = (0.95, 0.85, 0.1, 1.0)

_DEFAULTS = task_defaults("O3FCollect-v0", {})


@register_env("O3FCollect-v0", max_episode_steps=_DEFAULTS["max_options"] * _DEFAULTS["option_steps"])
class O3FCollectEnv(ClutterTableEnv):
    """
    **Task Description:**
    A Panda must bring every cube on the table into the yellow goal area (a square on the table top,
    27 x 27 cm at the table centre by default), without dropping any cube off the 50 x 70 cm table
    top and without driving the robot into the table.

    **Randomizations:**
    - the number of cubes, uniform in `object_count` (1-6) per episode (or `reset(options=dict(count=k))`);
    - their xy anywhere on the table top, clear of each other and (`start_outside_area`) of the area;
    - their yaw; the robot's initial joint noise as ManiSkill's tabletop tasks.

    **Success Conditions:**
    - every active cube's centre lies inside the area (in xy) and at rest (`rest_speed`), with no
      failure; held by the gripper or not, as the authors' code (`success_needs_release: true` also
      asks that none is held: an option ends with its object at rest at the goal, often still in the
      fingers, so under that rule the last cube counts only once another option makes the gripper let go).

    **Failure Conditions** (info keys `fail_dropped`, `fail_table_collision`):
    - any cube's centre leaves the table top or sinks `drop_below` under it;
    - a robot link touches the table with more than `table_collision_force` newtons.
    The option planner's decision limit (16 options) is the O3F layer's, as for every task.
    """

    ENV_ID = "O3FCollect-v0"

    def _check_cfg(self):
        super()._check_cfg()
        lo, hi = self.cfg["object_count"]
        if not (isinstance(lo, int) and isinstance(hi, int) and 1 <= lo <= hi <= self.cfg["max_objects"]):
            raise ValueError(f"O3FCollect-v0: object_count={self.cfg['object_count']!r}; allowed: [min, max] ints with "
                             f"1 <= min <= max <= max_objects ({self.cfg['max_objects']})")
        if not isinstance(self.cfg["success_needs_release"], bool):
            raise ValueError(f"O3FCollect-v0: success_needs_release={self.cfg['success_needs_release']!r}; "
                             "allowed: true or false")
        size = self.cfg["area_size"]
        if len(size) != 2 or not all(0 < s <= t for s, t in zip(size, self.cfg["table_size"])):
            raise ValueError(f"O3FCollect-v0: area_size={size!r}; allowed: two positive lengths within table_size")

    def _slot_specs(self):
        h = self.cfg["cube_half_size"]
        return [SlotSpec(f"cube_{i}", (h, h, h), PALETTE[i % len(PALETTE)]) for i in range(self.cfg["max_objects"])]

    def _load_scene(self, options: dict):
        super()._load_scene(options)
        (cx, cy), (ax, ay) = self.cfg["table_center"], self.cfg["area_center"]
        self.area_center = torch.tensor([cx + ax, cy + ay], device=self.device)
        self.area_half = torch.tensor(self.cfg["area_size"], device=self.device) / 2
        self.target_index[:] = -1  # no single target: no option is "the task's own move"
        if self.scene.can_render():
            builder = self.scene.create_actor_builder()
            builder.add_box_visual(half_size=[*self.area_half.tolist(), 2e-4],
                                   material=sapien.render.RenderMaterial(base_color=AREA_COLOR))
            builder.initial_pose = sapien.Pose(p=[*self.area_center.tolist(), 1e-4])
            self.area_mat = builder.build_kinematic(name="o3f_goal_area")

    # ------------------------------------------------------------------ layouts
    def _sample_layout(self, env_idx: torch.Tensor, options: dict) -> Layout:
        cfg, dev = self.cfg, self.device
        b, n, h = len(env_idx), self.num_slots, cfg["cube_half_size"]
        lo, hi = cfg["object_count"]
        if "count" in options:
            k = options["count"]
            if isinstance(k, bool) or not isinstance(k, int) or not 1 <= k <= n:
                raise ValueError(f"O3FCollect-v0: count={k!r} in reset options; allowed: an int in 1..{n}")
            lo = hi = k
        trials = cfg["placement_trials"]
        sizes = dict(count=1, xy=n * trials * 2, yaw=n)
        u = dict(zip(sizes, self._batched_uniform(env_idx, sum(sizes.values())).split(list(sizes.values()), dim=1)))
        count = torch.clamp(lo + (u["count"][:, 0] * (hi - lo + 1)).long(), max=hi)
        radius = h * math.sqrt(2)
        cand = table_candidates(cfg, u["xy"].view(b, n, trials, 2), radius)
        allowed = None
        if cfg["start_outside_area"]:  # the cube's bounding circle clear of the area
            allowed = ((cand - self.area_center).abs() > self.area_half + radius).any(dim=-1)
        wanted = torch.arange(n, device=dev)[None, :] < count[:, None]
        none = torch.zeros((b, 0, 2), device=dev)
        xy, active = place_clear(cand, none, none[..., 0].bool(), wanted, 2 * radius + cfg["free_min_clearance"], allowed)
        yaw = u["yaw"] * 2 * math.pi if cfg["free_yaw"] else torch.zeros_like(u["yaw"])
        quats = torch.stack([torch.cos(yaw / 2), 0 * yaw, 0 * yaw, torch.sin(yaw / 2)], dim=-1)
        positions = torch.cat([xy, torch.full((b, n, 1), h, device=dev)], dim=-1)
        return Layout(positions, quats, active, torch.full((b,), -1, dtype=torch.long, device=dev),
                      active.sum(dim=1))

    # ------------------------------------------------------------------ success
    def objects_inside(self, centers: torch.Tensor) -> torch.Tensor:
        """(B, N) bool: active objects whose centre lies inside the area (xy)."""
        inside = ((centers[..., :2] - self.area_center).abs() <= self.area_half).all(dim=-1)
        return inside & self.object_active

    def evaluate(self):
        centers, quats = self.object_poses()
        inside = self.objects_inside(centers)
        velocities = self.object_velocities()
        still = velocities.norm(dim=-1) <= self.cfg["rest_speed"]
        collected = inside & still
        if self.cfg["success_needs_release"]:
            collected = collected & ~self.object_grasps()
        info = self._failure_checks(centers)
        all_in = (collected | ~self.object_active).all(dim=1) & self.object_active.any(dim=1)
        info.update(success=all_in & ~info["fail"], inside_count=inside.sum(dim=1), level=self.level.clone(),
                    object_centers=centers, object_quats=quats, object_velocities=velocities,
                    object_inside=inside)  # read once a step: get_scene_state and o3f_task_info take them from here
        return info

    # ------------------------------------------------------------------ O3F task hooks
    def o3f_task_info(self, info: dict, scene: dict) -> torch.Tensor:
        """The area (centre xy, size xy), objects inside / slots, active objects / slots, and per slot
        whether it is inside (inactive slots 0)."""
        inside = info["object_inside"].float()  # evaluate()'s, this step's
        n = float(self.num_slots)
        b = self.num_envs
        return torch.cat([self.area_center.expand(b, 2), (2 * self.area_half).expand(b, 2),
                          inside.sum(dim=1, keepdim=True) / n, self.object_active.float().sum(dim=1, keepdim=True) / n,
                          inside], dim=1)

    def o3f_task_goal(self, scene: dict) -> torch.Tensor:
        """No single goal position (every object's goal is the area, given in the task info): NaN,
        which the planner's OET leaves unmarked."""
        return torch.full((self.num_envs, 3), float("nan"), device=self.device)

    def o3f_task_progress(self, info: dict) -> torch.Tensor:
        """The number of objects inside the area; the O3F layer takes its change over each option
        (`task_reward: change`), the paper's r_task for collecting."""
        return info["inside_count"].float()

    def _get_obs_extra(self, info: dict):
        obs = dict(tcp_pose=self.agent.tcp.pose.raw_pose)
        if self.obs_mode_struct.use_state:
            p, q = self._poses(info)
            obs.update(object_poses=torch.cat([p, q], dim=-1).flatten(1), object_active=self.object_active.float(),
                       area=torch.cat([self.area_center, 2 * self.area_half]).expand(self.num_envs, 4),
                       inside=self.objects_inside(p).float())
        return obs

    def compute_dense_reward(self, obs, action, info: dict):
        # The fraction inside (0..1, x4), 5 on success, -1 on failure (ours, for flat baselines).
        active = self.object_active.float().sum(dim=1).clamp(min=1)
        reward = 4 * info["inside_count"].float() / active
        reward = torch.where(info["success"], torch.full_like(reward, 5.0), reward)
        return torch.where(info["fail"], torch.full_like(reward, -1.0), reward)

    def compute_normalized_dense_reward(self, obs, action, info: dict):
        return self.compute_dense_reward(obs, action, info) / 5.0
