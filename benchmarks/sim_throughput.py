"""Env steps/s of O3FGrasp-v0 (hard level, random actions) against ManiSkill's PickCube-v1,
measured side by side in one run on one backend. JSON out (stdout and --out).

    python benchmarks/sim_throughput.py [--backend physx_cpu|physx_cuda] [--num-envs N] [--steps S]
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import gymnasium as gym
import mani_skill.envs  # noqa: F401  (PickCube-v1)
import torch

import o3f_maniskill  # noqa: F401


def steps_per_second(env_id: str, backend: str, num_envs: int, steps: int, warmup: int, **kwargs) -> dict:
    env = gym.make(env_id, num_envs=num_envs, sim_backend=backend, obs_mode="state", render_backend="none",
                   control_mode="pd_ee_delta_pos", **kwargs)
    env.reset(seed=0)
    for _ in range(warmup):
        env.step(env.action_space.sample())
    resets = 0
    start = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        done = terminated | truncated
        if done.any():  # reset finished envs so the run measures live episodes, resets included
            resets += int(done.sum())
            env.reset(options=dict(env_idx=done.nonzero().flatten())) if num_envs > 1 else env.reset()
    elapsed = time.perf_counter() - start
    env.close()
    return dict(env_id=env_id, env_steps_per_s=steps * num_envs / elapsed, seconds=elapsed, resets=resets, **kwargs)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--backend", default="physx_cuda" if torch.cuda.is_available() else "physx_cpu",
                   choices=["physx_cpu", "physx_cuda"])
    p.add_argument("--num-envs", type=int, default=None, help="default: 1 on physx_cpu, 1024 on physx_cuda")
    p.add_argument("--steps", type=int, default=500)
    p.add_argument("--warmup", type=int, default=20)
    p.add_argument("--out", type=Path, default=Path("benchmarks/results/sim_throughput.json"))
    args = p.parse_args()
    num_envs = args.num_envs or (1 if args.backend == "physx_cpu" else 1024)
    if args.backend == "physx_cpu" and num_envs != 1:
        p.error(f"--num-envs={num_envs}: physx_cpu runs one env per process (allowed: 1)")

    o3f = steps_per_second("O3FGrasp-v0", args.backend, num_envs, args.steps, args.warmup, level="hard")
    ref = steps_per_second("PickCube-v1", args.backend, num_envs, args.steps, args.warmup)
    result = dict(
        benchmark="sim_throughput",
        backend=args.backend,
        num_envs=num_envs,
        steps=args.steps,
        machine=dict(cpu=platform.processor() or platform.machine(), torch=torch.__version__,
                     cuda=torch.cuda.get_device_name() if torch.cuda.is_available() else None),
        o3f_grasp=o3f,
        pick_cube=ref,
        ratio_o3f_over_pickcube=o3f["env_steps_per_s"] / ref["env_steps_per_s"],
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2))
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
