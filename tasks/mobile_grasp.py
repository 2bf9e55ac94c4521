"""O3FMobileGrasp-v0: a mobile manipulator grasps a blocked juice bottle (the paper's Fig. 4a)."""

from __future__ import annotations

import sapien
import torch

from mani_skill.sensors.camera import CameraConfig
from mani_skill.utils import sapien_utils
from mani_skill.utils.registration import register_env

from o3f_maniskill.config import task_defaults
from o3f_maniskill.tasks.table import Layout, LiftTargetEnv, SlotSpec, place_clear

TARGET_COLOR = (1.0, 0.55, 0.0, 1.0)  # orange juice
OBSTACLE_COLORS = ((0.55, 0.55, 0.55, 1.0), (0.35, 0.45, 0.6, 1.0), (0.5, 0.4, 0.3, 1.0))
BASKET_COLOR = (0.45, 0.3, 0.15, 1.0)
BASE_JOINTS = 3  # Fetch's qpos starts with the base's x, y and yaw

_DEFAULTS = task_defaults("O3FMobileGrasp-v0", {})


@register_env("O3FMobileGrasp-v0", max_episode_steps=_DEFAULTS["max_options"] * _DEFAULTS["option_steps"])
class O3FMobileGraspEnv(LiftTargetEnv):
    """
    **Task Description:**
    A Fetch (mobile base, 7-DoF arm, parallel gripper) starts away from the table and must grasp the
    orange juice bottle (a cylinder) and lift it, while boxes and cylinders block it: one or two stand
    touching it at its sides (the axis the fingers close along) and maybe right in front of it (between
    it and the robot, where the gripper comes from). Obstacles can be moved away, for instance into the basket (an open box) beside the objects.
    The agent drives the base, moves the arm's end effector and opens / closes the gripper (ManiSkill's
    Fetch `pd_ee_delta_pos`: base forward and turning velocity, head and torso deltas as well).

    **Randomizations:**
    - the base's start: `base_start_offset` behind ManiSkill's table pose, with uniform x, y, yaw noise;
      the arm's joints as the tabletop tasks;
    - random scenes: the bottle's xy in `object_region`; 1-2 blockers at its sides, 0-2 in front, 0-2
      free objects, each a different obstacle slot drawn at random (mixed shapes and sizes); free
      objects anywhere in the region clear of the others;
    - `scene=0..2` (or `reset(options=dict(scene=k))`): one of Table I's fixed scenes, every object
      offset by up to `scene_offset` in x and y.

    **Success Conditions:**
    - the bottle is grasped (`agent.is_grasping`) with its bottom `lift_height` above the table top and
      `lift_min_rise` above where it started, with no failure.

    **Failure Conditions** (info keys `fail_dropped`, `fail_table_collision`):
    - an object's centre leaves the table-top footprint (which includes the basket: an object in the
      basket has not fallen) or sinks `drop_below` under it;
    - a robot link (base included) touches the table with more than `table_collision_force` newtons.
    The limits are the O3F layer's: 8 planner decisions of at most 150 executor steps.
    """

    ENV_ID = "O3FMobileGrasp-v0"
    SUPPORTED_ROBOTS = ["fetch"]

    def _check_cfg(self):
        super()._check_cfg()
        self._check_scene(self.cfg["scene"], "the config")
        m = len(self.cfg["obstacles"])
        for key in ("front", "sides", "free"):
            lo, hi = self.cfg[key]
            if not 0 <= lo <= hi:
                raise ValueError(f"O3FMobileGrasp-v0: {key}={self.cfg[key]!r}; allowed: [min, max] with 0 <= min <= max")
        if self.cfg["front"][0] + self.cfg["sides"][0] < 1:
            raise ValueError(f"O3FMobileGrasp-v0: front={self.cfg['front']!r}, sides={self.cfg['sides']!r}: the bottle "
                             "must always be blocked, so their minimums must add up to at least 1")
        if self.cfg["front"][1] > 2 or self.cfg["sides"][1] > 2:
            raise ValueError("O3FMobileGrasp-v0: at most 2 blockers in front and 2 at the sides (front, sides)")
        if self.cfg["front"][1] + self.cfg["sides"][1] + self.cfg["free"][1] > m:
            raise ValueError(f"O3FMobileGrasp-v0: front + sides + free can reach more than the {m} obstacles")
        for i, entries in enumerate(self.cfg["scenes"]):
            slots = [int(e[0]) for e in entries]
            if 0 not in slots or len(set(slots)) != len(slots) or not all(0 <= s <= m for s in slots):
                raise ValueError(f"O3FMobileGrasp-v0: scenes[{i}] must place slot 0 (the bottle) and distinct "
                                 f"slots in 0..{m}, got {slots}")

    def _check_scene(self, scene, where: str) -> None:
        n = len(self.cfg["scenes"])
        if scene is not None and (isinstance(scene, bool) or not isinstance(scene, int) or not 0 <= scene < n):
            raise ValueError(f"O3FMobileGrasp-v0: scene={scene!r} in {where}; allowed: None or an int in 0..{n - 1}")

    def _slot_specs(self):
        t = self.cfg["target"]
        specs = [SlotSpec("bottle", tuple(t["half_size"]), TARGET_COLOR, t["shape"])]
        specs += [SlotSpec(f"obstacle_{i}", tuple(o["half_size"]), OBSTACLE_COLORS[i % len(OBSTACLE_COLORS)], o["shape"])
                  for i, o in enumerate(self.cfg["obstacles"])]
        return specs

    def _load_scene(self, options: dict):
        super()._load_scene(options)
        centers, halves = self._basket_walls()
        self._fixture_c = torch.tensor(centers, dtype=torch.float32, device=self.device)
        self._fixture_h = torch.tensor(halves, dtype=torch.float32, device=self.device)
        builder = self.scene.create_actor_builder()
        material = sapien.render.RenderMaterial(base_color=BASKET_COLOR) if self.scene.can_render() else None
        for c, h in zip(centers, halves):
            builder.add_box_collision(pose=sapien.Pose(p=c), half_size=h)
            if self.scene.can_render():
                builder.add_box_visual(pose=sapien.Pose(p=c), half_size=h, material=material)
        builder.initial_pose = sapien.Pose()  # the walls' poses above are in the world frame
        self.basket = builder.build_static(name="basket")
        lim = super().o3f_joint_limits()
        lim[:BASE_JOINTS] = torch.tensor(self.cfg["base_limits"], dtype=lim.dtype, device=lim.device)
        self._joint_limits = lim
        names = [j.name for j in self.agent.robot.get_active_joints()]
        self._arm_joints = torch.tensor([n in self.agent.arm_joint_names for n in names], device=self.device)
        self._arm_joint_index = torch.tensor([names.index(n) for n in self.agent.arm_joint_names], device=self.device)

    def _basket_walls(self) -> tuple[list, list]:
        """Bottom and four walls of the basket as (centre, half size) boxes."""
        (bx, by), (ix, iy) = self.cfg["basket_center"], self.cfg["basket_inner"]
        hgt, w = self.cfg["basket_height"], self.cfg["basket_wall"]
        ox, oy = ix / 2 + w, iy / 2 + w  # outer half extents
        return ([[bx, by, w / 2], [bx - ix / 2 - w / 2, by, hgt / 2], [bx + ix / 2 + w / 2, by, hgt / 2],
                 [bx, by - iy / 2 - w / 2, hgt / 2], [bx, by + iy / 2 + w / 2, hgt / 2]],
                [[ox, oy, w / 2], [w / 2, oy, hgt / 2], [w / 2, oy, hgt / 2], [ox, w / 2, hgt / 2], [ox, w / 2, hgt / 2]])

    def fixture_boxes(self):
        return self._fixture_c, self._fixture_h

    def _frame_links(self):
        return [self.agent.base_link]  # read with the robot's other frames each step: the base pose below

    def _scene_extras(self, frames: torch.Tensor, qpos: torch.Tensor) -> dict[str, torch.Tensor]:
        """`base_pose` (B, 3): the base's world x, y and yaw, and `arm_qpos` (B, 7): the arm's joints in
        the order of ManiSkill's `arm_joint_names`, what a scripted teacher drives; the learned
        executor sees all joints, normalised, instead."""
        base = frames[:, -1]  # _frame_links' base link
        yaw = 2 * torch.atan2(base[:, 6], base[:, 3])  # the base only turns about z; in (-2 pi, 2 pi] ...
        yaw = torch.atan2(torch.sin(yaw), torch.cos(yaw))  # ... wrapped to (-pi, pi]: a teacher steering it turns the short way
        return dict(base_pose=torch.cat([base[:, :2], yaw[:, None]], dim=1), arm_qpos=qpos[:, self._arm_joint_index])

    def o3f_joint_limits(self):
        return self._joint_limits

    @property
    def _default_human_render_camera_configs(self):
        pose = sapien_utils.look_at(eye=[0.1, -1.1, 0.9], target=[-0.9, 0.1, -0.15])  # robot, table edge, basket
        return CameraConfig("render_camera", pose=pose, width=512, height=512, fov=1.1, near=0.01, far=100)

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        super()._initialize_episode(env_idx, options)
        qpos = self.agent.robot.get_qpos()[env_idx].clone()
        u = self._batched_uniform(env_idx, BASE_JOINTS + qpos.shape[1])
        dx, dy = self.cfg["base_start_offset"]
        noise = torch.tensor(self.cfg["base_start_noise"], device=self.device)
        qpos[:, :BASE_JOINTS] = torch.tensor([dx, dy, 0.0], device=self.device) + (2 * u[:, :BASE_JOINTS] - 1) * noise
        arm_noise = (2 * u[:, BASE_JOINTS:] - 1) * self.cfg["robot_init_qpos_noise"]
        self.agent.reset(torch.where(self._arm_joints, qpos + arm_noise, qpos))

    # ------------------------------------------------------------------ layouts
    def _sample_layout(self, env_idx: torch.Tensor, options: dict) -> Layout:
        scene = options.get("scene", self.cfg["scene"])
        if "scene" in options:
            self._check_scene(scene, "reset options")
        if scene is not None:
            return self._fixed_scene(env_idx, scene)
        return self._random_scene(env_idx)

    def _fixed_scene(self, env_idx: torch.Tensor, index: int) -> Layout:
        b, n, dev = len(env_idx), self.num_slots, self.device
        cx, cy = self.cfg["table_center"]
        positions = torch.zeros((b, n, 3), device=dev)
        active = torch.zeros((b, n), dtype=torch.bool, device=dev)
        offset = (2 * self._batched_uniform(env_idx, 2 * n).view(b, n, 2) - 1) * self.cfg["scene_offset"]
        for slot, x, y in self.cfg["scenes"][index]:
            slot = int(slot)
            positions[:, slot] = torch.tensor([cx + x, cy + y, float(self.object_half_sizes[slot, 2])], device=dev)
            positions[:, slot, :2] += offset[:, slot]
            active[:, slot] = True
        return Layout(positions, _upright(b, n, dev), active, torch.zeros(b, dtype=torch.long, device=dev),
                      torch.full((b,), 1 + index, dtype=torch.long, device=dev))

    def _random_scene(self, env_idx: torch.Tensor) -> Layout:
        cfg, dev = self.cfg, self.device
        b, n = len(env_idx), self.num_slots
        m = n - 1  # obstacle slots 1..m
        trials = cfg["placement_trials"]
        sizes = dict(bottle=2, counts=3, order=m, free_xy=m * trials * 2)
        u = dict(zip(sizes, self._batched_uniform(env_idx, sum(sizes.values())).split(list(sizes.values()), dim=1)))
        (x0, y0), (x1, y1) = cfg["object_region"]
        half = self.object_half_sizes  # (n, 3)
        r_b, gap = float(half[0, 0]), cfg["block_gap"]
        # room for two blockers in front (-x) and one at each side
        widest = float(half[1:, :2].max())
        lo = torch.tensor([x0 + r_b + gap + 2 * widest, y0 + r_b + gap + 2 * widest], device=dev)
        hi = torch.tensor([x1 - r_b, y1 - r_b - gap - 2 * widest], device=dev)
        bottle = lo + u["bottle"] * (hi - lo).clamp(min=0)

        def count(key, col):
            c_lo, c_hi = cfg[key]
            return torch.clamp(c_lo + (u["counts"][:, col] * (c_hi - c_lo + 1)).long(), max=c_hi)

        k_front, k_side, k_free = count("front", 0), count("sides", 1), count("free", 2)
        rank = u["order"].argsort(dim=1).argsort(dim=1)  # (b, m): a random order of the obstacle slots
        positions = torch.zeros((b, n, 3), device=dev)
        active = torch.zeros((b, n), dtype=torch.bool, device=dev)
        positions[:, 0, :2], positions[:, 0, 2] = bottle, half[0, 2]
        active[:, 0] = True
        is_free = torch.zeros((b, m), dtype=torch.bool, device=dev)
        for j in range(m):
            hx, hy, hz = half[1 + j].tolist()
            r = rank[:, j]
            front = r < k_front
            side = (r >= k_front) & (r < k_front + k_side)
            # front: straight ahead of the bottle; with two, one each side of the approach line
            two = k_front == 2
            sign = torch.where(r == 0, 1.0, -1.0)
            front_xy = torch.stack([bottle[:, 0] - r_b - gap - hx, bottle[:, 1] + torch.where(two, sign * (hy + gap / 2), 0.0)], 1)
            s_sign = torch.where(r - k_front == 0, 1.0, -1.0)
            side_xy = torch.stack([bottle[:, 0], bottle[:, 1] + s_sign * (r_b + gap + hy)], 1)
            xy = torch.where(front[:, None], front_xy, side_xy)
            positions[:, 1 + j, :2], positions[:, 1 + j, 2] = xy, hz
            active[:, 1 + j] = front | side
            is_free[:, j] = (r >= k_front + k_side) & (r < k_front + k_side + k_free)
        # free objects: anywhere in the region, clear of everything placed (bounding circles)
        radius = half[:, :2].norm(dim=1)  # (n,)
        big = float(radius.max())
        cand = torch.tensor([x0 + big, y0 + big], device=dev) + u["free_xy"].view(b, m, trials, 2) * torch.tensor(
            [x1 - x0 - 2 * big, y1 - y0 - 2 * big], device=dev)
        free_xy, free_ok = place_clear(cand, positions[:, :, :2], active, is_free, 2 * big + cfg["free_min_clearance"])
        positions[:, 1:, :2] = torch.where(is_free[..., None], free_xy, positions[:, 1:, :2])
        active[:, 1:] = active[:, 1:] | free_ok
        return Layout(positions, _upright(b, n, dev), active, torch.zeros(b, dtype=torch.long, device=dev),
                      torch.zeros(b, dtype=torch.long, device=dev))

    # ------------------------------------------------------------------ O3F task hooks, reward
    def o3f_task_info(self, info: dict, scene: dict) -> torch.Tensor:
        """Bottle position (3), its rise above its start (1), active objects / slots (1), bottle grasped
        (1), the base's pose (x, y, cos yaw, sin yaw) in the world (4)."""
        centers = scene["object_centers"]
        bottle = centers[:, 0]
        grasped = info["grasped"].float()  # evaluate()'s, this step's
        base = scene["base_pose"]  # get_scene_state's, this step's
        return torch.cat([bottle, (bottle[:, 2] - self.target_start_z)[:, None],
                          self.object_active.float().mean(dim=1, keepdim=True), grasped[:, None],
                          base[:, :2], torch.cos(base[:, 2:3]), torch.sin(base[:, 2:3])], dim=1)

    def compute_dense_reward(self, obs, action, info: dict):
        # Reach, grasp, lift (ours, for flat baselines): up to 4, 5 on success, -1 on failure.
        reach = 1 - torch.tanh(3 * (self.target.pose.p - self.agent.tcp.pose.p).norm(dim=-1))
        grasped = info["grasped"].float()
        bottom = self.target.pose.p[:, 2] - self.object_half_sizes[0, 2]
        reward = reach + grasped + 2 * grasped * (bottom / self.cfg["lift_height"]).clamp(0, 1)
        reward = torch.where(info["success"], torch.full_like(reward, 5.0), reward)
        return torch.where(info["fail"], torch.full_like(reward, -1.0), reward)

    def compute_normalized_dense_reward(self, obs, action, info: dict):
        return self.compute_dense_reward(obs, action, info) / 5.0


def _upright(b: int, n: int, device) -> torch.Tensor:
    q = torch.zeros((b, n, 4), device=device)
    q[..., 0] = 1
    return q

