"""Scaling with the number of envs: env steps/s of O3FGrasp-v0 with the O3F layer (random actions
through ExecutorVecEnv), peak memory (host RSS of this process and its sim workers; on the GPU also
device memory), and the executor's rollout-storage bytes per env step (the OET kept as uint8), per
num_envs; JSON and a PNG of the curves.

    python benchmarks/scaling.py [--num-envs 1 2] [--seconds 20]      # CPU workers
    python benchmarks/scaling.py --num-envs 64 256 1024 4096            # physx_cuda, one process each
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import threading
import time
from pathlib import Path

import torch


def _rss_tree(proc) -> int:
    """Bytes resident in a process and its children (the CPU backend's sim workers)."""
    import psutil

    total = 0
    for p in [proc, *proc.children(recursive=True)]:
        try:
            total += p.memory_info().rss
        except psutil.Error:  # a worker that just exited
            pass
    return total


def _gpu_used_bytes() -> int | None:
    """Device memory this process holds (PhysX's buffers included, which torch's allocator does not see)."""
    try:
        import pynvml

        pynvml.nvmlInit()
        handle = pynvml.nvmlDeviceGetHandleByIndex(torch.cuda.current_device())
        import os

        for proc in pynvml.nvmlDeviceGetComputeRunningProcesses(handle):
            if proc.pid == os.getpid():
                return int(proc.usedGpuMemory)
        return int(pynvml.nvmlDeviceGetMemoryInfo(handle).used)  # containers hide pids: the whole device
    except Exception:  # no NVML: torch's own share only
        return None


def storage_bytes_per_step(venv, agent: str, num_steps: int = 8) -> dict:
    """Bytes of rsl-rl's rollout storage per env step for the executor (its observations, actions,
    values, log-probs, distribution parameters), built for `venv` as train.py builds it."""
    from hydra import compose, initialize_config_module
    from omegaconf import OmegaConf

    from o3f_maniskill.agents.ppo_runner import build_ppo

    with initialize_config_module(config_module="o3f_maniskill.configs", version_base=None):
        cfg = OmegaConf.to_container(compose("train", overrides=[f"agent={agent}"]), resolve=True)["agent"]
    obs = venv.get_observations()
    ppo = build_ppo(obs, venv.num_envs, venv.num_actions, cfg["executor"], num_steps, venv.device)
    total, oet = 0, 0
    for name, value in vars(ppo.storage).items():
        tensors = value.values() if hasattr(value, "values") and not isinstance(value, torch.Tensor) else (
            value if isinstance(value, (tuple, list)) else [value])
        for t in tensors:
            if isinstance(t, torch.Tensor):
                total += t.numel() * t.element_size()
    for t in obs.values():
        if t.dtype == torch.uint8:
            oet += t[0].numel()
    return dict(bytes_per_env_step=total / (num_steps * venv.num_envs), oet_bytes_per_env_step=oet,
                oet_dtype="uint8")


def _measure(num_envs: int, backend: str, seconds: float, agent: str, queue) -> None:
    import psutil

    from o3f_maniskill.batched_env import make_vec_env
    from o3f_maniskill.agents.proposers import SampledOptions, give_options, start_options
    from o3f_maniskill.executor_env import ExecutorVecEnv

    try:
        me = psutil.Process()
        peak = [0]
        stop = threading.Event()

        def sample():
            while not stop.is_set():
                peak[0] = max(peak[0], _rss_tree(me))
                time.sleep(0.2)

        sampler = threading.Thread(target=sample, daemon=True)
        sampler.start()
        env = make_vec_env("O3FGrasp-v0", num_envs, backend=backend, level="hard")
        venv = ExecutorVecEnv(env, seed=0, teacher_state=False)  # as a learned executor trains (PPO)
        proposer = SampledOptions.for_env(venv)
        start_options(venv, proposer)

        def step():  # one executor step, the sampler's next options for the ended ones
            _, _, over, extras = venv.step(torch.rand(num_envs, venv.num_actions, device=venv.device) * 2 - 1)
            give_options(venv, proposer, over, extras["outcome"].episode_over)

        for _ in range(3):
            step()
        steps, start = 0, time.time()
        while time.time() - start < seconds:
            step()
            steps += 1
        if backend == "gpu":
            torch.cuda.synchronize()
        elapsed = time.time() - start
        row = dict(num_envs=num_envs, env_steps_per_s=steps * num_envs / elapsed,
                   storage=storage_bytes_per_step(venv, agent))
        stop.set()
        sampler.join()
        row["peak_host_rss_bytes"] = max(peak[0], _rss_tree(me))
        if backend == "gpu":
            row["gpu_used_bytes"] = _gpu_used_bytes()
            row["torch_max_allocated_bytes"] = torch.cuda.max_memory_allocated()
        env.close()
        queue.put(row)
    except Exception as err:
        queue.put(dict(num_envs=num_envs, error=f"{type(err).__name__}: {err}"))


def plot(rows: list[dict], backend: str, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = [r["num_envs"] for r in rows]
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    a.plot(n, [r["env_steps_per_s"] for r in rows], "o-")
    a.set(xscale="log", xlabel="num_envs", ylabel="env steps/s", title=f"O3FGrasp-v0 hard + O3F layer ({backend})")
    b.plot(n, [r["peak_host_rss_bytes"] / 2**30 for r in rows], "o-", label="host RSS (peak)")
    if any(r.get("gpu_used_bytes") for r in rows):
        b.plot(n, [(r.get("gpu_used_bytes") or 0) / 2**30 for r in rows], "s-", label="GPU memory")
    b.set(xscale="log", xlabel="num_envs", ylabel="GiB", title="memory")
    b.legend()
    for ax in (a, b):
        ax.grid(alpha=0.3)
        ax.set_xticks(n, [str(v) for v in n])
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def main():
    gpu = torch.cuda.is_available()
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--backend", default="gpu" if gpu else "cpu", choices=["gpu", "cpu"])
    p.add_argument("--num-envs", type=int, nargs="+", default=None,
                   help="default: 1 2 (CPU workers), 64 256 1024 4096 (GPU)")
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--agent", default=None, help="whose rollout storage to size; default o3f (GPU), o3f_cpu (CPU)")
    p.add_argument("--out", default="benchmarks/results/scaling.json")
    a = p.parse_args()
    counts = a.num_envs or ([64, 256, 1024, 4096] if a.backend == "gpu" else [1, 2])
    agent = a.agent or ("o3f" if a.backend == "gpu" else "o3f_cpu")
    ctx = mp.get_context("spawn")
    rows = []
    for n in counts:  # one process each: a fresh PhysX scene and a clean memory peak
        queue = ctx.Queue()
        proc = ctx.Process(target=_measure, args=(n, a.backend, a.seconds, agent, queue))
        proc.start()
        row = queue.get()
        proc.join()
        if "error" in row:
            raise RuntimeError(f"scaling: num_envs={n} on {a.backend} failed: {row['error']}")
        rows.append(row)
        print(json.dumps(row), flush=True)
    out = Path(a.out)
    png = plot(rows, a.backend, out.with_suffix(".png"))
    result = dict(benchmark="scaling", env_id="O3FGrasp-v0", level="hard", backend=a.backend, agent=agent,
                  seconds=a.seconds, rows=rows, plot=str(png))
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2))
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
