"""scripts/probe_side_push.py on the real sim: a cube touching the target on the fingers' axis is
lifted by the top-down grasp only after the push along the other axis (docs/results.md, "Free goals")."""

import gymnasium as gym
import pytest

from conftest import load_script


@pytest.fixture(scope="module")
def probe_module():
    return load_script("probe_side_push")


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


def _y_side_option(turn: bool) -> dict:
    """The hard scene of seed 1, its stack taken off, an option for the cube touching the target on the
    y axis, run for 60 steps by the scripted teacher: the pushing one on pd_ee_delta_pos (`turn`
    False) or the turning one on pd_ee_delta_pose. -> the option's first push_dir and grasp_turn,
    the cube's start, its highest z, how far it moved in xy before it rose 1 cm, the target's shift."""
    import torch
    from tensordict import TensorDict

    from o3f_maniskill.agents.scripted import ScriptedExecutor
    from o3f_maniskill.config import load_agent_config, load_o3f_config
    from o3f_maniskill.options import Option
    from o3f_maniskill.primitives import closing_angle
    from o3f_maniskill.states import StateBuilder, teacher_fields

    mode, dim = ("pd_ee_delta_pose", 7) if turn else ("pd_ee_delta_pos", 4)
    env = gym.make("O3FGrasp-v0", num_envs=1, sim_backend="physx_cpu", obs_mode="state", render_backend="none",
                   control_mode=mode)
    try:
        u = env.unwrapped
        env.reset(seed=1, options=dict(level="hard"))
        p, active = u.object_poses()[0][0], u.object_active[0]
        stacked = active & (p[:, 2] > p[0, 2] + 0.025) & ((p[:, :2] - p[0, :2]).norm(dim=1) < 0.03)
        u.remove_objects(stacked[None])
        still = torch.zeros(1, dim)
        still[0, -1] = 1.0  # fingers open, no motion
        _, _, _, _, info = env.step(still)
        p = u.object_poses()[0][0]
        d = p - p[0]
        side = (d[:, 0].abs() < 0.015) & (d[:, 1].abs() > 0.04) & (d[:, 1].abs() < 0.065) & (p[:, 2] < 0.04)
        side[0] = False
        s = int(side.nonzero()[0])
        start, target = p[s].clone(), p[0].clone()
        fingers = tuple(load_o3f_config("cpu")["sampler"]["finger_clearance"])
        teacher = ScriptedExecutor(load_agent_config("o3f")["scripted_executor"], dim)
        option = Option(torch.tensor([s]), torch.tensor([[0.1, float(start[1]) - 0.05, 0.025]]), torch.tensor([False]))
        first, top, slid, closed_at = None, 0.0, 0.0, None
        for _ in range(60):
            obs = u.o3f_observation(info)
            vec = StateBuilder.teacher(obs, option, obs["object_centers"][:, s], fingers)
            if first is None:
                f = teacher_fields(vec)
                first = (f["push_dir"].item(), f["grasp_turn"].item())
            action = teacher(TensorDict(teacher=vec, batch_size=[1]))
            if closed_at is None and action[0, -1] < 0:  # the fingers' angle when they first close
                closed_at = closing_angle(obs["tcp_quat"]).item()
            _, _, _, _, info = env.step(action)
            now = u.object_poses()[0][0, s]
            top = max(top, now[2].item())
            if top < start[2].item() + 0.01:
                slid = (now[:2] - start[:2]).norm().item()
        p = u.object_poses()[0][0]
    finally:
        env.close()
    return dict(push_dir=first[0], grasp_turn=first[1], start=start, top=top, slid=slid,
                target_moved=(p[0] - target).norm().item(), closed_at=closed_at)


def test_the_scripted_teacher_pushes_such_a_cube_clear_then_lifts_it():
    """The teacher itself (agents/scripted.py with the push) on the same scene: within 60 steps the
    y-side cube is pushed clear and carried up."""
    r = _y_side_option(turn=False)
    import math

    from o3f_maniskill.config import load_agent_config

    along_y = load_agent_config("o3f")["scripted_executor"]["closing_angles"][0]
    assert r["push_dir"] == 1.0  # the option began in push mode
    assert abs(math.remainder(r["closed_at"] - along_y, math.pi)) < 0.15  # closed along y, as the Panda stands
    assert r["slid"] > 0.03  # pushed along the table first
    assert r["top"] > r["start"][2].item() + 0.03  # then grasped and carried up
    assert r["target_moved"] < 0.10  # the target stayed (the option's displacement limit)


def test_the_turning_teacher_takes_such_a_cube_from_its_free_x_faces_without_a_push():
    """With pd_ee_delta_pose the teacher turns its fingers to close along x and lifts the same cube where
    it stands."""
    r = _y_side_option(turn=True)
    import math

    from o3f_maniskill.config import load_agent_config

    along_x = load_agent_config("o3f")["scripted_executor"]["closing_angles"][1]
    assert r["grasp_turn"] == 1.0 and r["push_dir"] == 1.0  # the 4-D teacher would push it
    assert abs(math.remainder(r["closed_at"] - along_x, math.pi)) < 0.15  # the fingers closed along x
    assert r["slid"] < 0.02  # not pushed: grasped where it stood
    assert r["top"] > r["start"][2].item() + 0.03
    assert r["target_moved"] < 0.05
