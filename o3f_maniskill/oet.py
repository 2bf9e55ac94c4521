"""Batched voxelisation of oriented boxes into the object encoding tensor (OET, paper IV-B, V).

A voxel's value is the largest code among the boxes that contain its centre (in the box's own
frame, boundary inclusive), 0 (air) where none does. Boxes with code 0 are ignored; boxes partly
or wholly outside the grid are clipped.

How: every box gets a tight region: the voxel columns under its world-frame bounds, and in each
column exactly the run of voxels where the column's vertical line is inside the box (the box is
convex: three slabs, solved for z, in float64). All runs of all boxes of all envs are laid out in
one flat ragged list (no padding to the largest box) and one scatter with an `amax` reduction
writes them. No Python loop over envs or boxes.
"""

from __future__ import annotations

import math
from functools import lru_cache
from dataclasses import dataclass
from enum import IntEnum
from typing import Sequence

import torch



class Code(IntEnum):
    """Voxel codes; higher wins where boxes overlap. Order from the authors' code, whose later
    writes overwrote earlier ones: other objects outrank the option object (official-code-notes)."""

    AIR = 0
    TABLE = 1
    ARM = 2
    FINGER = 3
    OPTION_GOAL = 4
    OPTION_OBJECT = 5
    OTHER_OBJECT = 6


NUM_CODES = len(Code)
BOUNDARY_TOLERANCE = 1e-6  # metres: a centre on a box face counts as inside despite float rounding
# Voxel columns processed per pass; bigger batches are split over envs to bound memory.
MAX_COLUMNS_PER_CHUNK = 1 << 20


@dataclass(frozen=True)
class OETGrid:
    """A regular grid: voxel (i, j, k) is centred at lower + (index + 0.5) * voxel_size."""

    lower: tuple[float, float, float]
    upper: tuple[float, float, float]
    voxel_size: float

    def __post_init__(self):
        if not self.voxel_size > 0:
            raise ValueError(f"OETGrid: voxel_size={self.voxel_size!r} must be a positive length in metres")
        if len(self.lower) != 3 or len(self.upper) != 3 or any(u <= l for l, u in zip(self.lower, self.upper)):
            raise ValueError(f"OETGrid: need lower < upper on all 3 axes, got lower={self.lower} upper={self.upper}")
        object.__setattr__(self, "lower", tuple(float(v) for v in self.lower))
        object.__setattr__(self, "upper", tuple(float(v) for v in self.upper))

    @property
    def shape(self) -> tuple[int, int, int]:
        # a partial last voxel counts as one; the slack keeps 0.50 / 0.02 at 25 despite rounding
        return tuple(max(1, math.ceil((u - l) / self.voxel_size - 1e-6)) for l, u in zip(self.lower, self.upper))

    @classmethod
    def above_table(cls, center_xy: Sequence[float], size_xy: Sequence[float], height: float, voxel_size: float):
        """The grid over a table top at z = 0: its footprint and `height` above it."""
        (cx, cy), (sx, sy) = center_xy, size_xy
        return cls((cx - sx / 2, cy - sy / 2, 0.0), (cx + sx / 2, cy + sy / 2, height), voxel_size)

    def centers(self, device=None, dtype=torch.float32) -> torch.Tensor:
        """(X, Y, Z, 3) voxel centres."""
        axes = [l + (torch.arange(n, device=device, dtype=dtype) + 0.5) * self.voxel_size
                for l, n in zip(self.lower, self.shape)]
        return torch.stack(torch.meshgrid(*axes, indexing="ij"), dim=-1)


def _check_inputs(centers, quats, half_sizes, codes):
    if centers.ndim != 3 or centers.shape[-1] != 3:
        raise ValueError(f"voxelize: centers must be (B, N, 3), got {tuple(centers.shape)}")
    b, n = centers.shape[:2]
    for name, t, last in (("quats", quats, 4), ("half_sizes", half_sizes, 3)):
        if tuple(t.shape) != (b, n, last):
            raise ValueError(f"voxelize: {name} must be ({b}, {n}, {last}) to match centers, got {tuple(t.shape)}")
    if tuple(codes.shape) != (b, n):
        raise ValueError(f"voxelize: codes must be ({b}, {n}), got {tuple(codes.shape)}")
    if codes.numel() and (int(codes.max()) >= NUM_CODES or int(codes.min()) < 0):
        raise ValueError(f"voxelize: codes must be in 0..{NUM_CODES - 1}, got {int(codes.min())}..{int(codes.max())}")


def voxelize(centers: torch.Tensor, quats: torch.Tensor, half_sizes: torch.Tensor, codes: torch.Tensor,
             grid: OETGrid) -> torch.Tensor:
    """Oriented boxes -> (B, X, Y, Z) uint8 OET.

    centers (B, N, 3), quats (B, N, 4) wxyz, half_sizes (B, N, 3), codes (B, N) integer (0 = skip).
    """
    _check_inputs(centers, quats, half_sizes, codes)
    b = centers.shape[0]
    out = torch.zeros((b, *grid.shape), dtype=torch.uint8, device=centers.device)
    if b == 0 or centers.shape[1] == 0:
        return out
    boxes = _Boxes.build(centers, quats, half_sizes, codes, grid)
    # Split over envs only when one pass would hold too many columns (memory bound).
    per_env = boxes.columns.view(b, -1).sum(dim=1).cumsum(dim=0)
    start = 0
    while start < b:
        base = per_env[start - 1] if start > 0 else per_env.new_zeros(())
        stop = int(torch.searchsorted(per_env, base + MAX_COLUMNS_PER_CHUNK, right=True).clamp(min=start + 1))
        _scatter(out[start:stop], boxes.envs(start, stop))
        start = stop
    return out


@dataclass
class _Boxes:
    """Per box, in voxel units, what the column pass needs (float64, so the slab bounds agree with
    the definition to ~1e-15 m rather than float32's ~1e-7 m).

    For box axis a_k (world) and the voxel column (i, j), the box-frame coordinate along the
    column's vertical line is  s_k + (z - c_z) a_kz  with  s_k = s0_k + i gx_k + j gy_k. The line is
    inside slab k where |s_k + (z - c_z) a_kz| <= h_k, i.e. in voxel index space
    k in [m_k - r_k, m_k + r_k] + offset with m_k = s_k * neg_inv_az_v, r_k = |h_k / (a_kz v)|.
    """

    slope: torch.Tensor  # (B, N, 9) float64: s0 (3), gx (3), gy (3)
    neg_inv_az_v: torch.Tensor  # (B, N, 3) float64
    reach: torch.Tensor  # (B, N, 3) float64: r_k
    offset: torch.Tensor  # (B, N) float64: (c_z - z_lower) / v - 0.5
    ints: torch.Tensor  # (B, N, 4) long: first column x, first column y, columns along x, code
    columns: torch.Tensor  # (B, N) long: columns under the box's AABB (0 = nothing to draw)

    @classmethod
    def build(cls, centers, quats, half_sizes, codes, grid: OETGrid):
        centers, half = centers.double(), half_sizes.double() + BOUNDARY_TOLERANCE
        rot = _rotation_matrices(quats.double())  # rot[..., r, k]: world axis r of box axis k
        extent = (rot.abs() @ half[..., None])[..., 0]  # world AABB half extents
        lower = torch.tensor(grid.lower, device=centers.device, dtype=torch.float64)
        dims = torch.tensor(grid.shape, device=centers.device)
        v = grid.voxel_size
        # voxel indices whose centres lower + (i + 0.5) v lie in [c - e, c + e]
        first = torch.ceil((centers - extent - lower) / v - 0.5).long().clamp(min=0)
        last = torch.floor((centers + extent - lower) / v - 0.5).long().minimum(dims - 1)
        count = (last - first + 1).clamp(min=0)
        columns = torch.where(codes == 0, 0, count.prod(dim=-1).clamp(max=1) * count[..., 0] * count[..., 1])
        d0 = lower[:2] + 0.5 * v - centers[..., :2]  # column (0, 0) relative to the centre
        s0 = d0[..., 0:1] * rot[..., 0, :] + d0[..., 1:2] * rot[..., 1, :]
        slope = torch.cat([s0, v * rot[..., 0, :], v * rot[..., 1, :]], dim=-1)
        az = rot[..., 2, :]
        # A box axis level with the table makes a slab the vertical line is wholly in or out of:
        # a tiny az turns that into an interval of +-1e12 voxels (in) or one far off the grid (out).
        az = torch.where(az.abs() < 1e-9, torch.full_like(az, 1e-12), az)
        inv = 1.0 / (az * v)
        return cls(slope, -inv, (half * inv).abs(), (centers[..., 2] - grid.lower[2]) / v - 0.5,
                   torch.cat([first[..., :2], count[..., :1], codes[..., None].long()], dim=-1), columns)

    def envs(self, start: int, stop: int) -> "_Boxes":
        return _Boxes(*(getattr(self, f)[start:stop] for f in self.__dataclass_fields__))


@lru_cache(maxsize=None)
def _quat_to_matrix_map(device) -> torch.Tensor:
    """(16, 9): the rotation matrix of a unit quaternion q (wxyz) is a linear map of q q^T."""
    m = torch.zeros(4, 4, 3, 3, dtype=torch.float64)
    w, x, y, z = range(4)
    entries = {  # R[r][c] = sum of coef * q_a q_b
        (0, 0): [(w, w, 1), (x, x, 1), (y, y, -1), (z, z, -1)],
        (1, 1): [(w, w, 1), (x, x, -1), (y, y, 1), (z, z, -1)],
        (2, 2): [(w, w, 1), (x, x, -1), (y, y, -1), (z, z, 1)],
        (0, 1): [(x, y, 2), (w, z, -2)], (1, 0): [(x, y, 2), (w, z, 2)],
        (0, 2): [(x, z, 2), (w, y, 2)], (2, 0): [(x, z, 2), (w, y, -2)],
        (1, 2): [(y, z, 2), (w, x, -2)], (2, 1): [(y, z, 2), (w, x, 2)],
    }
    for (r, c), terms in entries.items():
        for a, b, coef in terms:
            m[a, b, r, c] = coef
    return m.view(16, 9).to(device)


def _rotation_matrices(quats: torch.Tensor) -> torch.Tensor:
    """(..., 4) wxyz, any norm -> (..., 3, 3); one outer product and one matmul (few small ops
    matter: at B = 1 the voxeliser is bound by per-op overhead)."""
    outer = (quats[..., :, None] * quats[..., None, :]).flatten(-2)
    return (outer @ _quat_to_matrix_map(quats.device) / outer[..., ::5].sum(-1, keepdim=True)).unflatten(-1, (3, 3))


def _ragged_arange(lengths: torch.Tensor):
    """For lengths (K,): (owner (M,), position within owner (M,)) with M = lengths.sum()."""
    total = int(lengths.sum())
    owner = torch.repeat_interleave(torch.arange(len(lengths), device=lengths.device), lengths, output_size=total)
    start = torch.cumsum(lengths, 0) - lengths
    return owner, torch.arange(total, device=lengths.device) - start.index_select(0, owner)


def _scatter(out: torch.Tensor, boxes: _Boxes):
    X, Y, Z = out.shape[1:]
    n = boxes.columns.shape[1]
    # 1. every voxel column (i, j) under every box's AABB
    col_box, pos = _ragged_arange(boxes.columns.flatten())
    if col_box.numel() == 0:
        return
    take = lambda t: t.flatten(0, 1).index_select(0, col_box)  # noqa: E731  per-column gather
    first_x, first_y, count_x, code = take(boxes.ints).unbind(dim=1)
    i = first_x + pos % count_x
    j = first_y + pos // count_x
    slope = take(boxes.slope)
    s = slope[:, 0:3] + i[:, None] * slope[:, 3:6] + j[:, None] * slope[:, 6:9]
    # 2. the z-run of the column inside all three slabs: the box is convex, so one interval
    m, r, off = s * take(boxes.neg_inv_az_v), take(boxes.reach), take(boxes.offset)
    k0 = torch.ceil((m - r).amax(dim=1) + off).clamp(0, Z).long()
    k1 = torch.floor((m + r).amin(dim=1) + off).clamp(-1, Z - 1).long()
    run = (k1 - k0 + 1).clamp(min=0)
    # 3. write the runs: one scatter, the highest code wins
    vox_col, dk = _ragged_arange(run)
    if vox_col.numel() == 0:
        return
    base = (((col_box // n) * X + i) * Y + j) * Z + k0
    flat = base.index_select(0, vox_col) + dk
    values = code.to(torch.uint8).index_select(0, vox_col)
    out.view(-1).scatter_reduce_(0, flat, values, reduce="amax")
