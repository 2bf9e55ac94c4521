"""Training over several processes under torchrun: one ManiSkill sim per rank (its own GPU, or CPU
workers), rsl-rl's PPO averaging the gradients of every update over the ranks (its multi-GPU mode).

    torchrun --nproc_per_node=4 train.py env=O3FGrasp-v0 train.distributed=true

Every rank runs the same loop on its own envs (env seeds offset by rank), so the ranks must agree on
everything that changes the number of collective calls: when an update happens, when training
stops. They do so here, in one small all-reduce per iteration. Rank 0 writes the run folder. The
process group is NCCL between GPUs and gloo on CPUs (tests/test_distributed.py runs 2 CPU ranks).
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass

import torch
import torch.distributed as dist


@dataclass(frozen=True)
class Ranks:
    rank: int
    local_rank: int
    world_size: int

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    def multi_gpu_cfg(self) -> dict:
        """rsl-rl's PPO(multi_gpu_cfg=...)."""
        return dict(global_rank=self.rank, local_rank=self.local_rank, world_size=self.world_size)


def init(gpu: bool) -> Ranks:
    """Join torchrun's process group (NCCL on GPUs, gloo on CPUs); on GPUs pin this rank's device."""
    if "WORLD_SIZE" not in os.environ or "RANK" not in os.environ:
        raise ValueError("train.distributed=true runs under torchrun, which sets WORLD_SIZE and RANK: "
                         "torchrun --nproc_per_node=<N> train.py ... train.distributed=true")
    ranks = Ranks(int(os.environ["RANK"]), int(os.environ.get("LOCAL_RANK", os.environ["RANK"])),
                  int(os.environ["WORLD_SIZE"]))
    if gpu:
        if ranks.local_rank >= torch.cuda.device_count():
            raise ValueError(f"rank {ranks.rank}: LOCAL_RANK={ranks.local_rank} but torch sees "
                             f"{torch.cuda.device_count()} GPUs; use --nproc_per_node <= the GPU count")
        torch.cuda.set_device(ranks.local_rank)
    if not dist.is_initialized():
        dist.init_process_group("nccl" if gpu else "gloo", rank=ranks.rank, world_size=ranks.world_size)
    return ranks


def _reduce(flag: bool, op) -> bool:
    device = "cuda" if dist.get_backend() == "nccl" else "cpu"
    t = torch.tensor([int(flag)], device=device)
    dist.all_reduce(t, op=op)
    return bool(t.item())


def any_rank(flag: bool) -> bool:
    return _reduce(flag, dist.ReduceOp.MAX)


def all_ranks(flag: bool) -> bool:
    return _reduce(flag, dist.ReduceOp.MIN)


def least(value: int) -> int:
    """The smallest of every rank's value."""
    device = "cuda" if dist.get_backend() == "nccl" else "cpu"
    t = torch.tensor([int(value)], device=device)
    dist.all_reduce(t, op=dist.ReduceOp.MIN)
    return int(t.item())


def average_buffers(modules) -> None:
    """Average the float buffers (BatchNorm's running statistics) over the ranks: the gradients are
    averaged by rsl-rl, but each rank's BatchNorm saw only its own mini-batches."""
    world = dist.get_world_size()
    for m in modules:
        for t in m.buffers():
            if t.is_floating_point():
                dist.all_reduce(t, op=dist.ReduceOp.SUM)
                t /= world


def broadcast(obj):
    """Rank 0's value of a picklable object on every rank."""
    box = [obj]
    dist.broadcast_object_list(box, src=0)
    return box[0]


def fingerprint(modules) -> str:
    """A hash of the modules' parameters and buffers (to check the ranks agree)."""
    h = hashlib.sha256()
    for m in modules:
        for t in m.state_dict().values():
            h.update(t.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


def in_sync(modules) -> bool:
    """Whether every rank holds the same weights."""
    prints = [None] * dist.get_world_size()
    dist.all_gather_object(prints, fingerprint(modules))
    return len(set(prints)) == 1
