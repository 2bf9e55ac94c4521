"""Free goals (o3f_maniskill/free_goals.py): hand-computed projections and a brute-force check of
the batched occupancy test."""

import math

import pytest
import torch

from o3f_maniskill.free_goals import FreeGoals
from o3f_maniskill.options import OptionSpace

H = 0.025  # cube half size
R = H * math.sqrt(2)  # its bounding circle
GOALS = FreeGoals(clearance=0.01, target_clearance=0.03, spacing=0.01)
SPACE = OptionSpace.above_table((-0.1, 0.0), (0.5, 0.7), 0.34, free_goals=GOALS)


def scene(centers, active=None, target_index=0, goal=(0.0, 0.0, 0.2)):
    centers = torch.tensor(centers, dtype=torch.float32)
    if centers.dim() == 2:
        centers = centers[None]
    b, n = centers.shape[:2]
    return dict(object_centers=centers,
                object_half_sizes=torch.full((b, n, 3), H),
                object_active=torch.ones((b, n), dtype=torch.bool) if active is None else torch.tensor(active),
                target_index=torch.full((b,), target_index),
                task_goal=torch.tensor([goal] * b))


def test_a_free_goal_and_a_goal_on_top_of_another_object_are_kept_exactly():
    obs = scene([[0.0, 0.0, H], [0.1, 0.1, H], [-0.2, 0.0, H]])
    # select cube 2, send it to an empty spot: unchanged
    opt = SPACE.map(torch.tensor([[-0.2, 0.0, H, -0.2, 0.25, H]]), obs)
    assert opt.object_index.item() == 2 and torch.allclose(opt.goal, torch.tensor([[-0.2, 0.25, H]]))
    # on top of cube 1 (its top + a half size): the boxes touch, they do not overlap
    opt = SPACE.map(torch.tensor([[-0.2, 0.0, H, 0.1, 0.1, 3 * H + 1e-4]]), obs)
    assert torch.allclose(opt.goal, torch.tensor([[0.1, 0.1, 3 * H + 1e-4]]))


def test_a_goal_inside_another_object_moves_to_the_nearest_free_grid_point():
    # target at the origin, far away; cube 1 at (0.1, 0.1); cube 2 is sent into cube 1
    obs = scene([[-0.3, -0.3, H], [0.1, 0.1, H], [-0.2, 0.0, H]])
    opt = SPACE.map(torch.tensor([[-0.2, 0.0, H, 0.1, 0.1, H]]), obs)
    # free needs a centre distance >= 2 R + 0.01 = 0.0807 m from cube 1; the answer is the nearest
    # 1 cm grid point (the grid passes through (0.1, 0.1)) that far away, found here by enumeration
    d = (opt.goal[0, :2] - torch.tensor([0.1, 0.1])).norm().item()
    assert 2 * R + 0.01 <= d
    best = min(math.hypot(i * 0.01, j * 0.01) for i in range(-12, 13) for j in range(-12, 13)
               if math.hypot(i * 0.01, j * 0.01) >= 2 * R + 0.01)
    assert d == pytest.approx(best, abs=1e-6)
    assert opt.goal[0, 2].item() == pytest.approx(H)  # the requested height kept


def test_the_target_column_is_kept_clear_at_any_height_but_the_target_itself_is_not_moved():
    obs = scene([[0.0, 0.0, H], [0.2, 0.2, H]], target_index=0, goal=(0.0, 0.0, 0.135))
    # cube 1 sent 0.3 m above the target: no box overlap, but in its column
    opt = SPACE.map(torch.tensor([[0.2, 0.2, H, 0.0, 0.0, 0.3]]), obs)
    assert (opt.goal[0, :2].norm().item() >= 2 * R + 0.03 - 1e-6) and opt.goal[0, 2].item() == pytest.approx(0.3)
    # the target chosen: the task's goal, untouched by the projection
    opt = SPACE.map(torch.tensor([[0.0, 0.0, H, 0.2, 0.2, H]]), obs)
    assert opt.is_task.item() and torch.allclose(opt.goal, torch.tensor([[0.0, 0.0, 0.135]]))


def test_inactive_slots_occupy_nothing_and_the_footprint_stays_in_the_box():
    # an inactive slot where the goal is: kept; a goal in the box's corner under a cube: moved inward
    obs = scene([[-0.3, -0.3, H], [0.1, 0.1, H], [0.0, 0.2, H]], active=[[True, False, True]])
    opt = SPACE.map(torch.tensor([[0.0, 0.2, H, 0.1, 0.1, H]]), obs)
    assert torch.allclose(opt.goal, torch.tensor([[0.1, 0.1, H]]))
    corner = torch.tensor([0.15, 0.35])  # the box's upper xy corner
    obs = scene([[-0.3, -0.3, H], [0.14, 0.34, H], [0.0, 0.2, H]])
    opt = SPACE.map(torch.tensor([[0.0, 0.2, H, 0.15, 0.35, H]]), obs)
    assert (opt.goal[0, :2] <= corner - R + 1e-6).all()
    assert (opt.goal[0, :2] - torch.tensor([0.14, 0.34])).norm().item() >= 2 * R + 0.01 - 1e-6


def test_a_full_table_keeps_the_requested_goal_and_says_so():
    goals = FreeGoals(clearance=10.0, target_clearance=0.0, spacing=0.05)  # everything is "near" cube 1
    obs = scene([[-0.3, -0.3, H], [0.1, 0.1, H]])
    goal = torch.tensor([[0.0, 0.0, H]])
    moved, none = goals.project(goal, torch.tensor([0]), obs, SPACE.lower, SPACE.upper)
    assert none.tolist() == [True] and torch.equal(moved, goal)


def test_batched_occupancy_matches_a_loop_over_envs_points_and_objects():
    g = torch.Generator().manual_seed(0)
    b, n, k = 4, 6, 50
    centers = torch.rand((b, n, 3), generator=g) * torch.tensor([0.4, 0.4, 0.1]) - torch.tensor([0.2, 0.2, 0.0])
    half = 0.01 + 0.03 * torch.rand((b, n, 3), generator=g)
    active = torch.rand((b, n), generator=g) < 0.8
    obs = dict(object_centers=centers, object_half_sizes=half, object_active=active,
               target_index=torch.tensor([0, 2, -1, 5]))
    index = torch.tensor([1, 2, 3, 0])
    points = torch.rand((b, k, 3), generator=g) * torch.tensor([0.4, 0.4, 0.1]) - torch.tensor([0.2, 0.2, 0.0])
    got = GOALS.occupied(points, index, obs)
    for e in range(b):
        i = index[e].item()
        r_i, h_i = math.hypot(half[e, i, 0], half[e, i, 1]), half[e, i, 2].item()
        for p in range(k):
            hit = False
            for j in range(n):
                if j == i or not active[e, j]:
                    continue
                r_j, h_j = math.hypot(half[e, j, 0], half[e, j, 1]), half[e, j, 2].item()
                dxy = math.hypot(points[e, p, 0] - centers[e, j, 0], points[e, p, 1] - centers[e, j, 1])
                dz = abs(points[e, p, 2] - centers[e, j, 2])
                hit |= bool(dxy < r_i + r_j + GOALS.clearance and dz < h_i + h_j)
                hit |= bool(j == obs["target_index"][e].item() and dxy < r_i + r_j + GOALS.target_clearance)
            assert got[e, p].item() == hit, (e, p)


@pytest.mark.parametrize("cfg,match", [(dict(enabled=True, clearance=-0.1, target_clearance=0.0, spacing=0.01), "clearance=-0.1"),
                                       (dict(enabled=True, clearance=0.0, target_clearance=0.0, spacing=0.0), "spacing=0.0"),
                                       (dict(enabled=True, clearence=0.0, target_clearance=0.0, spacing=0.01), "clearence")])
def test_bad_free_goal_settings_raise_clear_errors(cfg, match):
    with pytest.raises(ValueError, match=match):
        FreeGoals.from_config(cfg)


def test_disabled_or_absent_free_goals_are_the_papers_option_space():
    assert FreeGoals.from_config(None) is None and FreeGoals.from_config(dict(enabled=False)) is None
