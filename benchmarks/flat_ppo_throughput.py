"""Env steps/s of the flat PPO baseline's training (train.py's code: sim, OET, policy, PPO updates)
against sim-only stepping with random actions, on the same backend and envs, one JSON.

    python benchmarks/flat_ppo_throughput.py [--seconds 60] [--num-envs 2] [--agent ppo_cpu]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import torch
from hydra import compose, initialize_config_module
from omegaconf import OmegaConf


def sim_only(env_id: str, num_envs: int, seconds: float) -> float:
    from o3f_maniskill.vec_env import make_vec_env

    env = make_vec_env(env_id, num_envs, backend="cpu")
    try:
        env.reset(seed=0)
        steps, start = 0, time.time()
        while time.time() - start < seconds:
            env.step(torch.rand(num_envs, env.action_dim) * 2 - 1)
            steps += 1
        return steps * num_envs / (time.time() - start)
    finally:
        env.close()


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="O3FGrasp-v0")
    p.add_argument("--agent", default="ppo_cpu")
    p.add_argument("--num-envs", type=int, default=2)
    p.add_argument("--seconds", type=float, default=60.0)
    p.add_argument("--out", default="benchmarks/results/flat_ppo_throughput.json")
    a = p.parse_args()
    from o3f_maniskill.agents.launch import train

    with tempfile.TemporaryDirectory() as run, initialize_config_module(config_module="o3f_maniskill.configs",
                                                                         version_base=None):
        cfg = OmegaConf.to_container(compose("train", overrides=[
            f"env={a.env}", f"agent={a.agent}", "train.backend=cpu", f"train.num_envs={a.num_envs}",
            "train.progress=false", "train.torch_threads=1", f"train.time_limit_s={a.seconds}",
            "train.total_steps=100000000", f"run_dir={run}"]), resolve=True)
        summary = train(cfg)
    sim = sim_only(a.env, a.num_envs, a.seconds / 2)
    result = dict(env_id=a.env, agent=a.agent, backend="cpu", num_envs=a.num_envs, seconds=a.seconds,
                  train_env_steps_per_s=summary["env_steps_per_s"], sim_only_env_steps_per_s=sim,
                  train_over_sim=summary["env_steps_per_s"] / sim, env_steps=summary["env_steps"],
                  iterations=summary["iterations"])
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(result, indent=2))
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
