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


def test_link_boxes_of_the_merged_view_are_each_envs_own_links():
    """The one merged pose read (link-major) regrouped as (B, L): each env's row is its own links' poses."""
    env = gym.make("O3FGrasp-v0", num_envs=3, sim_backend="physx_cuda", render_backend="none")
    try:
        env.reset(seed=[0, 1, 2])
        u = env.unwrapped
        action = torch.zeros(env.action_space.shape, device="cuda")
        action[1, 2] = 1.0  # only env 1's arm moves: the envs' link poses differ
        for _ in range(5):
            env.step(action)
        _, quats, _ = u.link_boxes()
        for i, link in enumerate(u.box_links):
            assert torch.equal(quats[:, i], link.pose.q), link.name
    finally:
        env.close()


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
    from o3f_maniskill.batched_env import make_vec_env
    from o3f_maniskill.executor_env import ExecutorVecEnv

    from o3f_maniskill.agents.proposers import SampledOptions, give_options, start_options

    ex = ExecutorVecEnv(make_vec_env("O3FGrasp-v0", 16, backend="gpu"), seed=0)
    try:
        proposer = SampledOptions.for_env(ex)
        start_options(ex, proposer)
        for _ in range(5):
            obs, rew, dones, extras = ex.step(torch.zeros(16, ex.num_actions, device="cuda"))
            obs = give_options(ex, proposer, dones, extras["outcome"].episode_over)
        assert obs["oet"].device.type == "cuda" and obs["oet"].dtype == torch.uint8
        assert rew.shape == (16,) and torch.isfinite(rew).all()
    finally:
        ex.env.close()


@pytest.mark.parametrize("env_id", ["O3FGrasp-v0", "O3FCollect-v0", "O3FMobileGrasp-v0"])
def test_every_task_steps_and_resets_subsets_on_cuda(env_id):
    from o3f_maniskill.batched_env import make_vec_env
    from o3f_maniskill.executor_env import ExecutorVecEnv

    env = make_vec_env(env_id, 8, backend="gpu")
    try:
        from o3f_maniskill.agents.proposers import SampledOptions, give_options, start_options

        venv = ExecutorVecEnv(env, seed=0)
        proposer = SampledOptions.for_env(venv)
        start_options(venv, proposer)
        for _ in range(3):
            _, _, dones, extras = venv.step(torch.zeros(8, venv.num_actions, device="cuda"))
            give_options(venv, proposer, dones, extras["outcome"].episode_over)
        before = env.reset(mask=torch.zeros(8, dtype=torch.bool, device="cuda"))["object_centers"].clone()
        mask = torch.zeros(8, dtype=torch.bool, device="cuda")
        mask[[1, 6]] = True
        after = env.reset(mask=mask)["object_centers"]
        assert torch.equal(after[~mask], before[~mask])  # partial resets leave the other envs alone
        assert not torch.equal(after[mask], before[mask])
        assert torch.isfinite(venv.get_observations()["option"]).all()
    finally:
        env.close()


def test_a_full_contact_buffer_is_raised_not_ignored():
    from o3f_maniskill.physx_watch import ContactBufferOverflow
    from o3f_maniskill.batched_env import make_vec_env

    tiny = dict(gpu_memory_config=dict(max_rigid_contact_count=64, max_rigid_patch_count=64))
    env = make_vec_env("O3FGrasp-v0", 64, backend="gpu", level="hard", sim_config=tiny)
    try:
        env.reset(seed=0)
        with pytest.raises(ContactBufferOverflow, match="max_rigid_contact_count"):
            for _ in range(20):  # 64 hard scenes, ~9 cubes each on the table: far over 64 contacts
                env.step(torch.zeros(64, env.action_dim, device="cuda"))
    finally:
        env.close()


def _primitive_outcomes(backend: str, seeds: list[int]) -> list[tuple]:
    """Scripted primitives on one-free-cube easy scenes: grasp the target (contact-based success) in
    even envs, drive the closed fingers 5 cm into the table (contact-based collision) in odd ones."""
    import yaml
    from pathlib import Path

    from o3f_maniskill.config import load_o3f_config, task_defaults
    from o3f_maniskill.primitives import GRASP, PUSH, PrimitiveVecEnv
    from o3f_maniskill.batched_env import make_vec_env

    cfg = yaml.safe_load((Path(__file__).parents[1] / "configs" / "agent" / "vpg.yaml").read_text())["primitives"]
    levels = dict(task_defaults("O3FGrasp-v0", {})["levels"],
                  easy={"on_top": [0, 0], "sides": [0, 0], "under": [0, 0], "free": [1, 1]})
    out = []
    for k, seed in enumerate(seeds):  # one env at a time: the same episode on both backends
        env = make_vec_env("O3FGrasp-v0", 1, backend=backend, control_mode="pd_ee_delta_pose", level="easy",
                           levels=levels, free_yaw=False, **({"in_process": True} if backend == "cpu" else {}))
        try:
            press = dict(cfg, push_height=-0.05) if k % 2 else cfg
            venv = PrimitiveVecEnv(env, load_o3f_config("cpu"), press, seed=seed)
            lo = torch.tensor(venv.heightmaps.grid.lower[:2])
            xy = venv.scene()["object_centers"][0, 0, :2].cpu()
            if k % 2:
                xy = xy + torch.tensor([0.0, 0.12])  # bare table beside the target
            i, j = ((xy - lo) / venv.heightmaps.voxel_size).floor().long().tolist()
            action = torch.tensor([[PUSH if k % 2 else GRASP, 0, i, j]], device=env.device)
            _, _, _, extras = venv.step(action)
            ep = extras["outcome"]
            out.append((bool(ep.success[0]), bool(ep.fail_table_collision[0])))
        finally:
            env.close()
    return out


def test_scripted_primitives_end_the_same_on_cpu_and_cuda():
    """Identical episode semantics where PhysX allows: the same seeded scenes and scripted motions
    give the same success / collision outcome on both backends (contact queries on merged actors)."""
    seeds = [11, 12, 13, 14]
    cpu, gpu = _primitive_outcomes("cpu", seeds), _primitive_outcomes("gpu", seeds)
    assert cpu == gpu
    assert [o[0] for o in cpu[::2]] == [True, True] and [o[1] for o in cpu[1::2]] == [True, True]


def test_removed_objects_leave_the_gpu_scene():
    """VPG's obstacle removal on physx_cuda: parked after the next step, in that env only."""
    from o3f_maniskill.batched_env import make_vec_env

    env = make_vec_env("O3FGrasp-v0", 2, backend="gpu", level="easy")
    try:
        before = env.reset(seed=0)["object_centers"].clone()
        mask = torch.zeros(2, before.shape[1], dtype=torch.bool, device="cuda")
        mask[0, 1] = True
        env.remove_objects(mask)
        after = env.step(torch.zeros(2, env.action_dim, device="cuda"))[0]
        assert float(after["object_centers"][0, 1, 2]) < 0 and not bool(after["object_active"][0, 1])
        assert torch.allclose(after["object_centers"][1], before[1], atol=2e-3)  # env 1 untouched
    finally:
        env.close()
