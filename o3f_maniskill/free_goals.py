"""Free goals (ours, not the paper's option space): a relocation goal that would put its object
into another object, or into the task target's grasp column, moves to the nearest point that does not.

Why: a planner trained on the CPU's budget learns one dump spot for every obstacle (docs/results.md,
"Why the hard level fails"). The spot is free only once; every later obstacle sent there lands on the
first, and the executor fails or knocks the scene over. The paper's planner, after 30M steps, learns
where free space is; this projection gives it for free, as the select point's nearest-object rule
already does for the first three numbers. It is scripted geometry, labelled so wherever it is on.

Occupancy, per env, for the moved object i with bounding circle r_i = |(hx_i, hy_i)| (its footprint's
circumscribed circle, any yaw) and z half-height h_i, at a candidate centre p:

- another active object j occupies p when |p_xy - c_j,xy| < r_i + r_j + clearance and
  |p_z - c_j,z| < h_i + h_j (the two boxes' bounding cylinders intersect);
- the task's target t (when i is not the target) occupies the whole column above and below it:
  |p_xy - c_t,xy| < r_i + r_t + target_clearance, at any height (the gripper goes down there).

Candidates: the requested goal itself, then the points of a `spacing` grid over the option space's
xy box (shrunk by r_i, so the object stays on it) at the requested height. The free candidate nearest
the requested goal in xy wins; a free requested goal is kept exactly. Where nothing is free, the
requested goal stays (counted by `project`'s second output). Batched: (B, K, N) distances, no loops
(K ~ 3,600 points at 1 cm on the grasp table: ~1 GB of intermediates at 4,096 envs; chunk before
using it on the GPU).

Not covered: fixtures (the mobile task's basket walls) are not obstacles here, and a goal sunk a
little into another object's top (a stack aimed too low) moves sideways at that height, becoming an
in-air goal. Tried on O3FGrasp-v0 (docs/results.md, "Free goals") and O3FCollect-v0 (the shipped
planner trained with them: "Free goals on the collecting task").
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class FreeGoals:
    clearance: float  # m between bounding circles of the moved object and any other
    target_clearance: float  # m between bounding circles of the moved object and the task's target, at any height
    spacing: float  # m between candidate grid points

    @classmethod
    def from_config(cls, cfg: dict | None) -> "FreeGoals | None":
        """options.free_goals of the O3F config: None where absent or `enabled: false`."""
        if not cfg or not cfg.get("enabled", False):
            return None
        keys = {"enabled", "clearance", "target_clearance", "spacing"}
        if set(cfg) != keys:
            raise ValueError(f"options.free_goals has keys {sorted(cfg)}; it needs exactly {sorted(keys)} (m)")
        goals = cls(float(cfg["clearance"]), float(cfg["target_clearance"]), float(cfg["spacing"]))
        for name in ("clearance", "target_clearance"):
            if getattr(goals, name) < 0:
                raise ValueError(f"options.free_goals.{name}={getattr(goals, name)}: must be >= 0 (m)")
        if goals.spacing <= 0:
            raise ValueError(f"options.free_goals.spacing={goals.spacing}: must be > 0 (m)")
        return goals

    def grid(self, lower: torch.Tensor, upper: torch.Tensor) -> torch.Tensor:
        """(K, 2) candidate xy points covering [lower, upper] (xy) at `spacing`, both ends included."""
        axes = [torch.linspace(float(lo), float(hi), max(2, int(round(float(hi - lo) / self.spacing)) + 1),
                               device=lower.device) for lo, hi in zip(lower[:2], upper[:2])]
        return torch.cartesian_prod(*axes)

    def occupied(self, points: torch.Tensor, index: torch.Tensor, obs: dict) -> torch.Tensor:
        """(B, K) whether object `index` (B,) centred at `points` (B, K, 3) is in another object or
        in the target's column (module docstring)."""
        centers, active = obs["object_centers"], obs["object_active"]
        half = obs["object_half_sizes"]
        radius = half[..., :2].norm(dim=-1)  # (B, N)
        rows = torch.arange(centers.shape[0], device=centers.device)
        r_i, h_i = radius[rows, index][:, None, None], half[rows, index, 2][:, None, None]
        d_xy = (points[:, :, None, :2] - centers[:, None, :, :2]).norm(dim=-1)  # (B, K, N)
        d_z = (points[:, :, None, 2] - centers[:, None, :, 2]).abs()
        others = active & (torch.arange(active.shape[1], device=active.device)[None] != index[:, None])
        hit = (d_xy < r_i + radius[:, None] + self.clearance) & (d_z < h_i + half[:, None, :, 2])
        target = obs["target_index"]  # -1: the task has no target
        is_target = torch.arange(active.shape[1], device=active.device)[None] == target[:, None]
        column = d_xy < r_i + radius[:, None] + self.target_clearance
        hit = hit | (column & is_target[:, None])
        return (hit & others[:, None]).any(dim=-1)

    def project(self, goal: torch.Tensor, index: torch.Tensor, obs: dict, lower: torch.Tensor,
                upper: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(goal (B, 3) moved to the nearest free point, (B,) bool: no free point was found, the
        goal stayed). `lower`/`upper`: the option space's box."""
        b = goal.shape[0]
        rows = torch.arange(b, device=goal.device)
        r_i = obs["object_half_sizes"][rows, index, :2].norm(dim=-1)  # (B,)
        grid = self.grid(lower, upper)  # (K, 2)
        lo, hi = lower[:2] + r_i[:, None], upper[:2] - r_i[:, None]  # (B, 2): the footprint stays in the box
        inside = ((grid[None] >= lo[:, None]) & (grid[None] <= hi[:, None])).all(dim=-1)  # (B, K)
        cand = torch.cat([goal[:, None, :2], grid[None].expand(b, -1, -1)], dim=1)  # (B, 1 + K, 2)
        cand = torch.cat([cand, goal[:, None, 2:].expand(-1, cand.shape[1], -1)], dim=-1)
        free = ~self.occupied(cand, index, obs)
        free[:, 1:] &= inside
        cost = (cand[..., :2] - goal[:, None, :2]).norm(dim=-1)
        cost[:, 0] = -1.0  # the requested goal first when it is free
        cost = torch.where(free, cost, torch.full_like(cost, torch.inf))
        best = cost.argmin(dim=1)
        none = ~free.any(dim=1)
        chosen = torch.where(none[:, None], goal, cand[rows, best])
        return chosen, none
