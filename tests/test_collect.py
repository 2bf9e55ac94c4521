"""O3FCollect-v0 on the real simulator: registration, shapes, seeding, object counts, success and
every failure, the option layer's map() and r_task (the change of the count inside), a frame."""

import gymnasium as gym
import numpy as np
import pytest
import torch

import o3f_maniskill  # noqa: F401
from o3f_maniskill.agents.proposers import start_options
from o3f_maniskill.agents.scripted import ScriptedExecutor
from o3f_maniskill.config import load_agent_config, load_env_config, load_o3f_config
from o3f_maniskill.batched_env import make_vec_env
from o3f_maniskill.executor_env import ExecutorVecEnv
from conftest import Plan, hold_action, move_tcp, settle

CFG = load_env_config("O3FCollect-v0")["task"]


def make_collect(**kw):
    kw.setdefault("obs_mode", "state")
    kw.setdefault("render_backend", "none")
    return gym.make("O3FCollect-v0", num_envs=1, sim_backend="physx_cpu", **kw)


@pytest.fixture(scope="module")
def env():
    e = make_collect()
    yield e
    e.close()


def area(u):
    return u.area_center.numpy(), u.area_half.numpy()


def test_registered_with_its_limits_and_state_shapes(env):
    assert gym.spec("O3FCollect-v0").max_episode_steps == CFG["max_options"] * CFG["option_steps"] == 1600
    obs, info = env.reset(seed=0)
    n = CFG["max_objects"]
    assert obs.shape == (1, env.observation_space.shape[-1]) and torch.isfinite(obs).all()
    scene = env.unwrapped.o3f_observation(info)
    assert scene["object_centers"].shape == (1, n, 3) and scene["target_index"].tolist() == [-1]
    assert scene["task_info"].shape == (1, 6 + n) and torch.isnan(scene["task_goal"]).all()


def test_counts_in_range_parked_slots_and_every_start_outside_the_area(env):
    u = env.unwrapped
    (ax, ay), (hx, hy) = area(u)
    seen = set()
    for seed in range(24):
        env.reset(seed=seed)
        p, _ = u.object_poses()
        p, active = p[0].numpy(), u.object_active[0].numpy()
        k = int(active.sum())
        seen.add(k)
        assert CFG["object_count"][0] <= k <= CFG["object_count"][1] and u.level[0].item() == k
        assert active[:k].all() and not active[k:].any()  # active slots first
        r = CFG["cube_half_size"] * np.sqrt(2)
        outside = (np.abs(p[:k, 0] - ax) > hx + r) | (np.abs(p[:k, 1] - ay) > hy + r)
        assert outside.all()
        assert (p[k:, 2] < -0.5).all()  # inactive: parked on the floor
        d = np.linalg.norm(p[:k, None, :2] - p[None, :k, :2], axis=-1) + np.eye(k)
        assert (d > 2 * r).all()
    assert len(seen) >= 4  # the count varies per episode
    env.reset(seed=0, options=dict(count=3))
    assert int(u.object_active[0].sum()) == 3
    with pytest.raises(ValueError, match="count=9 in reset options"):
        env.reset(seed=0, options=dict(count=9))


def test_same_seed_same_scene(env):
    env.reset(seed=5)
    a = env.unwrapped.object_poses()[0].clone()
    env.reset(seed=6)
    env.reset(seed=5)
    assert torch.equal(a, env.unwrapped.object_poses()[0])


def _put(env, index, xy, z=None):
    """Teleport cube `index` (at rest) to xy on the table."""
    u = env.unwrapped
    from mani_skill.utils.structs import Pose

    h = CFG["cube_half_size"]
    u.objects[index].set_pose(Pose.create_from_pq(p=torch.tensor([[*xy, h if z is None else z]])))
    u.objects[index].set_linear_velocity(torch.zeros(1, 3))


def test_success_only_when_every_active_cube_rests_inside(env):
    u = env.unwrapped
    env.reset(seed=1, options=dict(count=2))
    (ax, ay), _ = area(u)
    _put(env, 0, (ax - 0.05, ay))
    settle(env, 3)
    _, _, _, _, info = env.step(hold_action(env))
    assert info["inside_count"].item() == 1 and not info["success"].item()
    _put(env, 1, (ax + 0.05, ay + 0.05))
    settle(env, 3)
    _, _, term, _, info = env.step(hold_action(env))
    assert info["inside_count"].item() == 2 and info["success"].item() and term.item()


def _grip_inside(env, seed):
    """One cube teleported into the area and grasped there: the gripper closes on it and stays."""
    u = env.unwrapped
    env.reset(seed=seed, options=dict(count=1))
    (ax, ay), _ = area(u)
    _put(env, 0, (ax, ay))
    settle(env, 3)
    h = CFG["cube_half_size"]
    move_tcp(env, [ax, ay, h + 0.08], gripper=1.0, steps=60)
    move_tcp(env, [ax, ay, h], gripper=1.0, steps=60)
    for _ in range(15):  # close the fingers where it is
        a = torch.zeros(env.action_space.shape)
        a[..., -1] = -1.0
        _, _, _, _, info = env.step(a)
    assert bool(u.object_grasps()[0, 0]), "the gripper should hold the cube"
    return info


def test_a_held_cube_inside_counts_as_the_authors_code_unless_success_needs_release(env):
    info = _grip_inside(env, seed=3)
    assert info["inside_count"].item() == 1 and info["success"].item()  # held, at rest, inside: collected
    strict = make_collect(success_needs_release=True)
    try:
        info = _grip_inside(strict, seed=3)
        assert info["inside_count"].item() == 1 and not info["success"].item()  # still in the fingers
        u = strict.unwrapped
        tcp = u.agent.tcp.pose.p[0].tolist()
        info = move_tcp(strict, [tcp[0], tcp[1], tcp[2] + 0.08], gripper=1.0, steps=40)  # let go, back off
        settle(strict, 5)
        _, _, term, _, info = strict.step(hold_action(strict))
        assert info["success"].item() and term.item()
    finally:
        strict.close()
    with pytest.raises(ValueError, match="success_needs_release='yes'"):
        make_collect(success_needs_release="yes")


def test_fail_dropped_and_fail_table_collision(env):
    u = env.unwrapped
    env.reset(seed=2, options=dict(count=1))
    _put(env, 0, (0.4, 0.0))  # off the 50 x 70 cm table top
    _, _, term, _, info = env.step(hold_action(env))
    assert info["fail_dropped"].item() and info["fail"].item() and term.item() and not info["success"].item()
    env.reset(seed=2, options=dict(count=1))
    tcp = u.agent.tcp.pose.p[0].clone()
    info = move_tcp(env, [tcp[0], tcp[1], -0.05], gripper=1.0, steps=80)  # press into the table
    assert info["fail_table_collision"].item() and not info["fail_dropped"].item()
    # the one-walk CPU read gives ManiSkill's pairwise figure, link by link's largest
    force = u.robot_table_contact_force()
    assert force.item() > u.cfg["table_collision_force"] and torch.equal(force, pairwise_table_force(u))


def pairwise_table_force(u) -> torch.Tensor:
    """ManiSkill's own read: the largest robot-link / table contact force, one pairwise query a link."""
    table = u.table_scene.table
    return torch.stack([u.scene.get_pairwise_contact_forces(link, table).norm(dim=-1) for link in u._collision_links],
                       dim=1).max(dim=1).values


def test_option_map_and_r_task_is_the_change_of_the_count_inside():
    env = make_vec_env("O3FCollect-v0", 1, backend="cpu")
    try:
        env.plan_episodes([(7, {"count": 1})])
        cube = env.reset()["object_centers"][0, 0].tolist()
        goal = [-0.10, 0.02, 0.025]  # inside the area at the table centre
        venv = ExecutorVecEnv(env, load_o3f_config("cpu"), seed=0)
        obs = start_options(venv, Plan([[*cube, *goal]], venv.option_space))
        option = venv.current_options()
        assert int(option.object_index) == 0 and not bool(option.is_task)  # no target: never the task's move
        assert torch.allclose(option.goal[0], torch.tensor(goal))
        executor = ScriptedExecutor(load_agent_config("o3f")["scripted_executor"])
        for _ in range(300):
            obs, _, over, extras = venv.step(executor(obs))
            if over.any():
                break
        o = extras["outcome"]
        assert bool(o.success[0]) and not bool(o.option_failed[0])  # one cube, now inside: collected
        assert o.option_progress[0].item() == pytest.approx(1.0)  # the count inside rose by one over the option
    finally:
        env.close()


def test_a_frame_shows_the_yellow_area():
    e = make_collect(render_mode="rgb_array", render_backend="gpu")
    try:
        e.reset(seed=0)
        frame = e.render()[0].numpy()
        r, g, b = (frame[..., i].astype(int) for i in range(3))
        assert ((r > 180) & (g > 160) & (b < 90)).sum() > 500  # the goal area
    finally:
        e.close()


def test_the_grasping_executor_is_reused_for_collecting_and_eval_reports_collect_success(tmp_path):
    """The paper's workflow: train.py env=O3FCollect-v0 train.executor_checkpoint=<an O3FGrasp-v0
    executor> trains only the planner over it; eval.py prints the collecting table."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from test_eval import TINY_AGENT, TINY_EVAL, compose_cfg

    from o3f_maniskill.agents.checkpoint import load_checkpoint
    from o3f_maniskill.agents.launch import train
    from o3f_maniskill.evaluation import evaluate

    grasp = train(compose_cfg("train", [*TINY_AGENT, "train.mode=executor", f"run_dir={tmp_path / 'grasp'}"]))
    collect = train(compose_cfg("train", [a for a in TINY_AGENT if not a.startswith(("env.task.level", "train.mode"))]
                                + ["env=O3FCollect-v0", f"train.executor_checkpoint={grasp['checkpoint']}",
                                   f"run_dir={tmp_path / 'collect'}"]))
    assert collect["mode"] == "planner"  # a given executor: only the planner's stage is left
    reused = load_checkpoint(collect["checkpoint"])["executor"]["actor_state_dict"]
    original = load_checkpoint(grasp["checkpoint"])["executor"]["actor_state_dict"]
    assert all(torch.equal(reused[k], original[k]) for k in original)  # frozen: the very same weights
    res = evaluate(compose_cfg("eval", [*TINY_EVAL, "env=O3FCollect-v0", f"checkpoint={collect['checkpoint']}",
                                        "eval.episodes=3", "eval.oet_pictures=false", f"eval.out_dir={tmp_path / 'eval'}"]))
    md = (tmp_path / "eval" / "results.md").read_text()
    assert "| Method | Collect |" in md and "*O3F (paper)* | *90*" in md
    assert res["results"]["methods"]["O3F"]["checkpoints"][0]["suites"]["collect"]["episodes"] == 3
