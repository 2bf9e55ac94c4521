"""The flat PPO baseline (agent=ppo): its MDP and reward, two training iterations through train.py's
code, and eval.py on the result with O3F beside it in one table."""

import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).parent))
from test_eval import TINY_AGENT, TINY_EVAL, compose_cfg  # noqa: E402

from o3f_maniskill.config import load_o3f_config  # noqa: E402
from o3f_maniskill.flat_env import FlatVecEnv  # noqa: E402
from o3f_maniskill.batched_env import make_vec_env  # noqa: E402

FLAT = ["agent=ppo" if a == "agent=o3f_cpu" else a for a in TINY_AGENT if a != "train.mode=joint"]


def test_flat_env_sees_the_planners_inputs_and_pays_the_planner_reward_per_step():
    env = make_vec_env("O3FGrasp-v0", 1, backend="cpu", level="easy", max_options=1, option_steps=4)
    try:
        venv = FlatVecEnv(env, load_o3f_config("cpu"), seed=0)
        obs = venv.get_observations()
        assert set(obs.keys()) == {"oet", "joints", "task"} and obs["oet"].dtype == torch.uint8
        w = venv.cfg["rewards"]["planner"]
        rewards, done, extras = [], None, None
        for _ in range(4):
            _, r, done, extras = venv.step(torch.zeros(1, venv.num_actions))
            rewards.append(float(r[0]))
        # 3 ordinary steps: the planner's time term spread over T_max = 4 steps (nothing grasped)
        assert rewards[:3] == pytest.approx([-w["time"] / 4] * 3)
        # the 4th hits the episode limit (1 option x 4 steps): -1 as the planner's decision limit
        assert bool(done[0]) and bool(extras["time_outs"][0]) and bool(extras["outcome"].decision_limit[0])
        assert rewards[3] == pytest.approx(-w["time"] / 4 - w["success"])
        assert int(extras["outcome"].episode_length[0]) == 4
        with pytest.raises(ValueError, match="flat reward='nope'"):
            FlatVecEnv(env, reward="nope")
    finally:
        env.close()


def test_the_dense_option_pays_maniskills_dense_reward():
    env = make_vec_env("O3FGrasp-v0", 1, backend="cpu", level="easy", reward_mode="normalized_dense")
    try:
        venv = FlatVecEnv(env, load_o3f_config("cpu"), seed=0, reward="dense")
        _, r, _, _ = venv.step(torch.zeros(1, venv.num_actions))
        # normalized dense: reach (1 - tanh(5 d)) / 5 with nothing grasped, in (0, 0.2)
        d = (venv.scene()["object_centers"][0, 0] - venv.scene()["tcp_pos"][0]).norm()
        assert float(r[0]) == pytest.approx(float(1 - torch.tanh(5 * d)) / 5, abs=1e-4)
    finally:
        env.close()


def test_without_a_reward_mode_the_env_computes_no_maniskill_reward_and_dense_is_refused():
    env = make_vec_env("O3FGrasp-v0", 1, backend="cpu", level="easy")  # BatchedEnv's default: reward_mode none
    try:
        assert env.reward_mode == "none"
        env.reset(seed=0)
        _, r, _, _, _, _ = env.step(torch.zeros(1, env.action_dim))
        assert float(r[0]) == 0.0  # nothing computed: the O3F layer pays its own rewards
        with pytest.raises(ValueError, match="reward_mode='normalized_dense'"):
            FlatVecEnv(env, load_o3f_config("cpu"), seed=0, reward="dense")
    finally:
        env.close()


def test_flat_ppo_trains_two_iterations_and_evaluates_beside_o3f(tmp_path):
    from o3f_maniskill.agents.checkpoint import load_checkpoint
    from o3f_maniskill.agents.launch import train
    from o3f_maniskill.evaluation import evaluate

    ppo = train(compose_cfg("train", [*FLAT, "train.total_steps=16", f"run_dir={tmp_path / 'ppo'}"]))
    assert ppo["mode"] == "flat" and ppo["iterations"] == 2 and ppo["env_steps"] == 16
    state = load_checkpoint(ppo["checkpoint"])
    assert state["planner"] is None and state["signature"]["planner_obs"] is None
    o3f = train(compose_cfg("train", [*TINY_AGENT, f"run_dir={tmp_path / 'o3f'}"]))
    res = evaluate(compose_cfg("eval", [*TINY_EVAL, f"checkpoint=[{ppo['checkpoint']},{o3f['checkpoint']}]",
                                        "eval.episodes=2", "eval.suites=[easy,medium,hard]", "eval.oet_pictures=false",
                                        f"eval.out_dir={tmp_path / 'eval'}"]))
    md = (tmp_path / "eval" / "results.md").read_text()
    assert "| PPO |" in md and "| O3F |" in md  # one table, one row per method
    flat = res["results"]["methods"]["PPO"]["checkpoints"][0]
    assert {s: v["episodes"] for s, v in flat["suites"].items()} == {"easy": 2, "medium": 2, "hard": 2}
    assert all(r["options"] == 0 and r["length"] >= 1 for r in flat["episodes"])


def test_flat_mode_only_with_the_flat_agent(tmp_path):
    from o3f_maniskill.agents.launch import train

    with pytest.raises(ValueError, match="with agent 'o3f_cpu' .*this agent trains in executor, distill, planner, joint, sequential"):
        train(compose_cfg("train", [*TINY_AGENT, "train.mode=flat", f"run_dir={tmp_path}"]))
    with pytest.raises(ValueError, match="belong to O3F's planner and executor"):
        train(compose_cfg("train", [*FLAT, "train.executor=scripted", f"run_dir={tmp_path}"]))
    with pytest.raises(ValueError, match="agent.planner.no_repeat=true: the flat PPO baseline has no planner"):
        train(compose_cfg("train", [*FLAT, "agent.planner.no_repeat=true", f"run_dir={tmp_path}"]))
    with pytest.raises(ValueError, match="agent.planner.skip_reached=true: the flat PPO baseline has no planner"):
        train(compose_cfg("train", [*FLAT, "agent.planner.skip_reached=true", f"run_dir={tmp_path}"]))
