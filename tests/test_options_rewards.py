"""Option map/beta, the paper's rewards on constructed states, and the processed states."""

import math

import pytest
import torch

from o3f_maniskill.free_goals import FreeGoals
from o3f_maniskill.options import Option, OptionSpace, others_displaced, resting_height, terminated
from o3f_maniskill.rewards import distances, executor_reward, executor_reward_authors, planner_reward
from o3f_maniskill.config import load_o3f_config

W = load_o3f_config()["rewards"]
SPACE = OptionSpace.above_table((-0.1, 0.0), (0.5, 0.7), 0.34)


def scene(centers, active, target_index=0, tcp=(0.0, 0.0, 0.3), goal=(0.0, 0.0, 0.2)):
    centers = torch.tensor(centers, dtype=torch.float32)[None]
    n = centers.shape[1]
    return dict(
        object_centers=centers,
        object_quats=torch.tensor([[1.0, 0, 0, 0]]).expand(1, n, 4),
        object_half_sizes=torch.full((1, n, 3), 0.025),
        object_velocities=torch.zeros((1, n, 3)),
        object_active=torch.tensor([active]),
        target_index=torch.tensor([target_index]),
        task_goal=torch.tensor([goal]),
        tcp_pos=torch.tensor([tcp]),
    )


def test_map_picks_the_nearest_active_object_never_an_inactive_one():
    obs = scene([[0.0, 0.0, 0.025], [0.1, 0.1, 0.025], [0.02, 0.0, 0.025]], [True, True, False])
    # the inactive slot 2 is nearest the select point, yet slot 0 is chosen
    opt = SPACE.map(torch.tensor([[0.02, 0.0, 0.025, 0.0, 0.2, 0.1]]), obs)
    assert opt.object_index.tolist() == [0]
    opt = SPACE.map(torch.tensor([[0.09, 0.09, 0.0, -0.2, 0.1, 0.05]]), obs)
    assert opt.object_index.tolist() == [1] and not opt.is_task.item()
    assert torch.allclose(opt.goal, torch.tensor([[-0.2, 0.1, 0.05]]))


def test_selectable_slots_limit_the_choice_but_the_goal_still_rests_on_every_active_object():
    """map(..., selectable): the select point goes to the nearest selectable active slot; the goal's resting
    height (rest_goals) still counts a slot left out of the choice as a support (the no-repeat rule's case)."""
    rest = OptionSpace.above_table((-0.1, 0.0), (0.5, 0.7), 0.34, rest_goals=True)
    obs = scene([[0.0, 0.0, 0.025], [0.1, 0.1, 0.025], [-0.2, 0.1, 0.025]], [True, True, True])
    point = torch.tensor([[0.01, 0.0, 0.025, 0.0, 0.0, 0.2]])  # select at the target, the goal over the target
    assert rest.map(point, obs).is_task.item()
    not_target = torch.tensor([[False, True, True]])
    opt = rest.map(point, obs, selectable=not_target)
    assert opt.object_index.tolist() == [1] and not opt.is_task.item()  # slot 1 is nearer (0.13 m) than slot 2
    assert opt.goal[0, 2].item() == pytest.approx(0.075)  # on the target's top (0.05) + h_1: the target still holds it up
    opt = rest.map(point, obs, selectable=torch.tensor([[False, False, True]]))
    assert opt.object_index.tolist() == [2]


def test_rest_goals_put_a_relocation_down_on_what_is_under_it_and_leave_the_task_goal():
    """options.rest_goals: the goal's height is h_i (the moved object's half height) over the table, or
    over the top z_j + h_j of another object whose bounding circle |(hx_j, hy_j)| holds the goal's xy; the
    moved object itself and inactive slots hold nothing up; the task's own goal stays; xy as asked, clipped."""
    rest = OptionSpace.above_table((-0.1, 0.0), (0.5, 0.7), 0.34, rest_goals=True)
    # 0: the target; 1: the moved box, half height 0.04; 2: a flat box (0.03 x 0.04 x 0.01: circle 5 cm) at
    # (0.1, -0.1); 3: a cube (0.025) on a cube, centre z 0.075, at (-0.2, 0.1); 4: inactive at (0.0, 0.2)
    obs = scene([[0.0, 0.0, 0.025], [0.1, 0.1, 0.04], [0.1, -0.1, 0.01], [-0.2, 0.1, 0.075], [0.0, 0.2, 0.025]],
                [True, True, True, True, False])
    obs["object_half_sizes"] = torch.tensor([[[0.025] * 3, [0.02, 0.02, 0.04], [0.03, 0.04, 0.01], [0.025] * 3,
                                              [0.025] * 3]])
    select = [0.1, 0.1, 0.04]
    cases = [([-0.3, -0.2, 0.3], [-0.3, -0.2, 0.04]),          # on the table: h_i, whatever height was asked
             ([0.1, -0.1 + 0.048, 0.0], [0.1, -0.052, 0.06]),  # 4.8 cm off box 2 (< 5 cm): on its top, 0.02 + 0.04
             ([0.1, -0.1 + 0.052, 0.2], [0.1, -0.048, 0.04]),  # 5.2 cm off: outside its circle, the table
             ([-0.2, 0.1, 0.01], [-0.2, 0.1, 0.14]),           # on the stack's top (0.1): 0.1 + 0.04
             ([0.1, 0.1, 0.2], [0.1, 0.1, 0.04]),              # where the moved box itself stands: not a support
             ([0.0, 0.2, 0.2], [0.0, 0.2, 0.04]),              # over the inactive slot: the table
             ([5.0, -5.0, 0.2], [0.15, -0.35, 0.04])]          # outside the box: clipped to its corner, then rested
    for xyz, want in cases:
        opt = rest.map(torch.tensor([select + xyz]), obs)
        assert opt.object_index.tolist() == [1] and not opt.is_task.item()
        assert torch.allclose(opt.goal, torch.tensor([want]), atol=1e-6), (xyz, opt.goal)
        asked = SPACE.map(torch.tensor([select + xyz]), obs).goal[0, 2]  # off: the height as asked (clipped)
        assert asked == pytest.approx(min(max(xyz[2], 0.0), 0.34))
    task = rest.map(torch.tensor([[0.0, 0.0, 0.025, -0.3, -0.2, 0.3]]), obs)
    assert task.is_task.item() and torch.allclose(task.goal, obs["task_goal"])
    with pytest.raises(ValueError, match=r"options.rest_goals='yes': true .* or false"):
        OptionSpace.above_table((-0.1, 0.0), (0.5, 0.7), 0.34, rest_goals="yes")


def test_rest_goals_with_free_goals_rest_again_where_free_goals_moved_them():
    """A goal over the target rests on the target's top; free goals then move it out of the target's
    column at that height; with rest goals it comes down to the table there, never left in the air.
    A goal on another cube's top, kept or (float rounding in the stacked test) moved aside, rests where it ends."""
    free = FreeGoals(clearance=0.01, target_clearance=0.03, spacing=0.01)
    both = OptionSpace.above_table((-0.1, 0.0), (0.5, 0.7), 0.34, free_goals=free, rest_goals=True)
    only_free = OptionSpace.above_table((-0.1, 0.0), (0.5, 0.7), 0.34, free_goals=free)
    obs = scene([[0.0, 0.0, 0.025], [0.1, 0.1, 0.025], [-0.2, -0.1, 0.025]], [True, True, True])
    over_target = torch.tensor([[0.1, 0.1, 0.025, 0.0, 0.0, 0.1]])
    moved = only_free.map(torch.tensor([[0.1, 0.1, 0.025, 0.0, 0.0, 0.075]]), obs).goal[0]
    assert moved[2] == pytest.approx(0.075) and moved[:2].norm() > 0.05  # free goals alone: aside, in the air
    goal = both.map(over_target, obs).goal[0]
    assert goal[2] == pytest.approx(0.025) and goal[:2].norm() > 0.05  # aside, and down on the table
    on_cube = both.map(torch.tensor([[0.1, 0.1, 0.025, -0.2, -0.1, 0.3]]), obs).goal[0]
    assert on_cube[2] == pytest.approx(float(resting_height(on_cube[None, :2], torch.tensor([1]), obs)[0]))
    assert on_cube[2] == pytest.approx(0.075 if (on_cube[:2] - torch.tensor([-0.2, -0.1])).norm() < 0.0354 else 0.025)


def test_choosing_the_target_means_the_task_goal_and_goals_are_clipped():
    obs = scene([[0.0, 0.0, 0.025], [0.1, 0.1, 0.025]], [True, True], target_index=0, goal=(0.0, 0.0, 0.135))
    opt = SPACE.map(torch.tensor([[0.0, 0.0, 0.0, 5.0, 5.0, 5.0]]), obs)
    assert opt.is_task.item() and torch.allclose(opt.goal, torch.tensor([[0.0, 0.0, 0.135]]))
    opt = SPACE.map(torch.tensor([[0.1, 0.1, 0.0, 5.0, -5.0, -1.0]]), obs)
    assert torch.allclose(opt.goal, torch.tensor([[0.15, -0.35, 0.0]]))


@pytest.mark.parametrize("bad,match", [(torch.zeros((1, 5)), r"shape \(1, 6\)"),
                                       (torch.tensor([[0.0, 0, 0, math.nan, 0, 0]]), "NaN or inf in envs \\[0\\]")])
def test_bad_options_raise_clear_errors(bad, match):
    obs = scene([[0.0, 0.0, 0.025]], [True])
    with pytest.raises(ValueError, match=match):
        SPACE.map(bad, obs)


def test_beta_needs_the_object_within_tolerance_and_at_rest():
    obs = scene([[0.0, 0.0, 0.025]], [True])
    opt = Option(torch.tensor([0]), torch.tensor([[0.015, 0.0, 0.025]]), torch.tensor([False]))
    assert terminated(obs, opt, tolerance=0.02, rest_speed=0.05).item()
    assert not terminated(obs, opt, tolerance=0.01, rest_speed=0.05).item()
    obs["object_velocities"][0, 0, 2] = 0.2
    assert not terminated(obs, opt, tolerance=0.02, rest_speed=0.05).item()


def test_others_displaced_ignores_the_option_object_and_inactive_slots():
    obs = scene([[0.3, 0.0, 0.025], [0.0, 0.3, 0.025], [0.0, 0.0, -0.9]], [True, True, False])
    start = torch.zeros((1, 3, 3))
    start[0, :, 2] = 0.025
    start[0, 1] = torch.tensor([0.0, 0.3, 0.025])
    opt = Option(torch.tensor([0]), torch.zeros((1, 3)), torch.tensor([False]))
    assert not others_displaced(obs, start, opt, 0.05).item()  # slot 0 moved, but it is the option's
    obs["object_centers"][0, 1, 0] = 0.06
    assert others_displaced(obs, start, opt, 0.05).item()


def test_executor_reward_matches_the_paper_by_hand():
    before = scene([[0.0, 0.0, 0.025]], [True], tcp=(0.0, 0.0, 0.225))
    after = scene([[0.0, 0.0, 0.025]], [True], tcp=(0.0, 0.0, 0.125))
    goal = torch.tensor([[0.3, 0.0, 0.025]])
    d0 = distances(before, torch.tensor([0]), goal)
    d1 = distances(after, torch.tensor([0]), goal)
    assert torch.allclose(d0[0], torch.tensor([0.2])) and torch.allclose(d1[0], torch.tensor([0.1]))
    no = torch.tensor([False])
    r = executor_reward(W["executor"], d0, d1, no, no)
    assert torch.allclose(r, torch.tensor([0.1 * 0.1 - 0.001]))  # handnear 0.1 m closer, time -1
    r = executor_reward(W["executor"], d0, d1, torch.tensor([True]), no)
    assert torch.allclose(r, torch.tensor([1.0 + 0.01 - 0.001]))
    r = executor_reward(W["executor"], d0, d1, no, torch.tensor([True]))
    assert torch.allclose(r, torch.tensor([-1.0 + 0.01 - 0.001]))


def test_executor_reward_authors_variant_by_hand():
    w = W["executor_authors"]
    d0 = (torch.tensor([0.20]), torch.tensor([0.30]))
    d1 = (torch.tensor([0.19]), torch.tensor([0.30]))
    no = torch.tensor([False])
    r = executor_reward_authors(w, d0, d1, no, no, no)
    assert torch.allclose(r, torch.tensor([1.0]))  # 100 * 0.01
    assert executor_reward_authors(w, d0, d1, torch.tensor([True]), no, no).item() == 10.0  # clipped
    assert executor_reward_authors(w, d0, d1, no, torch.tensor([True]), no).item() == -10.0


def test_planner_reward_matches_the_paper_by_hand():
    w = W["planner"]
    t, f = torch.tensor([True]), torch.tensor([False])
    assert torch.allclose(planner_reward(w, f, f, f, torch.tensor([0.0])), torch.tensor([-0.1]))
    assert torch.allclose(planner_reward(w, f, f, f, torch.tensor([1.0])), torch.tensor([0.0]))
    assert torch.allclose(planner_reward(w, t, f, f, torch.tensor([1.0])), torch.tensor([1.0]))
    assert torch.allclose(planner_reward(w, f, t, f, torch.tensor([0.0])), torch.tensor([-1.1]))
    assert torch.allclose(planner_reward(w, f, f, t, torch.tensor([0.0])), torch.tensor([-1.1]))  # decision limit


def test_o3f_presets_compose_like_hydra():
    default, cpu = load_o3f_config(), load_o3f_config("cpu")
    assert default["oet"]["voxel_size"] == 0.01 and cpu["oet"]["voxel_size"] == 0.02  # paper / authors
    assert cpu["rewards"] == default["rewards"] and cpu["oet"]["height"] == default["oet"]["height"]
    with pytest.raises(ValueError, match="'gpu2'.*cpu"):
        load_o3f_config("gpu2")


def test_shared_constants_are_made_once_outside_inference_mode():
    """A constant first asked for inside a rollout's inference mode is still a normal tensor (an
    update outside that mode may read it), and each argument tuple gets one tensor, shared."""
    from o3f_maniskill.shared_tensors import shared_constant

    made = []

    @shared_constant
    def ramp(n: int) -> torch.Tensor:
        made.append(n)
        return torch.arange(n, dtype=torch.float32)

    with torch.inference_mode():
        first = ramp(3)
    assert not first.is_inference()
    assert ramp(3) is first and ramp(4) is not first
    assert made == [3, 4]
    torch.testing.assert_close(ramp(4) * 2, torch.tensor([0.0, 2.0, 4.0, 6.0]))  # usable outside inference mode
