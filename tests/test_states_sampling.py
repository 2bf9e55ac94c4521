"""Processed states and the executor-training option sampler, on real O3FGrasp-v0 scenes."""

import math

import pytest
import torch

from conftest import make_grasp_env
from o3f_maniskill.config import load_o3f_config
from o3f_maniskill.oet import Code
from o3f_maniskill.options import Option, OptionSpace
from o3f_maniskill.sampling import OptionSampler
from o3f_maniskill.states import StateBuilder, fine_offset

CFG = load_o3f_config()


def _env_and_builder(**kwargs):
    env = make_grasp_env(**kwargs)
    env.reset(seed=0)
    u = env.unwrapped
    states = StateBuilder.from_config(CFG, u.cfg, u.agent.robot.get_qlimits()[0], u.link_names, "cpu")
    return env, u, states


def _voxel_of(states, point):
    idx = ((torch.as_tensor(point) - torch.tensor(states.grid.lower)) / states.grid.voxel_size).long()
    return tuple(idx.tolist())


def test_executor_oet_marks_the_option_object_and_goal():
    env, u, states = _env_and_builder(layout=1)  # target (slot 0) with one cube on top, a tower away
    try:
        obs = u.o3f_observation(u.evaluate())
        goal = torch.tensor([[0.05, 0.25, 0.025]])
        opt = Option(torch.tensor([3]), goal, torch.tensor([False]))  # slot 3: top of the 2-cube tower
        td = states.executor_obs(obs, opt)
        assert td["oet"].shape == (1, 1, *states.grid.shape) and td["oet"].dtype == torch.uint8
        grid = td["oet"][0, 0]
        assert grid[_voxel_of(states, obs["object_centers"][0, 3])] == Code.OPTION_OBJECT
        assert grid[_voxel_of(states, goal[0])] == Code.OPTION_GOAL
        assert grid[_voxel_of(states, obs["object_centers"][0, 0])] == Code.OTHER_OBJECT
        assert (grid == Code.FINGER).any() and (grid == Code.ARM).any()  # the robot is drawn (default on)
        assert td["option"].shape == (1, 7)
        assert torch.allclose(td["option"][0, 6], (obs["tcp_pos"][0] - obs["object_centers"][0, 3]).norm())
    finally:
        env.close()


def test_the_executor_window_is_the_oet_around_the_option_object_only_when_asked_for():
    env, u, states = _env_and_builder(layout=1)  # the target (slot 0) with one cube on top
    try:
        obs = u.o3f_observation(u.evaluate())
        opt = Option(torch.tensor([0]), torch.tensor([[0.05, 0.25, 0.025]]), torch.tensor([False]))
        assert "oet_local" not in states.executor_obs(obs, opt).keys()  # default: off (oet.local_crop null)
        cfg = dict(CFG, oet=dict(CFG["oet"], local_crop=[7, 7, 7]))
        states = StateBuilder.from_config(cfg, u.cfg, u.agent.robot.get_qlimits()[0], u.link_names, "cpu")
        td = states.executor_obs(obs, opt)
        i, j, k = _voxel_of(states, obs["object_centers"][0, 0])
        window, oet = td["oet_local"][0, 0], td["oet"][0, 0]
        assert td["oet_local"].shape == (1, 1, 7, 7, 7) and window[3, 3, 3] == Code.OPTION_OBJECT
        for z in range(7):  # below the table top: off the grid, air; else the OET's own voxels
            if k + z - 3 < 0:
                assert window[:, :, z].eq(Code.AIR).all()
            else:
                assert torch.equal(window[:, :, z], oet[i - 3:i + 4, j - 3:j + 4, k + z - 3])
        assert (window[3, 3, 4:] == Code.OTHER_OBJECT).any()  # the cube on top of it
        for bad in (7, [7, 7], [6, 7, 7], [7, 7, 7.0]):
            with pytest.raises(ValueError, match=r"o3f.oet.local_crop=.*three odd voxel counts"):
                StateBuilder.from_config(dict(CFG, oet=dict(CFG["oet"], local_crop=bad)), u.cfg,
                                         u.agent.robot.get_qlimits()[0], u.link_names, "cpu")
    finally:
        env.close()


def test_the_gripper_groups_fine_offset_is_the_offset_over_its_range_clipped_only_when_asked_for():
    env, u, states = _env_and_builder(layout=1)
    try:
        obs = u.o3f_observation(u.evaluate())
        opt = Option(torch.tensor([0]), torch.tensor([[0.05, 0.25, 0.025]]), torch.tensor([False]))
        assert states.executor_obs(obs, opt)["gripper"].shape == (1, 6)  # default: off
        cfg = dict(CFG, states=dict(CFG["states"], gripper_fine_range=0.03))
        fine = StateBuilder.from_config(cfg, u.cfg, u.agent.robot.get_qlimits()[0], u.link_names, "cpu")
        group = fine.executor_obs(obs, opt)["gripper"]
        offset = obs["object_centers"][0, 0] - obs["tcp_pos"][0]
        assert group.shape == (1, 9) and torch.equal(group[0, :6], states.executor_obs(obs, opt)["gripper"][0])
        assert torch.allclose(group[0, 6:], (offset / 0.03).clamp(-1, 1))
        near = torch.tensor([[0.006, -0.012, 0.09]])  # hand-computed: 6 mm -> 0.2, -12 mm -> -0.4, 9 cm -> 1
        assert torch.allclose(fine_offset(near, 0.03), torch.tensor([[0.2, -0.4, 1.0]]))
        no_group = dict(CFG["states"], gripper_state=False, goal_fine_range=0.03)
        all_in_group = r"states.goal_fine_range=0.03, states.gripper_axis=False: all go into the gripper group"
        with pytest.raises(ValueError, match=all_in_group):
            StateBuilder.from_config(dict(CFG, states=no_group), u.cfg, u.agent.robot.get_qlimits()[0], u.link_names, "cpu")
        for key in ("gripper_fine_range", "goal_fine_range"):
            for bad in (0, -0.01, True, "3cm"):
                with pytest.raises(ValueError, match=rf"states.{key}=.*a positive length"):
                    StateBuilder.from_config(dict(CFG, states=dict(CFG["states"], **{key: bad})), u.cfg,
                                             u.agent.robot.get_qlimits()[0], u.link_names, "cpu")
    finally:
        env.close()


def test_the_goal_fine_offset_is_the_goals_offset_from_the_option_object_after_the_objects():
    """states.goal_fine_range g: the gripper group ends with (goal - object centre) / g clipped to [-1, 1],
    after the object's own fine offset where both are on; it follows the goal, not the tcp."""
    env, u, _ = _env_and_builder(layout=1)
    try:
        obs = u.o3f_observation(u.evaluate())
        centre = obs["object_centers"][0, 0]
        both = StateBuilder.from_config(dict(CFG, states=dict(CFG["states"], gripper_fine_range=0.03, goal_fine_range=0.02)),
                                        u.cfg, u.agent.robot.get_qlimits()[0], u.link_names, "cpu")
        only = StateBuilder.from_config(dict(CFG, states=dict(CFG["states"], goal_fine_range=0.02)),
                                        u.cfg, u.agent.robot.get_qlimits()[0], u.link_names, "cpu")
        # the goal 4 mm, -30 mm, +1 mm from the object: / 2 cm -> 0.2, -1 (clipped), 0.05
        goal = centre + torch.tensor([0.004, -0.030, 0.001])
        group = both.executor_obs(obs, Option(torch.tensor([0]), goal[None], torch.tensor([False])))["gripper"]
        assert group.shape == (1, 12) and torch.allclose(group[0, 9:], torch.tensor([0.2, -1.0, 0.05]), atol=1e-5)
        assert torch.allclose(group[0, 6:9], ((centre - obs["tcp_pos"][0]) / 0.03).clamp(-1, 1))
        alone = only.executor_obs(obs, Option(torch.tensor([0]), goal[None], torch.tensor([False])))["gripper"]
        assert alone.shape == (1, 9) and torch.equal(alone[0, 6:], group[0, 9:])
        moved = only.executor_obs(obs, Option(torch.tensor([0]), (centre - 0.01)[None], torch.tensor([False])))["gripper"]
        assert torch.allclose(moved[0, 6:], torch.full((3,), -0.5), atol=1e-5) and torch.equal(moved[0, :6], alone[0, :6])
    finally:
        env.close()


def test_the_gripper_axis_is_the_fingers_closing_direction_in_the_world_last_in_the_group():
    """states.gripper_axis: the gripper group ends with the tcp frame's local y in world coordinates; hand-
    computed for a tcp pointing down turned about z, and the same for q and -q."""
    env, u, _ = _env_and_builder(layout=1)
    try:
        obs = u.o3f_observation(u.evaluate())
        on = StateBuilder.from_config(dict(CFG, states=dict(CFG["states"], gripper_fine_range=0.03, gripper_axis=True)),
                                      u.cfg, u.agent.robot.get_qlimits()[0], u.link_names, "cpu")
        off = StateBuilder.from_config(dict(CFG, states=dict(CFG["states"], gripper_fine_range=0.03)),
                                       u.cfg, u.agent.robot.get_qlimits()[0], u.link_names, "cpu")
        option = Option(torch.tensor([0]), obs["object_centers"][:, 0], torch.tensor([False]))
        # pointing down (a half turn about x: y -> -y), then turned by a about world z: local y = (sin a, -cos a, 0)
        a = 0.3
        down = torch.tensor([0.0, 1.0, 0.0, 0.0])  # wxyz, 180 deg about x
        about_z = torch.tensor([math.cos(a / 2), 0.0, 0.0, math.sin(a / 2)])
        q = _quat_mul(about_z, down)
        for sign in (1.0, -1.0):
            group = on.executor_obs(dict(obs, tcp_quat=(sign * q)[None]), option)["gripper"]
            assert group.shape == (1, 12)
            assert torch.allclose(group[0, 9:], torch.tensor([math.sin(a), -math.cos(a), 0.0]), atol=1e-6)
        # not pointing down: about z alone, R not symmetric (a row read for a column would give (sin a, cos a, 0))
        upright = on.executor_obs(dict(obs, tcp_quat=about_z[None]), option)["gripper"]
        assert torch.allclose(upright[0, 9:], torch.tensor([-math.sin(a), math.cos(a), 0.0]), atol=1e-6)
        plain = off.executor_obs(obs, option)["gripper"]
        assert torch.equal(on.executor_obs(obs, option)["gripper"][0, :9], plain[0])
        with pytest.raises(ValueError, match=r"states.gripper_axis='yes': true .* or false"):
            StateBuilder.from_config(dict(CFG, states=dict(CFG["states"], gripper_axis="yes")), u.cfg,
                                     u.agent.robot.get_qlimits()[0], u.link_names, "cpu")
        with pytest.raises(ValueError, match=r"states.gripper_axis=True: all go into the gripper group"):
            StateBuilder.from_config(dict(CFG, states=dict(CFG["states"], gripper_state=False, gripper_axis=True)),
                                     u.cfg, u.agent.robot.get_qlimits()[0], u.link_names, "cpu")
    finally:
        env.close()


def _quat_mul(p, q):
    """Hamilton product of wxyz quaternions, written out."""
    w1, x1, y1, z1 = p
    w2, x2, y2, z2 = q
    return torch.stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def test_planner_oet_marks_the_task_target_and_goal_and_robot_switch():
    env, u, states = _env_and_builder(layout=1)  # one cube on the target: the lift goal is clear above it
    try:
        obs = u.o3f_observation(u.evaluate())
        td = states.planner_obs(obs)
        grid = td["oet"][0, 0]
        assert grid[_voxel_of(states, obs["object_centers"][0, 0])] == Code.OPTION_OBJECT
        assert grid[_voxel_of(states, obs["task_goal"][0])] == Code.OPTION_GOAL
        assert td["task"].shape == (1, 7) and td["joints"].shape == (1, 9)
        states.include_robot = False
        grid = states.planner_obs(obs)["oet"][0, 0]
        assert not (grid == Code.ARM).any() and not (grid == Code.FINGER).any()
    finally:
        env.close()


def test_joint_state_is_min_max_normalised():
    states = StateBuilder(None, torch.tensor([-2.0, 0.0]), torch.tensor([2.0, 0.04]), torch.tensor([]))
    q = states.joints(dict(qpos=torch.tensor([[-2.0, 0.04], [1.0, 0.01]]), qvel=torch.zeros(2, 2)))
    assert torch.allclose(q, torch.tensor([[-1.0, 1.0], [0.5, -0.5]]))
    states.joint_velocities = True
    q = states.joints(dict(qpos=torch.zeros(1, 2), qvel=torch.tensor([[10.0, -1.0]])))
    assert q.shape == (1, 4) and torch.allclose(q[0, 2:], torch.tensor([1.0, -0.5]))


@pytest.mark.parametrize("in_air", [0.5, 1.0])
def test_sampler_options_are_feasible_on_real_scenes(in_air):
    env = make_grasp_env()
    u = env.unwrapped
    space = OptionSpace.above_table(u.cfg["table_center"], u.cfg["table_size"], CFG["oet"]["height"])
    sampler = OptionSampler(dict(CFG["sampler"], in_air_probability=in_air), space, 1, "cpu", seed=0)
    seen_modes, seen_air = set(), 0
    try:
        for seed in range(24):
            env.reset(seed=seed)
            obs = u.o3f_observation(u.evaluate())
            everyone = torch.ones(1, dtype=torch.bool)
            sampler.new_episodes(everyone)
            seen_modes.add(int(sampler.episode_mode))
            for _ in range(CFG["sampler"]["options_per_episode"]):
                opt = sampler.sample(obs, everyone)
                idx, goal = int(opt.object_index), opt.goal[0]
                assert obs["object_active"][0, idx]
                if int(sampler.episode_mode) == 2:  # random mode moves an object with nothing on it
                    assert not _covered(obs, idx), (seed, idx)
                assert (goal >= space.lower - 1e-6).all() and (goal <= space.upper + 1e-6).all()
                h = 0.025
                for j in torch.nonzero(obs["object_active"][0]).flatten().tolist():
                    if j == idx:
                        continue
                    c = obs["object_centers"][0, j]
                    gap = (goal[:2] - c[:2]).norm() - 2 * h * math.sqrt(2)
                    overlap_z = abs(goal[2] - c[2]) < 2 * h - 1e-3
                    assert not (overlap_z and gap < 0), (seed, idx, j)  # never inside another cube
                seen_air += int(goal[2] > 0.05)
        assert seen_modes == {0, 1, 2} and seen_air > 0
    finally:
        env.close()


def _covered(obs, i):
    c, active = obs["object_centers"][0], obs["object_active"][0]
    d = (c[:, :2] - c[i, :2]).norm(dim=-1)
    return bool(((d < 0.05) & (c[:, 2] > c[i, 2] + 0.025) & active).any())


def test_nearby_mode_puts_table_goals_at_the_configured_distance_and_direction():
    space = OptionSpace.above_table((-0.10, 0.0), (0.50, 0.70), 0.34)
    cfg = dict(CFG["sampler"], modes=["nearby"], in_air_probability=0.0, nearby_distance=[0.08, 0.15],
               nearby_angle=[-0.6, 0.6])
    b = 256
    sampler = OptionSampler(cfg, space, b, "cpu", seed=3)
    centers = torch.zeros(b, 2, 3)
    centers[:, 0] = torch.tensor([-0.20, 0.0, 0.025])  # one free cube mid-table; slot 1 inactive
    obs = dict(object_centers=centers, object_active=torch.tensor([[True, False]]).expand(b, -1),
               object_half_sizes=torch.full((b, 2, 3), 0.025), target_index=torch.zeros(b, dtype=torch.long))
    everyone = torch.ones(b, dtype=torch.bool)
    sampler.new_episodes(everyone)
    opt = sampler.sample(obs, everyone)
    offset = opt.goal[:, :2] - centers[:, 0, :2]
    dist, angle = offset.norm(dim=1), torch.atan2(offset[:, 1], offset[:, 0])
    assert (opt.object_index == 0).all() and torch.allclose(opt.goal[:, 2], torch.tensor(0.025))
    assert (dist >= 0.08 - 1e-6).all() and (dist <= 0.15 + 1e-6).all()
    assert (angle.abs() <= 0.6 + 1e-5).all() and angle.std() > 0.2  # spread over the allowed cone
    with pytest.raises(ValueError, match="allowed modes"):
        OptionSampler(dict(cfg, modes=["shove"]), space, 1, "cpu")


def test_finger_room_by_hand_and_its_sign_is_the_finger_test_on_random_scenes():
    from o3f_maniskill.states import NO_NEIGHBOUR, finger_room

    clearance = (0.015, 0.03)
    # the option object (slot 0) a 5 cm cube at the origin; a 5 cm cube 9 cm away along y, one 20 cm away along x
    c = torch.tensor([[[0.0, 0.0, 0.025], [0.0, 0.09, 0.025], [0.2, 0.0, 0.025]]])
    obs = dict(object_centers=c, object_half_sizes=torch.full((1, 3, 3), 0.025), object_active=torch.ones(1, 3, dtype=torch.bool))
    option = Option(torch.tensor([0]), torch.zeros(1, 3), torch.tensor([False]))
    assert finger_room(obs, option, c[:, 0], clearance, axis=1).item() == pytest.approx(0.09 - (0.025 + 0.025 + 0.03))
    assert finger_room(obs, option, c[:, 0], clearance, axis=0).item() == pytest.approx(0.2 - 0.08)
    obs["object_active"][0, 2] = False  # nothing left in the x fingers' band
    assert finger_room(obs, option, c[:, 0], clearance, axis=0).item() == NO_NEIGHBOUR

    g = torch.Generator().manual_seed(0)
    b, n = 256, 5
    centers = torch.rand(b, n, 3, generator=g) * torch.tensor([0.3, 0.3, 0.1])
    half = 0.01 + 0.04 * torch.rand(b, n, 3, generator=g)
    active = torch.rand(b, n, generator=g) < 0.8
    obs = dict(object_centers=centers, object_half_sizes=half, object_active=active)
    slot = torch.randint(0, n, (b,), generator=g)
    option = Option(slot, torch.zeros(b, 3), torch.zeros(b, dtype=torch.bool))
    centre = centers[torch.arange(b), slot]
    for axis in (0, 1):
        room = finger_room(obs, option, centre, clearance, axis)
        across = 1 - axis
        for e in range(b):  # brute force: any other active object in a finger's column
            i = int(slot[e])
            hit = False
            for j in range(n):
                if j == i or not active[e, j]:
                    continue
                d = centers[e, j] - centers[e, i]
                hit |= bool((d[across].abs() < half[e, j, across] + clearance[0])
                            & (d[axis].abs() < half[e, i, axis] + half[e, j, axis] + clearance[1])
                            & (d[2].abs() < half[e, i, 2] + half[e, j, 2]))
            assert bool(room[e] < 0) == hit
        assert (room < 0).any() and (room >= 0).any()  # both kinds of scene drawn


def test_on_the_mobile_task_free_spots_keep_out_of_the_basket_walls_and_some_are_inside_it():
    """Goals of the table-spot modes: the largest object's bounding circle (its box) never meets the
    footprint of a fixture box whose top is above sampler.fixture_floor (the basket's walls: a goal there
    cannot be reached), while the basket's floor is a place to put things (brute force over real scenes)."""
    import gymnasium as gym

    import o3f_maniskill  # noqa: F401  (registers the envs)

    env = gym.make("O3FMobileGrasp-v0", num_envs=1, sim_backend="physx_cpu", render_backend="none")
    u = env.unwrapped
    space = OptionSpace.above_table(u.cfg["table_center"], u.cfg["table_size"], CFG["oet"]["height"])
    cfg = dict(CFG["sampler"], modes=["random", "dismantle"], in_air_probability=0.0)
    sampler = OptionSampler(cfg, space, 1, "cpu", seed=1)
    (bx, by), (ix, iy) = u.cfg["basket_center"], u.cfg["basket_inner"]
    inside = spots = 0
    try:
        for seed in range(12):
            env.reset(seed=seed)
            obs = u.o3f_observation(u.evaluate())
            fc, fh = obs["fixture_centers"][0], obs["fixture_half_sizes"][0]
            walls = (fc[:, 2] + fh[:, 2] > cfg["fixture_floor"]).nonzero().flatten().tolist()
            assert len(walls) == 4  # the floor is not a wall
            radius = obs["object_half_sizes"][0, :, :2].amax() * math.sqrt(2)
            everyone = torch.ones(1, dtype=torch.bool)
            for _ in range(8):
                sampler.new_episodes(everyone)
                opt = sampler.sample(obs, everyone)
                goal, half_z = opt.goal[0], obs["object_half_sizes"][0, int(opt.object_index), 2]
                if sampler.last_unplaced[0] or goal[2] > half_z + 1e-6:
                    continue  # no clear spot found (the best try), or stacked instead: not a free spot
                spots += 1
                for w in walls:
                    gap = (goal[:2] - fc[w, :2]).abs() - fh[w, :2]
                    assert (gap >= radius - 1e-6).any(), (seed, goal.tolist(), w)
                inside += int(abs(goal[0] - bx) < ix / 2 and abs(goal[1] - by) < iy / 2)
        assert spots >= 80 and inside > 0, (spots, inside)
    finally:
        env.close()


def test_a_sampler_config_without_fixture_floor_is_named_where_the_task_has_fixtures():
    space = OptionSpace.above_table([0.0, 0.0], [0.5, 0.5], 0.3)
    cfg = {k: v for k, v in CFG["sampler"].items() if k != "fixture_floor"}
    sampler = OptionSampler(cfg, space, 1, "cpu")
    centers, active, half = torch.tensor([[[0.1, 0.1, 0.05]]]), torch.tensor([[True]]), torch.full((1, 1), 0.05)
    sampler._free_spot(centers, active, half)  # no fixtures (the Panda tasks): not needed
    wall_c, wall_h = torch.tensor([[[0.0, 0.0, 0.05]]]), torch.tensor([[[0.01, 0.1, 0.05]]])
    with pytest.raises(ValueError, match=r"sampler.fixture_floor is missing \(an older run's config.yaml\?\)"):
        sampler._free_spot(centers, active, half, wall_c, wall_h)
