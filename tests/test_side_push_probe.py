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


def test_the_scripted_teacher_pushes_such_a_cube_clear_then_lifts_it():
    """The teacher itself (agents/scripted.py with the push) on the same scene: the stack taken off,
    an option for the y-side cube; within 60 steps it is pushed clear and carried up."""
    import torch
    from tensordict import TensorDict

    from o3f_maniskill.agents.scripted import ScriptedExecutor
    from o3f_maniskill.config import load_agent_config, load_o3f_config
    from o3f_maniskill.options import Option
    from o3f_maniskill.states import StateBuilder

    env = gym.make("O3FGrasp-v0", num_envs=1, sim_backend="physx_cpu", obs_mode="state", render_backend="none")
    try:
        u = env.unwrapped
        env.reset(seed=1, options=dict(level="hard"))
        p, active = u.object_poses()[0][0], u.object_active[0]
        stacked = active & (p[:, 2] > p[0, 2] + 0.025) & ((p[:, :2] - p[0, :2]).norm(dim=1) < 0.03)
        u.remove_objects(stacked[None])
        _, _, _, _, info = env.step(torch.tensor([[0.0, 0.0, 0.0, 1.0]]))
        p = u.object_poses()[0][0]
        d = p - p[0]
        side = (d[:, 0].abs() < 0.015) & (d[:, 1].abs() > 0.04) & (d[:, 1].abs() < 0.065) & (p[:, 2] < 0.04)
        side[0] = False
        s = int(side.nonzero()[0])
        start, target = p[s].clone(), p[0].clone()
        fingers = tuple(load_o3f_config("cpu")["sampler"]["finger_clearance"])
        teacher = ScriptedExecutor(load_agent_config("o3f")["scripted_executor"])
        option = Option(torch.tensor([s]), torch.tensor([[0.1, float(start[1]) - 0.05, 0.025]]), torch.tensor([False]))
        pushed_first = None
        top = 0.0
        for _ in range(60):
            obs = u.o3f_observation(info)
            vec = StateBuilder.teacher(obs, option, obs["object_centers"][:, s], fingers)
            if pushed_first is None:
                pushed_first = vec[0, -1].item()
            _, _, _, _, info = env.step(teacher(TensorDict(teacher=vec, batch_size=[1])))
            top = max(top, u.object_poses()[0][0, s, 2].item())
        p = u.object_poses()[0][0]
    finally:
        env.close()
    assert pushed_first == 1.0  # the option began in push mode
    assert top > start[2].item() + 0.03  # then the cube was grasped and carried up
    assert (p[0] - target).norm().item() < 0.10  # the target stayed (the option's displacement limit)
