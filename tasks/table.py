"""ClutterTableEnv: the shared clutter-table base of the O3F tasks.

A ManiSkill table (TableSceneBuilder) with a robot and a fixed number of object slots built
once in every sub-scene. Each episode a subclass decides, per env, which slots are active and
where they go (`_sample_layout`); inactive slots are parked at rest on the floor behind the
robot inside their own sub-scene, and are never part of success, failure or the scene state's
active mask.

The "table top" of the O3F tasks is the paper's 50 x 70 cm workspace: a footprint on
ManiSkill's (larger) table, drawn as a mat when the scene renders. An object whose centre
leaves that footprint, or sinks `drop_below` under the table top, counts as dropped.

Everything is batched: `_initialize_episode(env_idx)` touches only the envs in env_idx (partial
resets on physx_cuda); loops run over object slots and robot links, never over envs. Random
numbers come from ManiSkill's per-env `_batched_episode_rng`, so one seed gives one scene on
physx_cpu and physx_cuda, whatever the number of envs.
"""

from __future__ import annotations

import abc
import functools
import inspect
from dataclasses import dataclass

import numpy as np
import sapien
import torch

from mani_skill.envs.sapien_env import BaseEnv
from mani_skill.sensors.camera import CameraConfig
from mani_skill.utils import common, sapien_utils
from mani_skill.utils.geometry.trimesh_utils import get_component_mesh
from mani_skill.utils.scene_builder.table import TableSceneBuilder
from mani_skill.utils.structs import Actor, Link, Pose
from mani_skill.utils.structs.types import GPUMemoryConfig, SimConfig

from o3f_maniskill.arm_twist import JOINT_MODE, TWIST_MODE, check_arm_twist
from o3f_maniskill.config import task_defaults
from o3f_maniskill.gripper_floor import arm_z_bounds, check_gripper_floor, floor_z_action, lowest_point
from o3f_maniskill.held_orientation import INNER_MODE, check_hold_orientation
from o3f_maniskill.vulkan import vulkan_errors_explained

PANDA_BASE_POSE = sapien.Pose(p=[-0.615, 0, 0])  # where TableSceneBuilder puts the Panda
TABLE_HEIGHT = 0.9196429  # TableSceneBuilder: table top at z = 0, floor at -TABLE_HEIGHT
FETCH_BASE_POSE = sapien.Pose(p=[-1.05, 0, -TABLE_HEIGHT])  # where TableSceneBuilder puts the Fetch
ROBOT_BASE_POSES = {"panda": PANDA_BASE_POSE, "fetch": FETCH_BASE_POSE}


@dataclass
class SlotSpec:
    """One object slot, identical in every sub-scene. A cylinder stands upright: half_size is
    (radius, radius, half height), its bounding box in the object's frame (what the OET draws)."""

    name: str
    half_size: tuple[float, float, float]
    color: tuple[float, float, float, float]
    shape: str = "box"  # box | cylinder


@dataclass
class Layout:
    """Where a reset puts the objects of the envs being reset (b = len(env_idx))."""

    positions: torch.Tensor  # (b, N, 3) absolute, ignored for inactive slots
    quats: torch.Tensor  # (b, N, 4) wxyz
    active: torch.Tensor  # (b, N) bool
    target_index: torch.Tensor  # (b,) long, slot of the task's target
    level: torch.Tensor  # (b,) long, task-defined difficulty index


def table_candidates(cfg: dict, u: torch.Tensor, radius: float) -> torch.Tensor:
    """Uniforms u (..., 2) in [0, 1) -> xy on the table top, `radius` clear of its edges."""
    (cx, cy), (sx, sy) = cfg["table_center"], cfg["table_size"]
    low = torch.tensor([cx - sx / 2 + radius, cy - sy / 2 + radius], device=u.device)
    span = torch.tensor([sx - 2 * radius, sy - 2 * radius], device=u.device)
    return low + u * span


def place_clear(cand: torch.Tensor, placed_xy: torch.Tensor, placed_ok: torch.Tensor, wanted: torch.Tensor,
                min_gap: float, allowed: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Rejection sampling, batched over envs. For each of F new objects in turn, the first of its T
    candidates cand (b, F, T, 2) at least `min_gap` from every placed centre (placed_xy (b, P, 2)
    where placed_ok) and from the new ones placed before it, and `allowed` (b, F, T) if given.
    -> xy (b, F, 2) and placed (b, F): wanted (b, F) and a candidate found."""
    b, n_new = cand.shape[:2]
    if n_new == 0:
        return cand.new_zeros((b, 0, 2)), wanted.new_zeros((b, 0))
    rows = torch.arange(b, device=cand.device)
    out_xy, out_ok = [], []
    for f in range(n_new):
        dist = (cand[:, f, :, None] - placed_xy[:, None]).norm(dim=-1)  # (b, T, P)
        clear = ((dist > min_gap) | ~placed_ok[:, None]).all(dim=-1)
        if allowed is not None:
            clear = clear & allowed[:, f]
        chosen = cand[rows, f, clear.int().argmax(dim=1)]
        ok = wanted[:, f] & clear.any(dim=1)
        out_xy.append(chosen)
        out_ok.append(ok)
        placed_xy = torch.cat([placed_xy, chosen[:, None]], dim=1)
        placed_ok = torch.cat([placed_ok, ok[:, None]], dim=1)
    return torch.stack(out_xy, dim=1), torch.stack(out_ok, dim=1)


class ClutterTableEnv(BaseEnv, metaclass=abc.ABCMeta):
    """Base for O3F clutter tasks; subclasses set `ENV_ID` and implement `_slot_specs`,
    `_sample_layout` and `evaluate` (calling `_failure_checks`)."""

    ENV_ID: str = ""
    SUPPORTED_ROBOTS = ["panda"]
    SUPPORTED_REWARD_MODES = ("dense", "normalized_dense", "sparse", "none")
    twist_actions = False  # set by o3f_maniskill.arm_twist.ArmTwistActions when it wraps this env (pd_ee_twist)
    held_orientation = False  # set by o3f_maniskill.held_orientation.HeldOrientation when it wraps this env

    def __init__(self, *args, robot_uids=None, control_mode=None, **kwargs):
        task_keys = set(task_defaults(self.ENV_ID, {}))
        overrides = {k: kwargs.pop(k) for k in list(kwargs) if k in task_keys}
        if robot_uids is not None:
            overrides["robot_uids"] = robot_uids
        if control_mode is not None:
            overrides["control_mode"] = control_mode
        self.cfg = task_defaults(self.ENV_ID, overrides)
        self._check_cfg()
        # Per-env RNG streams for everything, the robot's start noise included (TableSceneBuilder
        # otherwise draws it for all envs from env 0's stream): same seed, same scene, any backend.
        kwargs.setdefault("enhanced_determinism", True)
        # pd_ee_twist (ours): ManiSkill runs pd_joint_delta_pos; make_vec_env's ArmTwistActions turns the
        # twist into its joint deltas (o3f_maniskill/arm_twist.py)
        # hold_orientation (ours): ManiSkill runs pd_ee_delta_pose; make_vec_env's HeldOrientation turns the hand
        # back under the same 4-D action (o3f_maniskill/held_orientation.py)
        mode = JOINT_MODE if self.cfg["control_mode"] == TWIST_MODE else self.cfg["control_mode"]
        mode = INNER_MODE if self.cfg["hold_orientation"] else mode
        super().__init__(*args, robot_uids=self.cfg["robot_uids"], control_mode=mode, **kwargs)

    def step(self, action):
        # pd_ee_twist: ManiSkill's actions underneath are joint deltas; without the wrapper a twist would be
        # refused by shape, or joint deltas taken for it silently
        if self.cfg["control_mode"] == TWIST_MODE and not self.twist_actions:
            raise RuntimeError(f"{self.ENV_ID}: control_mode={TWIST_MODE} takes its twist through "
                               "o3f_maniskill.arm_twist.ArmTwistActions, which make_vec_env puts on; this env was "
                               "made without it (gym.make alone): wrap it with arm_twist.for_task(env)")
        if self.cfg["hold_orientation"] and not self.held_orientation:
            raise RuntimeError(f"{self.ENV_ID}: hold_orientation=true takes its 4-D actions through "
                               "o3f_maniskill.held_orientation.HeldOrientation, which make_vec_env puts on; this env was "
                               "made without it (gym.make alone): wrap it with held_orientation.for_task(env)")
        if self.cfg["gripper_floor"] is not None:  # ours, a safety limit: o3f_maniskill/gripper_floor.py
            action = self._floored(action)
        return super().step(action)

    def _floored(self, action) -> torch.Tensor:
        """`action` (B, A) or (A,) with the arm's z move floored at cfg gripper_floor (gripper_floor.py)."""
        index, low, high = self._gripper_floor_bounds
        centers, quats, halves = self.link_boxes()
        lowest = lowest_point(*(x[:, self._gripper_box_index] for x in (centers, quats, halves)))
        action = common.to_tensor(action, device=self.device).to(torch.float32).clone()
        flat = action.view(-1, action.shape[-1])
        flat[:, index] = floor_z_action(flat[:, index], lowest, self.cfg["gripper_floor"], low, high)
        return action

    @functools.cached_property
    def _gripper_floor_bounds(self) -> tuple[int, float, float]:
        return arm_z_bounds(self.agent.controller)

    # ------------------------------------------------------------------ config
    def _check_cfg(self):
        robot = self.cfg["robot_uids"]
        if robot not in self.SUPPORTED_ROBOTS:
            raise ValueError(f"{self.ENV_ID}: robot_uids={robot!r} is not supported; allowed: {self.SUPPORTED_ROBOTS}")
        if self.cfg["control_mode"] == TWIST_MODE:
            check_arm_twist(self.cfg.get("arm_twist"), self.ENV_ID)
        check_gripper_floor(self.cfg["gripper_floor"], self.cfg["gripper_links"], self.cfg["control_mode"], None,
                            self.ENV_ID, robot)
        check_hold_orientation(self.cfg["hold_orientation"], self.cfg["control_mode"], self.ENV_ID, robot)
        size = self.cfg["table_size"]
        if len(size) != 2 or min(size) <= 0:
            raise ValueError(f"{self.ENV_ID}: table_size={size!r} must be two positive lengths (x, y) in metres")

    @property
    def _default_sim_config(self):
        # Clutter means many contacts per sub-scene: the GPU buffers are raised well above
        # ManiSkill 3.0.1's defaults of 2**19 contacts and 2**18 patches (docs/sources.md "The stack").
        return SimConfig(
            gpu_memory_config=GPUMemoryConfig(
                max_rigid_contact_count=2**21, max_rigid_patch_count=2**19, found_lost_pairs_capacity=2**25
            )
        )

    @property
    def _default_sensor_configs(self):
        pose = sapien_utils.look_at(eye=[0.35, 0.0, 0.55], target=[-0.1, 0.0, 0.05])
        return [CameraConfig("base_camera", pose=pose, width=128, height=128, fov=np.pi / 2, near=0.01, far=100)]

    @property
    def _default_human_render_camera_configs(self):
        pose = sapien_utils.look_at(eye=[0.45, 0.55, 0.55], target=[-0.1, 0.0, 0.05])
        return CameraConfig("render_camera", pose=pose, width=512, height=512, fov=1.0, near=0.01, far=100)

    # ------------------------------------------------------------------ scene building
    def _reconfigure(self, options=dict()):
        # Building the scene is where SAPIEN first needs Vulkan: explain a missing driver.
        with vulkan_errors_explained():
            super()._reconfigure(options)

    def _load_agent(self, options: dict):
        super()._load_agent(options, ROBOT_BASE_POSES[self.cfg["robot_uids"]])

    @abc.abstractmethod
    def _slot_specs(self) -> list[SlotSpec]:
        """The object slots every sub-scene gets (slot order is the scene state's order)."""

    def _load_scene(self, options: dict):
        self.table_scene = TableSceneBuilder(env=self, robot_init_qpos_noise=self.cfg["robot_init_qpos_noise"])
        self.table_scene.build()
        specs = self._slot_specs()
        parks = [self._park_position(i, s.half_size[2]) for i, s in enumerate(specs)]
        self.objects: list[Actor] = [self._build_object(s, p) for s, p in zip(specs, parks)]
        self.object_half_sizes = torch.tensor([s.half_size for s in specs], dtype=torch.float32, device=self.device)
        self.num_slots = len(specs)
        self._park_positions = torch.stack(parks).to(self.device)
        # One view over every slot in every sub-scene: one pose read per step instead of N.
        self._slots_view = Actor.merge(self.objects, name="o3f_object_slots")
        if self.scene.can_render():
            self._build_footprint_mat()
        n = self.num_envs
        self.object_active = torch.zeros((n, self.num_slots), dtype=torch.bool, device=self.device)
        self.target_index = torch.zeros(n, dtype=torch.long, device=self.device)
        self.level = torch.zeros(n, dtype=torch.long, device=self.device)

    def _build_object(self, spec: SlotSpec, park: torch.Tensor) -> Actor:
        builder = self.scene.create_actor_builder()
        render = self.scene.can_render()  # visuals (and materials) need a render device; physics-only runs skip them
        material = sapien.render.RenderMaterial(base_color=spec.color) if render else None
        if spec.shape == "box":
            builder.add_box_collision(half_size=spec.half_size)
            if render:
                builder.add_box_visual(half_size=spec.half_size, material=material)
        elif spec.shape == "cylinder":
            upright = sapien.Pose(q=[np.cos(np.pi / 4), 0, np.sin(np.pi / 4), 0])  # SAPIEN's axis is x: turn it to z
            radius, half_length = spec.half_size[0], spec.half_size[2]
            builder.add_cylinder_collision(pose=upright, radius=radius, half_length=half_length)
            if render:
                builder.add_cylinder_visual(pose=upright, radius=radius, half_length=half_length, material=material)
        else:
            raise ValueError(f"{self.ENV_ID}: slot {spec.name!r} has shape={spec.shape!r}; allowed: box, cylinder")
        builder.initial_pose = sapien.Pose(p=park.tolist())
        return builder.build(name=spec.name)

    def _build_footprint_mat(self):
        sx, sy = self.cfg["table_size"]
        builder = self.scene.create_actor_builder()
        builder.add_box_visual(
            half_size=[sx / 2, sy / 2, 5e-4],
            material=sapien.render.RenderMaterial(base_color=[0.55, 0.62, 0.70, 1.0]),
        )
        cx, cy = self.cfg["table_center"]
        builder.initial_pose = sapien.Pose(p=[cx, cy, -4e-4])
        self.footprint_mat = builder.build_kinematic(name="o3f_table_top")

    def fixture_boxes(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Static scenery on the table top besides the table (e.g. a basket's walls): centres (F, 3)
        and half sizes (F, 3), axis-aligned; drawn into the OET as table. None by default."""
        empty = torch.zeros((0, 3), device=self.device)
        return empty, empty

    def o3f_joint_limits(self) -> torch.Tensor:
        """(J, 2) the range each qpos entry is normalised over (paper IV-B): the robot's joint limits;
        a task overrides it where a limit is not a useful range (a mobile base's +-20 m)."""
        lim = self.agent.robot.get_qlimits()[0].clone()
        return torch.where(torch.isfinite(lim), lim, torch.tensor([-np.pi, np.pi], device=lim.device))  # continuous: a turn

    def _park_position(self, slot: int, half_height: float) -> torch.Tensor:
        """Rest position of an inactive slot: on the floor behind the robot, one spot per slot."""
        x, y0 = self.cfg["park_xy"]
        return torch.tensor([x, y0 + slot * self.cfg["park_pitch"], -TABLE_HEIGHT + half_height])

    def _after_reconfigure(self, options: dict):
        self._cache_link_boxes()

    def _frame_links(self) -> list[Link]:
        """Robot links besides the box links and the TCP whose poses the task's scene state reads each
        step (`robot_frames`, read with them): none by default."""
        return []

    def _cache_link_boxes(self):
        """Robot links as oriented boxes: each link's collision meshes bounded in the link frame,
        computed once (the meshes never change) and posed by the link's pose at query time."""
        links, centers, halves = [], [], []
        for link in self.agent.robot.get_links():
            mesh = get_component_mesh(link._objs[0], to_world_frame=False)
            if mesh is None:  # links without collision geometry (e.g. the TCP frame)
                continue
            lo, hi = mesh.bounds
            links.append(link)
            centers.append((lo + hi) / 2)
            halves.append((hi - lo) / 2)
        self.box_links = links
        # The links whose poses the scene state reads every step, in one view (one read a step): the
        # box links, the TCP, then the task's own frames (`_frame_links`). Link.merge would also merge
        # their joints, which fails on a Fetch's fixed ones; the poses need only the bodies.
        frames = links + [self.agent.tcp] + self._frame_links()
        self._frames_view = Link.create([o for link in frames for o in link._objs], scene=self.scene,
                                        scene_idxs=torch.cat([link._scene_idxs for link in frames]))
        self._num_frames = len(frames)
        self.link_names = [link.name for link in links]
        self.link_box_offsets = torch.tensor(np.array(centers), dtype=torch.float32, device=self.device)
        self.link_half_sizes = torch.tensor(np.array(halves), dtype=torch.float32, device=self.device)
        excluded = set(self.cfg["table_collision_exclude"])
        unknown = excluded - set(l.name for l in self.agent.robot.get_links())
        if unknown:
            raise ValueError(f"{self.ENV_ID}: table_collision_exclude names unknown links {sorted(unknown)}")
        self._collision_links = [link for link in links if link.name not in excluded]
        if check_gripper_floor(self.cfg["gripper_floor"], self.cfg["gripper_links"], self.cfg["control_mode"],
                               self.link_names, self.ENV_ID, self.cfg["robot_uids"]) is not None:
            self._gripper_box_index = torch.tensor([self.link_names.index(n) for n in self.cfg["gripper_links"]],
                                                   device=self.device)

    # ------------------------------------------------------------------ episodes
    @abc.abstractmethod
    def _sample_layout(self, env_idx: torch.Tensor, options: dict) -> Layout:
        """Per-env object placement for the envs in env_idx."""

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        with torch.device(self.device):
            self.table_scene.initialize(env_idx)
            layout = self._sample_layout(env_idx, options)
            b = len(env_idx)
            zeros = torch.zeros((b, 3))
            for i, obj in enumerate(self.objects):
                active = layout.active[:, i]
                p = torch.where(active[:, None], layout.positions[:, i], self._park_positions[i].expand(b, 3))
                q = torch.where(active[:, None], layout.quats[:, i], torch.tensor([1.0, 0, 0, 0]).expand(b, 4))
                obj.set_pose(Pose.create_from_pq(p=p, q=q))
                obj.set_linear_velocity(zeros)
                obj.set_angular_velocity(zeros)
            self.object_active[env_idx] = layout.active
            self.target_index[env_idx] = layout.target_index
            self.level[env_idx] = layout.level

    def remove_objects(self, mask: torch.Tensor) -> None:
        """Take the slots in `mask` (B, N) bool out of the scene: parked at rest behind the robot and
        inactive from now on (VPG's grasped obstacles leave the workspace, agents/vpg.py). The
        observations show it after the next step."""
        mask = torch.as_tensor(mask, device=self.device).bool()
        if tuple(mask.shape) != (self.num_envs, self.num_slots):
            raise ValueError(f"remove_objects: mask must be ({self.num_envs}, {self.num_slots}), got {tuple(mask.shape)}")
        if not mask.any():
            return
        reset_mask = self.scene._reset_mask.clone() if self.gpu_sim_enabled else None
        if self.gpu_sim_enabled:  # the GPU pose setters write the envs of the last reset's mask: all of them here
            self.scene._reset_mask[:] = True
        zeros = torch.zeros((self.num_envs, 3), device=self.device)
        for i in mask.any(dim=0).nonzero().flatten().tolist():
            obj, rows = self.objects[i], mask[:, i, None]
            pose = obj.pose
            park = self._park_positions[i].expand(self.num_envs, 3)
            q = torch.tensor([1.0, 0, 0, 0], device=self.device).expand(self.num_envs, 4)
            obj.set_pose(Pose.create_from_pq(p=torch.where(rows, park, pose.p), q=torch.where(rows, q, pose.q)))
            obj.set_linear_velocity(torch.where(rows, zeros, obj.linear_velocity))
            obj.set_angular_velocity(torch.where(rows, zeros, obj.angular_velocity))
        if reset_mask is not None:
            self.scene._reset_mask[:] = reset_mask
            # the setters wrote the GPU buffer only; a step applies just the robot's targets to PhysX
            self.scene.px.gpu_apply_rigid_dynamic_data()
        self.object_active &= ~mask

    def _batched_uniform(self, env_idx: torch.Tensor, count: int) -> torch.Tensor:
        """(b, count) uniforms in [0, 1) from each env's own seeded RNG (one call per reset)."""
        u = self._batched_episode_rng[env_idx].random_sample(count)
        return torch.as_tensor(np.asarray(u, dtype=np.float32).reshape(len(env_idx), count), device=self.device)

    # ------------------------------------------------------------------ state
    def object_poses(self) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, N, 3) centres and (B, N, 4) wxyz quaternions of all slots."""
        raw = raw_poses(self._slots_view, self.num_slots)
        return raw[..., :3], raw[..., 3:]

    def _poses(self, info: dict | None) -> tuple[torch.Tensor, torch.Tensor]:
        """The object poses evaluate() read into `info` this step (`object_centers`, `object_quats`), or
        read now where there is no such info."""
        if info is not None and "object_centers" in info:
            return info["object_centers"], info["object_quats"]
        return self.object_poses()

    def robot_frames(self) -> torch.Tensor:
        """(B, K, 7) the poses (xyz, wxyz) of the box links, the TCP, then `_frame_links`, in one read."""
        return raw_poses(self._frames_view, self._num_frames)

    def link_boxes(self, frames: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Robot links as oriented boxes: centres (B, L, 3), quats (B, L, 4), half sizes (B, L, 3).
        `frames`: this step's `robot_frames()`, if already read."""
        raw = (self.robot_frames() if frames is None else frames)[:, :len(self.box_links)]
        p, q = raw[..., :3], raw[..., 3:]
        centers = p + rotate(q, self.link_box_offsets.expand_as(p))
        return centers, q, self.link_half_sizes.expand_as(p)

    @functools.cached_property
    def _table_box(self) -> tuple[torch.Tensor, torch.Tensor]:
        (cx, cy), (sx, sy) = self.cfg["table_center"], self.cfg["table_size"]
        half_t = 0.025  # nominal slab thickness; only the top face matters
        with torch.inference_mode(False):  # normal tensors, whether first read inside inference mode or not
            return (torch.tensor([cx, cy, -half_t], device=self.device),
                    torch.tensor([sx / 2, sy / 2, half_t], device=self.device))

    def table_box(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The table-top footprint as a box whose top face is the table surface: centre (3,), half size (3,).
        Made once (read every step; never written: callers get views of the same tensors)."""
        return self._table_box

    def object_velocities(self) -> torch.Tensor:
        """(B, N, 3) linear velocities of all slots."""
        return self._slots_view.linear_velocity.view(self.num_slots, -1, 3).transpose(0, 1)

    def get_scene_state(self, info: dict | None = None) -> dict[str, torch.Tensor]:
        """Batched scene state for the O3F layer (voxelisation, options, rewards): no voxels here.
        Read-only: some entries are views of tensors the env keeps (the table box, the half sizes).
        `info`: this step's evaluate(), whose object poses (and velocities, where it read them) are
        reused (read once a step; without it, read here)."""
        centers, quats = self._poses(info)
        frames = self.robot_frames()
        link_c, link_q, link_h = self.link_boxes(frames)
        table_c, table_h = self.table_box()
        qpos = self.agent.robot.get_qpos()
        fix_c, fix_h = self.fixture_boxes()
        tcp = frames[:, len(self.box_links)]
        return dict(
            object_centers=centers,
            object_quats=quats,
            object_half_sizes=self.object_half_sizes.expand(self.num_envs, -1, -1),
            object_velocities=info["object_velocities"] if info is not None and "object_velocities" in info
            else self.object_velocities(),  # evaluate()'s, where it read them
            object_active=self.object_active.clone(),
            target_index=self.target_index.clone(),
            link_centers=link_c,
            link_quats=link_q,
            link_half_sizes=link_h,
            table_center=table_c.expand(self.num_envs, 3),
            table_half_size=table_h.expand(self.num_envs, 3),
            fixture_centers=fix_c.expand(self.num_envs, -1, -1),
            fixture_half_sizes=fix_h.expand(self.num_envs, -1, -1),
            qpos=qpos,
            qvel=self.agent.robot.get_qvel(),
            tcp_pos=tcp[:, :3],
            tcp_quat=tcp[:, 3:],
            **self._scene_extras(frames, qpos),
        )

    def _scene_extras(self, frames: torch.Tensor, qpos: torch.Tensor) -> dict[str, torch.Tensor]:
        """A task's own scene-state entries, from this step's `robot_frames()` and qpos: none by default."""
        return {}

    # ------------------------------------------------------------------ O3F task hooks
    @abc.abstractmethod
    def o3f_task_info(self, info: dict, scene: dict) -> torch.Tensor:
        """(B, T) the task information of the paper's IV-B (what the planner needs of the task);
        `info` is this step's evaluate(), `scene` this step's get_scene_state() (poses read once a step)."""

    @abc.abstractmethod
    def o3f_task_goal(self, scene: dict) -> torch.Tensor:
        """(B, 3) where the task wants its target: marked in the planner's OET as the goal."""

    @abc.abstractmethod
    def o3f_task_progress(self, info: dict) -> torch.Tensor:
        """(B,) float, the quantity behind the planner's r_task (paper IV-C)."""

    def object_grasps(self) -> torch.Tensor:
        """(B, N) bool: the gripper holds slot i (ManiSkill's is_grasping through `grasping`, one a slot)."""
        held = torch.stack([self.grasping(obj) for obj in self.objects], dim=1)
        return held & self.fresh_contacts()[:, None]

    def o3f_observation(self, info: dict) -> dict[str, torch.Tensor]:
        """Everything the O3F layer reads each step, as one flat dict of batched tensors.
        `object_grasped` (B, N) only with report_object_grasps (it costs a contact query per slot)."""
        obs = self.get_scene_state(info)
        obs.update(task_info=self.o3f_task_info(info, obs), task_goal=self.o3f_task_goal(obs),
                   task_progress=self.o3f_task_progress(info))
        if self.cfg["report_object_grasps"]:
            obs["object_grasped"] = self.object_grasps()
        return obs

    # ------------------------------------------------------------------ failure
    def objects_dropped(self, centers: torch.Tensor) -> torch.Tensor:
        """(B, N) bool: active objects off the table-top footprint or under its surface."""
        (cx, cy), (sx, sy) = self.cfg["table_center"], self.cfg["table_size"]
        off_x = (centers[..., 0] - cx).abs() > sx / 2
        off_y = (centers[..., 1] - cy).abs() > sy / 2
        sunk = centers[..., 2] < -self.cfg["drop_below"]
        return (off_x | off_y | sunk) & self.object_active

    def robot_table_contact_force(self) -> torch.Tensor:
        """(B,) the largest contact force between a robot link (not excluded) and the table.

        On physx_cpu, ManiSkill's pairwise read (`get_pairwise_contact_forces`) fetches and walks the
        scene's whole contact list once for each link (10 on the Panda, 20 on the Fetch): 15-40 % of a
        step (benchmarks/contact_read.py). Here one fetch and one walk serve every link (ManiSkill's
        `get_multiple_pairwise_contacts`), each link's impulses summed as its pairwise read sums them
        (`compute_total_impulse`, in the same contact order: its sign, which depends on which body
        comes first, goes in the norm), then float32 and / timestep as that read: the same figures."""
        table = self.table_scene.table
        if self.scene.gpu_sim_enabled:
            forces = [self.scene.get_pairwise_contact_forces(link, table).norm(dim=-1) for link in self._collision_links]
            return torch.stack(forces, dim=1).max(dim=1).values
        return self._cpu_contact_forces(table, self._collision_links).max()[None]  # (1,): one env a physx_cpu scene

    def _cpu_contact_forces(self, other: Actor, links: list[Link]) -> torch.Tensor:
        """(L,) on physx_cpu: the norm of each link's contact force with `other`, from one fetch and one
        walk of the scene's contact list (ManiSkill's `get_multiple_pairwise_contacts`); the figures of
        ManiSkill's pairwise read (`get_pairwise_contact_forces(link, other).norm(dim=-1)`)."""
        bodies = [link._bodies[0].entity for link in links]
        found = sapien_utils.get_multiple_pairwise_contacts(self.scene.px.get_contacts(), other._bodies[0].entity, bodies)
        impulses = np.stack([sapien_utils.compute_total_impulse(found[body]) for body in bodies])  # (L, 3) float64
        return (torch.from_numpy(impulses).to(torch.float32) / self.scene.px.timestep).norm(dim=-1).to(self.device)

    def grasping(self, obj: Actor) -> torch.Tensor:
        """(B,) bool: the agent's `is_grasping(obj)` (ManiSkill's, Panda's and Fetch's alike: each finger
        presses on obj with at least its `min_force`, within `max_angle` of its closing direction).

        That call costs ~1.1 ms a step on physx_cpu (two pairwise contact walks, the fingers' pose
        matrices), 15-22 % of a Grasp step (benchmarks/contact_read.py). So there it is made only where
        both fingers touch obj with at least min_force (read in one walk, `_cpu_contact_forces`: the
        same forces it reads); where one does not, its answer is False whatever the angles, and so is
        this one's."""
        if not self.scene.gpu_sim_enabled:
            fingers = [self.agent.finger1_link, self.agent.finger2_link]
            if bool((self._cpu_contact_forces(obj, fingers) < self._grasp_min_force).any()):
                return torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)
        return self.agent.is_grasping(obj)

    @functools.cached_property
    def _grasp_min_force(self) -> float:
        """The agent's is_grasping default `min_force` (N), read off its signature: the pre-check uses
        the threshold ManiSkill does."""
        return float(inspect.signature(self.agent.is_grasping).parameters["min_force"].default)

    def fresh_contacts(self) -> torch.Tensor:
        """(B,) bool: contact queries describe this episode. Right after a reset they still hold the
        previous episode's last physics step, so contact-based flags are masked until a step ran."""
        return self.elapsed_steps > 0

    def _failure_checks(self, centers: torch.Tensor) -> dict[str, torch.Tensor]:
        dropped = self.objects_dropped(centers).any(dim=1)
        collision = (self.robot_table_contact_force() > self.cfg["table_collision_force"]) & self.fresh_contacts()
        return dict(fail=dropped | collision, fail_dropped=dropped, fail_table_collision=collision)



def raw_poses(view: Actor | Link, count: int) -> torch.Tensor:
    """(B, count, 7) the poses (xyz, wxyz) of a view merged over `count` actors or links (slot- or
    link-major, as Actor.merge and Link.create order them). On physx_cpu (one sub-scene) each body's
    SAPIEN pose is taken as its 7 floats (`sapien.Pose.__getstate__`, its pickle state: p, then q) into
    one array: the same numbers as ManiSkill's CPU read (`view.pose`, which builds them through
    Pose.create from the list of poses) at a fifth of its cost, ~0.1 ms less a read at one env."""
    if view.scene.gpu_sim_enabled:
        return view.pose.raw_pose.view(count, -1, 7).transpose(0, 1)
    bodies = view._objs  # the SAPIEN entities (actors) or link components (links), one each on physx_cpu
    poses = [b.pose for b in bodies] if isinstance(view, Actor) else [b.entity_pose for b in bodies]
    return torch.from_numpy(np.array([pose.__getstate__() for pose in poses], dtype=np.float32)).to(view.device)[None]


def rotate(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """v (..., 3) rotated by unit quaternions q (..., 4) wxyz. With q = (w, u):
    q v q* = v + w t + u x t,  t = 2 u x v  (expand q v q* and use u x (u x v) = u (u.v) - v |u|^2
    with w^2 + |u|^2 = 1). Two cross products: a tenth of ManiSkill's quaternion_apply's time here
    (it multiplies quaternions twice), on the robot's links every step."""
    u = q[..., 1:]
    t = 2 * torch.linalg.cross(u, v, dim=-1)
    return v + q[..., :1] * t + torch.linalg.cross(u, t, dim=-1)


class LiftTargetEnv(ClutterTableEnv):
    """A clutter task whose goal is to grasp the target (slot 0) and lift it (O3FGrasp-v0,
    O3FMobileGrasp-v0): success, the planner's lift goal and r_task, the state obs extras."""

    target: Actor

    def _load_scene(self, options: dict):
        super()._load_scene(options)
        self.target = self.objects[0]
        self.target_start_z = torch.zeros(self.num_envs, device=self.device)

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        super()._initialize_episode(env_idx, options)
        self.target_start_z[env_idx] = self.target.pose.p[env_idx, 2]

    def evaluate(self):
        centers, quats = self.object_poses()
        target_z = centers[:, 0, 2]
        grasped = self.grasping(self.target) & self.fresh_contacts()
        lifted = ((target_z - self.object_half_sizes[0, 2] >= self.cfg["lift_height"])
                  & (target_z - self.target_start_z >= self.cfg["lift_min_rise"]))
        info = self._failure_checks(centers)
        info.update(success=grasped & lifted & ~info["fail"], grasped=grasped, lifted=lifted, level=self.level.clone(),
                    object_centers=centers, object_quats=quats)  # read once a step: get_scene_state takes them from here
        return info

    def o3f_task_goal(self, scene: dict) -> torch.Tensor:
        """The lift goal: above the target, its bottom `lift_height` (+1 cm) over the table."""
        goal = scene["object_centers"][:, 0].clone()  # slot 0: the target
        goal[:, 2] = self.object_half_sizes[0, 2] + self.cfg["lift_height"] + 0.01
        return goal

    def o3f_task_progress(self, info: dict) -> torch.Tensor:
        """Paper IV-C: in blocked-object grasping r_task indicates whether the target is grasped."""
        return info["grasped"].float()

    def _get_obs_extra(self, info: dict):
        obs = dict(tcp_pose=self.agent.tcp.pose.raw_pose)
        if self.obs_mode_struct.use_state:
            p, q = self._poses(info)
            obs.update(
                target_pose=self.target.pose.raw_pose,
                tcp_to_target=self.target.pose.p - self.agent.tcp.pose.p,
                object_poses=torch.cat([p, q], dim=-1).flatten(1),
                object_active=self.object_active.float(),
                is_grasped=info["grasped"].float(),
            )
        return obs
