"""O3FGrasp-v0: grasp a target cube that other cubes block (the paper's Fig. 4b)."""

from __future__ import annotations

import math

import torch

from mani_skill.utils.registration import register_env

from o3f_maniskill.config import task_defaults
from o3f_maniskill.tasks.layouts import grasp_layout_tensors
from o3f_maniskill.tasks.table import LiftTargetEnv, Layout, SlotSpec, place_clear, table_candidates

LEVELS = ("easy", "medium", "hard")
# Obstacle kinds, in the order their slots are filled after the target (slot 0).
_KINDS = ("under", "on_top", "sides", "free")
_SIDE_DIRECTIONS = ((1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0))
TARGET_COLOR = (0.0, 0.85, 0.85, 1.0)  # cyan, as the paper's figures
OBSTACLE_COLOR = (0.55, 0.55, 0.55, 1.0)  # grey

_DEFAULTS = task_defaults("O3FGrasp-v0", {})


@register_env("O3FGrasp-v0", max_episode_steps=_DEFAULTS["max_options"] * _DEFAULTS["option_steps"])
class O3FGraspEnv(LiftTargetEnv):
    """
    **Task Description:**
    A Panda must grasp the cyan target cube and lift it while grey obstacle cubes block it: stacked
    on top of it (a closed top stops a top-down grasp) and touching its sides (closed sides stop the
    fingers). Obstacles must be moved away first, without dropping any object off the 50 x 70 cm
    table top and without driving the robot into the table.

    **Levels** (all cubes 5 cm; counts are inclusive ranges from configs/env/O3FGrasp-v0.yaml):
    - easy: 1 cube on the target, the target on 0-1 cube, no side closed, 1-3 free cubes.
      At least 1 obstacle must move.
    - medium: 1-2 cubes on the target, 1-2 of its 4 sides closed by touching cubes, 1-2 free cubes.
      At least 1-2 obstacles must move, more when a closed side is on the fingers' axis.
    - hard: 2 cubes on the target, 3-4 sides closed, 0-2 free cubes. At least 3 obstacles must move:
      both on top, and with 3+ sides closed at least one side on every grasp axis.
    - mixed (default): one of the three, uniformly per episode.
    `layout=0..5` instead reproduces the authors' six fixed test layouts (two per level) exactly.
    Both can also be chosen per episode: `env.reset(options=dict(level="hard"))` or
    `options=dict(layout=3)` (what eval.py's test set does), else the constructor's apply.

    **Randomizations:**
    - level (mixed), obstacle counts per kind, the target's xy in `target_region`, which sides are
      closed, free cubes' xy anywhere on the table top clear of all other cubes, and their yaw.
    - Cubes are placed at rest (stacks on exact contact, side cubes `side_gap` apart), never
      interpenetrating; the robot's initial joint noise as ManiSkill's tabletop tasks.

    **Success Conditions:**
    - the target is grasped (`agent.is_grasping`) and its bottom is at least `lift_height` (0.10 m)
      above the table top and `lift_min_rise` above where it started, with no failure.

    **Failure Conditions** (info keys `fail_dropped`, `fail_table_collision`):
    - any object's centre leaves the table top or sinks `drop_below` under it;
    - a robot link touches the table with more than `table_collision_force` newtons.
    """

    ENV_ID = "O3FGrasp-v0"

    def _check_cfg(self):
        super()._check_cfg()
        self._check_scene_choice(self.cfg["level"], self.cfg["layout"], "the config")
        for lv in LEVELS:
            r = self.cfg["levels"][lv]
            if r["under"][1] > 0 and r["sides"][1] > 0:
                raise ValueError(f"O3FGrasp-v0: levels.{lv} has both 'under' and 'sides' > 0; side cubes stand on the "
                                 "table, so they would not touch a target raised on a cube (allowed: one of the two)")
        most = max(sum(self.cfg["levels"][lv][k][1] for k in _KINDS) for lv in LEVELS)
        most = max([most] + [len(lay["obstacles"]) for lay in self.cfg["layouts"]])
        if most + 1 > self.cfg["max_objects"]:
            raise ValueError(f"O3FGrasp-v0: max_objects={self.cfg['max_objects']} but a scene can need {most + 1} slots")

    def _slot_specs(self):
        h = self.cfg["cube_half_size"]
        specs = [SlotSpec("target", (h, h, h), TARGET_COLOR)]
        specs += [SlotSpec(f"obstacle_{i}", (h, h, h), OBSTACLE_COLOR) for i in range(self.cfg["max_objects"] - 1)]
        return specs

    def _load_scene(self, options: dict):
        super()._load_scene(options)
        self._layouts = grasp_layout_tensors(self.cfg, self.num_slots, self.device)
        counts = [[self.cfg["levels"][lv][k] for k in _KINDS] for lv in LEVELS]
        self._count_ranges = torch.tensor(counts, dtype=torch.long, device=self.device)  # (3 levels, 4 kinds, lo/hi)

    # ------------------------------------------------------------------ layouts
    def _sample_layout(self, env_idx: torch.Tensor, options: dict) -> Layout:
        level, layout = options.get("level", self.cfg["level"]), options.get("layout", self.cfg["layout"])
        if "level" in options or "layout" in options:
            self._check_scene_choice(level, layout, "reset options")
        if "level" in options and "layout" not in options:
            layout = None  # a level asked for in this reset means a random scene of it
        if layout is not None:
            return self._fixed_layout(len(env_idx), layout)
        return self._random_layout(env_idx, level)

    def _check_scene_choice(self, level, layout, where: str) -> None:
        if level not in LEVELS + ("mixed",):
            raise ValueError(f"O3FGrasp-v0: level={level!r} in {where}; allowed: {LEVELS + ('mixed',)}")
        n_layouts = len(self.cfg["layouts"])
        if layout is not None and (isinstance(layout, bool) or not isinstance(layout, int)
                                   or not 0 <= layout < n_layouts):
            raise ValueError(f"O3FGrasp-v0: layout={layout!r} in {where}; allowed: None or an int in 0..{n_layouts - 1}")

    def _fixed_layout(self, b: int, index: int) -> Layout:
        pos, active, level = self._layouts[index]
        quats = torch.zeros((b, self.num_slots, 4), device=self.device)
        quats[..., 0] = 1
        return Layout(
            positions=pos.expand(b, -1, -1).clone(),
            quats=quats,
            active=active.expand(b, -1).clone(),
            target_index=torch.zeros(b, dtype=torch.long, device=self.device),
            level=torch.full((b,), level, dtype=torch.long, device=self.device),
        )

    def _random_layout(self, env_idx: torch.Tensor, level_name: str) -> Layout:
        cfg, dev = self.cfg, self.device
        b, h = len(env_idx), cfg["cube_half_size"]
        hi_counts = self._count_ranges[..., 1].max(dim=0).values.tolist()  # most of each kind over levels
        n_under, n_top, n_free = hi_counts[0], hi_counts[1], hi_counts[3]
        trials = cfg["placement_trials"]
        # All random numbers of this reset in one draw from each env's seeded RNG.
        sizes = dict(level=1, counts=4, target=2, sides=4, free_xy=n_free * trials * 2, free_yaw=n_free)
        u = self._batched_uniform(env_idx, sum(sizes.values())).split(list(sizes.values()), dim=1)
        u = dict(zip(sizes, u))

        if level_name == "mixed":
            level = (u["level"][:, 0] * len(LEVELS)).long().clamp(max=len(LEVELS) - 1)
        else:
            level = torch.full((b,), LEVELS.index(level_name), dtype=torch.long, device=dev)
        lo, hi = self._count_ranges[level, :, 0], self._count_ranges[level, :, 1]  # (b, 4)
        counts = torch.minimum(lo + (u["counts"] * (hi - lo + 1)).long(), hi)
        k_under, k_top, k_sides, k_free = counts.unbind(dim=1)

        (rx0, ry0), (rx1, ry1) = cfg["target_region"]
        target_xy = torch.tensor([rx0, ry0], device=dev) + u["target"] * torch.tensor([rx1 - rx0, ry1 - ry0], device=dev)
        pitch = 2 * h + cfg["stack_gap"]
        target_z = h + k_under * pitch

        xy, z, valid, yaw = [], [], [], []  # virtual obstacles, compacted into slots below

        def add(p_xy, p_z, ok, p_yaw=None):
            xy.append(p_xy)
            z.append(p_z)
            valid.append(ok)
            yaw.append(torch.zeros(b, device=dev) if p_yaw is None else p_yaw)

        for j in range(n_under):
            add(target_xy, h + j * pitch * torch.ones(b, device=dev), j < k_under)
        for j in range(n_top):
            add(target_xy, target_z + (j + 1) * pitch, j < k_top)
        # Closed sides: a random subset of the 4 directions, k_sides of them.
        side_rank = u["sides"].argsort(dim=1).argsort(dim=1)
        for d, (dx, dy) in enumerate(_SIDE_DIRECTIONS):
            offset = torch.tensor([dx, dy], device=dev) * (2 * h + cfg["side_gap"])
            add(target_xy + offset, torch.full((b,), h, device=dev), side_rank[:, d] < k_sides)
        # Free cubes: rejection sampling against the bounding circles of everything placed so far.
        radius = h * math.sqrt(2)
        cand = table_candidates(cfg, u["free_xy"].view(b, n_free, trials, 2), radius)
        placed_xy = torch.stack([target_xy] + xy, dim=1)
        placed_ok = torch.stack([torch.ones(b, dtype=torch.bool, device=dev)] + valid, dim=1)
        wanted = torch.arange(n_free, device=dev)[None, :] < k_free[:, None]
        free_xy, free_ok = place_clear(cand, placed_xy, placed_ok, wanted, 2 * radius + cfg["free_min_clearance"])
        for f in range(n_free):
            p_yaw = u["free_yaw"][:, f] * 2 * math.pi if cfg["free_yaw"] else None
            add(free_xy[:, f], torch.full((b,), h, device=dev), free_ok[:, f], p_yaw)

        v_pos = torch.cat([torch.stack(xy, 1), torch.stack(z, 1)[..., None]], dim=-1)  # (b, V, 3)
        v_valid = torch.stack(valid, 1)
        v_yaw = torch.stack(yaw, 1)
        v_quat = torch.stack([torch.cos(v_yaw / 2), 0 * v_yaw, 0 * v_yaw, torch.sin(v_yaw / 2)], dim=-1)

        # Compact the valid virtual obstacles into slots 1.. (a spare column N swallows the rest).
        n = self.num_slots
        slot = torch.where(v_valid, v_valid.long().cumsum(dim=1), torch.full_like(v_valid, n, dtype=torch.long))
        positions = torch.zeros((b, n + 1, 3), device=dev).scatter(1, slot[..., None].expand(-1, -1, 3), v_pos)
        quats = torch.zeros((b, n + 1, 4), device=dev).scatter(1, slot[..., None].expand(-1, -1, 4), v_quat)
        active = torch.zeros((b, n + 1), dtype=torch.bool, device=dev).scatter(1, slot, v_valid)
        positions[:, 0, :2], positions[:, 0, 2] = target_xy, target_z
        quats[:, 0] = torch.tensor([1.0, 0, 0, 0], device=dev)
        active[:, 0] = True
        return Layout(positions[:, :n], quats[:, :n], active[:, :n], torch.zeros(b, dtype=torch.long, device=dev), level)

    # ------------------------------------------------------------------ O3F task hooks, reward
    def o3f_task_info(self, info: dict, scene: dict) -> torch.Tensor:
        """Target position (3), its height above its start (1), active objects / slots (1), highest
        object top above the table (1), target grasped (1)."""
        centers = scene["object_centers"]
        target = centers[:, 0]
        h = self.object_half_sizes[:, 2]
        tops = torch.where(self.object_active, centers[..., 2] + h, 0.0)
        grasped = info["grasped"].float()  # evaluate()'s, this step's
        return torch.cat([target, (target[:, 2] - self.target_start_z)[:, None],
                          self.object_active.float().mean(dim=1, keepdim=True), tops.amax(dim=1, keepdim=True),
                          grasped[:, None]], dim=1)

    def compute_dense_reward(self, obs, action, info: dict):
        # Reach, grasp, lift, as ManiSkill's PickCube: up to 4, 5 on success, -1 on failure.
        h = self.cfg["cube_half_size"]
        tcp_to_target = (self.target.pose.p - self.agent.tcp.pose.p).norm(dim=-1)
        reward = 1 - torch.tanh(5 * tcp_to_target)
        grasped = info["grasped"].float()
        lift = ((self.target.pose.p[:, 2] - h) / self.cfg["lift_height"]).clamp(0, 1)
        reward = reward + grasped + 2 * grasped * lift
        reward = torch.where(info["success"], torch.full_like(reward, 5.0), reward)
        return torch.where(info["fail"], torch.full_like(reward, -1.0), reward)

    def compute_normalized_dense_reward(self, obs, action, info: dict):
        return self.compute_dense_reward(obs, action, info) / 5.0
