"""Checkpoints of the two-level option policy: written atomically, read with clear errors.

One file per save, `model_<iteration>.pt` in the run folder, holding both policies (rsl-rl's PPO
state: actor, critic, optimiser), the run's resolved config, the step counters and a signature
of what the networks were built for (env, observation shapes, action sizes). A checkpoint whose
signature differs from the current run's is refused with the differences named.
"""

from __future__ import annotations

import contextlib
import os
import re
import signal
from pathlib import Path

import torch

FORMAT = "o3f-maniskill/option-policy/1"
_NAME = re.compile(r"^model_(\d+)\.pt$")


class CheckpointError(ValueError):
    """A checkpoint that cannot be read, or does not fit the run asking for it."""


def save_checkpoint(path: str | Path, state: dict) -> Path:
    """torch.save to a temporary file beside `path`, then rename: a crash mid-write leaves the
    previous checkpoint intact, never a truncated file under the final name."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    torch.save(dict(state, format=FORMAT), tmp)
    os.replace(tmp, path)
    return path


def load_checkpoint(path: str | Path, map_location="cpu") -> dict:
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {str(path)!r} does not exist")
    try:
        state = torch.load(path, map_location=map_location, weights_only=False)
    except Exception as err:  # truncated, not a torch file, ...
        raise CheckpointError(f"checkpoint {str(path)!r} cannot be read ({type(err).__name__}: {err}); "
                              "it is corrupt or not an o3f-maniskill checkpoint") from None
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        found = state.get("format") if isinstance(state, dict) else type(state).__name__
        raise CheckpointError(f"checkpoint {str(path)!r} is not an o3f-maniskill option-policy checkpoint "
                              f"(format {found!r}, expected {FORMAT!r})")
    return state


def check_signature(path, saved: dict, current: dict, keys=None) -> None:
    """Raise CheckpointError naming every entry (of `keys`, default all) that differs."""
    keys = keys or sorted(set(saved) | set(current))
    diffs = [f"{k}: checkpoint {saved.get(k)!r}, this run {current.get(k)!r}" for k in keys
             if saved.get(k) != current.get(k)]
    if diffs:
        raise CheckpointError(f"checkpoint {str(path)!r} does not match this run's config:\n  " + "\n  ".join(diffs))


def list_checkpoints(run_dir: str | Path) -> list[Path]:
    """model_<i>.pt files in run_dir, oldest iteration first."""
    run_dir = Path(run_dir)
    found = [(int(m.group(1)), p) for p in run_dir.glob("model_*.pt") if (m := _NAME.match(p.name))]
    return [p for _, p in sorted(found)]


def newest_checkpoint(run_dir: str | Path) -> Path | None:
    found = list_checkpoints(run_dir)
    return found[-1] if found else None


def prune_checkpoints(run_dir: str | Path, keep: int) -> None:
    """Delete all but the newest `keep` checkpoints (keep <= 0 keeps all)."""
    if keep > 0:
        for p in list_checkpoints(run_dir)[:-keep]:
            p.unlink(missing_ok=True)


class SavesOnStop:
    """For a runner with `save()`, `log_dir` and a `_stop_signal` its loop checks each iteration:
    Ctrl-C / SIGTERM ask it to stop (and save) at the next boundary, a second Ctrl-C stops at once,
    and an exception saves the weights before it propagates (training never loses more than one
    checkpoint interval of work)."""

    _stop_signal: str | None = None

    def _on_signal(self, signum, _frame):
        if self._stop_signal is not None and signum == signal.SIGINT:
            raise KeyboardInterrupt  # a second Ctrl-C: stop now, without the checkpoint
        self._stop_signal = signal.Signals(signum).name

    @contextlib.contextmanager
    def stoppable(self):
        self._stop_signal = None
        handlers = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            yield
        except Exception:
            if self.log_dir is not None:  # the weights are fine whatever failed: keep this interval's work
                print(f"[o3f] training failed; saved {self.save()} before re-raising", flush=True)
            raise
        finally:
            for s, h in handlers.items():
                signal.signal(s, h)
