"""Training over several processes (agents/distributed.py) with the gloo backend on 2 CPU processes:
what a multi-GPU torchrun run does with NCCL, minus the GPUs."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import torch.multiprocessing as tmp_mp

sys.path.insert(0, str(Path(__file__).parent))
from test_eval import TINY_AGENT, compose_cfg  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def _collectives(rank: int, world: int, port: int, out: str) -> None:
    import torch.distributed as dist

    from o3f_maniskill.agents import distributed

    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank), WORLD_SIZE=str(world))
    ranks = distributed.init(gpu=False)
    same, different = torch.nn.Linear(2, 2), torch.nn.Linear(2, 2)
    torch.manual_seed(0)
    same.reset_parameters()
    torch.manual_seed(rank)
    different.reset_parameters()
    result = dict(rank=ranks.rank, any=distributed.any_rank(rank == 1), all=distributed.all_ranks(rank == 1),
                  all_true=distributed.all_ranks(True), broadcast=distributed.broadcast(f"from {rank}"),
                  same=distributed.in_sync([same]), different=distributed.in_sync([different]))
    Path(out, f"rank{rank}.json").write_text(json.dumps(result))
    dist.destroy_process_group()


def test_rank_agreement_helpers_over_gloo(tmp_path):
    port = 29500 + os.getpid() % 1000
    tmp_mp.spawn(_collectives, args=(2, port, str(tmp_path)), nprocs=2, join=True)
    rows = [json.loads((tmp_path / f"rank{r}.json").read_text()) for r in range(2)]
    for r in rows:
        assert (r["any"], r["all"], r["all_true"]) == (True, False, True)  # rank 1 alone said yes
        assert r["broadcast"] == "from 0"
        assert r["same"] is True and r["different"] is False


def test_two_ranks_train_in_lock_step_under_torchrun(tmp_path):
    """torchrun, 2 CPU ranks, joint mode (both policies' PPO all-reduce): one run folder written by
    rank 0, the step budget counted over both ranks, and the same weights on both at the end."""
    run = tmp_path / "run"
    overrides = [a for a in TINY_AGENT if not a.startswith("train.total_steps")]
    env = {k: v for k, v in os.environ.items() if k not in ("RANK", "WORLD_SIZE", "LOCAL_RANK")}
    res = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--nproc_per_node=2",
                          "--master_port", str(30500 + os.getpid() % 1000), str(REPO / "train.py"), *overrides,
                          "train.total_steps=64", "train.distributed=true", f"run_dir={run}"],
                         cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    summary = json.loads((run / "summary.json").read_text())
    assert summary["world_size"] == 2 and summary["ranks_in_sync"] is True
    # 8 steps x 1 env x 2 ranks an iteration: 64 steps in 4 iterations; the planner updated on both
    assert summary["env_steps"] == 64 and summary["iterations"] == 4 and summary["planner_updates"] >= 1
    assert sorted(p.name for p in run.glob("model_*.pt")) == ["model_4.pt"]
    assert res.stdout.count("[o3f] mode=joint") == 1  # only rank 0 reports


def test_distributed_needs_torchrun(tmp_path, monkeypatch):
    from o3f_maniskill.agents.launch import train

    for key in ("RANK", "WORLD_SIZE"):
        monkeypatch.delenv(key, raising=False)
    with pytest.raises(ValueError, match="runs under torchrun"):
        train(compose_cfg("train", [*TINY_AGENT, "train.distributed=true", f"run_dir={tmp_path}"]))
    with pytest.raises(ValueError, match="agent 'vpg' trains in one process"):
        train(compose_cfg("train", ["agent=vpg", "train.distributed=true", f"run_dir={tmp_path}"]))
