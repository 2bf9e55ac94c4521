"""OET voxelisation throughput: grids/s and bytes per grid at B = 1, 64, 1024, 4096 for 1 cm and 2 cm
voxels (on CPU the default back end, the C kernel, and beside it the array algorithm on numpy and
torch), against a reference that does what the authors' code did (a Python loop over boxes
writing axis-aligned index-range slices into a numpy array, rotation ignored), measured side by
side in one run; and the OET's share of an O3FGrasp-v0 env step. Each row also gives the bytes
of grids written per second as a share of this machine's memcpy bandwidth, measured in the same
run (a 64 MiB copy on the same device, before and after the rows: the distance to the physical
limit), and on CUDA the host syncs one call makes (torch's sync debug mode). JSON out.

    python benchmarks/oet_throughput.py [--device cpu|cuda] [--batches 1 64 1024 4096]
"""

from __future__ import annotations

import argparse
import json
import time
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

import o3f_maniskill  # noqa: F401
from o3f_maniskill.oet import CPU_ARRAYS, CPU_BACKENDS, Code, OETGrid, voxelize


def make_env():
    return gym.make("O3FGrasp-v0", num_envs=1, sim_backend="physx_cpu", render_backend="none", level="hard")


def scene_boxes(env, num_scenes: int = 8):
    """Boxes of real O3FGrasp-v0 hard-level scenes: objects and robot links."""
    u = env.unwrapped
    rows = []
    for seed in range(num_scenes):
        env.reset(seed=seed)
        s = u.get_scene_state()
        codes_obj = torch.where(s["object_active"], Code.OTHER_OBJECT, Code.AIR)
        finger = torch.tensor([["finger" in n for n in u.link_names]])
        codes_link = torch.where(finger, Code.FINGER, Code.ARM)
        rows.append((torch.cat([s["object_centers"], s["link_centers"]], 1),
                     torch.cat([s["object_quats"], s["link_quats"]], 1),
                     torch.cat([s["object_half_sizes"], s["link_half_sizes"]], 1),
                     torch.cat([codes_obj, codes_link], 1)))
    return [torch.cat(parts, 0) for parts in zip(*rows)]


def tile(boxes, b):
    reps = -(-b // boxes[0].shape[0])
    return [t.repeat(reps, *([1] * (t.ndim - 1)))[:b] for t in boxes]


def authors_reference(centers, half_sizes, codes, grid: OETGrid) -> np.ndarray:
    """The authors' scheme: per env, per box, an axis-aligned slice write; later writes win."""
    c, h, k = centers.numpy(), half_sizes.numpy(), codes.numpy()
    lower, v = np.array(grid.lower), grid.voxel_size
    out = np.zeros((c.shape[0], *grid.shape), dtype=np.uint8)
    for e in range(c.shape[0]):
        for i in np.argsort(k[e], kind="stable"):  # write in code order so the highest code wins
            if k[e, i] == 0:
                continue
            lo = np.floor((c[e, i] - h[e, i] - lower) / v).astype(int).clip(0)
            hi = np.ceil((c[e, i] + h[e, i] - lower) / v).astype(int)
            out[e, lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]] = k[e, i]
    return out


def available_backends() -> list[str]:
    """The CPU back ends this install can run (the C kernel only where it was built; the default
    back end is timed as "ours" and fails loudly if it cannot run)."""
    from o3f_maniskill.oet import _c_kernel

    try:
        _c_kernel()
        return list(CPU_BACKENDS)
    except ImportError as e:
        print(f"oet_throughput: not timing the C kernel: {e}")
        return [be for be in CPU_BACKENDS if be != "c"]


def calls_per_s(fn, seconds, sync):
    n, t0 = 0, time.perf_counter()
    while True:
        fn()
        n += 1
        sync()
        if time.perf_counter() - t0 >= seconds:
            return n / (time.perf_counter() - t0)


def side_by_side(fns: dict, rounds=5, seconds=0.2, sync=lambda: None) -> dict:
    """Calls/s of each fn, measured in alternating rounds (median): a shared, noisy machine then
    slows every contender alike instead of whichever happened to run during a busy spell."""
    for fn in fns.values():
        fn()
        sync()
    samples = {k: [] for k in fns}
    for _ in range(rounds):
        for k, fn in fns.items():
            samples[k].append(calls_per_s(fn, seconds, sync))
    return {k: float(np.median(v)) for k, v in samples.items()}


def memcpy_bytes_per_s(device: str, rounds: int, seconds: float, mib: int = 64) -> float:
    """Bytes copied per second by one large copy on `device` (beyond any cache: the memory's speed)."""
    src = torch.ones(mib << 20, dtype=torch.uint8, device=device)
    dst = torch.empty_like(src)
    sync = torch.cuda.synchronize if device == "cuda" else (lambda: None)
    copies = side_by_side({"copy": lambda: dst.copy_(src)}, rounds=rounds, seconds=seconds, sync=sync)["copy"]
    return copies * src.numel()


def host_syncs(fn) -> int:
    """How many times one call of `fn` makes the host wait for the GPU (torch's sync debug warnings)."""
    torch.cuda.synchronize()
    torch.cuda.set_sync_debug_mode("warn")
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            fn()
    finally:
        torch.cuda.set_sync_debug_mode("default")
    return sum("synchroniz" in str(w.message) for w in caught)


def _targets(results: list, device: str) -> dict:
    """The issue's targets, checked on this run's figures (None where this run cannot tell)."""
    row = {(r["voxel_size"], r["batch"]): r for r in results}
    cpu = device == "cpu"
    speedup = {key: r.get("speedup") for key, r in row.items()} if cpu else {}
    cpu64 = speedup.get((0.02, 64))
    memcpy = row.get((0.01, 1024), {}).get("share_of_memcpy") if cpu else None
    cuda1024 = row.get((0.01, 1024), {}).get("speedup") if device == "cuda" else None
    shares = {f"{v}": row[(v, 1)]["oet_share_of_env_step"] for v in (0.01, 0.02) if (v, 1) in row}
    return dict(cpu_1cm_speedup_at_least_1={f"B={b}": None if speedup.get((0.01, b)) is None else
                                            speedup[(0.01, b)] >= 1 for b in (1, 64, 1024)},
                cpu_b64_2cm_speedup_at_least_10=None if cpu64 is None else cpu64 >= 10,
                cpu_b1024_1cm_at_least_10pct_of_memcpy=None if memcpy is None else memcpy >= 0.10,
                cuda_b1024_speedup_over_cpu_reference_at_least_50=None if cuda1024 is None else cuda1024 >= 50,
                oet_share_of_step_at_most_5pct={k: v <= 0.05 for k, v in shares.items()})


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--batches", type=int, nargs="+", default=[1, 64, 1024, 4096])
    p.add_argument("--reference-max-batch", type=int, default=1024, help="skip the slow reference above this B")
    p.add_argument("--rounds", type=int, default=5, help="alternating measurement rounds (median)")
    p.add_argument("--seconds", type=float, default=0.2, help="seconds per contender and round")
    p.add_argument("--out", type=Path, default=Path("benchmarks/results/oet_throughput.json"))
    args = p.parse_args()
    env = make_env()
    boxes = scene_boxes(env)
    action = torch.zeros(env.action_space.shape)
    sync = torch.cuda.synchronize if args.device == "cuda" else (lambda: None)
    memcpy_before = memcpy_bytes_per_s(args.device, args.rounds, args.seconds)
    results = []
    for voxel in (0.01, 0.02):
        grid = OETGrid.above_table((-0.10, 0.0), (0.50, 0.70), 0.34, voxel)
        for b in args.batches:
            c, q, h, k = tile(boxes, b)
            dev = [t.to(args.device) for t in (c, q, h, k)]
            fns = {"ours": lambda: voxelize(*dev, grid)}
            if args.device == "cpu" and b <= args.reference_max_batch:  # each CPU back end on its own
                fns.update({f"ours_{be}": lambda be=be: voxelize(*dev, grid, cpu_backend=be)
                            for be in available_backends() if be != CPU_ARRAYS})
            if b <= args.reference_max_batch:
                fns["reference"] = lambda: authors_reference(c, h, k, grid)
            if b == 1:  # the share of a step: env steps timed in the same alternating rounds
                fns["env_step"] = lambda: env.step(action)
            rates = side_by_side(fns, rounds=args.rounds, seconds=args.seconds, sync=sync)
            ours = rates["ours"]
            row = dict(voxel_size=voxel, batch=b, grid=list(grid.shape), bytes_per_grid=int(np.prod(grid.shape)),
                       device=args.device, grids_per_s=ours * b)
            if args.device == "cpu":
                row["backend"] = CPU_ARRAYS
                row.update({f"grids_per_s_{k[5:]}": rates[k] * b for k in rates if k.startswith("ours_")})
            if "reference" in rates:
                ref = rates["reference"]
                row.update(reference_cpu_grids_per_s=ref * b, speedup=ours / ref)
                row.update({f"speedup_{k[5:]}": rates[k] / ref for k in rates if k.startswith("ours_")})
            if b == 1:
                row.update(env_step_s=1 / rates["env_step"], oet_share_of_env_step=rates["env_step"] / ours)
            if args.device == "cuda":
                row["host_syncs_per_call"] = host_syncs(fns["ours"])
            row["bytes_per_s"] = row["grids_per_s"] * row["bytes_per_grid"]
            results.append(row)
            print(json.dumps(row))
    # the copy's speed at both ends of the run (the machine's load may drift), their mean the yardstick
    memcpy_after = memcpy_bytes_per_s(args.device, args.rounds, args.seconds)
    memcpy = (memcpy_before + memcpy_after) / 2
    for row in results:
        row["share_of_memcpy"] = row["bytes_per_s"] / memcpy
    print(json.dumps(dict(memcpy_bytes_per_s=memcpy, share_of_memcpy={f"{r['voxel_size']}/{r['batch']}": r["share_of_memcpy"]
                                                                      for r in results})))
    out = dict(benchmark="oet_throughput", device=args.device, torch=torch.__version__,
               cuda=torch.cuda.get_device_name() if args.device == "cuda" else None,
               memcpy_bytes_per_s=memcpy, memcpy_bytes_per_s_before_after=[memcpy_before, memcpy_after],
               results=results, targets=_targets(results, args.device))
    print(json.dumps(out["targets"]))
    env.close()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
