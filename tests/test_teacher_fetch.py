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
FETCH = {k: v for k, v in AGENT["scripted_executor_fetch"].items() if k != "joints"}
CFG = {**AGENT["scripted_executor"], **FETCH}  # pd_ee_delta_pos (9-D)
JCFG = {**CFG, **AGENT["scripted_executor_fetch"]["joints"]}  # pd_joint_delta_pos (13-D)
HALF = 0.07  # the juice bottle: 14 cm high, 6 cm across


REST = AGENT["scripted_executor_fetch"]["joints"]["ik_rest"]


def _obs(tcp, obj, base, width=0.1, goal=None, half=HALF, half_width=0.03, clear_top=0.14, quat=(1.0, 0.0, 0.0, 0.0),
         room=(1.0, 1.0), half_length=0.03, arm=REST):
    goal = goal if goal is not None else [obj[0], obj[1] + 0.3, obj[2]]
    # push_dir 0, the tcp's orientation, grasp_turn 0
    vec = torch.tensor([[*tcp, *obj, half, *goal, width, 0.0, clear_top, 0.0, 0.0, *quat, 0.0,
                         *base, half_width, *arm, *room, half_length]])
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
    assert torch.allclose(a[0, :3], expect.clamp(-CFG["max_action"], CFG["max_action"]), atol=1e-5)
    assert a[0, 3] == grip[0]


def test_just_past_base_tol_the_arm_aims_between_the_plan_and_the_ready_point_in_proportion():
    """base_blend: the aim moves continuously from the plan (within base_tol) to the ready point (past
    base_tol + base_blend); hand-computed at a quarter of the band, with the base facing the table."""
    ex = FetchScriptedExecutor(CFG)
    obj = [-0.46, 0.0, HALF]
    stand = obj[0] - CFG["base_reach"]
    tcp = [-0.5, 0.0, 0.25]  # above the plan's height: no rise first
    ends = {}
    cases = {"plan": (0.0, 0.0), "quarter": (CFG["base_tol"] + CFG["base_blend"] / 4, 0.25),
             "ready": (CFG["base_tol"] + CFG["base_blend"] + 0.01, 1.0)}  # name: (distance off the stand, share)
    for name, (off, _) in cases.items():
        ends[name] = ex(_obs(tcp, obj, [stand - off, 0.0, 0.0]))[0, :3]
    plan, _, _ = ex.plan(teacher_fields(_obs(tcp, obj, [stand, 0.0, 0.0])["teacher"]))
    cap = CFG["max_action"]
    for name, (off, w) in cases.items():
        ready = torch.tensor([stand - off + CFG["arm_ready"], 0.0, plan[0, 2]])
        aim = plan[0] + w * (ready - plan[0])
        expect = ((aim - torch.tensor(tcp)) * CFG["gain"] / CFG["action_scale"]).clamp(-cap, cap)
        assert torch.allclose(ends[name], expect, atol=1e-5), (name, ends[name], expect)
    assert not torch.allclose(ends["quarter"], ends["plan"]) and not torch.allclose(ends["quarter"], ends["ready"])


def test_away_from_its_stand_with_the_tcp_below_the_plan_height_it_first_rises_where_it_is_and_the_base_waits():
    ex = FetchScriptedExecutor(CFG)
    low = [-0.95, -0.1, 0.08]  # far below the travel height over the objects
    a = ex(_obs(low, [-0.46, 0.0, HALF], [-1.6, 0.0, 0.0]))
    assert a[0, 7] == 0.0  # 0.5 m short of its stand, but it waits (a held object would be dragged along low)
    assert a[0, 0] == 0.0 and a[0, 1] == 0.0 and a[0, 2] > 0  # no sideways drag: straight up
    plan, _, _ = ex.plan(teacher_fields(_obs(low, [-0.46, 0.0, HALF], [-1.6, 0.0, 0.0])["teacher"]))
    up = [-0.95, -0.1, plan[0, 2].item()]
    assert ex(_obs(up, [-0.46, 0.0, HALF], [-1.6, 0.0, 0.0]))[0, 7] == 1.0  # risen: it drives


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


JOINTS = 13  # pd_joint_delta_pos: arm 7, gripper, head pan, head tilt, torso, base forward, base turn


def test_fetch_down_quat_points_the_gripper_down_with_its_fingers_along_the_closing_angle():
    from mani_skill.utils.geometry.rotation_conversions import quaternion_to_matrix

    from o3f_maniskill.agents.scripted_fetch import fetch_down_quat
    from o3f_maniskill.primitives import closing_angle

    angles = torch.tensor([0.0, 1.5708, -0.7, 2.5])
    r = quaternion_to_matrix(fetch_down_quat(angles))
    assert torch.allclose(r[:, :, 0], torch.tensor([0.0, 0.0, -1.0]).expand(4, 3), atol=1e-6)  # approach: down
    assert torch.allclose(r[:, :, 1], torch.stack([angles.cos(), angles.sin(), torch.zeros(4)], 1), atol=1e-6)
    assert torch.allclose(torch.linalg.det(r), torch.ones(4), atol=1e-6)
    assert torch.allclose(closing_angle(fetch_down_quat(angles)), angles, atol=1e-6)


def test_with_joint_deltas_the_fetch_closes_along_the_axis_with_more_room_and_opens_just_wider_than_the_object():
    from o3f_maniskill.agents.scripted_fetch import fetch_down_quat

    ex = FetchScriptedExecutor(JCFG, JOINTS)
    obj = [-0.46, 0.0, HALF]
    stand = [obj[0] - JCFG["base_reach"], 0.0, 0.0]
    along_y, along_x = JCFG["closing_angles"]
    # more room along x / along y / neither axis has room, whichever has less (both ways) / both have room, tied
    for room, goal in (((0.01, -0.02), along_x), ((-0.02, 0.01), along_y), ((-0.0203, -0.0201), along_x),
                       ((-0.0201, -0.0203), along_x), ((0.01, 0.01), along_y)):
        s = teacher_fields(_obs([-0.46, 0.0, 0.3], obj, stand, room=room)["teacher"])
        ex.plan(s)
        assert s["closing_goal"][0].item() == pytest.approx(goal)
    # pointing down, fingers along x, over the object: open 2 x (half length + open_margin), in the gripper's units
    down_x = fetch_down_quat(torch.tensor([along_x]))[0].tolist()
    obs = _obs([-0.46, 0.0, 0.3], obj, stand, quat=down_x, room=(0.01, -0.02), half_length=0.025)
    a = ex(obs)
    assert a.shape == (1, JOINTS)
    lo, hi = JCFG["finger_range"]
    finger = 0.025 + JCFG["open_margin"]
    assert a[0, 7].item() == pytest.approx(2 * (finger - lo) / (hi - lo) - 1, abs=1e-5)
    assert a[0, 10].item() == JCFG["torso_up"]
    assert a[0, 11].abs().item() < 0.05  # at its stand


def test_with_joint_deltas_the_arm_step_moves_and_turns_the_tcp_the_way_the_plan_wants_in_the_turned_frame():
    from mani_skill.utils.geometry.rotation_conversions import axis_angle_to_quaternion, quaternion_multiply

    from o3f_maniskill.agents.scripted_fetch import fetch_down_quat

    ex = FetchScriptedExecutor(JCFG, JOINTS)
    obj = [-0.46, 0.0, HALF]
    yaw = 0.3
    stand = [obj[0] - JCFG["base_reach"], 0.0, yaw]
    # fingers along y as it wants (a tie in room), but tilted 0.1 rad about world x: a turn back is asked
    want = fetch_down_quat(torch.tensor([JCFG["closing_angles"][0]]))
    quat = quaternion_multiply(axis_angle_to_quaternion(torch.tensor([[0.1, 0.0, 0.0]])), want)[0].tolist()
    tcp = [obj[0] + 0.01, obj[1] - 0.015, 0.3]
    plan, _, _ = ex.plan(teacher_fields(_obs(tcp, obj, stand, quat=quat)["teacher"]))
    tcp[2] = plan[0, 2].item() + 0.01  # 1 cm above the funnel: a move within one step's limit on every axis
    plan, _, _ = ex.plan(teacher_fields(_obs(tcp, obj, stand, quat=quat)["teacher"]))
    a = ex(_obs(tcp, obj, stand, quat=quat))
    twist = (ex.ik.jacobian(torch.tensor([REST])) @ (a[:, :7] * JCFG["joint_scale"])[..., None])[0, :, 0]
    c, s = math.cos(yaw), math.sin(yaw)

    def turned(v):  # world -> the torso's frame (the IK chain's root), turned by the yaw
        return torch.stack([c * v[0] + s * v[1], -s * v[0] + c * v[1], v[2]])

    move = turned(plan[0] - torch.tensor(tcp))
    assert move.abs().max() < JCFG["max_action"] * JCFG["action_scale"]  # not clipped: the direction is the plan's
    turn = turned(torch.tensor([-0.1 * JCFG["rot_gain"], 0.0, 0.0]))  # back about world x, rot_gain of the way
    for got, expect in ((twist[:3], move), (twist[3:], turn)):
        assert torch.dot(got, expect) / (got.norm() * expect.norm()) > 0.98
        assert got.norm().item() == pytest.approx(JCFG["ik_lead"] * expect.norm().item(), rel=0.2)  # ik_lead times the plan's, less what damping takes


def test_on_the_simulator_the_joint_teacher_turns_its_fingers_and_puts_a_blocker_into_the_basket():
    """Table I's scene 1 (scene=0): the obstacle beside the bottle into the basket. Its neighbours stand on
    its y sides, so the fingers turn to close along x; the base drives up, then nearer the table for the
    basket, 0.4 m to the side."""
    from o3f_maniskill.options import Option
    from o3f_maniskill.option_eval import outcome_kinds
    from o3f_maniskill.primitives import closing_angle

    env = make_vec_env("O3FMobileGrasp-v0", 1, backend="cpu", in_process=True, control_mode="pd_joint_delta_pos",
                       scene=0)
    try:
        venv = ExecutorVecEnv(env, load_o3f_config("cpu"), seed=0, teacher_state=True)
        ex = scripted_executor_for(AGENT, venv)
        assert isinstance(ex, FetchScriptedExecutor) and ex.action_dim == JOINTS
        scene = venv.scene()
        agent = env._env.unwrapped.agent  # in process: the arm's joints as ManiSkill names them
        names = [j.name for j in agent.robot.get_active_joints()]
        assert agent.arm_joint_names == JCFG["arm_joints"]
        assert torch.equal(scene["arm_qpos"], scene["qpos"][:, [names.index(n) for n in JCFG["arm_joints"]]])
        slot = 4  # the 7 cm wide cylinder right of the bottle
        half = scene["object_half_sizes"][0, slot, 2].item()
        obs = venv.restart(Option(torch.tensor([slot]), torch.tensor([[-0.54, 0.40, half + 0.02]]), torch.tensor([False])))
        room = teacher_fields(obs["teacher"])["grasp_room"][0]
        assert room[0] > 0 > room[1]  # room along x only
        angles, result = [], None
        with torch.inference_mode():
            for _ in range(150):
                obs, _, _, extras = venv.step(ex(obs))
                s = teacher_fields(obs["teacher"])
                if s["object"][0, 2] > half + 0.03:  # lifted
                    angles.append(closing_angle(s["tcp_quat"])[0].item())
                result = outcome_kinds(extras["outcome"])[0]
                if result is not None:
                    break
        assert result == "reached"
        assert angles and max(abs(a - JCFG["closing_angles"][1]) for a in angles) < 0.2  # carried with fingers along x
    finally:
        env.close()


def _venv(mode: str, actions: int):
    """What scripted_executor_for and check() read of an ExecutorVecEnv, without the simulator."""
    from types import SimpleNamespace

    return SimpleNamespace(env=SimpleNamespace(task_cfg=dict(robot_uids="fetch", control_mode=mode),
                                               env_id="O3FMobileGrasp-v0"), num_actions=actions, teacher_state=True)


def test_scripted_executor_for_merges_the_joints_block_only_for_joint_deltas_and_checks_the_control_mode():
    nine = scripted_executor_for(AGENT, _venv("pd_ee_delta_pos", 9))
    assert nine.action_dim == 9 and "ik_lead" not in nine.cfg and "joints" not in nine.cfg
    assert nine.cfg["max_action"] == AGENT["scripted_executor"]["max_action"]  # the Panda's: the block sets none outside joints
    assert nine.cfg["grasp_below_top"] == AGENT["scripted_executor_fetch"]["grasp_below_top"]
    joints = scripted_executor_for(AGENT, _venv("pd_joint_delta_pos", 13))
    for k, v in AGENT["scripted_executor_fetch"]["joints"].items():
        assert joints.cfg[k] == v
    with pytest.raises(ValueError, match="control_mode='pd_joint_pos'"):  # 13-D too, but absolute angles
        scripted_executor_for(AGENT, _venv("pd_joint_pos", 13))
    short = {**AGENT, "scripted_executor_fetch": {**AGENT["scripted_executor_fetch"],
                                                  "joints": {k: v for k, v in AGENT["scripted_executor_fetch"]["joints"].items()
                                                             if k != "closing_angles"}}}
    with pytest.raises(ValueError, match="joints lacks \\['closing_angles'\\]"):
        scripted_executor_for(short, _venv("pd_joint_delta_pos", 13))
    flat = {**AGENT, "scripted_executor_fetch": {**FETCH, **AGENT["scripted_executor_fetch"]["joints"]}}
    with pytest.raises(ValueError, match="before the `joints` block"):
        scripted_executor_for(flat, _venv("pd_joint_delta_pos", 13))


def test_a_twist_teacher_takes_the_envs_scale_and_an_older_block_keeps_its_hard_switch():
    """12-D pd_ee_twist: the joints block and the env's arm_twist.scale; a block from before base_blend: 0
    (the switch its run trained with), which aims at the plan within base_tol and at the ready point past it."""
    from o3f_maniskill.config import task_defaults

    env_block = task_defaults("O3FMobileGrasp-v0", {})["arm_twist"]
    venv = _venv("pd_ee_twist", 12)
    venv.env.task_cfg["arm_twist"] = dict(env_block, scale=[0.08, 0.35])  # wider than the env's own: read from it
    twist = scripted_executor_for(AGENT, venv)
    assert twist.action_dim == 12 and not hasattr(twist, "ik")
    assert torch.allclose(twist.twist_scale, torch.tensor([0.08] * 3 + [0.35] * 3))
    with pytest.raises(ValueError, match="only then"):
        FetchScriptedExecutor(JCFG, 13, [0.08, 0.35])
    venv.env.task_cfg["arm_twist"] = dict(env_block, damping=0.1)  # another IK than the teacher's
    with pytest.raises(ValueError, match="joints.ik_damping=0.05 against arm_twist.damping=0.1"):
        scripted_executor_for(AGENT, venv)
    venv.env.task_cfg["arm_twist"] = dict(env_block, scale=[0.05, 0.3])  # the teacher asks up to 7 cm a step
    with pytest.raises(ValueError, match=r"asks up to 0.07 m .* would clip them"):
        scripted_executor_for(AGENT, venv)
    old = {**AGENT, "scripted_executor_fetch": {k: v for k, v in AGENT["scripted_executor_fetch"].items() if k != "base_blend"}}
    ex = scripted_executor_for(old, _venv("pd_ee_delta_pos", 9))
    assert ex.cfg["base_blend"] == 0.0
    obj, tcp = [-0.46, 0.0, HALF], [-0.5, 0.0, 0.25]
    base_x = obj[0] - CFG["base_reach"] - CFG["base_tol"] - 0.005  # just past base_tol
    plan, _, _ = ex.plan(teacher_fields(_obs(tcp, obj, [base_x, 0.0, 0.0])["teacher"]))
    ready = torch.tensor([base_x + CFG["arm_ready"], 0.0, plan[0, 2]])
    expect = ((ready - torch.tensor(tcp)) * CFG["gain"] / CFG["action_scale"]).clamp(-CFG["max_action"], CFG["max_action"])
    assert torch.allclose(ex(_obs(tcp, obj, [base_x, 0.0, 0.0]))[0, :3], expect, atol=1e-5)  # all the way to ready
    blended = FetchScriptedExecutor(CFG)(_obs(tcp, obj, [base_x, 0.0, 0.0]))[0, :3]
    assert not torch.allclose(blended, expect, atol=1e-3)  # today's teacher only 10 % of the way there
