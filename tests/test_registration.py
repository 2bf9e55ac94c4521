"""Registration, construction errors, reset/step shapes for every obs mode and controller."""

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
import torch

from conftest import make_grasp_env
from o3f_maniskill.config import ENV_IDS


def test_import_registers_every_env_id():
    code = (
        "import gymnasium as gym\n"
        f"ids = {list(ENV_IDS)!r}\n"
        "assert not any(i in gym.registry for i in ids)\n"
        "import o3f_maniskill\n"
        "missing = [i for i in ids if i not in gym.registry]\n"
        "assert not missing, missing\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.parametrize("control_mode,action_dim", [("pd_ee_delta_pos", 4), ("pd_joint_delta_pos", 8)])
@pytest.mark.parametrize("obs_mode", ["state", "state_dict"])
def test_reset_step_shapes(obs_mode, control_mode, action_dim):
    env = make_grasp_env(obs_mode=obs_mode, control_mode=control_mode)
    try:
        obs, info = env.reset(seed=0)
        assert env.action_space.shape == (action_dim,)
        obs2, reward, terminated, truncated, info = env.step(env.action_space.sample())
        for o in (obs, obs2):
            if obs_mode == "state":
                assert o.shape == (1, env.observation_space.shape[-1]) and o.dtype == torch.float32
                assert torch.isfinite(o).all()
            else:
                n = env.unwrapped.num_slots
                assert o["agent"]["qpos"].shape == (1, 9)
                assert o["extra"]["object_poses"].shape == (1, n * 7)
                assert o["extra"]["object_active"].shape == (1, n)
                assert o["extra"]["target_pose"].shape == (1, 7)
        assert reward.shape == (1,) and reward.dtype == torch.float32
        assert terminated.dtype == torch.bool and truncated.dtype == torch.bool
        for key in ("success", "fail", "fail_dropped", "fail_table_collision", "grasped", "level"):
            assert info[key].shape == (1,), key
    finally:
        env.close()


def test_state_obs_matches_state_dict():
    flat, nested = make_grasp_env(obs_mode="state"), make_grasp_env(obs_mode="state_dict")
    try:
        o_flat, _ = flat.reset(seed=4)
        o_dict, _ = nested.reset(seed=4)
        assert o_flat.shape[-1] == sum(v.reshape(1, -1).shape[-1] for v in _leaves(o_dict))
        np.testing.assert_allclose(o_flat[0, :9], o_dict["agent"]["qpos"][0], atol=1e-6)
    finally:
        flat.close()
        nested.close()


def _leaves(d):
    for v in d.values():
        yield from (_leaves(v) if isinstance(v, dict) else [v])


def test_rgb_obs_mode_gives_camera_images():
    env = make_grasp_env(obs_mode="rgb", render_backend="gpu")  # falls back to the CPU (lavapipe) device
    try:
        obs, _ = env.reset(seed=0)
        rgb = obs["sensor_data"]["base_camera"]["rgb"]
        assert rgb.shape == (1, 128, 128, 3) and rgb.dtype == torch.uint8
        assert rgb.float().std() > 5  # a real image, not a blank buffer
    finally:
        env.close()


def test_unknown_option_is_named():
    with pytest.raises(TypeError, match="levle"):
        make_grasp_env(levle="hard")


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(level="insane"), "level='insane'.*easy"),
        (dict(layout=6), "layout=6.*0..5"),
        (dict(robot_uids="fetch"), "robot_uids='fetch'"),
        (dict(max_objects=4), "max_objects=4"),
    ],
)
def test_bad_config_values_raise_clear_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        make_grasp_env(**kwargs)


def test_episode_limit_is_options_times_executor_steps():
    spec = gym.spec("O3FGrasp-v0")
    assert spec.max_episode_steps == 16 * 100


@pytest.mark.parametrize("env_id", ["O3FGrasp-v0", "O3FCollect-v0", "O3FMobileGrasp-v0"])
def test_a_step_reads_the_object_poses_once_and_the_o3f_obs_holds_them(env_id, monkeypatch):
    """evaluate() reads the poses; the O3F observation (get_scene_state) and the state obs take them
    from its info instead of reading every slot's actor again."""
    env = gym.make(env_id, num_envs=1, sim_backend="physx_cpu", obs_mode="state", render_backend="none")
    try:
        env.reset(seed=0)
        u = env.unwrapped
        reads = []
        real = type(u).object_poses
        monkeypatch.setattr(type(u), "object_poses", lambda self: reads.append(1) or real(self))
        obs, _, _, _, info = env.step(torch.as_tensor(env.action_space.sample()))
        scene = u.o3f_observation(info)
        assert len(reads) == 1  # evaluate's only: the state obs and the O3F obs reused it
        centers, quats = real(u)  # a fresh read after the step: the same poses
        assert torch.equal(scene["object_centers"], centers) and torch.equal(scene["object_quats"], quats)
        assert len(u.get_scene_state()["object_centers"][0]) == u.num_slots  # without info: reads them itself
        assert len(reads) == 2
    finally:
        env.close()
