"""Decisions/s of the VPG baseline's training (train.py's code: primitives in the sim, heightmaps,
Q-nets over 16 rotations, DQN updates) against the primitives alone with random actions, on the
same backend and envs, one JSON.

    python benchmarks/vpg_throughput.py [--seconds 60] [--num-envs 2]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import torch
import yaml
from hydra import compose, initialize_config_module
from omegaconf import OmegaConf


def primitives_only(env_id: str, num_envs: int, seconds: float, agent: dict) -> dict:
    """Random primitives (uniform primitive, rotation and pixel): the simulator's share alone."""
    from o3f_maniskill.config import load_o3f_config
    from o3f_maniskill.primitives import PrimitiveVecEnv
    from o3f_maniskill.batched_env import make_vec_env

    env = make_vec_env(env_id, num_envs, backend="cpu", control_mode=agent["control_mode"])
    try:
        venv = PrimitiveVecEnv(env, load_o3f_config("cpu"), agent["primitives"], seed=0)
        x, y = venv.map_shape
        high = torch.tensor([2, venv.num_rotations, x, y])
        decisions, start = 0, time.time()
        while time.time() - start < seconds:
            venv.step((torch.rand(num_envs, 4) * high).long())
            decisions += num_envs
        elapsed = time.time() - start
        return dict(decisions_per_s=decisions / elapsed, env_steps_per_s=decisions * venv.steps_per_decision / elapsed,
                    steps_per_decision=venv.steps_per_decision)
    finally:
        env.close()


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="O3FGrasp-v0")
    p.add_argument("--num-envs", type=int, default=2)
    p.add_argument("--seconds", type=float, default=60.0)
    p.add_argument("--out", default="benchmarks/results/vpg_throughput.json")
    a = p.parse_args()
    from o3f_maniskill.agents.launch import train

    with tempfile.TemporaryDirectory() as run, initialize_config_module(config_module="o3f_maniskill.configs",
                                                                         version_base=None):
        cfg = OmegaConf.to_container(compose("train", overrides=[
            f"env={a.env}", "agent=vpg", "train.backend=cpu", f"train.num_envs={a.num_envs}", "train.progress=false",
            f"train.time_limit_s={a.seconds}", "train.total_steps=100000000", f"run_dir={run}"]), resolve=True)
        summary = train(cfg)
    agent = yaml.safe_load((Path(__file__).parents[1] / "configs" / "agent" / "vpg.yaml").read_text())
    sim = primitives_only(a.env, a.num_envs, a.seconds / 2, agent)
    result = dict(env_id=a.env, agent="vpg", backend="cpu", num_envs=a.num_envs, seconds=a.seconds,
                  train_decisions_per_s=summary["decisions_per_s"], train_env_steps_per_s=summary["env_steps_per_s"],
                  primitives_only_decisions_per_s=sim["decisions_per_s"],
                  primitives_only_env_steps_per_s=sim["env_steps_per_s"], steps_per_decision=sim["steps_per_decision"],
                  train_over_primitives=summary["decisions_per_s"] / sim["decisions_per_s"],
                  decisions=summary["decisions"], updates=summary["updates"])
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(result, indent=2))
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
