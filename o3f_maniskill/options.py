"""The object-oriented option space (paper IV-A, IV-C): an option o in R^6 = (select xyz, target xyz).

`OptionSpace.map(o, obs)` turns the planner's 6 numbers into (which object, where to): the active
object whose centre is nearest the select point, and the target point clipped to the workspace.
Choosing the task's target object means "bring the target to the task goal" (for grasping: the
lift goal), as the authors' code did. With `free_goals` (ours, off by default: free_goals.py) a
relocation goal inside another object or the target's column moves to the nearest free point; with
`rest_goals` (ours, off by default: `resting_height`) a relocation goal's height is where its object
would rest at that xy, so the planner chooses only where to put it down.
`terminated` is the paper's beta(s, o).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from o3f_maniskill.free_goals import FreeGoals
from o3f_maniskill.shared_tensors import shared_constant

OPTION_DIM = 6


@dataclass
class Option:
    """A mapped option per env: object slot, its goal position, whether it is the task's own move."""

    object_index: torch.Tensor  # (B,) long
    goal: torch.Tensor  # (B, 3)
    is_task: torch.Tensor  # (B,) bool

    def where(self, mask: torch.Tensor, other: "Option") -> "Option":
        """This option where mask, `other` elsewhere (per env)."""
        return Option(torch.where(mask, self.object_index, other.object_index),
                      torch.where(mask[:, None], self.goal, other.goal),
                      torch.where(mask, self.is_task, other.is_task))

    def rows(self, index: torch.Tensor) -> "Option":
        """The options of the envs in `index` (long)."""
        return Option(self.object_index[index], self.goal[index], self.is_task[index])


@dataclass
class OptionSpace:
    """Bounds of the 6-D option: both points live in the workspace box [lower, upper]."""

    lower: torch.Tensor  # (3,)
    upper: torch.Tensor  # (3,)
    free_goals: FreeGoals | None = None  # ours: relocation goals projected onto free space (None: the paper's)
    rest_goals: bool = False  # ours: a relocation goal's height set to where its object rests there (False: the paper's)

    @classmethod
    def above_table(cls, center_xy, size_xy, height, margin=0.0, device=None, free_goals: FreeGoals | None = None,
                    rest_goals: bool = False):
        (cx, cy), (sx, sy) = center_xy, size_xy
        lower = torch.tensor([cx - sx / 2 + margin, cy - sy / 2 + margin, 0.0], device=device)
        upper = torch.tensor([cx + sx / 2 - margin, cy + sy / 2 - margin, height], device=device)
        if not isinstance(rest_goals, bool):
            raise ValueError(f"options.rest_goals={rest_goals!r}: true (a relocation goal rests on what is under it) "
                             "or false (the planner's own height, the paper's)")
        return cls(lower, upper, free_goals, rest_goals)

    def check(self, options: torch.Tensor, num_envs: int) -> None:
        if options.shape != (num_envs, OPTION_DIM):
            raise ValueError(f"options must have shape ({num_envs}, {OPTION_DIM}), got {tuple(options.shape)}")
        if not torch.isfinite(options).all():
            bad = (~torch.isfinite(options)).any(dim=1).nonzero().flatten().tolist()
            raise ValueError(f"options must be finite; NaN or inf in envs {bad}")

    def from_unit(self, unit: torch.Tensor, obs: dict, selectable: torch.Tensor | None = None) -> Option:
        """The planner's Beta output (B, 6) in [0, 1] -> Option: both points scaled onto the workspace box."""
        lower, upper = torch.cat([self.lower, self.lower]), torch.cat([self.upper, self.upper])
        return self.map(lower + unit * (upper - lower), obs, selectable)

    def map(self, options: torch.Tensor, obs: dict, selectable: torch.Tensor | None = None) -> Option:
        """Planner output (B, 6) -> Option. Inactive slots are never chosen; `selectable` (B, N) bool: only
        these slots may be (None: every active one). The goal still sees every active object (rest, free goals)."""
        self.check(options, obs["object_centers"].shape[0])
        select, target = options[:, :3], options[:, 3:]
        dist = (obs["object_centers"] - select[:, None, :]).norm(dim=-1)
        pick = obs["object_active"] if selectable is None else obs["object_active"] & selectable
        dist = torch.where(pick, dist, torch.full_like(dist, torch.inf))
        index = dist.argmin(dim=1)
        is_task = index == obs["target_index"]
        goal = target.clamp(self.lower, self.upper)
        if self.rest_goals:  # before free_goals: it tests the height the object will rest at
            goal = self._rest(goal, index, obs)
        if self.free_goals is not None:
            goal, _ = self.free_goals.project(goal, index, obs, self.lower, self.upper)
            if self.rest_goals:  # and after: a goal it moved aside (off a stack, out of the target's column) rests again
                goal = self._rest(goal, index, obs)
        goal = torch.where(is_task[:, None], obs["task_goal"], goal)
        return Option(index, goal, is_task)

    def _rest(self, goal: torch.Tensor, index: torch.Tensor, obs: dict) -> torch.Tensor:
        """`goal` (B, 3) with its height where object `index` rests at its xy (`resting_height`), within the box."""
        z = resting_height(goal[:, :2], index, obs).clamp(self.lower[2], self.upper[2])
        return torch.cat([goal[:, :2], z[:, None]], dim=1)


def resting_height(xy: torch.Tensor, index: torch.Tensor, obs: dict) -> torch.Tensor:
    """(B,) the centre height at which object i (`index`) would rest with its centre over `xy` (B, 2):
    h_i + the highest top z_j + h_j of the other active objects j whose bounding circle (radius
    |(hx_j, hy_j)|: its footprint's circumscribed circle at any yaw; the teacher's goal_support takes a
    wider sqrt(2) max(hx_j, hy_j), so between the two it sees j under a goal set on the table, and
    releases there) holds xy, or h_i on the table top (z = 0) where none does. Fixtures are not
    looked at: the basket's floor (1 cm) is taken as table, as the sampler's goals take it, and a goal
    on one of its walls rests at h_i, in the wall; an object held in the air over xy would count as a
    support (the planner decides between options, when objects rest). Why (ours): a planner
    trained on the CPU's budget left its relocation heights near the middle of the option box (0.18 m
    over the table), in the air, where the executor holds the obstacle instead of putting it down
    (docs/results.md, "O3FMobileGrasp-v0: the goal's offset at a grasp's resolution, and goals that rest")."""
    centers, halves, active = obs["object_centers"], obs["object_half_sizes"], obs["object_active"]
    n = active.shape[1]
    others = active & (cached_arange(n, xy.device)[None] != index[:, None])
    under = (centers[..., :2] - xy[:, None]).norm(dim=-1) < halves[..., :2].norm(dim=-1)
    tops = torch.where(others & under, centers[..., 2] + halves[..., 2], torch.zeros_like(centers[..., 2]))
    return tops.amax(dim=1).clamp(min=0) + gather_slot(halves, index)[:, 2]


@shared_constant
def cached_arange(n: int, device: torch.device) -> torch.Tensor:
    """torch.arange(n) on `device`, made once per (n, device): the batch rows and slot ids that every
    step indexes with. Shared: never modify one in place."""
    return torch.arange(n, device=device)


def last_option_missed(scene: dict) -> torch.Tensor:
    """(B,) bool: the episode's last ended option (an ExecutorVecEnv scene's `last_option_object`, -1 for
    none, and `last_option_reached`) did not reach its goal."""
    return (scene["last_option_object"] >= 0) & ~scene["last_option_reached"]


def gather_slot(values: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """values (B, N, ...) at slot index (B,) -> (B, ...)."""
    return values[cached_arange(values.shape[0], values.device), index]


def terminated(obs: dict, option: Option, tolerance: float, rest_speed: float,
               goal_distance: torch.Tensor | None = None) -> torch.Tensor:
    """beta(s, o) (paper IV-A): the option object within `tolerance` of its goal and at rest.
    `goal_distance`: the object's distance to its goal (B,), if already known (rewards.distances)."""
    if goal_distance is None:
        goal_distance = torch.linalg.vector_norm(gather_slot(obs["object_centers"], option.object_index) - option.goal,
                                                 dim=-1)
    speed = torch.linalg.vector_norm(gather_slot(obs["object_velocities"], option.object_index), dim=-1)
    return (goal_distance <= tolerance) & (speed <= rest_speed)


def others_displaced(obs: dict, start_centers: torch.Tensor, option: Option, limit: float) -> torch.Tensor:
    """(B,) bool: an active object other than the option's moved more than `limit` since the option
    began (the authors' option failure)."""
    moved = torch.linalg.vector_norm(obs["object_centers"] - start_centers, dim=-1) > limit
    not_option = cached_arange(moved.shape[1], moved.device)[None, :] != option.object_index[:, None]
    return (moved & obs["object_active"] & not_option).any(dim=1)
