"""Differential IK (o3f_maniskill/arm_ik.py) on the Fetch's arm: its Jacobian against finite differences
of the forward kinematics, the step against the twist it was asked for, the null space, the step limit."""

import pytest
import torch
from mani_skill.agents.robots.fetch.fetch import Fetch

from o3f_maniskill.arm_ik import DifferentialIK
from o3f_maniskill.config import load_agent_config

FETCH = load_agent_config("o3f")["scripted_executor_fetch"]["joints"]
ROOT, EE = FETCH["ik_links"]


def _ik(damping=0.0, null_gain=0.0, max_step=10.0):
    return DifferentialIK(Fetch.urdf_arm_ik_path, EE, ROOT, FETCH["arm_joints"], FETCH["ik_rest"], damping, null_gain,
                          max_step)


def _postures(n=4, seed=0):
    g = torch.Generator().manual_seed(seed)
    rest = torch.tensor(FETCH["ik_rest"])
    return rest + 0.4 * (2 * torch.rand(n, 7, generator=g) - 1)


def _fk(ik, q):
    m = ik.chain.forward_kinematics(q).get_matrix()
    return m[:, :3, 3], m[:, :3, :3]


def test_the_jacobian_matches_finite_differences_of_the_forward_kinematics():
    ik = _ik()
    q = _postures().double()
    ik.chain = ik.chain.to(dtype=torch.float64)
    j = ik.jacobian(q)
    eps = 1e-6
    p0, r0 = _fk(ik, q)
    for i in range(7):
        dq = torch.zeros_like(q)
        dq[:, i] = eps
        p1, r1 = _fk(ik, q + dq)
        assert torch.allclose((p1 - p0) / eps, j[:, :3, i], atol=1e-5)
        w = (r1 @ r0.transpose(1, 2) - torch.eye(3, dtype=q.dtype)) / eps  # skew matrix of the angular velocity
        assert torch.allclose(torch.stack([w[:, 2, 1], w[:, 0, 2], w[:, 1, 0]], 1), j[:, 3:, i], atol=1e-5)


def test_the_step_makes_the_twist_and_the_posture_pull_stays_in_the_null_space():
    q = _postures()
    twist = torch.tensor([[0.01, -0.02, 0.015, 0.03, -0.01, 0.02]]).expand(4, 6)
    plain = _ik()(q, twist)
    pulled = _ik(null_gain=0.5)(q, twist)
    j = _ik().jacobian(q)
    assert torch.allclose((j @ plain[..., None])[..., 0], twist, atol=1e-4)
    assert torch.allclose((j @ pulled[..., None])[..., 0], twist, atol=1e-4)  # the pull moves no end effector
    assert not torch.allclose(pulled, plain, atol=1e-3)  # but it does move joints
    # the pull goes towards the rest posture: the distance to it falls for a twist of zero
    rest = torch.tensor(FETCH["ik_rest"])
    still = _ik(null_gain=0.5)(q, torch.zeros(4, 6))
    assert ((q + 0.1 * still - rest).norm(dim=1) < (q - rest).norm(dim=1)).all()


def test_a_step_over_the_limit_is_scaled_as_a_whole_and_damping_bounds_a_singular_one():
    q = _postures(1)
    twist = torch.tensor([[0.3, 0.0, -0.2, 0.0, 0.0, 0.5]])
    free = _ik()(q, twist)
    capped = _ik(max_step=0.05)(q, twist)
    assert capped.abs().max() == pytest.approx(0.05)
    assert torch.allclose(capped / capped.norm(), free / free.norm(), atol=1e-5)  # same direction
    straight = torch.zeros(1, 7)  # the arm stretched out: a singular posture
    assert torch.isfinite(_ik(damping=0.05)(straight, twist)).all()  # undamped, J J^T has no inverse there
    near = straight + 1e-3  # just off it: the undamped step blows up, the damped one stays bounded
    assert _ik(damping=0.05)(near, twist).abs().max() < 0.01 * _ik(max_step=1e9)(near, twist).abs().max()


def test_bad_settings_name_what_is_allowed():
    with pytest.raises(ValueError, match="must be the same, in order"):
        DifferentialIK(Fetch.urdf_arm_ik_path, EE, ROOT, list(reversed(FETCH["arm_joints"])), FETCH["ik_rest"], 0, 0, 1)
    with pytest.raises(ValueError, match="one angle per arm joint"):
        DifferentialIK(Fetch.urdf_arm_ik_path, EE, ROOT, FETCH["arm_joints"], [0.0] * 6, 0, 0, 1)
    with pytest.raises(ValueError, match="max_step > 0"):
        _ik(max_step=0.0)


def test_a_continuous_joint_is_pulled_back_the_short_way_a_limited_one_straight():
    import math

    ik = _ik(null_gain=0.5)
    assert ik.continuous.tolist() == [False, False, True, False, True, False, True]  # the Fetch's three rolls
    rest = torch.tensor(FETCH["ik_rest"])
    q = rest.clone()[None]
    q[0, 6] += 2 * math.pi - 0.1  # the wrist roll wound once round, 0.1 short of its rest angle
    assert ik.posture_pull(q)[0, 6].item() == pytest.approx(0.5 * 0.1, abs=1e-5)  # on to rest + 2 pi, not back
    q = rest.clone()[None]
    q[0, 5] = -2.1  # wrist flex near its lower limit (-2.16), 3.15 rad from rest: straight back up, no wrap
    assert ik.posture_pull(q)[0, 5].item() == pytest.approx(0.5 * (rest[5].item() + 2.1), abs=1e-5)
