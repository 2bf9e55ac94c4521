"""scripts/probe_side_push.py on the real sim: a cube touching the target on the fingers' axis is
lifted by the top-down grasp only after the push along the other axis (docs/results.md, "Free goals")."""

import importlib.util
from pathlib import Path

import gymnasium as gym
import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "probe_side_push.py"


@pytest.fixture(scope="module")
def probe_module():
    spec = importlib.util.spec_from_file_location("probe_side_push", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_push_frees_a_cube_the_grasp_alone_cannot_take(probe_module):
    env = gym.make("O3FGrasp-v0", num_envs=1, sim_backend="physx_cpu", obs_mode="state", render_backend="none")
    try:
        pushed = probe_module.probe(env, seed=1, push=0.10, height=0.02)
        alone = probe_module.probe(env, seed=1, push=0.0, height=0.02)
    finally:
        env.close()
    assert abs(pushed["side_dy"]) == pytest.approx(0.052, abs=0.005)  # a cube on the y side, touching
    assert pushed["lifted"] and pushed["cube_moved"] > 0.08 and pushed["target_moved"] < 0.10
    assert not pushed["table_contact"]
    assert not alone["lifted"]
