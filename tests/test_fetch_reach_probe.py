"""scripts/probe_fetch_reach.py: the orientation error on hand values, and, on the real sim, the Fetch's
gripper held turned by pd_ee_delta_pose reaching far lower than pd_ee_delta_pos lets it (docs/results.md,
"O3FMobileGrasp-v0: a first Fetch teacher")."""

import math

import gymnasium as gym
import pytest
import torch

from conftest import load_script


@pytest.fixture(scope="module")
def probe_module():
    return load_script("probe_fetch_reach")


def test_tilt_is_the_rotation_angle_between_orientations(probe_module):
    identity = torch.tensor([1.0, 0.0, 0.0, 0.0])
    quarter_x = torch.tensor([math.cos(math.pi / 4), math.sin(math.pi / 4), 0.0, 0.0])
    assert probe_module.tilt_deg(identity, quarter_x) == pytest.approx(90.0, abs=1e-3)
    assert probe_module.tilt_deg(quarter_x, -quarter_x) == pytest.approx(0.0, abs=0.1)  # q and -q: one orientation


def test_the_turned_gripper_held_by_pd_ee_delta_pose_goes_below_the_position_modes_floor(probe_module):
    env = gym.make("O3FMobileGrasp-v0", num_envs=1, sim_backend="physx_cpu", obs_mode="none", render_backend="none",
                   control_mode="pd_ee_delta_pose")
    try:
        lowest = probe_module.lowest_reach(env, seed=0, reach=0.65, torso=0.386, min_down=0.6, roll=math.pi / 2)
    finally:
        env.close()
    # pd_ee_delta_pos bottoms out at 0.11-0.14 m pointing down (its probe); a rotation command of the
    # wrong sign (rot_lower is -0.1) turns the gripper away from its goal and stops this at the start
    assert lowest is not None and lowest < 0.09
