"""O3FMobileGrasp-v0 (Fetch) on the real simulator: registration, shapes, seeding, the start away
from the table, blocked random scenes and Table I's fixed ones, parked slots, success and every
failure from constructed states and scripted motions, the option layer on it, a frame."""

import math

import gymnasium as gym
import numpy as np
import pytest
import torch
from mani_skill.utils.structs import Pose

import o3f_maniskill  # noqa: F401
from o3f_maniskill.config import load_env_config, load_o3f_config
from o3f_maniskill.oet import Code
from o3f_maniskill.batched_env import make_vec_env
from o3f_maniskill.executor_env import ExecutorVecEnv

CFG = load_env_config("O3FMobileGrasp-v0")["task"]
GRIPPER, BASE_FORWARD = 3, 7  # pd_ee_delta_pos action: arm xyz, gripper, head pan/tilt + torso, base forward/turn


@pytest.fixture(scope="module")
def env():
    e = gym.make("O3FMobileGrasp-v0", num_envs=1, sim_backend="physx_cpu", obs_mode="state", render_backend="none")
    yield e
    e.close()


def still(env, gripper=1.0):
    a = torch.zeros(env.action_space.shape)
    a[..., GRIPPER] = gripper
    return a


def test_registered_with_the_mobile_limits_and_shapes(env):
    assert gym.spec("O3FMobileGrasp-v0").max_episode_steps == CFG["max_options"] * CFG["option_steps"] == 8 * 150
    obs, info = env.reset(seed=0)
    assert env.action_space.shape == (9,) and torch.isfinite(obs).all()
    u = env.unwrapped
    scene = u.o3f_observation(info)
    assert scene["object_centers"].shape == (1, 1 + len(CFG["obstacles"]), 3)
    assert scene["fixture_centers"].shape == (1, 5, 3)  # the basket: bottom and four walls
    assert scene["task_info"].shape == (1, 10) and scene["qpos"].shape == (1, 15)
    assert torch.isfinite(u.o3f_joint_limits()).all()  # continuous wrist joints and the base get finite ranges


def test_the_scene_states_base_pose_and_tcp_are_the_links_poses(env):
    """get_scene_state reads the base link with the robot's other frames: its x, y and yaw, the
    yaw from the quaternion's general formula (hand-computed here), and the TCP, after random driving."""
    env.reset(seed=1)
    env.action_space.seed(1)
    for _ in range(10):
        env.step(env.action_space.sample())
    u = env.unwrapped
    scene = u.get_scene_state()
    (x, y, _), (w, qx, qy, qz) = u.agent.base_link.pose.p[0].tolist(), u.agent.base_link.pose.q[0].tolist()
    yaw = math.atan2(2 * (w * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
    got_x, got_y, got_yaw = scene["base_pose"][0].tolist()
    assert [got_x, got_y] == pytest.approx([x, y], abs=1e-6)
    assert abs(math.remainder(got_yaw - yaw, 2 * math.pi)) < 1e-5  # the same angle, whichever side of +-pi
    assert torch.equal(scene["tcp_pos"], u.agent.tcp.pose.p)


def test_the_robot_starts_away_from_the_table(env):
    u = env.unwrapped
    (x0, _), _ = CFG["object_region"]
    bases = []
    for seed in range(4):
        env.reset(seed=seed)
        assert u.agent.tcp.pose.p[0, 0] < x0 - 0.3  # it has to drive before the arm reaches anything
        bases.append(u.agent.base_link.pose.p[0, :2].clone())
    assert len({tuple(b.tolist()) for b in bases}) == 4  # the start is randomised


def _blockers(centers, half, active):
    """Indices of active obstacles touching the bottle (slot 0) in front (-x) or at its sides (+-y)."""
    b, r, out = centers[0], half[0, 0], []
    for j in range(1, len(centers)):
        if not active[j]:
            continue
        d = centers[j, :2] - b[:2]
        side = abs(d[0]) < 1e-3 and abs(abs(d[1]) - (r + CFG["block_gap"] + half[j, 1])) < 2e-3
        front = abs(d[0] + r + CFG["block_gap"] + half[j, 0]) < 2e-3
        if side or front:
            out.append(j)
    return out


def test_random_scenes_always_block_the_bottle_and_park_the_rest(env):
    u = env.unwrapped
    half = u.object_half_sizes.numpy()
    (x0, y0), (x1, y1) = CFG["object_region"]
    counts = set()
    for seed in range(16):
        env.reset(seed=seed)
        p, active = u.object_poses()[0][0].numpy(), u.object_active[0].numpy()
        assert active[0] and len(_blockers(p, half, active)) >= 1
        counts.add(int(active.sum()))
        assert (p[active, 0] >= x0 - 1e-6).all() and (p[active, 0] <= x1 + 1e-6).all()
        assert (p[active, 1] >= y0 - 1e-6).all() and (p[active, 1] <= y1 + 1e-6).all()
        assert (p[~active, 2] < -0.5).all()  # parked on the floor
        np.testing.assert_allclose(p[active, 2], half[active, 2], atol=1e-4)  # standing on the table
    assert len(counts) >= 3
    env.reset(seed=3)
    before = u.object_poses()[0][0].clone()
    for _ in range(10):
        env.step(still(env))
    assert (u.object_poses()[0][0] - before).norm(dim=-1).max() < 5e-3  # placed at rest, no interpenetration


@pytest.mark.parametrize("index", range(3))
def test_table_one_scenes_with_offsets(env, index):
    u = env.unwrapped
    (cx, cy), entries = CFG["table_center"], CFG["scenes"][index]
    env.reset(seed=index, options=dict(scene=index))
    p, active = u.object_poses()[0][0].numpy(), u.object_active[0].numpy()
    assert sorted(np.flatnonzero(active).tolist()) == sorted(int(e[0]) for e in entries)
    for slot, x, y in entries:
        assert np.abs(p[int(slot), :2] - [cx + x, cy + y]).max() <= CFG["scene_offset"] + 1e-6
    assert u.level[0].item() == 1 + index
    with pytest.raises(ValueError, match="scene=7 in reset options"):
        env.reset(seed=0, options=dict(scene=7))


def test_success_when_the_bottle_is_held_and_lifted(env):
    u = env.unwrapped
    env.reset(seed=0, options=dict(scene=0))
    q = u.agent.robot.get_qpos().clone()
    q[0, 0] += 0.6  # the base driven up to the table
    u.agent.robot.set_qpos(q)
    env.step(still(env, gripper=1.0))
    tcp = u.agent.tcp.pose.p[0]
    assert CFG["object_region"][0][0] - 0.1 < tcp[0] < CFG["object_region"][1][0] + 0.1
    u.target.set_pose(Pose.create_from_pq(p=tcp[None]))  # the bottle between the open fingers, 18 cm up
    u.target.set_linear_velocity(torch.zeros(1, 3))
    _, _, term, _, info = env.step(still(env, gripper=-1.0))  # close
    assert info["grasped"].item() and info["lifted"].item() and info["success"].item() and term.item()
    assert torch.equal(u.grasping(u.target), u.agent.is_grasping(u.target))  # the CPU pre-check passes it on
    assert not u.grasping(u.objects[1]).item() and not u.agent.is_grasping(u.objects[1]).item()


def test_fail_dropped_but_not_in_the_basket(env):
    u = env.unwrapped
    env.reset(seed=1, options=dict(scene=0))
    bx, by = CFG["basket_center"]
    u.objects[1].set_pose(Pose.create_from_pq(p=torch.tensor([[bx, by, 0.08]])))  # into the basket
    for _ in range(10):
        _, _, _, _, info = env.step(still(env))
    assert not info["fail"].item()
    assert abs(u.objects[1].pose.p[0, 0] - bx) < 0.12 and u.objects[1].pose.p[0, 2] < 0.1  # resting in it
    u.objects[1].set_pose(Pose.create_from_pq(p=torch.tensor([[-0.2, -0.6, 0.05]])))  # off the footprint
    _, _, term, _, info = env.step(still(env))
    assert info["fail_dropped"].item() and term.item() and not info["success"].item()


def test_fail_when_the_base_drives_into_the_table(env):
    env.reset(seed=0, options=dict(scene=0))
    a = still(env)
    a[..., BASE_FORWARD] = 1.0
    for _ in range(80):
        _, _, term, _, info = env.step(a)
        if term.item():
            break
    assert info["fail_table_collision"].item() and not info["fail_dropped"].item()
    u = env.unwrapped  # the one-walk CPU read against ManiSkill's pairwise queries, the base's contact among them
    table = u.table_scene.table
    pairwise = torch.stack([u.scene.get_pairwise_contact_forces(link, table).norm(dim=-1) for link in u._collision_links],
                           dim=1).max(dim=1).values
    assert pairwise.item() > 0 and torch.equal(u.robot_table_contact_force(), pairwise)


def test_option_layer_on_the_mobile_task():
    env = make_vec_env("O3FMobileGrasp-v0", 1, backend="cpu")
    try:
        env.plan_episodes([(0, {"scene": 1})])
        venv = ExecutorVecEnv(env, load_o3f_config("cpu"), seed=0)
        assert venv.num_actions == 9 and venv.max_options == 8 and venv.max_episode_length == 150
        obs = venv.scene()
        bottle = obs["object_centers"][0, 0]
        o = torch.cat([bottle, torch.tensor([-0.5, 0.0, 0.05])])[None]
        option = venv.option_space.map(o, obs)
        assert int(option.object_index) == 0 and bool(option.is_task)  # the bottle: the task's own move
        assert torch.allclose(option.goal[0], obs["task_goal"][0])
        oet = venv.states.planner_obs(obs)["oet"][0, 0]
        assert (oet == Code.OPTION_OBJECT).any() and (oet == Code.OTHER_OBJECT).any()
        bx, by = CFG["basket_center"]
        grid = venv.states.grid
        bottom = ((np.array([bx, by, 0.005]) - np.array(grid.lower)) / grid.voxel_size).astype(int)
        assert oet[tuple(bottom)] == Code.TABLE  # the basket is in the OET (drawn as fixed scenery)
        venv.restart(option)
        _, _, over, extras = venv.step(torch.zeros(1, 9))
        assert extras["outcome"].option_progress.shape == (1,)
        # options.rest_goals from the O3F config: an obstacle sent 20 cm over the basket's middle rests on its
        # floor (taken as the table: the obstacle's half height); without it the goal stays in the air. Last: a
        # second ExecutorVecEnv on this env resets it under the first
        rest_cfg = load_o3f_config("cpu")
        rest_cfg["options"]["rest_goals"] = True
        k = int(obs["object_active"][0, 1:].nonzero()[0]) + 1  # the first obstacle the scene has
        to_basket = torch.cat([obs["object_centers"][0, k], torch.tensor([bx, by, 0.2])])[None]
        rested = ExecutorVecEnv(env, rest_cfg, seed=0).option_space.map(to_basket, obs)
        assert int(rested.object_index) == k and not bool(rested.is_task)
        assert torch.allclose(rested.goal[0], torch.tensor([bx, by, float(obs["object_half_sizes"][0, k, 2])]))
        assert torch.allclose(venv.option_space.map(to_basket, obs).goal[0], torch.tensor([bx, by, 0.2]))
    finally:
        env.close()


def test_a_frame_shows_the_orange_bottle():
    e = gym.make("O3FMobileGrasp-v0", num_envs=1, sim_backend="physx_cpu", obs_mode="state", render_mode="rgb_array",
                 render_backend="gpu")
    try:
        e.reset(seed=0, options=dict(scene=0))
        frame = e.render()[0].numpy()
        r, g, b = (frame[..., i].astype(int) for i in range(3))
        assert ((r > 180) & (g > 80) & (g < 170) & (b < 60)).sum() > 30
    finally:
        e.close()


def test_train_and_eval_run_unchanged_on_it(tmp_path):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from test_eval import TINY_AGENT, TINY_EVAL, compose_cfg

    from o3f_maniskill.agents.launch import train
    from o3f_maniskill.evaluation import evaluate

    summary = train(compose_cfg("train", [a for a in TINY_AGENT if not a.startswith("env.task.level")]
                                + ["env=O3FMobileGrasp-v0", f"run_dir={tmp_path / 'run'}"]))
    assert summary["env_steps"] >= 8
    res = evaluate(compose_cfg("eval", [*TINY_EVAL, "env=O3FMobileGrasp-v0", f"checkpoint={summary['checkpoint']}",
                                        "eval.episodes=2", "eval.fixed_episodes=2", "eval.suites=[random,scene1,scene2,scene3]",
                                        "eval.oet_pictures=false", f"eval.out_dir={tmp_path / 'eval'}"]))
    md = (tmp_path / "eval" / "results.md").read_text()
    assert "| Method | Random |" in md and "| Method | scene1 (Table I) | scene2 (Table I) | scene3 (Table I) | Average |" in md
    assert "| *O3F (paper)* | *88* | *95* | *91* | *91.3* |" in md  # Table I's row beside ours
    suites = res["results"]["methods"]["O3F"]["checkpoints"][0]["suites"]
    assert {s: v["episodes"] for s, v in suites.items()} == {"random": 2, "scene1": 2, "scene2": 2, "scene3": 2}


def test_the_panda_scripted_executor_refuses_the_fetch():
    from o3f_maniskill.agents.scripted import ScriptedExecutor
    from o3f_maniskill.config import load_agent_config

    env = make_vec_env("O3FMobileGrasp-v0", 1, backend="cpu")
    try:
        venv = ExecutorVecEnv(env, load_o3f_config("cpu"), seed=0)
        with pytest.raises(ValueError, match="made for a Panda with pd_ee_delta_pos.*'fetch' with 9-D actions"):
            ScriptedExecutor(load_agent_config("o3f")["scripted_executor"]).check(venv)
    finally:
        env.close()


def test_same_seed_same_scene_and_start(env):
    u = env.unwrapped
    env.reset(seed=11)
    a, q = u.object_poses()[0].clone(), u.agent.robot.get_qpos().clone()
    env.reset(seed=12)
    assert not torch.equal(a, u.object_poses()[0])
    env.reset(seed=11)
    assert torch.equal(a, u.object_poses()[0]) and torch.equal(q, u.agent.robot.get_qpos())


@pytest.mark.parametrize("env_id", ["O3FMobileGrasp-v0", "O3FCollect-v0"])
def test_the_decision_limit_ends_the_episode(env_id):
    from o3f_maniskill.agents.proposers import RandomOptions, give_options, start_options

    env = make_vec_env(env_id, 1, backend="cpu", max_options=2, option_steps=3)
    try:
        venv = ExecutorVecEnv(env, load_o3f_config("cpu"), seed=0)
        proposer = RandomOptions(venv.option_space, venv.max_options, venv.device, seed=0)
        start_options(venv, proposer)
        ended = None
        for _ in range(6):  # two options of 3 executor steps each, at most
            _, _, over, extras = venv.step(torch.zeros(1, venv.num_actions))
            give_options(venv, proposer, over, extras["outcome"].episode_over)
            if extras["outcome"].episode_over.any():
                ended = extras["outcome"]
                break
        assert ended is not None and bool(ended.decision_limit[0]) and not bool(ended.success[0])
        assert int(ended.episode_options[0]) == 2 and int(ended.episode_length[0]) <= 6
    finally:
        env.close()
