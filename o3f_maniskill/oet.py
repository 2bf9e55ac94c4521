"""Batched voxelisation of oriented boxes into the object encoding tensor (OET, paper IV-B, V).

A voxel's value is the largest code among the boxes that contain its centre (in the box's own
frame, boundary inclusive), 0 (air) where none does. Boxes with code 0 are ignored; boxes partly
or wholly outside the grid are clipped.

How: every box gets a tight region: the voxel columns under its world-frame bounds, and in each
column exactly the run of voxels where the column's vertical line is inside the box (the box is
convex: three slabs, solved for z, in float64). The slab bounds are affine in the column index,
so per box row they are two numbers and a slope, and each column adds only its offset along the
row (no per-column gather of box data, no integer division). All runs of all boxes of all envs
are laid out in one flat ragged list (no padding to the largest box); boxes sorted by code make
that list grouped by code, so plain writes of each code's voxels in ascending order leave the
highest code where boxes overlap (no scatter-max). No Python loop over envs or boxes. The
algorithm is written once against a few dozen array operations and runs on torch (CUDA) or numpy.

On CPU the default is a compiled kernel (_oet_kernel.c, built at install): the same per-column
runs, one box at a time with max-writes, so it touches only the boxes' columns and voxels and
allocates nothing (its caller makes float64 copies of the boxes and the zeroed output). The
array algorithm costs a few dozen array operations a call (their fixed overhead dominates at one
env) and passes over int64 voxel indices (at many envs); benchmarks/oet_throughput.py times every
back end side by side. All give the same voxels (tested: brute force and recorded grids).
"""

from __future__ import annotations

import functools
import math
import os
from dataclasses import dataclass
from enum import IntEnum
from typing import Sequence

import numpy as np
import torch

from o3f_maniskill.shared_tensors import shared_constant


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
# Back end for CPU tensors: "c" (the compiled kernel, _oet_kernel.c: per box, only its columns and
# voxels, no intermediate arrays), "numpy" or "torch" (the array algorithm below; numpy's lower
# per-operation overhead beats eager torch on CPU). CUDA always uses torch. The environment
# variable O3F_OET_CPU sets it per process (e.g. numpy where no C compiler built the kernel).
CPU_BACKENDS = ("c", "numpy", "torch")
CPU_ARRAYS = os.environ.get("O3F_OET_CPU", "c")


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

    @functools.cached_property  # (read on every call of voxelize: computing it was ~2 us of a one-env grid's ~50)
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


def _check_codes(low: int, high: int) -> None:
    """The codes' range, read with the sizes (_voxelize): no host read of its own on CUDA."""
    if high >= NUM_CODES or low < 0:
        raise ValueError(f"voxelize: codes must be in 0..{NUM_CODES - 1}, got {low}..{high}")


def voxelize(centers: torch.Tensor, quats: torch.Tensor, half_sizes: torch.Tensor, codes: torch.Tensor,
             grid: OETGrid, cpu_backend: str | None = None) -> torch.Tensor:
    """Oriented boxes -> (B, X, Y, Z) uint8 OET.

    centers (B, N, 3), quats (B, N, 4) wxyz, half_sizes (B, N, 3), codes (B, N) integer (0 = skip).
    cpu_backend: one of CPU_BACKENDS for CPU tensors (default CPU_ARRAYS); CUDA tensors use torch.
    Any two back ends give the same voxels (tests/test_oet.py).
    """
    backend = CPU_ARRAYS if cpu_backend is None else cpu_backend
    if backend not in CPU_BACKENDS:
        raise ValueError(f"voxelize: cpu_backend={backend!r} (or O3F_OET_CPU); allowed: {', '.join(CPU_BACKENDS)}")
    _check_inputs(centers, quats, half_sizes, codes)
    if centers.device.type != "cpu" or backend == "torch":
        return _voxelize(_TORCH, centers, quats, half_sizes, codes, grid)
    if backend == "c":
        return torch.from_numpy(_voxelize_c(centers, quats, half_sizes, codes, grid))
    arrays = [t.detach().numpy() for t in (centers, quats, half_sizes, codes)]  # the same algorithm on numpy
    return torch.from_numpy(_voxelize(_NUMPY, *arrays, grid))


def crop(oet: torch.Tensor, grid: OETGrid, centres: torch.Tensor, size) -> torch.Tensor:
    """(B, 1, X, Y, Z) OETs -> (B, 1, sx, sy, sz): the window of `size` voxels (odd, per axis) around
    the voxel that contains each env's `centres` (B, 3) (world; a centre off the grid clamps to its
    edge voxel), AIR where the window leaves the grid. Voxel (i, j, k) of the window is voxel
    (c + i - sx // 2, ...) of the grid, c the centre's voxel: one gather, no Python loop over envs."""
    size = tuple(int(s) for s in size)
    if len(size) != 3 or any(s < 1 or s % 2 == 0 for s in size):
        raise ValueError(f"crop size={list(size)}: three odd voxel counts (x, y, z), e.g. [7, 7, 7]")
    b, dims = oet.shape[0], grid.shape
    lower = torch.tensor(grid.lower, device=centres.device, dtype=centres.dtype)
    limit = torch.tensor(dims, device=centres.device) - 1
    centre = torch.minimum(torch.floor((centres - lower) / grid.voxel_size).long().clamp(min=0), limit)  # (B, 3)
    axes = [centre[:, a:a + 1] + torch.arange(s, device=centres.device) - s // 2 for a, s in enumerate(size)]  # (B, s)
    inside = [(ix >= 0) & (ix < n) for ix, n in zip(axes, dims)]
    ix, iy, iz = (ax.clamp(0, n - 1) for ax, n in zip(axes, dims))
    rows = torch.arange(b, device=oet.device)[:, None, None, None]
    window = oet[rows, 0, ix[:, :, None, None], iy[:, None, :, None], iz[:, None, None, :]]  # (B, sx, sy, sz)
    keep = inside[0][:, :, None, None] & inside[1][:, None, :, None] & inside[2][:, None, None, :]
    return torch.where(keep, window, torch.zeros((), dtype=oet.dtype, device=oet.device))[:, None]


C_KERNEL_ABI = 1  # _oet_kernel.c's oet_kernel_abi(): the argument list below


@functools.lru_cache(maxsize=1)
def _c_kernel():
    """The compiled kernel's entry point. Its arrays go as raw pointers (ctypes' checked array types cost
    ~40 us a call, a quarter of a one-env grid): _voxelize_c makes them C-contiguous of the right dtypes.
    The library is found where setuptools built it (as an extension module's file), not imported."""
    import ctypes
    import importlib.util

    spec = importlib.util.find_spec("o3f_maniskill._oet_kernel")
    if spec is None or spec.origin is None:
        raise ImportError("voxelize: the OET's C kernel (o3f_maniskill/_oet_kernel.c) is not built; reinstall "
                          "where a C compiler is (pip install -e .), or run with O3F_OET_CPU=numpy")
    lib = ctypes.CDLL(spec.origin)
    lib.oet_kernel_abi.restype = ctypes.c_int64
    if lib.oet_kernel_abi() != C_KERNEL_ABI:
        raise ImportError(f"voxelize: {spec.origin} was built from another version of _oet_kernel.c (argument "
                          f"list {lib.oet_kernel_abi()}, this oet.py needs {C_KERNEL_ABI}): reinstall (pip install -e .)")
    fn = lib.oet_voxelize
    ptr, f64, i64 = ctypes.c_void_p, ctypes.c_double, ctypes.c_int64
    fn.argtypes = [ptr, ptr, ptr, ptr, i64, i64, f64, f64, f64, f64, i64, i64, i64, f64, i64, ptr]
    fn.restype = i64
    return fn


def _voxelize_c(centers, quats, half_sizes, codes, grid: OETGrid) -> np.ndarray:
    """The C kernel on CPU tensors: float64 copies of the boxes (what the array back ends compute in), one call."""
    f64 = lambda t: np.ascontiguousarray(t.detach().numpy(), dtype=np.float64)  # noqa: E731
    c, q, h = f64(centers), f64(quats), f64(half_sizes)
    k = np.ascontiguousarray(codes.detach().numpy(), dtype=np.int64)
    b, n = k.shape
    shape = grid.shape
    out = np.zeros((b, *shape), dtype=np.uint8)
    bad = _c_kernel()(c.ctypes.data, q.ctypes.data, h.ctypes.data, k.ctypes.data, b, n, *grid.lower, grid.voxel_size,
                      *shape, BOUNDARY_TOLERANCE, NUM_CODES, out.ctypes.data)
    if bad >= 0:
        _check_codes(int(k.min()), int(k.max()))
    if bad <= -2:
        env, box = divmod(-2 - int(bad), n)
        raise ValueError(f"voxelize: box {box} of env {env} (code {int(k[env, box])}) has a non-finite centre, "
                         f"quaternion or size, or a zero quaternion: centre {c[env, box].tolist()}, quat {q[env, box].tolist()}, "
                         f"half size {h[env, box].tolist()}")
    return out


def _voxelize(xp, centers, quats, half_sizes, codes, grid: OETGrid):
    b, n = codes.shape
    out = xp.zeros((b, *grid.shape), like=centers)
    if b == 0 or n == 0:
        return out
    boxes, env_rows, env_columns = _boxes(xp, centers, quats, half_sizes, codes, grid)
    # The sizes every ragged step needs, known up front (with the codes' range, checked before any
    # write): on CUDA one host read instead of one a step.
    num_rows, num_columns, low, high = xp.ints(env_rows.sum(), env_columns.sum(), codes.min(), codes.max())
    _check_codes(low, high)
    if num_columns <= MAX_COLUMNS_PER_CHUNK:
        _fill(xp, out, boxes, num_rows, num_columns)
        return out
    # Split over envs only when one pass would hold too many columns (memory bound).
    rows_to, columns_to = np.cumsum(env_rows.tolist()), np.cumsum(env_columns.tolist())  # per env, on the host
    start = 0
    while start < b:
        base_rows, base = (rows_to[start - 1], columns_to[start - 1]) if start > 0 else (0, 0)
        stop = max(int(np.searchsorted(columns_to, base + MAX_COLUMNS_PER_CHUNK, side="right")), start + 1)
        chunk = xp.nonzero((boxes["env"] >= start) & (boxes["env"] < stop))
        _fill(xp, out, {k: xp.take(v, chunk) for k, v in boxes.items()}, int(rows_to[stop - 1] - base_rows),
              int(columns_to[stop - 1] - base))
        start = stop
    return out


def _boxes(xp, centers, quats, half_sizes, codes, grid: OETGrid) -> tuple[dict, object, object]:
    """Per box, in voxel index units, what the row and column passes need; float64, so the slab
    bounds agree with the definition to ~1e-15 m rather than float32's ~1e-7 m.

    For box axis a_k (world) and the voxel column (i, j), the box-frame coordinate along the
    column's vertical line at height index kz is  s_k + (z - c_z) a_kz,  s_k = s0_k + i gx_k + j gy_k,
    z = lower_z + (kz + 0.5) v. The line is inside slab k where |s_k + (z - c_z) a_kz| <= h_k, i.e.

        kz in [m_k - r_k, m_k + r_k],  m_k = off - s_k / (a_kz v),  r_k = |h_k / (a_kz v)|,
        off = (c_z - lower_z) / v - 0.5.

    m_k is affine in the column: with i = i0 + di, j = j0 + dj (i0, j0 the box's first column),
    m_k = m0_k + di bi_k + dj bj_k. So a box row (fixed di) needs m0 + di bi (3 numbers, +- r)
    and bj, and each column of it only dj: no per-column gather of box data.
    Boxes that touch no voxel, or have code 0, get no columns (kept, so that no step waits for a
    count); all are sorted by code.
    -> (per box: its env, code, first column, column counts and slab terms; rows and columns per env).
    """
    b, n = codes.shape
    centers, half = xp.f64(centers).reshape(-1, 3), xp.f64(half_sizes).reshape(-1, 3) + BOUNDARY_TOLERANCE
    rot = _rotation_matrices(xp, xp.f64(quats).reshape(-1, 4))  # rot[:, r, k]: world axis r of box axis k
    extent = (xp.abs(rot) @ half[..., None])[..., 0]  # world AABB half extents
    lower = xp.const(grid.lower, like=centers)
    v = grid.voxel_size
    # voxel indices whose centres lower + (i + 0.5) v lie in the bounds
    dims = xp.const(grid.shape, like=centers)
    first = xp.minimum(xp.maximum(xp.ceil((centers - extent - lower) / v - 0.5), 0.0), dims)
    last = xp.maximum(xp.minimum(xp.floor((centers + extent - lower) / v - 0.5), dims - 1), -1.0)
    count = xp.i64(xp.maximum(last - first + 1, 0.0))
    codes = xp.i64(codes).reshape(-1)
    nonempty = (count[:, 0] > 0) & (count[:, 1] > 0) & (count[:, 2] > 0) & (codes != 0)
    count = xp.where(nonempty[:, None], count, 0)
    env_rows = count[:, 0].reshape(b, n).sum(-1)
    env_columns = (count[:, 0] * count[:, 1]).reshape(b, n).sum(-1)
    keep = xp.argsort(codes)  # ascending codes: the voxels come grouped by code
    centers, rot, half, first, count = (xp.take(t, keep) for t in (centers, rot, half, first, count))
    az = rot[:, 2, :]
    # A box axis level with the table makes a slab the vertical line is wholly in or out of:
    # a tiny az turns that into an interval of +-1e12 voxels (in) or one far off the grid (out).
    az = xp.where(xp.abs(az) < 1e-9, 1e-12, az)
    neg_inv = -1.0 / (az * v)
    d0 = lower[:2] + (first[:, :2] + 0.5) * v - centers[:, :2]  # the first column relative to the centre
    s0 = d0[:, 0:1] * rot[:, 0, :] + d0[:, 1:2] * rot[:, 1, :]
    m0 = s0 * neg_inv + ((centers[:, 2:3] - grid.lower[2]) / v - 0.5)
    return dict(env=keep // n, code=xp.take(codes, keep), first=xp.i64(first[:, :2]), count=count[:, :2],
                m0=m0, r=xp.abs(half * neg_inv), bi=v * rot[:, 0, :] * neg_inv,
                bj=v * rot[:, 1, :] * neg_inv), env_rows, env_columns


def _fill(xp, out, box: dict, num_rows: int, num_columns: int):
    """Write the boxes (as _boxes gives them, or a subset: its box rows and columns) into out."""
    X, Y, Z = out.shape[1:]
    if num_columns == 0:
        return
    # 1. rows: every (box, di), its slab bounds at dj = 0 and their slope along j
    row_box, di = _ragged_arange(xp, box["count"][:, 0], num_rows)
    m = xp.take(box["m0"], row_box) + xp.f64(di)[:, None] * xp.take(box["bi"], row_box)
    r = xp.take(box["r"], row_box)
    rows = xp.rows(xp.cat([m - r, m + r, xp.take(box["bj"], row_box)]))  # (9, R)
    count_y = xp.take(box["count"][:, 1], row_box)
    first = xp.take(box["first"], row_box)
    row_base = ((xp.take(box["env"], row_box) * X + first[:, 0] + di) * Y + first[:, 1]) * Z
    # 2. columns: the z-run where the vertical line is inside all three slabs (one interval: convex)
    cols = xp.repeat(rows, count_y, 1, num_columns)
    dj = _positions(xp, count_y, num_columns)
    djf = xp.f64(dj)
    t0, t1, t2 = djf * cols[6], djf * cols[7], djf * cols[8]
    lo = xp.maximum(xp.maximum(cols[0] + t0, cols[1] + t1), cols[2] + t2)
    hi = xp.minimum(xp.minimum(cols[3] + t0, cols[4] + t1), cols[5] + t2)
    k0 = xp.i64(xp.clip(xp.ceil(lo), 0, Z))
    run = xp.maximum(xp.i64(xp.clip(xp.floor(hi), -1, Z - 1)) - k0 + 1, 0)
    # 3. voxels: the runs laid out flat; the highest code wins, so each code's voxels are written
    # after the lower codes' (one value a group: repeats inside a group are harmless)
    col_code = xp.repeat(xp.take(box["code"], row_box), count_y, 0, num_columns)
    ends = xp.cumsum(xp.code_counts(col_code, run)).tolist()  # each code's last voxel + 1 (the host's one wait)
    col_start = xp.repeat(row_base, count_y, 0, num_columns) + dj * Z + k0 - (xp.cumsum(run) - run)
    index = xp.repeat(col_start, run, 0, ends[-1]) + xp.arange(ends[-1], like=run)
    flat = out.reshape(-1)
    for code in range(1, NUM_CODES):
        if ends[code] > ends[code - 1]:
            flat[index[ends[code - 1]:ends[code]]] = code


def _positions(xp, lengths, total: int):
    """For lengths (K,) summing to `total`: each of those elements' position within its owner."""
    return xp.arange(total, like=lengths) - xp.repeat(xp.cumsum(lengths) - lengths, lengths, 0, total)


def _ragged_arange(xp, lengths, total: int):
    """For lengths (K,) summing to `total`: (owner (total,), position within owner (total,))."""
    owner = xp.repeat(xp.arange(lengths.shape[0], like=lengths), lengths, 0, total)
    return owner, _positions(xp, lengths, total)


def _rotation_matrices(xp, quats):
    """(K, 4) wxyz, any norm -> (K, 3, 3): one outer product and one matmul (few small ops matter:
    at small batches the voxeliser is bound by per-operation overhead)."""
    outer = (quats[:, :, None] * quats[:, None, :]).reshape(-1, 16)
    m = xp.const(_QUAT_TO_MATRIX, like=quats)
    norm2 = outer[:, 0] + outer[:, 5] + outer[:, 10] + outer[:, 15]
    return (outer @ m / norm2[:, None]).reshape(-1, 3, 3)


def _quat_to_matrix_map() -> tuple:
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
    return tuple(tuple(row) for row in m)  # a tuple: the device constants' cache key


_QUAT_TO_MATRIX = _quat_to_matrix_map()


class _TorchOps:
    """The array operations the voxeliser uses, on torch tensors (any device)."""

    f64 = staticmethod(lambda t: t.double())
    i64 = staticmethod(lambda t: t.long())
    abs, ceil, floor = staticmethod(torch.abs), staticmethod(torch.ceil), staticmethod(torch.floor)
    cumsum = staticmethod(lambda t: torch.cumsum(t, 0))
    maximum = staticmethod(lambda a, b: torch.clamp(a, min=b) if not isinstance(b, torch.Tensor) else torch.maximum(a, b))
    minimum = staticmethod(lambda a, b: torch.clamp(a, max=b) if not isinstance(b, torch.Tensor) else torch.minimum(a, b))
    clip = staticmethod(lambda t, lo, hi: t.clamp(lo, hi))
    where = staticmethod(lambda c, a, b: torch.where(c, a, b))
    cat = staticmethod(lambda ts: torch.cat(ts, dim=-1))
    take = staticmethod(lambda t, idx: t.index_select(0, idx))
    rows = staticmethod(lambda t: t.T.contiguous())
    nonzero = staticmethod(lambda mask: torch.nonzero(mask).flatten())
    argsort = staticmethod(lambda t: torch.argsort(t, stable=True))
    # the output size given: CUDA need not wait for the counts' sum
    repeat = staticmethod(lambda t, counts, axis, total: torch.repeat_interleave(t, counts, dim=axis, output_size=total))
    # a scatter-add over the codes (bincount would wait for the codes' max)
    code_counts = staticmethod(lambda codes, n: torch.zeros(NUM_CODES, dtype=n.dtype, device=n.device).index_add_(0, codes, n))
    ints = staticmethod(lambda *ts: torch.stack([t.long() for t in ts]).tolist())  # one transfer to the host

    @staticmethod
    def zeros(shape, like):
        return torch.zeros(shape, dtype=torch.uint8, device=like.device)

    @staticmethod
    def const(values, like):
        return _torch_const(values, like.device)

    @staticmethod
    def arange(n, like):
        return torch.arange(n, device=like.device)


class _NumpyOps:
    """The same operations on numpy arrays (CPU, small batches)."""

    f64 = staticmethod(lambda a: a.astype(np.float64))
    i64 = staticmethod(lambda a: a.astype(np.int64))
    abs, ceil, floor, cumsum = staticmethod(np.abs), staticmethod(np.ceil), staticmethod(np.floor), staticmethod(np.cumsum)
    maximum, minimum, clip, where = (staticmethod(f) for f in (np.maximum, np.minimum, np.clip, np.where))
    cat = staticmethod(lambda arrays: np.concatenate(arrays, axis=-1))
    take = staticmethod(lambda a, idx: np.take(a, idx, axis=0))
    rows = staticmethod(lambda a: np.ascontiguousarray(a.T))
    nonzero = staticmethod(np.flatnonzero)
    argsort = staticmethod(lambda a: np.argsort(a, kind="stable"))
    repeat = staticmethod(lambda a, counts, axis, total: np.repeat(a, counts, axis=axis))
    code_counts = staticmethod(lambda codes, n: np.bincount(codes, weights=n, minlength=NUM_CODES).astype(np.int64))
    ints = staticmethod(lambda *arrays: [int(a) for a in arrays])

    @staticmethod
    def zeros(shape, like):
        return np.zeros(shape, dtype=np.uint8)

    @staticmethod
    def const(values, like):
        return _numpy_const(values)

    @staticmethod
    def arange(n, like):
        return np.arange(n)


@shared_constant
def _torch_const(values: tuple, device: torch.device) -> torch.Tensor:
    """The grid's and the rotation map's constants (tuples, the cache key), copied to a device once
    (on CUDA each copy of host values would make the host wait). Shared by every call: never
    modify one in place (the numpy ones are locked; torch has no such flag)."""
    return torch.tensor(values, dtype=torch.float64, device=device)


@functools.lru_cache(maxsize=64)
def _numpy_const(values: tuple) -> np.ndarray:
    a = np.asarray(values, dtype=np.float64)
    a.flags.writeable = False
    return a


_TORCH, _NUMPY = _TorchOps(), _NumpyOps()
