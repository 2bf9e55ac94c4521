"""Copy a trained run into pretrained/<env>/ so a fresh clone can evaluate it with no training:

    python scripts/export_pretrained.py runs/O3FGrasp-v0/o3f_cpu/<time> [--checkpoint model_900.pt]
        [--out pretrained/O3FGrasp-v0]

The folder is a run folder as eval.py and OptionPolicy.load read it (config.yaml + one model_<i>.pt),
with what made it: command.txt (the training command lines), summary.json (training's summary) and
source.json (the run, the checkpoint, the git commit it was trained at, its uncommitted diff's size).
The checkpoint is loaded (weights only) before it is copied, and refused above --max-mb.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path


def git_commit(run: Path) -> str | None:
    """The commit rsl-rl's logger recorded in <run>/git/*.diff ("--- git commit ---" then the hash)."""
    for diff in sorted((run / "git").glob("*.diff")):
        lines = diff.read_text().splitlines()
        for i, line in enumerate(lines[:-1]):
            if line.strip() == "--- git commit ---":
                return lines[i + 1].strip()
    return None


def export(run: Path, out: Path, checkpoint: str | None = None, max_mb: float = 5.0) -> dict:
    from o3f_maniskill.agents.checkpoint import load_checkpoint, newest_checkpoint

    ckpt = run / checkpoint if checkpoint else newest_checkpoint(run)
    if ckpt is None or not ckpt.is_file():
        raise SystemExit(f"export_pretrained: no checkpoint {checkpoint or 'model_<i>.pt'} in {run}")
    if not (run / "config.yaml").is_file():
        raise SystemExit(f"export_pretrained: {run} has no config.yaml (train.py writes one)")
    size_mb = ckpt.stat().st_size / 2**20
    if size_mb > max_mb:
        raise SystemExit(f"export_pretrained: {ckpt} is {size_mb:.1f} MB, over --max-mb={max_mb}")
    state = load_checkpoint(ckpt)  # refuses anything that is not a plain, weights-only checkpoint
    out.mkdir(parents=True, exist_ok=True)
    for old in out.glob("model_*.pt"):
        old.unlink()
    shutil.copy2(ckpt, out / ckpt.name)
    for name in ("config.yaml", "command.txt", "summary.json"):
        if (run / name).is_file():
            shutil.copy2(run / name, out / name)
    diffs = sorted((run / "git").glob("*.diff"))
    source = dict(run=str(run), checkpoint=ckpt.name, env_steps=state["counters"]["env_steps"],
                  stage=state["counters"].get("stage"), git_commit=git_commit(run),
                  uncommitted_diff_bytes=sum(d.stat().st_size for d in diffs), size_mb=round(size_mb, 2))
    (out / "source.json").write_text(json.dumps(source, indent=2) + "\n")
    return source


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run", type=Path)
    p.add_argument("--checkpoint", default=None, help="a model_<i>.pt in the run (default: the newest)")
    p.add_argument("--out", type=Path, default=None, help="default: pretrained/<the run's env id>")
    p.add_argument("--max-mb", type=float, default=5.0)
    a = p.parse_args()
    import yaml

    env_id = yaml.safe_load((a.run / "config.yaml").read_text())["env"]["env_id"]
    print(json.dumps(export(a.run, a.out or Path("pretrained") / env_id, a.checkpoint, a.max_mb), indent=2))


if __name__ == "__main__":
    main()
