"""Soak: does a long train.py run keep its memory and disk flat?

Runs `python train.py <args>` for `--minutes` (default 30) on CPU workers, and every `--every`
seconds (default 60) samples the resident memory (RSS) of the main process and of each sim
worker, and the size of the run folder. Reports, after a warm-up (`--warmup` minutes), the
least-squares slope of each RSS series as % of its post-warm-up mean per hour, and whether the run
folder stayed within `keep_checkpoints` checkpoints. Writes soak.json and soak.png.

    python benchmarks/soak.py --minutes 32 --out docs/results/soak --run-dir runs/soak -- agent=o3f_cpu

Target (issue 15): RSS growth < 5 % per hour after warm-up; run folder bounded by keep_checkpoints.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil

ROOT = Path(__file__).resolve().parents[1]


def folder_bytes(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file()) if path.is_dir() else 0


def slope_pct_per_hour(t_s: list[float], values: list[float]) -> float | None:
    """Least-squares slope of values over time, as % of their mean per hour."""
    n = len(values)
    if n < 3:
        return None
    mt, mv = sum(t_s) / n, sum(values) / n
    var = sum((t - mt) ** 2 for t in t_s)
    if var == 0 or mv == 0:
        return None
    slope = sum((t - mt) * (v - mv) for t, v in zip(t_s, values)) / var  # per second
    return 100 * slope * 3600 / mv


def sample(proc: psutil.Process) -> dict:
    """RSS of the main process and of each child that runs a sim worker, in bytes."""
    out = {"main": proc.memory_info().rss}
    workers = 0
    for child in sorted(proc.children(recursive=True), key=lambda p: p.pid):
        try:
            name = "resource_tracker" if "resource_tracker" in " ".join(child.cmdline()) else f"worker{workers}"
            out[name] = child.memory_info().rss
            workers += name != "resource_tracker"
        except psutil.Error:
            pass
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--minutes", type=float, default=30.0)
    p.add_argument("--every", type=float, default=60.0, help="seconds between samples")
    p.add_argument("--warmup", type=float, default=5.0, help="minutes left out of the slopes")
    p.add_argument("--out", default="runs/soak", help="where soak.json, soak.png and train.log go")
    p.add_argument("--run-dir", default=None, help="the training run folder (default: <out>/run)")
    p.add_argument("train_args", nargs="*", help="train.py overrides (after --)")
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    run_dir = Path(args.run_dir) if args.run_dir else out / "run"
    cmd = [sys.executable, str(ROOT / "train.py"), "train.backend=cpu", "train.num_envs=2", "train.progress=false",
           f"run_dir={run_dir}", f"train.time_limit_s={args.minutes * 60:.0f}", *args.train_args]
    log = open(out / "train.log", "w")
    child = subprocess.Popen(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
    proc = psutil.Process(child.pid)
    samples, start = [], time.time()
    try:
        while child.poll() is None:
            time.sleep(args.every)
            if child.poll() is not None:
                break
            try:
                rss = sample(proc)
            except psutil.Error:
                break
            samples.append(dict(t_s=time.time() - start, rss=rss, run_dir_bytes=folder_bytes(run_dir),
                                checkpoints=len(list(run_dir.glob("model_*.pt")))))
            print(f"[soak] {samples[-1]['t_s'] / 60:5.1f} min: " + ", ".join(
                f"{k} {v / 2**20:.0f} MiB" for k, v in rss.items()) + f", run folder {samples[-1]['run_dir_bytes'] / 2**20:.1f} MiB",
                flush=True)
    finally:
        if child.poll() is None:
            child.send_signal(signal.SIGTERM)
        rc = child.wait()
        log.close()
    after = [s for s in samples if s["t_s"] >= args.warmup * 60]
    series = sorted({k for s in samples for k in s["rss"]})
    slopes = {k: slope_pct_per_hour([s["t_s"] for s in after if k in s["rss"]],
                                    [s["rss"][k] for s in after if k in s["rss"]]) for k in series}
    total = slope_pct_per_hour([s["t_s"] for s in after], [sum(s["rss"].values()) for s in after])
    import yaml

    keep = yaml.safe_load((run_dir / "config.yaml").read_text())["agent"].get("keep_checkpoints", 0) if (
        run_dir / "config.yaml").is_file() else None
    result = dict(command=" ".join(cmd), exit_status=rc, minutes=args.minutes, warmup_minutes=args.warmup,
                  samples=samples, rss_slope_pct_per_hour=slopes, total_rss_slope_pct_per_hour=total,
                  max_checkpoints=max((s["checkpoints"] for s in samples), default=0), keep_checkpoints=keep,
                  run_dir_bytes_max=max((s["run_dir_bytes"] for s in samples), default=0),
                  target="RSS growth < 5 % per hour after warm-up; run folder bounded by keep_checkpoints",
                  rss_within_target=all(v is not None and v < 5 for v in slopes.values()) if slopes else None,
                  folder_within_target=(keep is None or keep <= 0 or
                                        max((s["checkpoints"] for s in samples), default=0) <= keep + 1))
    (out / "soak.json").write_text(json.dumps(result, indent=2))
    _plot(result, out / "soak.png")
    print(json.dumps({k: v for k, v in result.items() if k != "samples"}, indent=2))
    return 0


def _plot(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = result["samples"]
    if not s:
        return
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.5))
    t = [x["t_s"] / 60 for x in s]
    for k in sorted({k for x in s for k in x["rss"]}):
        a.plot(t, [x["rss"].get(k, float("nan")) / 2**20 for x in s], label=k)
    a.axvline(result["warmup_minutes"], color="gray", ls=":")
    a.set(xlabel="minutes", ylabel="RSS (MiB)", title="resident memory")
    a.legend(fontsize=8)
    b.plot(t, [x["run_dir_bytes"] / 2**20 for x in s])
    b.set(xlabel="minutes", ylabel="MiB", title="run folder")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
