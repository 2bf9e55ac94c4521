"""Scene generation of O3FGrasp-v0: seeding, the fixed layouts, level blocking, rest, parking."""

import math

import numpy as np
import pytest
import torch

from conftest import cube_positions, make_grasp_env, settle
from o3f_maniskill.config import load_env_config
from o3f_maniskill.tasks.table import TABLE_HEIGHT

CFG = load_env_config("O3FGrasp-v0")["task"]
H = CFG["cube_half_size"]


def test_same_seed_same_scene_other_seed_other_scene(grasp_env):
    grasp_env.reset(seed=11)
    a, act_a = cube_positions(grasp_env)
    qpos_a = grasp_env.unwrapped.agent.robot.get_qpos().clone()
    grasp_env.reset(seed=12)
    grasp_env.reset(seed=11)
    b, act_b = cube_positions(grasp_env)
    # the robot's start noise comes from the env's own seeded stream too (enhanced determinism)
    assert torch.equal(grasp_env.unwrapped.agent.robot.get_qpos(), qpos_a)
    np.testing.assert_array_equal(act_a, act_b)
    np.testing.assert_allclose(a, b, atol=1e-6)
    grasp_env.reset(seed=13)
    c, _ = cube_positions(grasp_env)
    assert np.abs(a[0] - c[0]).max() > 1e-3


@pytest.mark.parametrize("index", range(6))
def test_fixed_layouts_reproduce_their_coordinates(index):
    env = make_grasp_env(layout=index)
    try:
        env.reset(seed=index)
        layout = CFG["layouts"][index]
        cx, cy = CFG["table_center"]
        expected = np.array([layout["target"]] + layout["obstacles"]) + [cx, cy, 0]
        pos, active = cube_positions(env)
        assert active.sum() == len(expected) and active[: len(expected)].all()
        np.testing.assert_allclose(pos[: len(expected)], expected, atol=1e-5)
        assert env.unwrapped.level[0].item() == ["easy", "medium", "hard"].index(layout["level"])
        settle(env, 5)  # the authors' layouts are at rest: nothing moves
        np.testing.assert_allclose(cube_positions(env)[0][: len(expected)], expected, atol=2e-3)
    finally:
        env.close()


def _blocking(pos, active):
    """Count by geometry what blocks the target (slot 0): cubes on it, closed sides, cubes under it."""
    t = pos[0]
    on_top = sides = under = 0
    for i in np.flatnonzero(active)[1:]:
        d = pos[i] - t
        same_column = np.abs(d[:2]).max() < 1e-3
        if same_column and d[2] > 0:
            on_top += 1
        elif same_column and d[2] < 0:
            under += 1
        elif abs(d[2]) < 1e-3 and np.allclose(np.sort(np.abs(d[:2])), [0.0, 2 * H + CFG["side_gap"]], atol=1e-4):
            sides += 1
    return on_top, sides, under


def _min_gap(pos, quats, active):
    """Smallest separation between any two active cubes: exact for axis-aligned pairs
    (largest per-axis gap of the AABBs), bounding circles for yawed ones; negative = overlap."""
    idx = np.flatnonzero(active)
    gaps = []
    for a in idx:
        for b in idx[idx > a]:
            aligned = np.allclose(np.abs(quats[a]), [1, 0, 0, 0], atol=1e-6) and np.allclose(np.abs(quats[b]), [1, 0, 0, 0], atol=1e-6)
            if aligned:
                gaps.append((np.abs(pos[a] - pos[b]) - 2 * H).max())
            else:
                gaps.append(np.linalg.norm(pos[a, :2] - pos[b, :2]) - 2 * H * math.sqrt(2))
    return min(gaps)


@pytest.mark.parametrize("level", ["easy", "medium", "hard"])
def test_levels_block_the_target_as_documented(level):
    ranges = CFG["levels"][level]
    env = make_grasp_env(level=level)
    seen_top, seen_sides = set(), set()
    try:
        for seed in range(30):
            env.reset(seed=seed)
            pos, active = cube_positions(env)
            quats = env.unwrapped.object_poses()[1][0].numpy()
            on_top, sides, under = _blocking(pos, active)
            assert ranges["on_top"][0] <= on_top <= ranges["on_top"][1], (seed, on_top)
            assert ranges["sides"][0] <= sides <= ranges["sides"][1], (seed, sides)
            assert ranges["under"][0] <= under <= ranges["under"][1], (seed, under)
            assert on_top >= 1  # every level: the target is blocked from above
            assert env.unwrapped.level[0].item() == ["easy", "medium", "hard"].index(level)
            assert _min_gap(pos, quats, active) > -1e-4, seed  # no interpenetration
            seen_top.add(on_top)
            seen_sides.add(sides)
            if seed % 3 == 0:  # at rest: a few held steps move nothing
                settle(env, 4)
                after, _ = cube_positions(env)
                assert np.abs(after - pos)[active].max() < 2e-3, seed
                vel = torch.stack([o.linear_velocity[0] for o in env.unwrapped.objects]).numpy()
                assert np.abs(vel[active]).max() < 0.05, seed
        # the randomisation really varies the counts where the range allows
        assert len(seen_sides) == ranges["sides"][1] - ranges["sides"][0] + 1
        assert len(seen_top) == ranges["on_top"][1] - ranges["on_top"][0] + 1
    finally:
        env.close()


def test_harder_levels_need_more_obstacles_moved():
    def need(level):
        r = CFG["levels"][level]
        # cubes on top all have to go; with 3+ closed sides one side of every grasp axis must go too
        return r["on_top"][0] + (1 if r["sides"][0] >= 3 else 0)

    assert need("easy") <= need("medium") < need("hard")


def test_inactive_slots_are_parked_at_rest_on_the_floor(grasp_env):
    for seed in range(5):
        grasp_env.reset(seed=seed)
        pos, active = cube_positions(grasp_env)
        if active.all():
            continue
        parked = pos[~active]
        np.testing.assert_allclose(parked[:, 2], -TABLE_HEIGHT + H, atol=1e-4)
        assert (parked[:, 0] < -0.9).all()  # behind the robot, off the table
        settle(grasp_env, 3)
        np.testing.assert_allclose(cube_positions(grasp_env)[0][~active], parked, atol=1e-3)
        return
    pytest.fail("no seed among 0..4 produced an inactive slot")


def test_scene_state_shapes_and_link_boxes(grasp_env):
    grasp_env.reset(seed=0)
    u = grasp_env.unwrapped
    s = u.get_scene_state()
    n, links = u.num_slots, len(u.link_names)
    assert s["object_centers"].shape == (1, n, 3) and s["object_quats"].shape == (1, n, 4)
    assert s["object_half_sizes"].shape == (1, n, 3) and torch.allclose(s["object_half_sizes"], torch.tensor(H))
    assert s["object_active"].dtype == torch.bool and s["object_active"].shape == (1, n)
    assert s["target_index"].dtype == torch.long and s["target_index"].tolist() == [0]
    for k in ("link_centers", "link_quats", "link_half_sizes"):
        assert s[k].shape[:2] == (1, links), k
    assert s["qpos"].shape == (1, 9) and s["tcp_pos"].shape == (1, 3)
    half = s["link_half_sizes"][0]
    assert (half > 0).all() and (half < 0.2).all()
    # the TCP sits between the finger boxes, level with them
    tcp = s["tcp_pos"][0]
    left, right = (u.link_names.index(k) for k in ("panda_leftfinger", "panda_rightfinger"))
    mid = (s["link_centers"][0, left] + s["link_centers"][0, right]) / 2
    assert (mid[:2] - tcp[:2]).norm() < 0.01
    assert abs(s["link_centers"][0, left, 2] - tcp[2]) < half[left, 2] + 0.01
    hand = u.link_names.index("panda_hand")
    assert s["link_centers"][0, hand, 2] > tcp[2] + 0.03
    # link boxes follow the links: moving the arm moves the boxes
    before = s["link_centers"].clone()
    a = torch.zeros(grasp_env.action_space.shape)
    a[..., 2] = 1.0
    for _ in range(5):
        grasp_env.step(a)
    assert (u.get_scene_state()["link_centers"] - before)[0, -1, 2] > 0.05
    # the one merged pose read gives each link's own pose, its box offset rotated as ManiSkill rotates it
    from mani_skill.utils.geometry.rotation_conversions import quaternion_apply

    s = u.get_scene_state()
    for i, link in enumerate(u.box_links):
        pose = link.pose
        assert torch.equal(s["link_quats"][:, i], pose.q)
        want = pose.p + quaternion_apply(pose.q, u.link_box_offsets[i].expand_as(pose.p))
        assert torch.allclose(s["link_centers"][:, i], want, atol=1e-6), link.name
    # the robot's frames and the slots are read as SAPIEN's own 7 floats a pose: ManiSkill's reads, bit for bit
    assert torch.equal(s["tcp_pos"], u.agent.tcp.pose.p) and torch.equal(s["tcp_quat"], u.agent.tcp.pose.q)
    assert torch.equal(s["object_centers"], torch.stack([o.pose.p for o in u.objects], dim=1))
    assert torch.equal(s["object_quats"], torch.stack([o.pose.q for o in u.objects], dim=1))


def test_rotate_matches_maniskill_on_random_quaternions_and_hand_computed_turns():
    from mani_skill.utils.geometry.rotation_conversions import quaternion_apply

    from o3f_maniskill.tasks.table import rotate

    g = torch.Generator().manual_seed(0)
    q = torch.randn((64, 4), generator=g, dtype=torch.float64)
    q = q / q.norm(dim=-1, keepdim=True)
    v = torch.randn((64, 3), generator=g, dtype=torch.float64)
    assert torch.allclose(rotate(q, v), quaternion_apply(q, v), atol=1e-12)
    quarter_z = torch.tensor([[np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)]], dtype=torch.float64)  # +90 deg about z
    assert torch.allclose(rotate(quarter_z, torch.tensor([[1.0, 0, 0]], dtype=torch.float64)),
                          torch.tensor([[0.0, 1, 0]], dtype=torch.float64), atol=1e-12)



def test_level_and_layout_can_be_chosen_per_reset(grasp_env):
    u = grasp_env.unwrapped
    grasp_env.reset(seed=3, options=dict(layout=2))
    layout = CFG["layouts"][2]
    expected = np.array([layout["target"]] + layout["obstacles"]) + [*CFG["table_center"], 0]
    pos, active = cube_positions(grasp_env)
    assert active.sum() == len(expected)
    np.testing.assert_allclose(pos[: len(expected)], expected, atol=1e-5)
    for level in ("hard", "easy"):
        grasp_env.reset(seed=3, options=dict(level=level))
        assert u.level[0].item() == ["easy", "medium", "hard"].index(level)
    grasp_env.reset(seed=3)  # no options: the constructor's choice (mixed levels) again, a random scene
    assert not np.allclose(cube_positions(grasp_env)[0][: len(expected)], expected, atol=1e-3)
    with pytest.raises(ValueError, match="level='insane' in reset options"):
        grasp_env.reset(seed=3, options=dict(level="insane"))
    with pytest.raises(ValueError, match="layout=9 in reset options.*0..5"):
        grasp_env.reset(seed=3, options=dict(layout=9))


def test_levels_without_free_cubes_still_build():
    env = make_grasp_env(level="easy", levels={lv: {"on_top": [1, 1], "sides": [0, 0], "under": [0, 0], "free": [0, 0]}
                                               for lv in ("easy", "medium", "hard")})
    try:
        env.reset(seed=0)
        assert int(env.unwrapped.object_active[0].sum()) == 2  # the target and the cube on it
    finally:
        env.close()
