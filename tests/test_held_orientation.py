"""The held orientation (o3f_maniskill/held_orientation.py, ours): the step back by hand, the config's
checks, and the real Panda tilted 40 deg: pd_ee_delta_pos keeps the tilt, the held mode turns it back
while the same 4-D actions move the tcp as they do without it."""

import math

import gymnasium as gym
import pytest
import torch

import o3f_maniskill  # noqa: F401  (registers the tasks)
from conftest import tilt_deg, tilt_hand
from o3f_maniskill.held_orientation import check_hold_orientation, for_task, step_back, tilt_deg as tilt_of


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


def test_the_tilt_is_the_angle_of_the_tcp_z_axis_from_straight_down_batched_and_sign_free():
    """A level Panda tcp is turned 180 deg about x (its z axis points down): 0 deg; a quarter turn about x puts
    z along -y: 90 deg; the identity (z up) 180 deg; q and -q are one orientation; a batch gives each its own."""
    level = [0.0, 1.0, 0.0, 0.0]
    quarter = [math.cos(math.pi / 4), math.sin(math.pi / 4), 0.0, 0.0]
    up = [1.0, 0.0, 0.0, 0.0]  # identity: the tcp's z axis up
    q = torch.tensor([level, quarter, up, [-x for x in quarter]])
    assert tilt_of(q).tolist() == pytest.approx([0.0, 90.0, 180.0, 90.0], abs=1e-3)
    # batched against one quat at a time (the angle between R @ e_z and -e_z)
    from mani_skill.utils.geometry.rotation_conversions import quaternion_to_matrix
    for one in torch.nn.functional.normalize(torch.randn(16, 4, generator=torch.Generator().manual_seed(0)), dim=1):
        z = quaternion_to_matrix(one[None])[0] @ torch.tensor([0.0, 0.0, 1.0])
        want = math.degrees(math.acos(max(-1.0, min(1.0, float(-z[2])))))
        assert float(tilt_of(one[None])[0]) == pytest.approx(want, abs=1e-3)


def test_bad_settings_and_an_unwrapped_env_are_refused_with_what_is_allowed():
    assert check_hold_orientation(False, "pd_ee_twist", "X", "fetch") is False
    assert check_hold_orientation(None, "pd_ee_twist", "X", "fetch") is False  # null: off (eval.py: as trained)
    with pytest.raises(ValueError, match="X: hold_orientation='yes'; allowed: true, false or null"):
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


def test_a_partial_reset_takes_home_only_for_the_envs_it_resets():
    """`env_idx` (GPU envs reset apart): the other envs keep their home orientation. physx_cpu runs one env
    a process, so this drives HeldOrientation.reset over a stand-in with the arm controller's one read
    (`ee_pose_at_base.q`) and a batch of three."""
    from types import SimpleNamespace

    from o3f_maniskill.held_orientation import HeldOrientation

    arm = SimpleNamespace(ee_pose_at_base=SimpleNamespace(q=torch.eye(4)[:3].clone()))
    inner = SimpleNamespace(reset=lambda **kw: ("obs", {}),
                            agent=SimpleNamespace(controller=SimpleNamespace(controllers={"arm": arm})))
    inner.unwrapped = inner
    held = HeldOrientation.__new__(HeldOrientation)  # its __init__ checks a real controller (tested above)
    held.env = inner
    held.reset()
    first = arm.ee_pose_at_base.q.clone()
    assert torch.equal(held.home, first)
    arm.ee_pose_at_base.q = torch.eye(4)[1:].clone()  # every hand has turned since
    held.reset(options=dict(env_idx=torch.tensor([1])))
    assert torch.equal(held.home[[0, 2]], first[[0, 2]]) and torch.equal(held.home[1], torch.eye(4)[2])
    held.reset(options=dict(env_idx=[0, 2]))
    assert torch.equal(held.home, torch.eye(4)[1:])
