"""Env steps/s of train.py end to end (sim, O3F layer, both policies, PPO updates) against sim-only
stepping with random actions on the same backend and envs, per agent, one JSON. Target on the GPU:
training runs at least 70% as fast as the sim alone.

    python benchmarks/train_throughput.py [--agents o3f_cpu ppo_cpu] [--seconds 60] [--num-envs 2]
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

GPU_TARGET = 0.70  # issue 8: training at >= 70% of sim-only env steps/s on the GPU


def sim_only(env_id: str, backend: str, num_envs: int, seconds: float) -> float:
    """Random actions through BatchedEnv (the O3F scene state included, nothing else)."""
    from o3f_maniskill.batched_env import make_vec_env

    env = make_vec_env(env_id, num_envs, backend=backend)
    try:
        env.reset(seed=0)
        for _ in range(3):  # warm-up
            env.step(torch.rand(num_envs, env.action_dim, device=env.device) * 2 - 1)
        steps, start = 0, time.time()
        while time.time() - start < seconds:
            env.step(torch.rand(num_envs, env.action_dim, device=env.device) * 2 - 1)
            steps += 1
        return steps * num_envs / (time.time() - start)
    finally:
        env.close()


def train_rate(env_id: str, agent: str, backend: str, num_envs: int, seconds: float) -> dict:
    from o3f_maniskill.agents.launch import train

    with tempfile.TemporaryDirectory() as run, initialize_config_module(config_module="o3f_maniskill.configs",
                                                                         version_base=None):
        overrides = [f"env={env_id}", f"agent={agent}", f"train.backend={backend}", f"train.num_envs={num_envs}",
                     "train.progress=false", f"train.time_limit_s={seconds}", "train.total_steps=1000000000",
                     f"run_dir={run}"]
        if backend == "cpu":
            overrides.append("train.torch_threads=1")  # the cores belong to the sim workers
        if agent.startswith("o3f"):
            overrides.append("train.mode=joint")  # both policies act and learn: the costliest stage
        summary = train(OmegaConf.to_container(compose("train", overrides=overrides), resolve=True))
    return dict(env_steps_per_s=summary["env_steps_per_s"], env_steps=summary["env_steps"],
                iterations=summary["iterations"], mode=summary["mode"])


def main():
    gpu = torch.cuda.is_available()
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="O3FGrasp-v0")
    p.add_argument("--agents", nargs="+", default=["o3f", "ppo"] if gpu else ["o3f_cpu", "ppo_cpu"])
    p.add_argument("--backend", default="gpu" if gpu else "cpu", choices=["gpu", "cpu"])
    p.add_argument("--num-envs", type=int, default=None, help="default: 1024 on the GPU, 2 CPU workers")
    p.add_argument("--seconds", type=float, default=60.0)
    p.add_argument("--out", default="benchmarks/results/train_throughput.json")
    a = p.parse_args()
    num_envs = a.num_envs or (1024 if a.backend == "gpu" else 2)
    sim = sim_only(a.env, a.backend, num_envs, a.seconds / 2)
    rows = {}
    for agent in a.agents:
        row = train_rate(a.env, agent, a.backend, num_envs, a.seconds)
        row["train_over_sim"] = row["env_steps_per_s"] / sim
        rows[agent] = row
    result = dict(env_id=a.env, backend=a.backend, num_envs=num_envs, seconds=a.seconds,
                  sim_only_env_steps_per_s=sim, agents=rows,
                  targets={"gpu_train_at_least_70pct_of_sim": (all(r["train_over_sim"] >= GPU_TARGET for r in rows.values())
                                                               if a.backend == "gpu" else None)})
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(result, indent=2))
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
