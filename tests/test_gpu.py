"""physx_cuda checks: they skip cleanly without CUDA (run them on a GPU machine: pytest -m gpu)."""

import gymnasium as gym
import pytest
import torch

import o3f_maniskill  # noqa: F401

pytestmark = [pytest.mark.gpu, pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")]


def _centers(env):
    return env.unwrapped.object_poses()[0].cpu()


def test_same_seed_same_scene_on_cpu_and_cuda():
    gpu = gym.make("O3FGrasp-v0", num_envs=3, sim_backend="physx_cuda", render_backend="none")
    cpu = gym.make("O3FGrasp-v0", num_envs=1, sim_backend="physx_cpu", render_backend="none")
    try:
        gpu.reset(seed=[5, 6, 7])
        for i, seed in enumerate([5, 6, 7]):
            cpu.reset(seed=seed)
            active = cpu.unwrapped.object_active[0]
            assert torch.equal(gpu.unwrapped.object_active[i].cpu(), active)
            assert torch.allclose(_centers(gpu)[i][active], _centers(cpu)[0][active], atol=1e-5)
    finally:
        gpu.close()
        cpu.close()


def test_partial_reset_leaves_the_other_envs_untouched():
    env = gym.make("O3FGrasp-v0", num_envs=4, sim_backend="physx_cuda", render_backend="none")
    try:
        env.reset(seed=[0, 1, 2, 3])
        before = _centers(env)
        env.reset(options=dict(env_idx=torch.tensor([2], device="cuda")))
        after = _centers(env)
        assert torch.equal(after[[0, 1, 3]], before[[0, 1, 3]])
        assert not torch.equal(after[2], before[2])
    finally:
        env.close()


def test_executor_vec_env_runs_on_cuda():
    from o3f_maniskill.vec_env import ExecutorVecEnv, make_vec_env

    ex = ExecutorVecEnv(make_vec_env("O3FGrasp-v0", 16, backend="gpu"), seed=0)
    try:
        for _ in range(5):
            obs, rew, dones, extras = ex.step(torch.zeros(16, ex.num_actions, device="cuda"))
        assert obs["oet"].device.type == "cuda" and obs["oet"].dtype == torch.uint8
        assert rew.shape == (16,) and torch.isfinite(rew).all()
    finally:
        ex.env.close()
