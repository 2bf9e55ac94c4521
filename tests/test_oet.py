"""The OET voxeliser against a brute-force reference: every voxel centre against every box."""

import math

import pytest
import torch

from o3f_maniskill.oet import BOUNDARY_TOLERANCE, Code, OETGrid, voxelize

TABLE = OETGrid.above_table((-0.1, 0.0), (0.50, 0.70), 0.34, 0.02)


@pytest.fixture(autouse=True, params=["c", "torch", "numpy"])
def implementation(request, monkeypatch):
    """Every test runs on each CPU back end: the C kernel (the default), and the array algorithm on
    numpy and on torch (which CUDA uses)."""
    import o3f_maniskill.oet as oet

    monkeypatch.setattr(oet, "CPU_ARRAYS", request.param)
    return request.param


def brute_force(centers, quats, half_sizes, codes, grid):
    """For each env, voxel and box: is the voxel centre inside the box (box frame)? max code wins.
    Evaluated in float64, so that only a centre within ~1e-15 m of a face could be in doubt."""
    from mani_skill.utils.geometry.rotation_conversions import quaternion_to_matrix

    centers, quats, half_sizes = centers.double(), quats.double(), half_sizes.double()
    vc = grid.centers(dtype=torch.float64).reshape(-1, 3)  # (V, 3)
    out = torch.zeros((centers.shape[0], vc.shape[0]), dtype=torch.uint8)
    for e in range(centers.shape[0]):
        for i in range(centers.shape[1]):
            if codes[e, i] == 0:
                continue
            r = quaternion_to_matrix(quats[e, i])
            local = (vc - centers[e, i]) @ r  # rows: R^T (c - p)
            inside = (local.abs() <= half_sizes[e, i] + BOUNDARY_TOLERANCE).all(dim=1)
            out[e] = torch.where(inside, torch.maximum(out[e], codes[e, i].to(torch.uint8)), out[e])
    return out.view(centers.shape[0], *grid.shape)


def random_boxes(b, n, seed, lower, upper, max_half=0.08):
    g = torch.Generator().manual_seed(seed)
    lo, hi = torch.tensor(lower), torch.tensor(upper)
    span = hi - lo
    # centres over a region larger than the grid: some boxes partly or wholly outside it
    centers = lo - 0.1 * span + torch.rand((b, n, 3), generator=g) * 1.2 * span
    quats = torch.randn((b, n, 4), generator=g)
    quats = quats / quats.norm(dim=-1, keepdim=True)
    half = 0.005 + torch.rand((b, n, 3), generator=g) * max_half
    codes = torch.randint(0, len(Code), (b, n), generator=g)
    return centers, quats, half, codes


@pytest.mark.parametrize("voxel", [0.01, 0.02])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_matches_brute_force_on_random_rotated_overlapping_boxes(voxel, seed):
    grid = OETGrid.above_table((-0.1, 0.0), (0.50, 0.70), 0.34, voxel)
    boxes = random_boxes(3, 12, seed, grid.lower, grid.upper)
    got = voxelize(*boxes, grid)
    assert got.dtype == torch.uint8 and got.shape == (3, *grid.shape)
    want = brute_force(*boxes, grid)
    assert torch.equal(got, want)
    assert (got > 0).any() and len(got.unique()) > 3  # the case is not trivially empty


def test_grid_shapes_match_the_authors_and_the_paper():
    assert OETGrid.above_table((0, 0), (0.50, 0.70), 0.34, 0.02).shape == (25, 35, 17)
    assert OETGrid.above_table((0, 0), (0.50, 0.70), 0.34, 0.01).shape == (50, 70, 34)
    g = OETGrid((0, 0, 0), (0.1, 0.2, 0.3), 0.1)
    c = g.centers()
    assert c.shape == (1, 2, 3, 3) and torch.allclose(c[0, 1, 2], torch.tensor([0.05, 0.15, 0.25]))


def test_axis_aligned_cube_fills_exactly_its_voxels():
    grid = OETGrid((0, 0, 0), (0.1, 0.1, 0.1), 0.01)
    centers = torch.tensor([[[0.05, 0.05, 0.05]]])
    quat = torch.tensor([[[1.0, 0, 0, 0]]])
    half = torch.full((1, 1, 3), 0.02)  # faces at 0.03 and 0.07: voxel centres 0.035..0.065 inside
    out = voxelize(centers, quat, half, torch.tensor([[Code.OTHER_OBJECT]]), grid)
    assert out.sum() == 4**3 * Code.OTHER_OBJECT
    assert out[0, 3:7, 3:7, 3:7].eq(Code.OTHER_OBJECT).all()


def test_rotation_is_respected():
    grid = OETGrid((-0.1, -0.1, -0.1), (0.1, 0.1, 0.1), 0.005)
    half = torch.tensor([[[0.08, 0.01, 0.01]]])  # a long thin bar along x
    centers = torch.zeros((1, 1, 3))
    yaw = math.pi / 2
    quat = torch.tensor([[[math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)]]])  # bar now along y
    out = voxelize(centers, quat, half, torch.tensor([[Code.ARM]]), grid)[0]
    occ = out.nonzero().float() * 0.005 - 0.1 + 0.0025
    assert occ[:, 1].abs().max() > 0.07 and occ[:, 0].abs().max() < 0.011


def test_higher_code_wins_where_boxes_overlap_and_code_zero_is_ignored():
    grid = OETGrid((0, 0, 0), (0.1, 0.1, 0.1), 0.01)
    centers = torch.tensor([[[0.05, 0.05, 0.05], [0.05, 0.05, 0.05], [0.02, 0.02, 0.02]]])
    quats = torch.tensor([[[1.0, 0, 0, 0]] * 3])
    half = torch.tensor([[[0.03] * 3, [0.01] * 3, [0.05] * 3]])
    codes = torch.tensor([[Code.OPTION_OBJECT, Code.OTHER_OBJECT, Code.AIR]])
    out = voxelize(centers, quats, half, codes, grid)[0]
    assert out[5, 5, 5] == Code.OTHER_OBJECT and out[3, 3, 3] == Code.OPTION_OBJECT and out[0, 0, 0] == Code.AIR
    codes = torch.tensor([[Code.OTHER_OBJECT, Code.OPTION_OBJECT, Code.AIR]])
    assert voxelize(centers, quats, half, codes, grid)[0, 5, 5, 5] == Code.OTHER_OBJECT


def test_boxes_outside_the_grid_are_clipped_not_errors():
    grid = OETGrid((0, 0, 0), (0.1, 0.1, 0.1), 0.01)
    centers = torch.tensor([[[5.0, 5.0, 5.0], [0.1, 0.05, 0.05]]])
    quats = torch.tensor([[[1.0, 0, 0, 0]] * 2])
    half = torch.full((1, 2, 3), 0.02)
    out = voxelize(centers, quats, half, torch.tensor([[Code.TABLE, Code.TABLE]]), grid)[0]
    assert out[8:, 3:7, 3:7].eq(Code.TABLE).all() and out[:8].eq(0).all()


def test_large_batches_split_into_chunks_give_the_same_grid(monkeypatch, implementation):
    import o3f_maniskill.oet as oet

    if implementation == "c":
        pytest.skip("the C kernel needs no chunks")
    boxes = random_boxes(6, 8, 7, TABLE.lower, TABLE.upper)
    whole = voxelize(*boxes, TABLE)
    monkeypatch.setattr(oet, "MAX_COLUMNS_PER_CHUNK", 50)  # several chunks, one env alone too big for one
    assert torch.equal(voxelize(*boxes, TABLE), whole)


def test_bad_shapes_and_codes_are_named():
    c = torch.zeros((2, 3, 3))
    q = torch.zeros((2, 3, 4))
    h = torch.ones((2, 3, 3))
    with pytest.raises(ValueError, match=r"quats must be \(2, 3, 4\)"):
        voxelize(c, q[:, :2], h, torch.zeros((2, 3), dtype=torch.long), TABLE)
    with pytest.raises(ValueError, match="codes must be in 0..6"):
        voxelize(c, q, h, torch.full((2, 3), 9), TABLE)
    with pytest.raises(ValueError, match="voxel_size"):
        OETGrid((0, 0, 0), (1, 1, 1), 0.0)


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_gives_the_same_grid_as_cpu():
    for voxel in (0.01, 0.02):
        grid = OETGrid.above_table((-0.1, 0.0), (0.50, 0.70), 0.34, voxel)
        boxes = random_boxes(16, 20, 3, grid.lower, grid.upper)
        cpu = voxelize(*boxes, grid)
        cuda = voxelize(*(t.cuda() for t in boxes), grid)
        assert torch.equal(cuda.cpu(), cpu)


def test_rotation_matrices_match_maniskill():
    from mani_skill.utils.geometry.rotation_conversions import quaternion_to_matrix

    from o3f_maniskill.oet import _NUMPY, _TORCH, _rotation_matrices

    q = torch.randn(50, 4, dtype=torch.float64)
    want = quaternion_to_matrix(q / q.norm(dim=-1, keepdim=True))
    assert torch.allclose(_rotation_matrices(_TORCH, q), want, atol=1e-12)
    assert torch.allclose(_rotation_matrices(_TORCH, 3.0 * q), want, atol=1e-12)  # any norm
    assert torch.allclose(torch.from_numpy(_rotation_matrices(_NUMPY, q.numpy())), want, atol=1e-12)


@pytest.mark.parametrize("chunk_columns", [None, 50])  # 50: the chunked path, an env at a time or less
def test_recorded_scene_grids_are_reproduced_bit_for_bit(monkeypatch, chunk_columns, implementation):
    """tests/data/oet_recorded.npz: the voxeliser's inputs and outputs on real scenes of all three
    tasks at 1 and 2 cm (2 envs each, after 25 random steps), recorded with the column-gather
    voxeliser this one replaced (o3f_maniskill 2026-12-16): any change to the algorithm must give
    the same grids."""
    import numpy as np
    from pathlib import Path

    import o3f_maniskill.oet as oet

    if chunk_columns is not None:
        if implementation == "c":
            pytest.skip("the C kernel needs no chunks")
        monkeypatch.setattr(oet, "MAX_COLUMNS_PER_CHUNK", chunk_columns)
    data = np.load(Path(__file__).parent / "data" / "oet_recorded.npz", allow_pickle=False)
    cases = sorted({key.split("_")[0] for key in data.files})
    assert len(cases) == 6
    for case in cases:
        get = lambda name: torch.from_numpy(data[f"{case}_{name}"])  # noqa: E731
        grid = OETGrid(tuple(data[f"{case}_lower"]), tuple(data[f"{case}_upper"]), float(data[f"{case}_voxel"]))
        got = voxelize(get("centers"), get("quats"), get("half_sizes"), get("codes"), grid)
        want = get("grid")
        assert want.sum() > 0 and torch.equal(got, want), f"case {case}: {(got != want).sum().item()} voxels differ"


def test_the_c_kernel_names_non_finite_boxes_and_a_missing_build(monkeypatch, implementation):
    import sys

    import o3f_maniskill.oet as oet

    if implementation != "c":
        pytest.skip("the C kernel's own checks")
    c, q, h = torch.full((2, 3, 3), 0.1), torch.tensor([1.0, 0, 0, 0]).repeat(2, 3, 1), torch.full((2, 3, 3), 0.02)
    k = torch.tensor([[6, 6, 6], [6, 0, 6]])
    c[1, 1] = float("nan")  # code 0: skipped, no error
    assert voxelize(c, q, h, k, TABLE).sum() > 0
    c[1, 2, 0] = float("inf")
    with pytest.raises(ValueError, match=r"box 2 of env 1 \(code 6\) has a non-finite"):
        voxelize(c, q, h, k, TABLE)
    with pytest.raises(ValueError, match=r"cpu_backend='fortran' \(or O3F_OET_CPU\); allowed: c, numpy, torch"):
        voxelize(c, q, h, k, TABLE, cpu_backend="fortran")
    oet._c_kernel.cache_clear()
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name.endswith("_oet_kernel") else real(name, *a))
    try:
        with pytest.raises(ImportError, match="C kernel .* is not built"):
            voxelize(c, q, h, k, TABLE)
    finally:
        oet._c_kernel.cache_clear()


def _crop_brute_force(oet, grid, centre, size):
    """The window by loops: voxel (i, j, k) of it is grid voxel c + (i, j, k) - size // 2, c the centre's
    voxel (clamped onto the grid), AIR outside."""
    dims = grid.shape
    c = [min(max(int(math.floor((float(centre[a]) - grid.lower[a]) / grid.voxel_size)), 0), dims[a] - 1) for a in range(3)]
    out = torch.zeros(size, dtype=oet.dtype)
    for i in range(size[0]):
        for j in range(size[1]):
            for k in range(size[2]):
                v = (c[0] + i - size[0] // 2, c[1] + j - size[1] // 2, c[2] + k - size[2] // 2)
                if all(0 <= v[a] < dims[a] for a in range(3)):
                    out[i, j, k] = oet[v]
    return out


@pytest.mark.parametrize("size", [(7, 7, 7), (3, 5, 1)])
def test_crop_matches_brute_force_inside_at_the_edges_and_off_the_grid(size):
    from o3f_maniskill.oet import crop

    grid = OETGrid((-0.1, -0.2, 0.0), (0.1, 0.2, 0.1), 0.02)  # 10 x 20 x 5
    g = torch.Generator().manual_seed(0)
    oets = torch.randint(0, 7, (6, 1, *grid.shape), generator=g, dtype=torch.uint8)
    centres = torch.tensor([[0.001, 0.001, 0.05], [-0.099, 0.199, 0.001], [0.3, -0.5, -0.2],  # inside, a corner, off it
                            [0.05, -0.13, 0.09], [-0.021, 0.001, 0.021], [0.019, 0.039, 0.099]])  # off voxel faces
    windows = crop(oets, grid, centres, size)
    assert windows.shape == (6, 1, *size) and windows.dtype == torch.uint8
    for b in range(6):
        assert torch.equal(windows[b, 0], _crop_brute_force(oets[b, 0], grid, centres[b], size)), b


def test_crop_by_hand_and_bad_sizes_named():
    from o3f_maniskill.oet import crop

    grid = OETGrid((0.0, 0.0, 0.0), (0.1, 0.12, 0.06), 0.02)  # 5 x 6 x 3: voxel (i, j, k) holds 18 i + 3 j + k
    oet = torch.arange(90).reshape(1, 1, 5, 6, 3).to(torch.uint8)
    window = crop(oet, grid, torch.tensor([[0.05, 0.05, 0.03]]), (3, 3, 3))[0, 0]  # centre voxel (2, 2, 1)
    assert window[1, 1, 1] == 18 * 2 + 3 * 2 + 1 and window[0, 0, 0] == 18 + 3 + 0 and window[2, 2, 2] == 18 * 3 + 3 * 3 + 2
    corner = crop(oet, grid, torch.tensor([[0.001, 0.119, 0.0]]), (3, 3, 3))[0, 0]  # voxel (0, 5, 0)
    assert corner[0].eq(0).all() and corner[:, 2].eq(0).all() and corner[:, :, 0].eq(0).all()  # off the grid: air
    assert corner[1, 1, 1] == 3 * 5 and corner[2, 0, 2] == 18 + 3 * 4 + 1
    for bad in ((4, 3, 3), (3, 3), (0, 1, 1)):
        with pytest.raises(ValueError, match=r"crop size=.*three odd voxel counts"):
            crop(oet, grid, torch.zeros(1, 3), bad)
