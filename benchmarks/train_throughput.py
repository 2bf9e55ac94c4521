"""Env steps/s of train.py end to end (sim, O3F layer, policies, updates) against sim-only stepping
with random actions on the same backend and envs, per agent and training mode, one JSON. With
--profile, where the main process's time goes in each row (cProfile, cumulative seconds of the
functions that make up an iteration). Target on the GPU: training at least 70% as fast as the sim.

    python benchmarks/train_throughput.py [--agents o3f_cpu:distill o3f_cpu:executor ppo_cpu] [--seconds 60]
        [--num-envs 2] [--profile]

An agent without `:mode` trains in `joint` (O3F: both policies act and learn) or its own mode (flat PPO).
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


# --profile: where an iteration's time goes. Each part: (file, function) and, where the same function
# serves several parts, the (file, function) callers whose calls count; the first candidate profiled
# counts (an override calls its base: no double count).
PARTS = {
    # BatchedEnv.step as the O3F layer calls it: the workers' physics and the pipes, seen from here
    "sim_and_worker_ipc": [(("batched_env.py", "step"), [("executor_env.py", "step"), ("flat_env.py", "step")])],
    "env_layer": [(("executor_env.py", "step"), None), (("flat_env.py", "step"), None)],  # minus the sim inside
    "oet": [(("oet.py", "voxelize"), None)],
    "act": [(("o3f_runner.py", "act"), None), (("ppo_runner.py", "act"), None)],  # policies (and the teacher)
    "options": [(("o3f_runner.py", "after_step"), None)],  # ended options, the planner's next decisions
    "executor_update": [(("ppo.py", "update"), [("ppo_runner.py", "rollout")])],
    "distill_update": [(("dagger.py", "update"), None)],
    "planner_update": [(("o3f_runner.py", "_update_planner"), None)],
    "total": [(("runner.py", "learn"), None)],
}


def _profile_parts(stats) -> dict:
    """Cumulative seconds per PARTS entry; env_layer without the sim inside it."""
    def short(key):
        return Path(key[0]).name, key[2]

    found = {}
    for part, candidates in PARTS.items():
        for func, callers in candidates:
            hits = [(ct, by) for key, (_, _, _, ct, by) in stats.stats.items() if short(key) == func]
            if not hits:
                continue
            if callers is None:
                found[part] = sum(ct for ct, _ in hits)
            else:
                found[part] = sum(c[3] for _, by in hits for caller, c in by.items() if short(caller) in callers)
            break
    if "env_layer" in found:
        found["env_layer"] -= found.get("sim_and_worker_ipc", 0.0)
    return {k: round(v, 3) for k, v in found.items()}


def train_rate(env_id: str, agent: str, backend: str, num_envs: int, seconds: float, profile: bool = False) -> dict:
    import cProfile
    import pstats

    from o3f_maniskill.agents.launch import train

    name, _, mode = agent.partition(":")
    with tempfile.TemporaryDirectory() as run, initialize_config_module(config_module="o3f_maniskill.configs",
                                                                         version_base=None):
        overrides = [f"env={env_id}", f"agent={name}", f"train.backend={backend}", f"train.num_envs={num_envs}",
                     "train.progress=false", f"train.time_limit_s={seconds}", "train.total_steps=1000000000",
                     f"run_dir={run}"]
        if backend == "cpu":
            overrides.append("train.torch_threads=1")  # the cores belong to the sim workers
        if mode or name.startswith("o3f"):
            overrides.append(f"train.mode={mode or 'joint'}")  # joint: both policies act and learn
        cfg = OmegaConf.to_container(compose("train", overrides=overrides), resolve=True)
        prof = cProfile.Profile() if profile else None
        summary = prof.runcall(train, cfg) if prof else train(cfg)
    row = dict(env_steps_per_s=summary["env_steps_per_s"], env_steps=summary["env_steps"],
               iterations=summary["iterations"], mode=summary["mode"])
    if prof:
        row["profile_s"] = _profile_parts(pstats.Stats(prof))
    return row


def main():
    gpu = torch.cuda.is_available()
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="O3FGrasp-v0")
    p.add_argument("--agents", nargs="+", default=["o3f", "ppo"] if gpu else ["o3f_cpu", "ppo_cpu"])
    p.add_argument("--backend", default="gpu" if gpu else "cpu", choices=["gpu", "cpu"])
    p.add_argument("--num-envs", type=int, default=None, help="default: 1024 on the GPU, 2 CPU workers")
    p.add_argument("--seconds", type=float, default=60.0)
    p.add_argument("--profile", action="store_true", help="cProfile each row: where the main process's time goes")
    p.add_argument("--out", default="benchmarks/results/train_throughput.json")
    a = p.parse_args()
    num_envs = a.num_envs or (1024 if a.backend == "gpu" else 2)
    sim = sim_only(a.env, a.backend, num_envs, a.seconds / 2)
    rows = {}
    for agent in a.agents:
        row = train_rate(a.env, agent, a.backend, num_envs, a.seconds, a.profile)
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
