"""The held orientation (o3f_maniskill/held_orientation.py, ours): the step back by hand, the config's
checks, and the real Panda tilted 40 deg: pd_ee_delta_pos keeps the tilt, the held mode turns it back
while the same 4-D actions move the tcp as they do without it."""

import math

import gymnasium as gym
import pytest
import torch

import o3f_maniskill  # noqa: F401  (registers the tasks)
from conftest import tilt_deg, tilt_hand
from o3f_maniskill.held_orientation import check_hold_orientation, for_task, step_back


def test_the_step_back_is_the_rotation_from_the_current_orientation_to_home_scaled_by_rot_lower():
    """By hand: home the identity, the hand turned 0.05 rad about x: the rotation back is -0.05 rad about x,
    ManiSkill composes rot_lower * r, so r = -0.05 / -0.1 = 0.5 on x; the same for the quaternion's negative
    (one orientation, two signs: one rotation matrix); a turn about z (yaw) comes back on z."""
    home = torch.tensor([[1.0, 0.0, 0.0, 0.0]])
    tilted = torch.tensor([[math.cos(0.025), math.sin(0.025), 0.0, 0.0]])
    assert torch.allclose(step_back(home, tilted, -0.1), torch.tensor([[0.5, 0.0, 0.0]]), atol=1e-5)
    assert torch.allclose(step_back(home, -tilted, -0.1), torch.tensor([[0.5, 0.0, 0.0]]), atol=1e-5)
    yawed = torch.tensor([[math.cos(0.1), 0.0, 0.0, math.sin(0.1)]])
    assert torch.allclose(step_back(home, yawed, -0.1), torch.tensor([[0.0, 0.0, 2.0]]), atol=1e-5)
    assert torch.allclose(step_back(yawed, yawed, -0.1), torch.zeros(1, 3), atol=1e-6)


def test_bad_settings_and_an_unwrapped_env_are_refused_with_what_is_allowed():
    assert check_hold_orientation(False, "pd_ee_twist", "X", "fetch") is False
    with pytest.raises(ValueError, match="X: hold_orientation='yes'; allowed: true or false"):
        check_hold_orientation("yes", "pd_ee_delta_pos", "X", "panda")
    with pytest.raises(ValueError, match="X: hold_orientation=true is for the Panda .robot_uids=panda.; got robot_uids=fetch"):
        check_hold_orientation(True, "pd_ee_delta_pos", "X", "fetch")
    with pytest.raises(ValueError, match="O3FGrasp-v0: hold_orientation=true needs control_mode=pd_ee_delta_pos .*; "
                                         "got control_mode=pd_joint_delta_pos"):
        gym.make("O3FGrasp-v0", num_envs=1, hold_orientation=True, control_mode="pd_joint_delta_pos")
    env = gym.make("O3FGrasp-v0", num_envs=1, obs_mode="none", reward_mode="none", hold_orientation=True)
    try:
        env.reset(seed=0)
        with pytest.raises(RuntimeError, match="hold_orientation=true takes its 4-D actions through .*HeldOrientation"):
            env.step(torch.zeros(1, 7))
        held = for_task(env)
        assert held.single_action_space.shape == (4,)
        with pytest.raises(ValueError, match=r"actions have 4 columns .*; got shape \(1, 7\)"):
            held.step(torch.zeros(1, 7))
    finally:
        env.close()


def _tilted_then_moved(hold: bool) -> tuple[float, float, float]:
    """Reset, tilt the hand 40 deg, then 20 steps of +x at 0.2 with open fingers: (the tilt before and after,
    the tcp's x travel)."""
    env = for_task(gym.make("O3FGrasp-v0", num_envs=1, level="easy", obs_mode="none", reward_mode="none",
                            hold_orientation=hold))
    u = env.unwrapped
    try:
        env.reset(seed=3)
        tilt_hand(env, math.radians(40))
        before, x0 = tilt_deg(env), u.agent.tcp.pose.p[0, 0].item()
        for _ in range(20):
            env.step(torch.tensor([[0.2, 0.0, 0.0, 1.0]]))
        return before, tilt_deg(env), u.agent.tcp.pose.p[0, 0].item() - x0
    finally:
        env.close()


def test_a_tilted_hand_is_turned_back_when_held_and_kept_tilted_otherwise_with_the_same_moves():
    before, after, travel = _tilted_then_moved(hold=False)
    assert before > 35 and after > 35  # ManiSkill's pd_ee_delta_pos: the tilt stays
    held_before, held_after, held_travel = _tilted_then_moved(hold=True)
    assert held_before > 35 and held_after < 5  # back to the reset orientation (2-3 deg off level)
    assert travel > 0.1 and abs(held_travel - travel) < 0.02  # 20 steps of 0.02 m commanded
