"""The gripper floor (o3f_maniskill/gripper_floor.py, ours): the z action's bound and the boxes' lowest
point by hand, the config's checks, and the real Panda driven straight down at full speed onto the bare
table, level and tilted, with and without it."""

import math

import gymnasium as gym
import numpy as np
import pytest
import torch

import o3f_maniskill  # noqa: F401  (registers the tasks)
from conftest import tilt_hand
from o3f_maniskill.gripper_floor import check_gripper_floor, floor_z_action, lowest_point

HAND = ["panda_link7", "panda_hand", "panda_leftfinger", "panda_rightfinger"]


def test_the_z_action_is_raised_only_where_its_move_would_take_the_gripper_under_the_floor():
    """Hand-computed, Panda bounds (-0.1, 0.1) m, floor 0.005: with the gripper's lowest point at 0.04 the
    largest move down is 0.035 m, a = -0.35; at 0.30 the whole range is allowed; under the floor (-0.005)
    the arm is sent up 0.01 m (a = +0.1); an action above the bound is kept."""
    a = torch.tensor([-1.0, -0.2, 0.5, -1.0, -1.0, -1.0])
    lowest = torch.tensor([0.04, 0.04, 0.04, 0.30, -0.005, 0.105])
    out = floor_z_action(a, lowest, 0.005, -0.1, 0.1)
    assert torch.allclose(out, torch.tensor([-0.35, -0.2, 0.5, -1.0, 0.1, -1.0]), atol=1e-6)
    # asymmetric bounds (-0.05, 0.15): d = -0.05 + (a + 1) * 0.1, so d >= 0.005 - 0.04 = -0.035 <=> a >= -0.85
    assert torch.allclose(floor_z_action(torch.tensor([-1.0]), torch.tensor([0.04]), 0.005, -0.05, 0.15),
                          torch.tensor([-0.85]), atol=1e-6)
    # far under the floor the command is capped at +1 (the controller's largest step up)
    assert floor_z_action(torch.tensor([-1.0]), torch.tensor([-0.5]), 0.005, -0.1, 0.1).item() == 1.0


def test_the_lowest_point_of_oriented_boxes_against_their_corners():
    """Brute force: the lowest of the 8 corners of each box, over random poses, against the closed form;
    and by hand: a 0.1 x 0.2 x 0.3 box at z 1 turned 90 deg about x stands on its 0.2 side (1 - 0.1)."""
    from mani_skill.utils.geometry.rotation_conversions import quaternion_to_matrix

    g = torch.Generator().manual_seed(0)
    centers, halves = torch.randn(5, 3, 3, generator=g), torch.rand(5, 3, 3, generator=g) * 0.1 + 0.01
    quats = torch.nn.functional.normalize(torch.randn(5, 3, 4, generator=g), dim=-1)
    signs = torch.tensor([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=torch.float32)
    corners = centers[:, :, None] + torch.einsum("blij,blcj->blci", quaternion_to_matrix(quats), signs * halves[:, :, None])
    assert torch.allclose(lowest_point(centers, quats, halves), corners[..., 2].amin(dim=(1, 2)), atol=1e-6)
    turned = torch.tensor([[[math.cos(math.pi / 4), math.sin(math.pi / 4), 0.0, 0.0]]])
    assert lowest_point(torch.tensor([[[0.0, 0.0, 1.0]]]), turned, torch.tensor([[[0.05, 0.1, 0.15]]])).item() == \
        pytest.approx(0.9, abs=1e-6)


def test_bad_floors_links_and_control_modes_are_refused_with_what_is_allowed():
    assert check_gripper_floor(None, [], "pd_joint_delta_pos", None, "X", "fetch") is None
    assert check_gripper_floor(0.005, HAND, "pd_ee_delta_pos", HAND, "X", "panda") == 0.005
    for bad in (-0.01, 0.5, "0.01", True):
        with pytest.raises(ValueError, match=rf"X: gripper_floor={bad!r}; allowed: null \(off\) or a height"):
            check_gripper_floor(bad, HAND, "pd_ee_delta_pos", None, "X", "panda")
    with pytest.raises(ValueError, match=r"X: gripper_floor=0.005 needs gripper_links, .*; got \[\]"):
        check_gripper_floor(0.005, [], "pd_ee_delta_pos", None, "X", "panda")
    with pytest.raises(ValueError, match=r"X: gripper_floor=0.005 is for the Panda .*; got robot_uids=fetch"):
        check_gripper_floor(0.005, HAND, "pd_ee_delta_pos", None, "X", "fetch")
    with pytest.raises(ValueError, match=r"O3FGrasp-v0: gripper_floor=0.02 needs control_mode=pd_ee_delta_pos .*; got "
                                         "control_mode=pd_joint_delta_pos"):
        gym.make("O3FGrasp-v0", num_envs=1, gripper_floor=0.02, control_mode="pd_joint_delta_pos")
    with pytest.raises(ValueError, match=r"O3FMobileGrasp-v0: gripper_floor=0.02 is for the Panda .*; got robot_uids=fetch"):
        gym.make("O3FMobileGrasp-v0", num_envs=1, gripper_floor=0.02, control_mode="pd_ee_delta_pos")
    with pytest.raises(ValueError, match=r"O3FGrasp-v0: gripper_links names \['panda_tcp'\], not links with collision "
                                         r"geometry; allowed: \['panda_link0'"):
        gym.make("O3FGrasp-v0", num_envs=1, gripper_floor=0.005, gripper_links=["panda_hand", "panda_tcp"])


def _dive(gripper_floor, numpy_actions: bool = False, tilt: float = 0.0) -> tuple[float, float, bool]:
    """The Panda over a bare table spot (no cube within 10 cm, checked), its hand tilted by `tilt` rad about
    the world x axis (pd_ee_delta_pos then holds that orientation), then commanded straight down at full
    speed with open fingers for 15 control steps: (the lowest tcp z, the lowest point of the hand's boxes,
    any table collision)."""
    env = gym.make("O3FGrasp-v0", num_envs=1, level="easy", obs_mode="none", reward_mode="none",
                   gripper_floor=gripper_floor)
    u = env.unwrapped
    try:
        env.reset(seed=3)
        spot = torch.tensor([-0.05, 0.25, 0.14])
        centres = u._slots_view.pose.p.view(-1, 3)[u.object_active.view(-1)]
        assert (centres[:, :2] - spot[:2]).norm(dim=1).min() > 0.10, "a cube stands where the test dives"
        if tilt:  # the same arm posture but the hand turned: the controller keeps what it finds
            tilt_hand(env, tilt)
        for _ in range(60):  # to 14 cm over the spot
            a = torch.zeros(4)
            a[:3], a[3] = ((spot - u.agent.tcp.pose.p[0]) / 0.1).clamp(-1, 1), 1.0
            env.step(a[None])
        assert abs(u.agent.tcp.pose.p[0, 2].item() - 0.14) < 0.01
        index = torch.tensor([u.link_names.index(n) for n in HAND])
        lowest_tcp, lowest_box, hit = 1.0, 1.0, False
        for _ in range(15):
            a = np.array([0.0, 0.0, -1.0, 1.0], dtype=np.float32)
            _, _, _, _, info = env.step(a if numpy_actions else torch.from_numpy(a)[None])
            lowest_tcp = min(lowest_tcp, u.agent.tcp.pose.p[0, 2].item())
            box = lowest_point(*(x[:, index] for x in u.link_boxes())).item()
            lowest_box, hit = min(lowest_box, box), hit or bool(info["fail_table_collision"].any())
        return lowest_tcp, lowest_box, hit
    finally:
        env.close()


def test_a_full_speed_dive_onto_the_table_collides_without_the_floor_and_stops_at_it_with_it():
    tcp, box, hit = _dive(None)
    assert hit and tcp < 0.012 and box < 0.001  # the finger boxes reach the table top at ~9 mm of tcp height
    for numpy_actions in (False, True):  # gym's 1-D numpy action as well as a batched tensor
        tcp, box, hit = _dive(0.005, numpy_actions)
        assert not hit and 0.003 < box < 0.007 and 0.013 < tcp < 0.017  # level: the finger boxes 1 cm under the tcp


def test_a_tilted_hand_is_stopped_higher_where_a_tcp_height_alone_would_let_it_hit():
    """Tilted 45 deg, the hand reaches lower than the tcp: without the floor the dive hits the table with the
    tcp over 3 cm up (a floor on the tcp's height at 0.015 would not have stopped it); with it the lowest
    box stops at the floor and the tcp stays over 4 cm up."""
    tcp, box, hit = _dive(None, tilt=math.radians(45))
    assert hit and tcp > 0.03
    tcp, box, hit = _dive(0.005, tilt=math.radians(45))
    assert not hit and 0.003 < box < 0.007 and tcp > 0.04
