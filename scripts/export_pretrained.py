"""Copy a trained run into pretrained/<env>/ so a fresh clone can evaluate it with no training:

    python scripts/export_pretrained.py runs/O3FGrasp-v0/o3f_cpu/<time> [--checkpoint model_900.pt]
        [--out pretrained/O3FGrasp-v0]

The folder is a run folder as eval.py, OptionPolicy.load and train.executor_checkpoint read it
(config.yaml + one model_<i>.pt), with what made it: command.txt (the training command lines),
summary.json (training's summary) and source.json (the run, the checkpoint, the git commit its
first start was trained at and the size of the uncommitted diff then). The checkpoint is read
weights-only and written back without optimiser states (evaluating or reusing a policy needs none),
and refused above --max-mb.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

SHIPPED = ("config.yaml", "command.txt", "summary.json", "source.json")


def git_state(run: Path) -> tuple[str | None, int]:
    """(commit, bytes of uncommitted diff) as rsl-rl's logger recorded them at the run's first start
    in <run>/git/*.diff: "--- git commit ---", the hash, ..., "--- git diff ---", the diff."""
    commit, diff_bytes = None, 0
    for path in sorted((run / "git").glob("*.diff")):
        text = path.read_text()
        lines = text.splitlines()
        for i, line in enumerate(lines[:-1]):
            if line.strip() == "--- git commit ---" and commit is None:
                commit = lines[i + 1].strip()
        if "--- git diff ---" in text:
            diff_bytes += len(text.split("--- git diff ---", 1)[1].strip().encode())
    return commit, diff_bytes


def export(run: Path, out: Path, checkpoint: str | None = None, max_mb: float = 5.0) -> dict:
    from o3f_maniskill.agents.checkpoint import load_checkpoint, newest_checkpoint, save_checkpoint

    ckpt = run / checkpoint if checkpoint else newest_checkpoint(run)
    if ckpt is None or not ckpt.is_file():
        raise SystemExit(f"export_pretrained: no checkpoint {checkpoint or 'model_<i>.pt'} in {run}")
    if not (run / "config.yaml").is_file():
        raise SystemExit(f"export_pretrained: {run} has no config.yaml (train.py writes one)")
    state = load_checkpoint(ckpt)  # refuses anything that is not a plain, weights-only checkpoint
    state.pop("distill", None)  # Distillation's optimiser
    for policy in ("executor", "planner"):
        if isinstance(state.get(policy), dict):
            state[policy].pop("optimizer_state_dict", None)
    out.mkdir(parents=True, exist_ok=True)
    for old in [*out.glob("model_*.pt"), *(out / n for n in SHIPPED)]:
        old.unlink(missing_ok=True)  # nothing of an earlier export stays behind
    save_checkpoint(out / ckpt.name, state)
    size_mb = (out / ckpt.name).stat().st_size / 2**20
    if size_mb > max_mb:
        (out / ckpt.name).unlink()
        raise SystemExit(f"export_pretrained: {ckpt} is {size_mb:.1f} MB without optimiser states, over --max-mb={max_mb}")
    for name in ("config.yaml", "command.txt", "summary.json"):
        if (run / name).is_file():
            shutil.copy2(run / name, out / name)
    commit, diff_bytes = git_state(run)
    source = dict(run=str(run), checkpoint=ckpt.name, env_steps=state["counters"]["env_steps"],
                  stage=state["counters"].get("stage"), git_commit=commit, uncommitted_diff_bytes=diff_bytes,
                  size_mb=round(size_mb, 2))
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
