"""pd_ee_twist (o3f_maniskill/arm_twist.py) on the real simulator: the Fetch's arm takes a twist, which the
env's differential IK turns into the joint deltas the joint-mode teacher sends; bad configs fail clearly."""

import pytest
import torch

from o3f_maniskill.agents.proposers import SampledOptions, give_options, start_options
from o3f_maniskill.agents.scripted import scripted_executor_for
from o3f_maniskill.agents.scripted_fetch import FetchScriptedExecutor
from o3f_maniskill.arm_twist import check_arm_twist
from o3f_maniskill.batched_env import make_vec_env
from o3f_maniskill.config import load_agent_config, load_o3f_config, task_defaults
from o3f_maniskill.executor_env import ExecutorVecEnv

AGENT = load_agent_config("o3f")
TWIST = task_defaults("O3FMobileGrasp-v0", {})["arm_twist"]


def test_the_twist_teacher_through_the_env_sends_the_joint_teachers_deltas():
    """On one env the twist-mode teacher's 12-D actions, through the wrapper's IK, are the joint-mode teacher's
    13-D actions on the same observations, step after step (both read the same state; the IK is set up alike)."""
    env = make_vec_env("O3FMobileGrasp-v0", 1, backend="cpu", in_process=True, control_mode="pd_ee_twist")
    try:
        assert env.action_dim == 12 and env.task_cfg["control_mode"] == "pd_ee_twist"
        venv = ExecutorVecEnv(env, load_o3f_config("cpu"), seed=0)
        teacher = scripted_executor_for(AGENT, venv)
        fetch = dict(AGENT["scripted_executor_fetch"])
        joint_teacher = FetchScriptedExecutor({**AGENT["scripted_executor"], **fetch, **fetch.pop("joints")}, 13)
        to_joints = env._env.get_wrapper_attr("action")  # the wrapper's own conversion, as the env's step applies it
        proposer = SampledOptions.for_env(venv, seed=0, modes=["unblock"])
        obs = start_options(venv, proposer)
        moved = 0.0
        for _ in range(60):
            twist = teacher(obs)
            assert twist.shape == (1, 12) and twist[:, :6].abs().max() <= 1  # within the scale: never clipped
            joints = joint_teacher(obs)
            assert torch.allclose(to_joints(twist), joints, atol=1e-5), (to_joints(twist), joints)
            moved = max(moved, float(joints[:, :7].abs().max()))
            obs, _, over, extras = venv.step(twist)
            obs = give_options(venv, proposer, over, extras["outcome"].episode_over)
        assert moved > 0.1  # the arm was driven, not left still
    finally:
        env.close()


def test_worker_envs_take_twist_actions():
    """On a physx_cpu worker (the training path) the env's actions are the twist's 12 columns."""
    env = make_vec_env("O3FMobileGrasp-v0", 1, backend="cpu", control_mode="pd_ee_twist")
    try:
        assert env.action_dim == 12
        env.reset(seed=0)
        before = env.step(torch.zeros(1, 12))[0]["tcp_pos"]
        push = torch.zeros(1, 12)
        push[0, 2] = 1.0  # up along the torso's z
        for _ in range(3):
            after = env.step(push)[0]["tcp_pos"]
        rise, aside = after[0, 2] - before[0, 2], (after[0, :2] - before[0, :2]).norm()
        assert rise > 0.02 and rise > 3 * aside, (before, after)  # 3 x 7 cm asked: the arm lags its joint targets
    finally:
        env.close()


def test_a_twist_env_made_without_the_wrapper_refuses_to_step():
    """gym.make alone gives ManiSkill's joint deltas underneath: stepping it would take them for the twist."""
    import gymnasium as gym

    from o3f_maniskill.arm_twist import for_task

    env = gym.make("O3FMobileGrasp-v0", num_envs=1, sim_backend="physx_cpu", obs_mode="none", render_backend="none",
                   control_mode="pd_ee_twist")
    try:
        env.reset(seed=0)
        assert env.unwrapped.single_action_space.shape == (13,)  # ManiSkill's pd_joint_delta_pos
        with pytest.raises(RuntimeError, match="made without it .* arm_twist.for_task"):
            env.step(torch.zeros(1, 13))
        wrapped = for_task(env)
        assert wrapped.single_action_space.shape == (12,)
        wrapped.step(torch.zeros(1, 12))  # through the wrapper it steps
    finally:
        env.close()


def test_the_grasp_env_has_no_arm_twist_block():
    with pytest.raises(ValueError, match="needs the task config's arm_twist block"):
        make_vec_env("O3FGrasp-v0", 1, backend="cpu", in_process=True, control_mode="pd_ee_twist")


@pytest.mark.parametrize("change,message", [
    (dict(scale=[0.07]), "arm_twist.scale=[0.07]: two positive numbers"),
    (dict(scale=[0.07, -0.3]), "two positive numbers"),
    (dict(joint_step=0), "arm_twist.joint_step=0: a positive angle"),
])
def test_bad_arm_twist_blocks_are_refused(change, message):
    with pytest.raises(ValueError, match=message.replace("[", r"\[").replace("]", r"\]")):
        check_arm_twist({**TWIST, **change}, "O3FMobileGrasp-v0")


def test_an_arm_twist_block_without_a_key_is_named():
    missing = {k: v for k, v in TWIST.items() if k != "rest"}
    with pytest.raises(ValueError, match=r"lacks \['rest'\]"):
        check_arm_twist(missing, "O3FMobileGrasp-v0")
