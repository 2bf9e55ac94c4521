"""The Fetch's scripted executor (agents/scripted_fetch.py) on hand-built teacher fields, and on the
simulator: the base drives, the arm's world commands turn with the base, the grasp height."""

import math

import pytest
import torch
from tensordict import TensorDict

from o3f_maniskill.agents.scripted import ScriptedExecutor, scripted_executor_for
from o3f_maniskill.agents.scripted_fetch import FetchScriptedExecutor
from o3f_maniskill.batched_env import make_vec_env
from o3f_maniskill.config import load_agent_config, load_o3f_config
from o3f_maniskill.executor_env import ExecutorVecEnv
from o3f_maniskill.states import TEACHER, TEACHER_BASE, teacher_fields

AGENT = load_agent_config("o3f")
CFG = {**AGENT["scripted_executor"], **AGENT["scripted_executor_fetch"]}
HALF = 0.07  # the juice bottle: 14 cm high, 6 cm across


def _obs(tcp, obj, base, width=0.1, goal=None, half=HALF, half_width=0.03, clear_top=0.14):
    goal = goal if goal is not None else [obj[0], obj[1] + 0.3, obj[2]]
    # push_dir 0, the tcp's orientation (unread on the Fetch), grasp_turn 0
    vec = torch.tensor([[*tcp, *obj, half, *goal, width, 0.0, clear_top, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0,
                         *base, half_width]])
    assert vec.shape[1] == sum(k for _, k in TEACHER + TEACHER_BASE)
    return TensorDict(teacher=vec, batch_size=[1])


def test_far_from_the_table_the_base_drives_and_the_tcp_waits_ahead_of_it_at_the_plan_height():
    ex = FetchScriptedExecutor(CFG)
    base = [-1.9, 0.0, 0.1]  # x, y, yaw
    tcp = [-1.0, -0.1, 0.25]
    a = ex(_obs(tcp, [-0.46, 0.0, HALF], base))
    assert a.shape == (1, 9)
    assert a[0, 7] == 1.0  # full speed ahead: 0.79 m short of where it should stand (clamped to 1)
    assert a[0, 8] == pytest.approx(-CFG["yaw_gain"] * 0.1)  # yaw steered back to 0
    assert torch.equal(a[0, 4:7], torch.zeros(3))  # head and torso still
    # the tcp heads arm_ready ahead of the base (world), expressed in the base's turned frame
    plan, _, _ = ex.plan(teacher_fields(_obs(tcp, [-0.46, 0.0, HALF], base)["teacher"]))
    ready = torch.tensor([-1.9 + CFG["arm_ready"] * math.cos(0.1), CFG["arm_ready"] * math.sin(0.1), plan[0, 2]])
    world = ready - torch.tensor(tcp)
    c, s = math.cos(0.1), math.sin(0.1)
    local = torch.tensor([c * world[0] + s * world[1], -s * world[0] + c * world[1], world[2]])
    expect = (local * CFG["gain"] / CFG["action_scale"]).clamp(-CFG["max_action"], CFG["max_action"])
    assert torch.allclose(a[0, :3], expect, atol=1e-6)


def test_at_its_stand_the_base_stops_and_the_arm_follows_the_panda_plan_in_the_turned_frame():
    ex = FetchScriptedExecutor(CFG)
    obj = [-0.46, 0.0, HALF]
    stand = obj[0] - CFG["base_reach"]
    assert stand <= CFG["base_max_x"]
    # base turned a quarter to the left (facing +y): the torso frame's x is world +y, its y world -x
    tcp = [-0.46 - 0.03, 0.02, 0.2]
    obs = _obs(tcp, obj, [stand + 0.01, 0.0, math.pi / 2])
    a = ex(obs)
    assert abs(a[0, 7]) < 0.05  # within base_tol: a small correction only
    plan, grip, held = ex.plan(teacher_fields(obs["teacher"]))
    world = plan[0] - torch.tensor(tcp)  # hand-turned: local = (world y, -world x, world z)
    expect = torch.stack([world[1], -world[0], world[2]]) * CFG["gain"] / CFG["action_scale"]
    assert torch.allclose(a[0, :3], expect.clamp(-0.6, 0.6), atol=1e-5)
    assert a[0, 3] == grip[0]


def test_driving_with_the_tcp_below_the_plan_height_it_first_rises_where_it_is():
    ex = FetchScriptedExecutor(CFG)
    low = [-0.95, -0.1, 0.08]  # far below the travel height over the objects
    a = ex(_obs(low, [-0.46, 0.0, HALF], [-1.6, 0.0, 0.0]))
    assert a[0, 7] == 1.0  # driving
    assert a[0, 0] == 0.0 and a[0, 1] == 0.0 and a[0, 2] > 0  # no sideways drag: straight up


def test_the_base_never_stands_nearer_the_table_than_base_max_x():
    ex = FetchScriptedExecutor(CFG)
    near_edge = [-0.30, 0.0, HALF]  # far into the table: its stand would be at -0.95
    a = ex(_obs([-0.6, 0.0, 0.25], near_edge, [CFG["base_max_x"], 0.0, 0.0]))
    assert a[0, 7] == 0.0  # already at the limit: no forward command


def test_the_fetch_closes_under_a_tall_objects_top_and_at_a_short_ones_centre():
    ex = FetchScriptedExecutor(CFG)
    obj = torch.tensor([[-0.46, 0.0, HALF]])
    assert ex.grasp_point(obj, torch.tensor([HALF]))[0, 2] == pytest.approx(2 * HALF - CFG["grasp_below_top"])
    short = torch.tensor([[-0.46, 0.0, 0.02]])
    assert ex.grasp_point(short, torch.tensor([0.02]))[0, 2] == pytest.approx(0.02)
    assert torch.equal(ScriptedExecutor(AGENT["scripted_executor"]).grasp_point(obj, torch.tensor([HALF])), obj)


def test_a_fetch_config_needs_its_keys_and_a_teacher_group_with_the_base():
    with pytest.raises(ValueError, match="base_reach"):
        FetchScriptedExecutor({k: v for k, v in CFG.items() if k != "base_reach"})
    panda_group = TensorDict(teacher=torch.zeros(1, sum(k for _, k in TEACHER)), batch_size=[1])
    with pytest.raises(ValueError, match="base_pose"):
        FetchScriptedExecutor(CFG)(panda_group)
    with pytest.raises(ValueError, match="a teacher group of 16 columns"):
        teacher_fields(torch.zeros(1, 16))


def test_on_the_simulator_the_fetch_teacher_drives_to_the_table_with_the_tcp_above_the_objects():
    env = make_vec_env("O3FMobileGrasp-v0", 1, backend="cpu")
    try:
        venv = ExecutorVecEnv(env, load_o3f_config("cpu"), seed=0, teacher_state=True)
        ex = scripted_executor_for(AGENT, venv)
        assert isinstance(ex, FetchScriptedExecutor)  # the Panda's refuses it (test_mobile_grasp.py)
        from o3f_maniskill.agents.proposers import SampledOptions, start_options

        obs = start_options(venv, SampledOptions.for_env(venv, seed=0))
        start = teacher_fields(obs["teacher"])["base"][0, 0].item()
        tops = []
        for _ in range(12):
            obs, _, over, _ = venv.step(ex(obs))
            s = teacher_fields(obs["teacher"])
            tops.append(s["tcp"][0, 2].item())
            assert not over.any()
        s = teacher_fields(obs["teacher"])
        assert s["base"][0, 0].item() > start + 0.2  # it drove towards the table
        assert abs(s["base"][0, 2].item()) < 0.05  # facing it
        assert min(tops) > 0.10  # the tcp stayed up while driving (an arm_ready of 0.55 m dipped it to 7 cm)
    finally:
        env.close()
