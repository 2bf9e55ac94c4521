"""Batched voxelisation of oriented boxes into the object encoding tensor (OET, paper IV-B, V).

A voxel's value is the largest code among the boxes that contain its centre (in the box's own
frame, boundary inclusive), 0 (air) where none does. Boxes with code 0 are ignored; boxes partly
or wholly outside the grid are clipped.

How: every box gets a tight region: the voxel columns under its world-frame bounds, and in each
column exactly the run of voxels where the column's vertical line is inside the box (the box is
convex: three slabs, solved for z, in float64). All runs of all boxes of all envs are laid out in
one flat ragged list (no padding to the largest box) and one scatter with an `amax` reduction
writes them. No Python loop over envs or boxes. The algorithm is written once against a dozen
array operations and runs on torch (CUDA) or numpy (CPU, where eager torch's per-operation
overhead dominates at the sizes of one step); both give the same voxels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from typing import Sequence

import numpy as np
import torch



class Code(IntEnum):
    """Voxel codes; higher wins where boxes overlap. Order from the authors' code, whose later
    writes overwrote earlier ones: other objects outrank the option object (docs/sources.md "Object encoding tensor")."""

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
# Array back end for CPU tensors: numpy's lower per-operation overhead made it faster than eager
# torch at every batch size measured (1 to 1024 envs, benchmarks/oet_throughput.py); CUDA uses torch.
CPU_ARRAYS = "numpy"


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
    if centers.device.type == "cpu" and CPU_ARRAYS == "numpy":  # the same algorithm on numpy arrays
        arrays = [t.detach().numpy() for t in (centers, quats, half_sizes, codes)]
        return torch.from_numpy(_voxelize(_NUMPY, *arrays, grid))
    return _voxelize(_TORCH, centers, quats, half_sizes, codes, grid)


def _voxelize(xp, centers, quats, half_sizes, codes, grid: OETGrid):
    b, n = codes.shape
    out = xp.zeros((b, *grid.shape), like=centers)
    if b == 0 or n == 0:
        return out
    boxes = _boxes(xp, centers, quats, half_sizes, codes, grid)
    if int(boxes["columns"].sum()) <= MAX_COLUMNS_PER_CHUNK:
        _scatter(xp, out, boxes, n)
        return out
    # Split over envs only when one pass would hold too many columns (memory bound).
    per_env = xp.cumsum(boxes["columns"].reshape(b, n).sum(-1))
    start = 0
    while start < b:
        base = int(per_env[start - 1]) if start > 0 else 0
        stop = max(int(xp.searchsorted(per_env, base + MAX_COLUMNS_PER_CHUNK)), start + 1)
        chunk = dict(floats=boxes["floats"][:, start * n:stop * n], ints=boxes["ints"][:, start * n:stop * n],
                     columns=boxes["columns"][start * n:stop * n])
        _scatter(xp, out[start:stop], chunk, n)
        start = stop
    return out


def _boxes(xp, centers, quats, half_sizes, codes, grid: OETGrid) -> dict:
    """Per box (flattened over envs), in voxel units, what the column pass needs; float64, so the
    slab bounds agree with the definition to ~1e-15 m rather than float32's ~1e-7 m.

    For box axis a_k (world) and the voxel column (i, j), the box-frame coordinate along the
    column's vertical line is  s_k + (z - c_z) a_kz  with  s_k = s0_k + i gx_k + j gy_k. The line is
    inside slab k where |s_k + (z - c_z) a_kz| <= h_k, i.e. for voxel index k in
    [m_k - r_k, m_k + r_k] + offset with m_k = s_k * neg_inv_az_v and r_k = |h_k / (a_kz v)|.
    """
    centers, half = xp.f64(centers).reshape(-1, 3), xp.f64(half_sizes).reshape(-1, 3) + BOUNDARY_TOLERANCE
    rot = _rotation_matrices(xp, xp.f64(quats).reshape(-1, 4))  # rot[:, r, k]: world axis r of box axis k
    extent = (xp.abs(rot) @ half[..., None])[..., 0]  # world AABB half extents
    lo_w, hi_w = centers - extent, centers + extent
    lower = xp.const(grid.lower, like=centers)
    v = grid.voxel_size
    # voxel indices whose centres lower + (i + 0.5) v lie in the bounds
    dims = xp.const(grid.shape, like=centers)
    first = xp.minimum(xp.maximum(xp.ceil((lo_w - lower) / v - 0.5), 0.0), dims)
    last = xp.maximum(xp.minimum(xp.floor((hi_w - lower) / v - 0.5), dims - 1), -1.0)
    count = xp.i64(xp.maximum(last - first + 1, 0.0))
    codes = xp.i64(codes).reshape(-1)
    nonempty = (count[:, 0] > 0) & (count[:, 1] > 0) & (count[:, 2] > 0) & (codes != 0)
    columns = xp.where(nonempty, count[:, 0] * count[:, 1], 0)
    d0 = lower[:2] + 0.5 * v - centers[:, :2]  # column (0, 0) relative to the centre
    s0 = d0[:, 0:1] * rot[:, 0, :] + d0[:, 1:2] * rot[:, 1, :]
    az = rot[:, 2, :]
    # A box axis level with the table makes a slab the vertical line is wholly in or out of:
    # a tiny az turns that into an interval of +-1e12 voxels (in) or one far off the grid (out).
    az = xp.where(xp.abs(az) < 1e-9, 1e-12, az)
    inv = 1.0 / (az * v)
    offset = (centers[:, 2:3] - grid.lower[2]) / v - 0.5
    # one row per quantity (struct of arrays): the column pass then works on contiguous rows
    floats = xp.rows(xp.cat([s0, v * rot[:, 0, :], v * rot[:, 1, :], -inv, xp.abs(half * inv), offset]))
    ints = xp.rows(xp.cat([xp.i64(first[:, :2]), count[:, :1], codes[:, None]]))
    return dict(floats=floats, ints=ints, columns=columns)


def _ragged_arange(xp, lengths):
    """For lengths (K,): (owner (M,), position within owner (M,)) with M = lengths.sum()."""
    owner = xp.repeat(lengths)
    start = xp.cumsum(lengths) - lengths
    return owner, xp.arange_like(owner) - xp.take(start, owner)


def _scatter(xp, out, boxes: dict, n: int):
    X, Y, Z = out.shape[1:]
    # 1. every voxel column (i, j) under every box's AABB
    col_box, pos = _ragged_arange(xp, boxes["columns"])
    if col_box.shape[0] == 0:
        return
    f = xp.take_cols(boxes["floats"], col_box)  # (16, C)
    ints = xp.take_cols(boxes["ints"], col_box)  # (4, C)
    count_x, code = ints[2], ints[3]
    di = pos % count_x
    i, j = ints[0] + di, ints[1] + (pos - di) // count_x
    s = f[0:3] + xp.f64(i) * f[3:6] + xp.f64(j) * f[6:9]  # (3, C)
    # 2. the z-run of the column inside all three slabs: the box is convex, so one interval
    m, r, off = s * f[9:12], f[12:15], f[15]
    lo, hi = m - r, m + r
    k0 = xp.i64(xp.clip(xp.ceil(xp.maximum(xp.maximum(lo[0], lo[1]), lo[2]) + off), 0, Z))
    k1 = xp.i64(xp.clip(xp.floor(xp.minimum(xp.minimum(hi[0], hi[1]), hi[2]) + off), -1, Z - 1))
    run = xp.maximum(k1 - k0 + 1, 0)
    # 3. write the runs: one scatter, the highest code wins
    vox_col, dk = _ragged_arange(xp, run)
    if vox_col.shape[0] == 0:
        return
    base = (((col_box // n) * X + i) * Y + j) * Z + k0
    xp.scatter_max(out.reshape(-1), xp.take(base, vox_col) + dk, xp.take(xp.u8(code), vox_col))


def _rotation_matrices(xp, quats):
    """(K, 4) wxyz, any norm -> (K, 3, 3): one outer product and one matmul (few small ops matter:
    at small batches the voxeliser is bound by per-operation overhead)."""
    outer = (quats[:, :, None] * quats[:, None, :]).reshape(-1, 16)
    m = xp.const(_QUAT_TO_MATRIX, like=quats)
    norm2 = outer[:, 0] + outer[:, 5] + outer[:, 10] + outer[:, 15]
    return (outer @ m / norm2[:, None]).reshape(-1, 3, 3)


def _quat_to_matrix_map() -> list:
    """(16, 9): the rotation matrix of a unit quaternion q (wxyz) is a linear map of q q^T."""
    m = [[0.0] * 9 for _ in range(16)]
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
            m[a * 4 + b][r * 3 + c] = float(coef)
    return m


_QUAT_TO_MATRIX = _quat_to_matrix_map()


class _TorchOps:
    """The array operations the voxeliser uses, on torch tensors (any device)."""

    f64 = staticmethod(lambda t: t.double())
    i64 = staticmethod(lambda t: t.long())
    u8 = staticmethod(lambda t: t.to(torch.uint8))
    abs, ceil, floor = staticmethod(torch.abs), staticmethod(torch.ceil), staticmethod(torch.floor)
    cumsum = staticmethod(lambda t: torch.cumsum(t, 0))
    maximum = staticmethod(lambda a, b: torch.clamp(a, min=b) if not isinstance(b, torch.Tensor) else torch.maximum(a, b))
    minimum = staticmethod(lambda a, b: torch.clamp(a, max=b) if not isinstance(b, torch.Tensor) else torch.minimum(a, b))
    clip = staticmethod(lambda t, lo, hi: t.clamp(lo, hi))
    where = staticmethod(lambda c, a, b: torch.where(c, a, b))
    cat = staticmethod(lambda ts: torch.cat(ts, dim=-1))
    take = staticmethod(lambda t, idx: t.index_select(0, idx))
    take_cols = staticmethod(lambda t, idx: t.index_select(1, idx))
    rows = staticmethod(lambda t: t.T.contiguous())
    searchsorted = staticmethod(lambda s, v: torch.searchsorted(s, torch.tensor(v, device=s.device), right=True))

    @staticmethod
    def zeros(shape, like):
        return torch.zeros(shape, dtype=torch.uint8, device=like.device)

    @staticmethod
    def const(values, like):
        return torch.tensor(values, dtype=torch.float64, device=like.device)

    @staticmethod
    def repeat(lengths):
        total = int(lengths.sum())
        return torch.repeat_interleave(torch.arange(len(lengths), device=lengths.device), lengths, output_size=total)

    @staticmethod
    def arange_like(t):
        return torch.arange(t.shape[0], device=t.device)

    @staticmethod
    def scatter_max(flat_out, index, values):
        flat_out.scatter_reduce_(0, index, values, reduce="amax")


class _NumpyOps:
    """The same operations on numpy arrays (CPU, small batches)."""

    f64 = staticmethod(lambda a: a.astype(np.float64))
    i64 = staticmethod(lambda a: a.astype(np.int64))
    u8 = staticmethod(lambda a: a.astype(np.uint8))
    abs, ceil, floor, cumsum = staticmethod(np.abs), staticmethod(np.ceil), staticmethod(np.floor), staticmethod(np.cumsum)
    maximum, minimum, clip, where = (staticmethod(f) for f in (np.maximum, np.minimum, np.clip, np.where))
    cat = staticmethod(lambda arrays: np.concatenate(arrays, axis=-1))
    take = staticmethod(lambda a, idx: np.take(a, idx, axis=0))
    take_cols = staticmethod(lambda a, idx: np.take(a, idx, axis=1))
    rows = staticmethod(lambda a: np.ascontiguousarray(a.T))
    searchsorted = staticmethod(lambda s, v: np.searchsorted(s, v, side="right"))

    @staticmethod
    def zeros(shape, like):
        return np.zeros(shape, dtype=np.uint8)

    @staticmethod
    def const(values, like):
        return np.asarray(values, dtype=np.float64)

    @staticmethod
    def repeat(lengths):
        return np.repeat(np.arange(len(lengths)), lengths)

    @staticmethod
    def arange_like(a):
        return np.arange(a.shape[0])

    @staticmethod
    def scatter_max(flat_out, index, values):
        np.maximum.at(flat_out, index, values)


_TORCH, _NUMPY = _TorchOps(), _NumpyOps()
