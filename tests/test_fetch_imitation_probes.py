"""scripts/probe_fetch_imitation.py and scripts/probe_student_beside_teacher.py: what they compute, on
synthetic data (docs/results.md, "O3FMobileGrasp-v0: the arm's twist")."""

import pytest
import torch
from tensordict import TensorDict

from conftest import load_script
from o3f_maniskill.config import load_agent_config


def _obs(n: int, generator) -> TensorDict:
    return TensorDict(oet=torch.randint(0, 6, (n, 1, 9, 9, 5), dtype=torch.uint8, generator=generator),
                      joints=torch.randn(n, 8, generator=generator), option=torch.randn(n, 7, generator=generator),
                      gripper=torch.randn(n, 6, generator=generator), batch_size=[n])


def test_the_imitation_probe_scores_a_learnable_label_high_and_noise_at_or_below_zero():
    probe = load_script("probe_fetch_imitation")
    agent = load_agent_config("o3f_cpu_mobile")
    g = torch.Generator().manual_seed(0)
    obs = _obs(3000, g)
    smooth = obs["joints"][:, :2] @ torch.tensor([[1.0, -0.5], [0.5, 2.0]])  # a linear map of what it sees
    noise = torch.randn(3000, 2, generator=g)  # nothing it sees predicts it
    r2 = probe.fit_r2(agent, obs, torch.cat([smooth, noise], dim=1), iters=400, seed=0)
    assert r2.shape == (4,)
    assert (r2[:2] > 0.8).all(), r2
    assert (r2[2:] < 0.05).all(), r2  # held out: a fit of noise does not carry over


def test_the_imitation_probe_cuts_the_gripper_group_and_takes_the_recipes_fine_offsets():
    probe = load_script("probe_fetch_imitation")
    obs = _obs(4, torch.Generator().manual_seed(1))
    obs["gripper"] = torch.arange(48.0).reshape(4, 12)
    cut = probe.cut_gripper(obs, 9)
    assert torch.equal(cut["gripper"], obs["gripper"][:, :9]) and obs["gripper"].shape == (4, 12)  # a copy
    assert torch.equal(cut["joints"], obs["joints"])
    agent = load_agent_config("o3f_cpu_mobile")
    states = probe.recipe_o3f(agent)["states"]
    assert states["gripper_fine_range"] == agent["o3f"]["states"]["gripper_fine_range"] and states["goal_fine_range"] > 0
    assert [n for _, n in probe.GRIPPER_CUTS] == [6, 9, 12]
    for off in ("gripper_fine_range", "goal_fine_range"):  # the other one on: each is checked
        states = dict(agent["o3f"]["states"], **{off: None})
        with pytest.raises(ValueError, match=rf"{off}=None"):
            probe.recipe_o3f(dict(agent, o3f=dict(agent["o3f"], states=states)))


def test_the_side_by_side_probe_reads_a_twist_as_scaled_and_clipped_and_joint_steps_through_the_jacobian():
    probe = load_script("probe_student_beside_teacher")
    scale = torch.tensor([0.07] * 3 + [0.3] * 3)
    twist = torch.tensor([[0.5, -2.0, 0.0, 1.0, 0.0, -0.5, 0.9, 0, 0, 0, 0, 0]])
    got = probe.asked_twist(twist, None, None, "pd_ee_twist", scale)
    assert torch.allclose(got, torch.tensor([[0.035, -0.07, 0.0, 0.3, 0.0, -0.15]]))  # -2 clipped to -1

    class Teacher:  # J: joint i moves the tcp along axis i % 6 by 1 m per rad
        cfg = {"joint_scale": 0.1}
        ik = type("IK", (), {"jacobian": staticmethod(lambda q: torch.eye(6, 7).expand(q.shape[0], 6, 7))})

    joints = torch.tensor([[1.0, -0.5, 0.0, 0.0, 0.2, 0.0, 1.0, 0.9, 0, 0, 0, 0, 0]])
    got = probe.asked_twist(joints, Teacher(), torch.zeros(1, 7), "pd_joint_delta_pos", scale)
    assert torch.allclose(got, torch.tensor([[0.1, -0.05, 0.0, 0.0, 0.02, 0.0]]))  # 0.1 rad an action unit


def test_the_trace_probe_takes_a_test_episodes_seed_as_eval_py_builds_it():
    from o3f_maniskill.config import load_env_config
    from o3f_maniskill.evaluation import build_test_set

    probe = load_script("probe_student_beside_teacher")
    test_set = build_test_set(load_env_config("O3FMobileGrasp-v0"), 0, 8, 0, ["random"])
    assert [probe.episode_seed(k) for k in (0, 7)] == [test_set[0].seed, test_set[7].seed]
    for bad in (-1, 10_000):
        with pytest.raises(ValueError, match=rf"--test-episode={bad}: a random test episode's index, 0..9999"):
            probe.episode_seed(bad)
