"""The processed states of the paper (IV-B) and the planner / executor observations built on them.

From one O3F observation dict (`ClutterTableEnv.o3f_observation`, batched tensors):
- OET: the workspace voxelised (oet.py), objects, robot links, and a box marking a goal;
- joint state: qpos min-max normalised to [-1, 1] with the robot's joint limits (velocities optional);
- task info: the task's own vector;
- option info: the option object's centre, its goal, and the gripper-object distance;
- gripper (executor only, `states.gripper_state`): the gripper's position and the option object's
  offset from it, as the authors' executor state had (their 25-D executor state holds both); with
  `states.gripper_fine_range` r (ours, off by default) also that offset / r clipped to [-1, 1]: the
  same offset at the resolution of a grasp (`fine_offset`), and with `states.goal_fine_range` g (ours,
  off by default) the option goal's offset from the object / g, clipped: the same for setting it down;
  with `states.gripper_axis` (ours, off by default) also the world direction of the fingers' closing
  axis (`closing_axis`), which way the gripper is turned;
- last_option (planner only, ours: where the scene carries it, as an ExecutorVecEnv's does; read only by a
  planner whose obs_groups name it): the episode's last ended option, whether it reached, whether it was the
  target's, where its object is now (StateBuilder.last_option);
- oet_local (executor only, with `oet.local_crop`; ours, off by default): the executor's OET around
  the option object, a window of local_crop voxels centred on its voxel (oet.crop): no new
  information, the same voxels at a place fixed to the object, so a model reads how its neighbours
  stand the same way wherever it is (docs/design.md);
- teacher (executor only, in no model's obs_groups, only with `teacher_state`): the privileged state
  a scripted teacher reads (`TEACHER`), so a teacher acts on the same observations as the student.

Observations are rsl-rl TensorDicts of named groups; the OET group stays uint8 and 5-D
(B, 1, X, Y, Z): the model turns it into floats.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import torch
from mani_skill.utils.geometry.rotation_conversions import quaternion_to_matrix
from tensordict import TensorDict

from o3f_maniskill.oet import Code, OETGrid, crop, voxelize
from o3f_maniskill.options import Option, cached_arange, gather_slot
from o3f_maniskill.shared_tensors import shared_constant

OPTION_INFO_DIM = 7
LAST_OPTION_DIM = 6  # StateBuilder.last_option: had one, reached, the target's, its object's centre (3)
# the executor observation's "teacher" group, in order: gripper (tcp) position, option object centre,
# its half height, the option's goal, the finger opening, whether it is the task's own move, the highest
# top of the other active objects (what a carried object must clear; 0 = the table top), the height
# of the surface under the goal (a stacking goal: the top it rests on; 0: the table; above it: in the air),
# the side to push the object from when a top-down grasp cannot take it (push_direction; 0: none), the
# gripper's orientation (wxyz), and 1 where a grasp with the fingers closing along x takes the object
# and one closing along y cannot (grasp_turn: what a teacher that turns the gripper reads; 0: as is)
TEACHER = (("tcp", 3), ("object", 3), ("half_height", 1), ("goal", 3), ("finger_width", 1), ("is_task", 1),
           ("clear_top", 1), ("goal_support", 1), ("push_dir", 1), ("tcp_quat", 4), ("grasp_turn", 1))
# appended on a mobile robot (a scene state with `base_pose`): the base's world x, y, yaw, and the option
# object's half size along its own y, which is world y (the axis the fingers close along facing +x) while it
# stands unturned as the task places it (its boxes are not cubes), the arm's joint angles (rad, in the order
# of ManiSkill's arm_joint_names: what a teacher commanding joint deltas works its kinematics from), and the
# fingers' room beside the object closing along x and along y (finger_room, m: continuous while a neighbour
# stays in a finger's band, so a teacher that picks the axis with more room keeps its pick when the neighbour
# moves a millimetre, where grasp_turn's yes / no can flip), and
# the object's half size along x (world x, unturned: between fingers that close along x)
TEACHER_BASE = (("base", 3), ("half_width", 1), ("arm_qpos", 7), ("grasp_room", 2), ("half_length", 1))


# the codes as plain ints for torch.where, which takes an IntEnum member several times slower than an int
_AIR, _TABLE, _GOAL, _OPTION_OBJECT, _OTHER_OBJECT = (int(c) for c in (Code.AIR, Code.TABLE, Code.OPTION_GOAL,
                                                                        Code.OPTION_OBJECT, Code.OTHER_OBJECT))


def _local_crop(size) -> tuple | None:
    """o3f.oet.local_crop, checked: null, or three odd voxel counts."""
    if size is None:
        return None
    ok = isinstance(size, (list, tuple)) and len(size) == 3 and all(isinstance(s, int) and s > 0 and s % 2 for s in size)
    if not ok:
        raise ValueError(f"o3f.oet.local_crop={size!r}: null (no oet_local window) or three odd voxel counts "
                         "(x, y, z), e.g. [7, 7, 7]")
    return tuple(size)


def _fine_range(value, key: str) -> float | None:
    """states.<key> checked: a positive length (m) or None."""
    if value is not None and (isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0):
        raise ValueError(f"states.{key}={value!r}: a positive length (m), or null for none")
    return None if value is None else float(value)


def fine_offset(offset: torch.Tensor, fine_range: float) -> torch.Tensor:
    """(B, 3) an offset (the object's from the gripper, or the goal's from the object) / fine_range, clipped
    to [-1, 1]. Why: the offset also spans the whole drive up to the table (tens of cm), so the
    observation normaliser scales it by that, and the
    last millimetres a grasp needs (the Fetch teacher comes down only within 6 mm of the object's axis)
    become hundredths of a unit, which a small MLP resolves badly: a student stopped 4-7 mm off centre
    where its teacher corrected (docs/results.md, "O3FMobileGrasp-v0: the arm's twist"). The same holds
    for the goal: the Fetch teacher lowers a carried object only within 6 mm of its goal in xy (its
    funnel's `align`), and the option group gives the object and the goal apart, each at table scale.
    Linear within fine_range."""
    return (offset / fine_range).clamp(-1.0, 1.0)


def closing_axis(tcp_quat: torch.Tensor) -> torch.Tensor:
    """(B, 3) the unit world direction the fingers close along: the tcp frame's local y (the Panda's and the
    Fetch's alike), the second column of its rotation matrix R(q), so q and -q give the same. Why: a teacher
    that turns its fingers to the freer axis (the Fetch's) turns until this axis lies along world x or y;
    the joints give it only through the arm's forward kinematics and the base's yaw, and a student
    distilled without it did not turn where its teacher did, coming down with its fingers along the
    blocked axis; one with it turned there, but was no better over all (docs/results.md,
    "O3FMobileGrasp-v0: what limits the random scenes", item 2)."""
    return quaternion_to_matrix(tcp_quat)[..., :, 1]


def teacher_fields(teacher: torch.Tensor) -> dict[str, torch.Tensor]:
    """The (B, 20) teacher group (B, 34 on a mobile robot) as its named TEACHER (+ TEACHER_BASE) fields,
    each (B, size)."""
    fields = TEACHER + (TEACHER_BASE if teacher.shape[1] > sum(k for _, k in TEACHER) else ())
    if teacher.shape[1] != sum(k for _, k in fields):
        raise ValueError(f"a teacher group of {teacher.shape[1]} columns; allowed: {sum(k for _, k in TEACHER)} "
                         f"(states.TEACHER) or {sum(k for _, k in TEACHER + TEACHER_BASE)} (+ TEACHER_BASE)")
    return dict(zip([name for name, _ in fields], teacher.split([size for _, size in fields], dim=1)))


@dataclass
class StateBuilder:
    grid: OETGrid
    joint_low: torch.Tensor  # (J,)
    joint_high: torch.Tensor  # (J,)
    finger_links: torch.Tensor  # (L,) bool: which robot link boxes are fingers
    include_robot: bool = True
    include_table: bool = False
    joint_velocities: bool = False
    velocity_scale: float = 0.5
    gripper_state: bool = True
    finger_clearance: tuple | None = None  # sampler.finger_clearance: the fingers' reach beside an object [x, y] (m)
    teacher_state: bool = True  # the executor obs' privileged "teacher" group (off where no teacher reads it: its
    # cost every step is sim_throughput.py's layer_share_with_teacher against layer_share_of_step)
    local_crop: tuple | None = None  # oet.local_crop: the executor's "oet_local" group, voxels (x, y, z); None: none
    gripper_fine_range: float | None = None  # states.gripper_fine_range (m): the gripper group's fine offset; None: none
    goal_fine_range: float | None = None  # states.goal_fine_range (m): the gripper group's fine goal offset; None: none
    gripper_axis: bool = False  # states.gripper_axis: the gripper group's closing axis (3 columns, last)

    def __post_init__(self):
        if not isinstance(self.gripper_axis, bool):
            raise ValueError(f"states.gripper_axis={self.gripper_axis!r}: true (the gripper group also gives the "
                             "fingers' closing axis) or false")
        extras = self.gripper_fine_range is not None or self.goal_fine_range is not None or self.gripper_axis
        if not self.gripper_state and extras:
            raise ValueError(f"states.gripper_fine_range={self.gripper_fine_range!r}, states.goal_fine_range="
                             f"{self.goal_fine_range!r}, states.gripper_axis={self.gripper_axis!r}: all go into the "
                             "gripper group, which states.gripper_state=false turns off; set them to null / false, or "
                             "gripper_state to true")
        # the robot links' codes and the joints' ranges never change: made once, not every step
        self.link_codes = torch.where(self.finger_links.bool(), Code.FINGER, Code.ARM)
        self.joint_span = self.joint_high - self.joint_low

    @classmethod
    def from_config(cls, o3f_cfg: dict, task_cfg: dict, joint_limits: torch.Tensor, link_names: list[str], device):
        oet = o3f_cfg["oet"]
        grid = OETGrid.above_table(task_cfg["table_center"], task_cfg["table_size"], oet["height"], oet["voxel_size"])
        limits = torch.as_tensor(joint_limits, dtype=torch.float32, device=device)
        fingers = torch.tensor(["finger" in n for n in link_names], device=device)
        st = o3f_cfg["states"]
        return cls(grid, limits[:, 0], limits[:, 1], fingers, oet["include_robot"], oet["include_table"],
                   st["joint_velocities"], st["velocity_scale"], st.get("gripper_state", True),
                   tuple(o3f_cfg["sampler"]["finger_clearance"]),
                   local_crop=_local_crop(oet.get("local_crop")),
                   gripper_fine_range=_fine_range(st.get("gripper_fine_range"), "gripper_fine_range"),
                   goal_fine_range=_fine_range(st.get("goal_fine_range"), "goal_fine_range"),
                   gripper_axis=st.get("gripper_axis", False))

    # ------------------------------------------------------------------ the four processed states
    def oet(self, obs: dict, marked_object: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """(B, 1, X, Y, Z) uint8. `marked_object` (B,) slot drawn as the option object (-1: none);
        `goal` (B, 3) a box of that object's size drawn as the option goal (rows not all finite, e.g.
        NaN: none)."""
        b, n = obs["object_active"].shape
        device = goal.device
        slots = cached_arange(n, device)[None, :]
        object_codes = torch.where(obs["object_active"],
                                   torch.where(slots == marked_object[:, None], _OPTION_OBJECT, _OTHER_OBJECT), _AIR)
        goal_half = gather_slot(obs["object_half_sizes"], marked_object.clamp(min=0))
        has_goal = torch.isfinite(goal.sum(dim=1))  # every coordinate finite (a sum of finite metres is)
        parts = [
            (obs["object_centers"], obs["object_quats"], obs["object_half_sizes"], object_codes),
            (torch.nan_to_num(goal)[:, None], _unit_quats(b, 1, device), goal_half[:, None],
             torch.where(has_goal, _GOAL, _AIR)[:, None]),
        ]
        if self.include_robot:
            parts.append((obs["link_centers"], obs["link_quats"], obs["link_half_sizes"], self.link_codes.expand(b, -1)))
        if self.include_table:
            parts.append((obs["table_center"][:, None], _unit_quats(b, 1, device), obs["table_half_size"][:, None],
                          _table_codes(b, 1, device)))
        fixtures = obs.get("fixture_centers")
        if fixtures is not None and fixtures.shape[1]:  # static scenery (a basket): drawn as table
            f = fixtures.shape[1]
            parts.append((fixtures, _unit_quats(b, f, device), obs["fixture_half_sizes"], _table_codes(b, f, device)))
        centers, quats, halves, codes = (torch.cat(p, dim=1) for p in zip(*parts))
        return voxelize(centers, quats, halves, codes, self.grid)[:, None]

    def joints(self, obs: dict) -> torch.Tensor:
        """qpos min-max normalised to [-1, 1] (paper IV-B), optionally with scaled velocities."""
        q = 2 * (obs["qpos"] - self.joint_low) / self.joint_span - 1
        if self.joint_velocities:
            q = torch.cat([q, (obs["qvel"] * self.velocity_scale).clamp(-1, 1)], dim=1)
        return q

    @staticmethod
    def option_info(obs: dict, option: Option, centre: torch.Tensor | None = None) -> torch.Tensor:
        """(B, 7): option object centre, option goal, gripper-object distance (paper IV-B). `centre`:
        the option object's centre, if already gathered."""
        if centre is None:
            centre = gather_slot(obs["object_centers"], option.object_index)
        distance = torch.linalg.vector_norm(obs["tcp_pos"] - centre, dim=-1, keepdim=True)
        return torch.cat([centre, option.goal, distance], dim=1)

    # ------------------------------------------------------------------ observations
    def executor_obs(self, obs: dict, option: Option) -> TensorDict:
        """Executor (paper IV-D): OET with the option object and goal marked, joints, option info."""
        b = option.goal.shape[0]
        centre = gather_slot(obs["object_centers"], option.object_index)
        groups = dict(oet=self.oet(obs, option.object_index, option.goal), joints=self.joints(obs),
                      option=self.option_info(obs, option, centre))
        if self.local_crop is not None:
            groups["oet_local"] = crop(groups["oet"], self.grid, centre, self.local_crop)
        if self.gripper_state:
            offset = centre - obs["tcp_pos"]
            parts = [obs["tcp_pos"], offset]
            if self.gripper_fine_range is not None:
                parts.append(fine_offset(offset, self.gripper_fine_range))
            if self.goal_fine_range is not None:
                parts.append(fine_offset(option.goal - centre, self.goal_fine_range))
            if self.gripper_axis:
                parts.append(closing_axis(obs["tcp_quat"]))
            groups["gripper"] = torch.cat(parts, dim=1)
        if self.teacher_state:
            groups["teacher"] = self.teacher(obs, option, centre, self.finger_clearance)
        return TensorDict(groups, batch_size=[b])

    @staticmethod
    def teacher(obs: dict, option: Option, centre: torch.Tensor, finger_clearance) -> torch.Tensor:
        """(B, 20) the privileged state a scripted teacher executor reads and no learned executor is
        given (in no obs_groups): the TEACHER fields in order, then TEACHER_BASE on a mobile robot (B, 34).

        clear_top = max over the other active objects j of (z_j + h_j), 0 if none;
        goal_support = the same max over those whose bounding circle (radius sqrt(2) * max half
        size) holds the goal's xy: what an object put at the goal would rest on; push_dir and
        grasp_turn: see `push_direction` and `grasp_turn`."""
        half_z = gather_slot(obs["object_half_sizes"], option.object_index)[:, 2:3]
        width = obs["qpos"][:, -2:].sum(dim=1, keepdim=True)  # the two finger joints (m apart, summed)
        n = obs["object_active"].shape[1]
        others = obs["object_active"] & (cached_arange(n, centre.device)[None] != option.object_index[:, None])
        tops = obs["object_centers"][..., 2] + obs["object_half_sizes"][..., 2]  # (B, N)
        tops = torch.where(others, tops, torch.zeros_like(tops)).clamp(min=0)
        radius = obs["object_half_sizes"][..., :2].amax(dim=-1) * 2 ** 0.5
        under = (obs["object_centers"][..., :2] - option.goal[:, None, :2]).norm(dim=-1) < radius
        support = torch.where(under, tops, torch.zeros_like(tops))
        # the fingers' room along x and y, once a step: the finger tests below and grasp_room all read it
        room_x, room_y = (finger_room(obs, option, centre, finger_clearance, axis) for axis in (0, 1))
        blocked_y = room_y < 0
        push = push_direction(obs, option, centre, finger_clearance, blocked_y)
        turn = grasp_turn(room_x, room_y)
        fields = [obs["tcp_pos"], centre, half_z, option.goal, width, option.is_task[:, None].float(),
                  tops.amax(dim=1, keepdim=True), support.amax(dim=1, keepdim=True), push[:, None], obs["tcp_quat"],
                  turn[:, None].float()]
        if "base_pose" in obs:  # a mobile robot: where its base stands (TEACHER_BASE)
            half = gather_slot(obs["object_half_sizes"], option.object_index)
            fields += [obs["base_pose"], half[:, 1:2], obs["arm_qpos"], room_x[:, None], room_y[:, None], half[:, 0:1]]
        return torch.cat(fields, dim=1)

    def planner_obs(self, obs: dict) -> TensorDict:
        """Planner (paper IV-C): OET with the task's target and goal marked, joints, task info; where the
        scene carries its episode's last option (an ExecutorVecEnv's scene does), also that option's
        outcome (`last_option`, ours: read only by a planner whose obs_groups name it)."""
        b = obs["qpos"].shape[0]
        groups = dict(oet=self.oet(obs, obs["target_index"], obs["task_goal"]), joints=self.joints(obs),
                      task=obs["task_info"])
        if "last_option_object" in obs:
            groups["last_option"] = self.last_option(obs)
        return TensorDict(groups, batch_size=[b])

    @functools.cached_property
    def _grid_box(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The OET box's lower corner and size (3,) on the builder's device: last_option's units, made once."""
        lower = torch.tensor(self.grid.lower, device=self.joint_low.device)
        return lower, torch.tensor(self.grid.upper, device=self.joint_low.device) - lower

    def last_option(self, obs: dict) -> torch.Tensor:
        """(B, LAST_OPTION_DIM) the episode's last ended option (ours): [1, reached, its object is the task's
        target, that object's centre now in the OET box's units (0 at grid.lower, 1 at grid.upper)], all 0
        before the episode's first option ends. Why: a lift that timed out mostly leaves the scene as it
        was, so a planner that sees only the scene (the paper's state) asks for it again, deterministically
        the same, until its decisions run out (docs/results.md, "what limits the random scenes")."""
        index = obs["last_option_object"]
        had = index >= 0
        lower, span = self._grid_box
        centre = (gather_slot(obs["object_centers"], index.clamp(min=0)) - lower) / span
        flags = torch.stack([had, obs["last_option_reached"] & had, (index == obs["target_index"]) & had], dim=1)
        return torch.cat([flags.float(), centre * had[:, None]], dim=1)


@shared_constant
def _unit_quats(b: int, n: int, device: torch.device) -> torch.Tensor:
    """(b, n, 4) identity quaternions (wxyz), made once per size: boxes drawn unturned. Shared: never
    modify in place."""
    q = torch.zeros((b, n, 4), device=device)
    q[..., 0] = 1
    return q


@shared_constant
def _table_codes(b: int, n: int, device: torch.device) -> torch.Tensor:
    """(b, n) Code.TABLE, made once per size. Shared: never modify in place."""
    return torch.full((b, n), _TABLE, device=device)


def _finger_blocked(obs: dict, option: Option, centre: torch.Tensor, finger_clearance, axis: int) -> torch.Tensor:
    """(B,) bool: a top-down grasp whose fingers close along world `axis` (0: x, 1: y) cannot take the
    option object: another active object j stands in a finger's column (`finger_room` < 0)."""
    return finger_room(obs, option, centre, finger_clearance, axis) < 0


def finger_room(obs: dict, option: Option, centre: torch.Tensor, finger_clearance, axis: int) -> torch.Tensor:
    """(B,) m: how much room the fingers of a top-down grasp closing along world `axis` (0: x, 1: y) have
    beside the option object i, the least over the other active objects j in a finger's band,
    |d_across| < h_j + reach_x, whose heights overlap (|dz| < h_i + h_j), of |d_along| - (h_i + h_j +
    reach_y) (d = c_j - c_i, along = `axis`, across = the other one); `NO_NEIGHBOUR` where no object is
    in the band. Below 0: a neighbour stands in a finger's column (the sampler's finger test, with a
    plain height overlap in place of its resting rules; half sizes along the world axes, as the
    sampler takes them)."""
    if finger_clearance is None:
        raise ValueError("the finger test needs finger_clearance [x, y] (m): StateBuilder.from_config reads it "
                         "from the O3F config's sampler.finger_clearance (which a task's own finger_clearance replaces)")
    reach_x, reach_y = finger_clearance
    c, h, active = obs["object_centers"], obs["object_half_sizes"], obs["object_active"]
    b, n = active.shape
    h_i = h[cached_arange(b, c.device), option.object_index]  # (B, 3)
    others = active & (cached_arange(n, c.device)[None] != option.object_index[:, None])
    d = c - centre[:, None]  # (B, N, 3)
    across = 1 - axis
    near = (d[..., across].abs() < h[..., across] + reach_x) & (d[..., 2].abs() < h_i[:, None, 2] + h[..., 2]) & others
    room = d[..., axis].abs() - (h_i[:, None, axis] + h[..., axis] + reach_y)
    return torch.where(near, room, NO_NEIGHBOUR).amin(dim=1)


NO_NEIGHBOUR = 1.0  # m: finger_room where no object is in a finger's band (more room than any scene has)


def grasp_turn(room_x: torch.Tensor, room_y: torch.Tensor) -> torch.Tensor:
    """(B,) bool: the fingers should close along world x for this option's object: a grasp closing along
    y (the Panda's as ManiSkill resets it) is blocked and one along x is not (`finger_room` < 0 along y,
    not along x: the option's rooms along x and y). For the task's own move too: the target is grasped
    along whichever axis the planner cleared."""
    return (room_y < 0) & ~(room_x < 0)


def push_direction(obs: dict, option: Option, centre: torch.Tensor, finger_clearance,
                   blocked_y: torch.Tensor) -> torch.Tensor:
    """(B,) +1 / -1: push the option object along world +x / -x before grasping it; 0: grasp it as it is.

    The fingers close along world y, so a top-down grasp needs a finger's column free on both y faces
    (`_finger_blocked` along y). Then a push along x moves the object out of the way
    (scripts/probe_side_push.py), from the side whose finger column just behind the object (at
    h_i + reach_x behind the object's centre) is clear of every other object's bounding circle
    (+ reach_x), and whose path ahead (the object's y band, 4 h_i + reach_x) holds no other object.
    +x first where both sides would do: a fixed preference, because one read off the moving object
    (say, toward the goal's side) can flip in mid-push and undo it. Never for the task's own move
    (the target is not pushed: the planner clears what blocks it). `blocked_y`: the finger test along
    y (`finger_room` < 0), which the teacher group has computed already."""
    reach_x = finger_clearance[0]
    c, h, active = obs["object_centers"], obs["object_half_sizes"], obs["object_active"]
    b, n = active.shape
    h_i = h[cached_arange(b, c.device), option.object_index]  # (B, 3)
    others = active & (cached_arange(n, c.device)[None] != option.object_index[:, None])
    d = c - centre[:, None]  # (B, N, 3)
    radius = h[..., :2].norm(dim=-1)  # (B, N) bounding circles
    result = torch.zeros(b, device=c.device)
    for sign in (-1.0, 1.0):  # +x last: it overwrites where both sides are fine
        sx = torch.full((b,), sign, device=c.device)
        behind = centre[:, :2].clone()
        behind[:, 0] -= sx * (h_i[:, 0] + reach_x)
        column = ((c[..., :2] - behind[:, None]).norm(dim=-1) < radius + reach_x) & others
        ahead = sx[:, None] * d[..., 0]
        path = ((d[..., 1].abs() < h_i[:, None, 1] + h[..., 1]) & (ahead > 0) & (ahead < 4 * h_i[:, None, 0] + reach_x)
                & (d[..., 2].abs() < h_i[:, None, 2] + h[..., 2]) & others)
        ok = ~column.any(dim=1) & ~path.any(dim=1)
        result = torch.where(ok, sx, result)
    return torch.where(blocked_y & ~option.is_task, result, torch.zeros_like(result))
