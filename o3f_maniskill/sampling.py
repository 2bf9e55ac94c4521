"""Options for training the executor without a planner (the authors' scheme, docs/sources.md
"Executor"): each episode draws one mode, and several options are chained in it.

- stack: a free object (nothing on it) goes on top of the highest other object;
- dismantle: the highest object goes to a free spot on the table;
- random: a random active object goes to a free spot on the table;
- nearby: a random free object goes to a table spot `nearby_distance` [min, max] away from it
  (an easy, push-sized option distribution for short CPU runs; not in the authors' code);
- unblock: what a planner asks in the grasp task (ours, for distilling the executor): while
  something blocks the task's target (rests on it, or stands where a top-down gripper's fingers
  go down beside it: `finger_clearance`), the highest free blocker goes to a free spot; then the
  task's own move (the target to the task's goal, `is_task`). Tasks without a target
  (collecting) get dismantle's options instead;
- the last option of an episode may instead have an in-air goal (up to 0.30 m above the table).

Works for any clutter task (it only reads the O3F observation dict). Batched: each call fills the
envs in `mask`, every env from its own draw; free spots by rejection sampling against every
object's bounding circle.
"""

from __future__ import annotations

import math

import torch

from o3f_maniskill.options import Option, OptionSpace

SAMPLER_MODES = ("stack", "dismantle", "random", "nearby", "unblock")


class OptionSampler:
    def __init__(self, cfg: dict, space: OptionSpace, num_envs: int, device, seed: int = 0):
        unknown = sorted(set(cfg["modes"]) - set(SAMPLER_MODES))
        if unknown or not cfg["modes"]:
            raise ValueError(f"sampler.modes={cfg['modes']!r}: allowed modes are {list(SAMPLER_MODES)} (at least one)")
        self.cfg, self.space = cfg, space
        self.modes = torch.tensor([SAMPLER_MODES.index(m) for m in cfg["modes"]], device=device)
        self.generator = torch.Generator(device=device).manual_seed(seed)
        self.device = device
        self.episode_mode = torch.zeros(num_envs, dtype=torch.long, device=device)
        self.options_done = torch.zeros(num_envs, dtype=torch.long, device=device)
        self.last_unplaced = torch.zeros(num_envs, dtype=torch.bool, device=device)

    def _rand(self, *shape) -> torch.Tensor:
        return torch.rand(shape, generator=self.generator, device=self.device)

    def new_episodes(self, mask: torch.Tensor) -> None:
        """Draw a mode for the envs starting an episode."""
        pick = (self._rand(mask.shape[0]) * len(self.modes)).long().clamp(max=len(self.modes) - 1)
        self.episode_mode = torch.where(mask, self.modes[pick], self.episode_mode)
        self.options_done = torch.where(mask, 0, self.options_done)

    def sample(self, obs: dict, mask: torch.Tensor, current: Option | None = None) -> Option:
        """The next option for the envs in `mask` (others keep `current`)."""
        b = mask.shape[0]
        centers, active = obs["object_centers"], obs["object_active"]
        half = obs["object_half_sizes"][..., 2]
        tops = centers[..., 2] + half
        covered = self._covered(centers, active, half)
        free = active & ~covered
        neg = torch.full_like(tops, -torch.inf)
        highest = torch.where(active, tops, neg).argmax(dim=1)

        # random mode moves a free object (nothing resting on it) where there is one: moving a
        # covered one drags the cubes on top along, which fails the option by construction
        random_obj = torch.where(free.any(dim=1), self._pick(free), self._pick(active))
        free_obj = self._pick(free & (torch.arange(active.shape[1], device=self.device) != highest[:, None]))
        can_stack = free_obj >= 0
        spot, spot_found = self._free_spot(centers, active, obs["object_half_sizes"][..., :2].amax(dim=-1),
                                           obs.get("fixture_centers"), obs.get("fixture_half_sizes"))

        mode = self.episode_mode
        rows = torch.arange(b, device=self.device)
        nearby = mode == SAMPLER_MODES.index("nearby")
        if nearby.any():
            spot = torch.where(nearby[:, None], self._nearby_spot(centers, random_obj, half), spot)
        stack_goal = centers[rows, highest].clone()
        stack_goal[:, 2] = tops[rows, highest] + half[rows, free_obj.clamp(min=0)] + 0.002
        # unblock: the target's own lift once nothing blocks it, before that its highest (free) blocker's move
        unblock = mode == SAMPLER_MODES.index("unblock")
        target_index = obs["target_index"]  # -1: the task has no target (collecting)
        target = target_index.clamp(min=0)
        blockers = self._blockers(centers, active, half, target) & (target_index >= 0)[:, None]
        lift = unblock & (target_index >= 0) & ~blockers.any(dim=1) & active[rows, target]
        # the highest blocker, a free one where there is one
        pick = torch.where((blockers & free).any(dim=1, keepdim=True), blockers & free, blockers)
        blocker = torch.where(pick, tops, neg).argmax(dim=1)
        # no free table spot (a packed table): stack instead, which needs none
        stack = ((mode == SAMPLER_MODES.index("stack")) | (~spot_found & ~nearby & ~lift)) & can_stack
        unblocking = unblock & ~lift & blockers.any(dim=1)
        dismantle = (mode == SAMPLER_MODES.index("dismantle")) | (unblock & ~lift & ~unblocking)  # no target
        obj = torch.where(stack, free_obj, torch.where(dismantle, highest, random_obj))
        obj = torch.where(lift, target, torch.where(unblocking & ~stack, blocker, obj))
        goal = torch.where(stack[:, None], stack_goal, spot)
        goal[:, 2] = torch.where(stack, goal[:, 2], half[rows, obj])
        if lift.any():
            goal = torch.where(lift[:, None], obs["task_goal"], goal)

        # the episode's last option may go in the air (table-spot goals only: a stack goal's height is set)
        last = self.options_done >= self.cfg["options_per_episode"] - 1
        in_air = last & ~stack & ~lift & (self._rand(b) < self.cfg["in_air_probability"])
        z_low = half[rows, obj] + 0.05
        z_air = z_low + self._rand(b) * (self.cfg["in_air_max_height"] - z_low).clamp(min=0)
        goal[:, 2] = torch.where(in_air, z_air, goal[:, 2])
        goal = goal.clamp(self.space.lower, self.space.upper)

        # plain relocations, also of the task's target: only a planner's choice (or unblock's lift) is the task's own move
        option = Option(obj, goal, lift)
        # a packed table with nothing to stack on: the goal is the best of the tries, not a clear
        # spot; counted so the executor env can log it
        self.last_unplaced = mask & ~spot_found & ~stack & ~nearby & ~lift
        self.options_done = self.options_done + mask.long()
        return option if current is None else option.where(mask, current)

    def _nearby_spot(self, centers, obj, half) -> torch.Tensor:
        """(B, 3) a table spot at a distance in `nearby_distance` from object `obj`, in a direction
        drawn from `nearby_angle` (rad from +x), kept inside the workspace by the object's bounding circle."""
        b = centers.shape[0]
        rows = torch.arange(b, device=self.device)
        lo_d, hi_d = self.cfg["nearby_distance"]
        dist = lo_d + self._rand(b) * (hi_d - lo_d)
        lo_a, hi_a = self.cfg["nearby_angle"]
        angle = lo_a + self._rand(b) * (hi_a - lo_a)
        xy = centers[rows, obj, :2] + dist[:, None] * torch.stack([angle.cos(), angle.sin()], dim=1)
        margin = (half[rows, obj] * math.sqrt(2))[:, None]
        xy = torch.maximum(torch.minimum(xy, self.space.upper[:2] - margin), self.space.lower[:2] + margin)
        return torch.cat([xy, torch.zeros((b, 1), device=self.device)], dim=1)

    def _pick(self, allowed: torch.Tensor) -> torch.Tensor:
        """A uniformly random allowed slot per env (-1 where none is)."""
        score = torch.where(allowed, self._rand(*allowed.shape), torch.full(allowed.shape, -1.0, device=self.device))
        best = score.argmax(dim=1)
        return torch.where(allowed.any(dim=1), best, -1)

    def _blockers(self, centers, active, half, target) -> torch.Tensor:
        """(B, N) the active objects in the way of a top-down grasp of `target` (B,): resting on it,
        or where a finger goes down beside it. The fingers close along world y, each
        `finger_clearance[0]` (m) to either side of the target's centre in x and reaching
        `finger_clearance[1]` past its faces in y: an object j is in the way if
        |dx| < h_j + clearance_x and |dy| < h_t + h_j + clearance_y, and it stands beside the target
        (its top above the target's bottom, and not under the target)."""
        b, n = active.shape
        rows = torch.arange(b, device=self.device)
        covered_by = self._covered_by(centers, active, half)  # (B, i, j): j rests on i
        on = covered_by[rows, target]  # (B, N): j rests on the target
        under = covered_by[rows, :, target]  # (B, N): the target rests on j
        c_t = centers[rows, target][:, None]
        d = (centers - c_t).abs()  # (B, N, 3)
        reach_x, reach_y = self.cfg["finger_clearance"]
        h_t = half[rows, target][:, None]
        beside = ((d[..., 0] < half + reach_x) & (d[..., 1] < h_t + half + reach_y)
                  & (centers[..., 2] + half > c_t[..., 2] - h_t) & ~under)
        others = torch.arange(n, device=self.device)[None] != target[:, None]
        return (on | beside) & active & others

    @staticmethod
    def _covered_by(centers, active, half) -> torch.Tensor:
        """(B, i, j): object j rests on object i (xy overlap, higher), both active."""
        d_xy = (centers[:, :, None, :2] - centers[:, None, :, :2]).norm(dim=-1)  # (B, i, j)
        above = centers[:, None, :, 2] > centers[:, :, None, 2] + half[:, :, None]
        reach = 2 * math.sqrt(2) * half[:, :, None]  # yawed cubes can rest on a corner this far off
        return (d_xy < reach) & above & active[:, None, :] & active[:, :, None]

    @staticmethod
    def _covered(centers, active, half) -> torch.Tensor:
        """(B, N) an active object rests on this one (xy overlap, higher)."""
        return OptionSampler._covered_by(centers, active, half).any(dim=2)

    def _free_spot(self, centers, active, half_xy, fixture_centers=None, fixture_halves=None) -> torch.Tensor:
        """(B, 3) a table spot clear of every active object (z filled in by the caller), and (B,)
        whether one was found. `half_xy` (B, N): each object's larger half size in x and y, whose
        sqrt(2) multiple bounds its footprint (a cube's: its half size, as the authors' scenes). With
        fixtures (B, F, 3 centres and half sizes: a basket's floor and walls), the largest object's
        circle (its bounding square) also stays out of the footprint of every fixture box whose top is
        above `fixture_floor`: goals in a wall cannot be reached, while the floor is table to stand on
        (a goal there is still at the table's height, the floor's thickness lower: 1 cm in the basket)."""
        b, trials = centers.shape[0], self.cfg["placement_trials"]
        radius = half_xy.amax(dim=1) * math.sqrt(2)  # (B,) bounding circle of the largest object
        lo, hi = self.space.lower[:2], self.space.upper[:2]
        margin = radius[:, None, None]
        cand = lo + margin + self._rand(b, trials, 2) * (hi - lo - 2 * margin)
        d = (cand[:, :, None] - centers[:, None, :, :2]).norm(dim=-1)  # (B, T, N)
        clear = (d > 2 * radius[:, None, None] + self.cfg["spot_clearance"]) | ~active[:, None, :]
        clear = clear.all(dim=-1)
        if fixture_centers is not None and fixture_centers.shape[1]:
            if "fixture_floor" not in self.cfg:
                raise ValueError("sampler.fixture_floor is missing (an older run's config.yaml?): the task has fixtures, "
                                 "and free spots keep out of those whose top is above it; add fixture_floor: 0.02 "
                                 "(configs/o3f/default.yaml) under the run's o3f.sampler")
            walls = fixture_centers[..., 2] + fixture_halves[..., 2] > self.cfg["fixture_floor"]  # (B, F)
            gap = (cand[:, :, None] - fixture_centers[:, None, :, :2]).abs() - fixture_halves[:, None, :, :2]  # (B, T, F, 2)
            inside = (gap < margin[..., None]).all(dim=-1) & walls[:, None]  # the circle's box meets the wall's footprint
            clear = clear & ~inside.any(dim=-1)
        pick = clear.int().argmax(dim=1)  # the first clear trial
        xy = cand[torch.arange(b, device=self.device), pick]
        return torch.cat([xy, torch.zeros((b, 1), device=self.device)], dim=1), clear.any(dim=1)
