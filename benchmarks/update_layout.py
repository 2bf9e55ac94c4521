"""The executor actor's Conv3d weights in the default layout against channels-last, side by side in
one process: a policy update's forward + backward over a mini-batch (what Runner.updates runs
channels-last on the CPU) and acting on a few envs (what stays in the default layout). One JSON.

    python benchmarks/update_layout.py [--agent o3f_cpu] [--batch 256] [--act-batch 2] [--rounds 5]

The networks are the agent's executor actor (its Conv3d encoder, its MLP head) on random OETs of the
preset's grid (cpu: 2 cm voxels); threads as train.py uses them: every core for the update, one for
acting (train.torch_threads=1).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import torch
from tensordict import TensorDict


def actor(agent_name: str, batch: int):
    """The agent's executor actor and a batch of its observations (random codes and vectors)."""
    from o3f_maniskill.agents.models import VoxelMLPModel
    from o3f_maniskill.config import load_agent_config, load_env_config, load_o3f_config
    from o3f_maniskill.oet import NUM_CODES, OETGrid

    agent = load_agent_config(agent_name)
    o3f = load_o3f_config("cpu" if agent_name.endswith("_cpu") else "default")
    task = load_env_config("O3FGrasp-v0")["task"]
    grid = OETGrid.above_table(task["table_center"], task["table_size"], o3f["oet"]["height"], o3f["oet"]["voxel_size"])
    obs = TensorDict(oet=torch.randint(0, NUM_CODES, (batch, 1, *grid.shape), dtype=torch.uint8),
                     joints=torch.rand(batch, 9), option=torch.rand(batch, 7), gripper=torch.rand(batch, 6),
                     batch_size=[batch])
    a = agent["executor"]["actor"]
    model = VoxelMLPModel(obs, agent["executor"]["obs_groups"], "actor", 4, hidden_dims=a["hidden_dims"],
                          activation=a["activation"], obs_normalization=False,
                          encoder_cfg=a["encoder_cfg"], vector_latent_dim=a["vector_latent_dim"])
    return model, obs, tuple(grid.shape)


def timed(fn, rounds: int) -> list[float]:
    fn()  # warm-up: oneDNN builds its kernels for the shapes
    out = []
    for _ in range(rounds):
        start = time.perf_counter()
        fn()
        out.append(time.perf_counter() - start)
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--agent", default="o3f_cpu")
    p.add_argument("--batch", type=int, default=256, help="update mini-batch (agent.distill.algorithm.mini_batch_size)")
    p.add_argument("--act-batch", type=int, default=2, help="envs acting per step")
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--update-threads", type=int, default=os.cpu_count())
    p.add_argument("--out", type=Path, default=Path("benchmarks/results/update_layout.json"))
    args = p.parse_args()
    model, obs, grid = actor(args.agent, args.batch)
    act_obs = obs[: args.act_batch]
    layouts = {"default": torch.contiguous_format, "channels_last": torch.channels_last_3d}
    times = {k: dict(update=[], act=[]) for k in layouts}

    def update():
        model.zero_grad()
        model(obs).square().mean().backward()

    def act():
        with torch.inference_mode():
            model(act_obs)

    for _ in range(args.rounds):  # alternating, so a busy machine slows both alike
        for name, layout in layouts.items():
            model.to(memory_format=layout)
            torch.set_num_threads(args.update_threads)
            times[name]["update"] += timed(update, 1)
            torch.set_num_threads(1)
            times[name]["act"] += timed(act, 20)
    med = {k: {part: sorted(v)[len(v) // 2] for part, v in d.items()} for k, d in times.items()}
    out = dict(benchmark="update_layout", agent=args.agent, grid=grid, batch=args.batch, act_batch=args.act_batch,
               update_threads=args.update_threads, torch=torch.__version__,
               seconds_median={k: v for k, v in med.items()},
               update_speedup_channels_last=med["default"]["update"] / med["channels_last"]["update"],
               act_speedup_channels_last=med["default"]["act"] / med["channels_last"]["act"])
    print(json.dumps(out, indent=2))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
