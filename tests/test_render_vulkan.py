"""Rendering through lavapipe, and the clear error when there is no Vulkan device."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import make_grasp_env
from o3f_maniskill.vulkan import VulkanUnavailableError, is_vulkan_error, vulkan_errors_explained

REPO = Path(__file__).resolve().parents[1]


def test_human_render_frame_is_not_blank_and_shows_the_cyan_target():
    env = make_grasp_env(render_mode="rgb_array", render_backend="gpu")  # lavapipe on CPU machines
    try:
        env.reset(seed=0)
        frame = env.render()[0].numpy()
        assert frame.shape == (512, 512, 3) and frame.dtype == np.uint8
        assert frame.std() > 10
        r, g, b = (frame[..., i].astype(int) for i in range(3))
        cyan = (g > 120) & (b > 120) & (r < 90)
        assert cyan.sum() > 20  # the target cube is in view
    finally:
        env.close()


def test_sapien_vulkan_errors_become_one_clear_error():
    with pytest.raises(VulkanUnavailableError, match="mesa-vulkan-drivers") as err:
        with vulkan_errors_explained():
            raise RuntimeError("failed to find a rendering device")
    assert err.value.__cause__ is None and err.value.__suppress_context__
    with pytest.raises(RuntimeError, match="unrelated"):
        with vulkan_errors_explained():
            raise RuntimeError("unrelated")
    assert is_vulkan_error(RuntimeError("vk::createInstanceUnique: ErrorIncompatibleDriver"))
    assert not is_vulkan_error(ValueError("Vulkan"))


def _run_without_vulkan(code):
    env = dict(os.environ, VK_ICD_FILENAMES="/nonexistent/icd.json", VK_DRIVER_FILES="/nonexistent/icd.json")
    return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, cwd="/tmp")


def test_missing_vulkan_driver_gets_the_install_hint():
    res = _run_without_vulkan(
        "import gymnasium as gym, o3f_maniskill\n"
        "try:\n"
        "    gym.make('O3FGrasp-v0', sim_backend='physx_cpu')\n"
        "except o3f_maniskill.VulkanUnavailableError as e:\n"
        "    print('CLEAR:', e)\n"
    )
    assert res.returncode == 0, res.stderr
    assert "CLEAR:" in res.stdout and "mesa-vulkan-drivers" in res.stdout and "render_backend='none'" in res.stdout


def test_physics_only_runs_without_any_vulkan_driver():
    res = _run_without_vulkan(
        "import gymnasium as gym, o3f_maniskill\n"
        "env = gym.make('O3FGrasp-v0', sim_backend='physx_cpu', render_backend='none')\n"
        "env.reset(seed=0); env.step(env.action_space.sample()); print('OK')\n"
    )
    assert res.returncode == 0 and "OK" in res.stdout, res.stderr


def _fake_tools(tmp_path, mesa_version):
    """A PATH where `id` says non-root and dpkg-query reports the given Mesa version."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    (bin_dir / "id").write_text("#!/bin/sh\necho 1000\n")
    (bin_dir / "dpkg-query").write_text(f"#!/bin/sh\necho 'installed {mesa_version}'\n")
    for f in bin_dir.iterdir():
        f.chmod(0o755)
    return dict(os.environ, PATH=f"{bin_dir}:{os.environ['PATH']}")


def test_setup_script_prints_the_exact_command_when_not_root_and_mesa_too_old(tmp_path):
    if Path("/usr/share/vulkan/icd.d/nvidia_icd.json").exists():
        pytest.skip("an NVIDIA Vulkan driver is present: the script has nothing to do")
    env = _fake_tools(tmp_path, "22.3.6-1+deb12u1")
    res = subprocess.run(["bash", str(REPO / "scripts/ensure_vulkan.sh")], env=env, capture_output=True, text=True)
    assert res.returncode == 1
    assert "mesa-vulkan-drivers" in res.stderr and "apt-get install" in res.stderr and "22.3" in res.stderr


def test_setup_script_accepts_a_new_enough_lavapipe(tmp_path):
    env = _fake_tools(tmp_path, "25.0.7-2~bpo12+1")
    res = subprocess.run(["bash", str(REPO / "scripts/ensure_vulkan.sh")], env=env, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert "25.0.7" in res.stdout or "NVIDIA" in res.stdout


def test_collect_runs_physics_only_without_vulkan_and_the_fetch_task_says_why_it_cannot():
    res = _run_without_vulkan(
        "import gymnasium as gym, o3f_maniskill\n"
        "env = gym.make('O3FCollect-v0', sim_backend='physx_cpu', render_backend='none')\n"
        "env.reset(seed=0); env.step(env.action_space.sample()); print('OK')\n"
        "try:\n"
        "    gym.make('O3FMobileGrasp-v0', sim_backend='physx_cpu', render_backend='none')\n"
        "except o3f_maniskill.VulkanUnavailableError as e:\n"
        "    print('CLEAR:', e)\n"
    )
    assert res.returncode == 0 and "OK" in res.stdout, res.stderr
    # SAPIEN's URDF loader makes render materials for the Fetch's coloured links, physics-only or not
    assert "CLEAR:" in res.stdout and "mesa-vulkan-drivers" in res.stdout
