"""Checkpoints of the two-level option policy: written atomically, read with clear errors.

One file per save, `model_<iteration>.pt` in the run folder, holding both policies (rsl-rl's PPO
state: actor, critic, optimiser), the run's resolved config, the step counters and a signature
of what the networks were built for (env, observation shapes, action sizes). A checkpoint whose
signature differs from the current run's is refused with the differences named.

Loading never runs code from the file: checkpoints hold only tensors and plain containers
(dict, list, tuple, str, int, float, bool, None), `save_checkpoint` refuses anything else, and
`load_checkpoint` reads with torch's weights-only unpickler, which refuses every other global (a
pickle that would call os.system, say) before it runs. An older file that holds other objects is
refused with the converter's command: `python -m o3f_maniskill.agents.checkpoint convert PATH --trust`.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import pickle
import re
import signal
import sys
from collections import OrderedDict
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
    state = dict(state, format=FORMAT)
    check_plain(state)
    torch.save(state, tmp)
    os.replace(tmp, path)
    return path


def load_checkpoint(path: str | Path, map_location="cpu") -> dict:
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {str(path)!r} does not exist")
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as err:
        found = re.search(r"GLOBAL (\S+)", str(err))  # the weights-only unpickler named what it refused
        if found is None:  # garbage, truncated: not a refusal
            raise CheckpointError(f"checkpoint {str(path)!r} cannot be read (UnpicklingError: "
                                  f"{str(err).strip().splitlines()[0][:200]}); it is corrupt or not an o3f-maniskill "
                                  "checkpoint") from None
        what = found.group(1)
        raise CheckpointError(f"checkpoint {str(path)!r} refused: it would have to run {what} to load, and loading "
                              "a checkpoint never runs code from it. o3f-maniskill checkpoints hold only tensors and "
                              "plain containers; if this is an older one from a source you trust, convert it with: "
                              f"python -m o3f_maniskill.agents.checkpoint convert {path} --trust") from None
    except Exception as err:  # truncated, not a torch file, ...
        raise CheckpointError(f"checkpoint {str(path)!r} cannot be read ({type(err).__name__}: {err}); "
                              "it is corrupt or not an o3f-maniskill checkpoint") from None
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        found = state.get("format") if isinstance(state, dict) else type(state).__name__
        raise CheckpointError(f"checkpoint {str(path)!r} is not an o3f-maniskill option-policy checkpoint "
                              f"(format {found!r}, expected {FORMAT!r})")
    return state


_PLAIN = (str, int, float, bool, type(None), torch.Tensor)


def check_plain(value, where: str = "checkpoint") -> None:
    """Raise TypeError naming the first entry that is not a tensor or a plain container / scalar
    (what the weights-only loader accepts)."""
    if isinstance(value, _PLAIN):
        return
    if isinstance(value, (dict, OrderedDict)):
        for k, v in value.items():
            check_plain(k, f"{where} key")
            check_plain(v, f"{where}[{k!r}]")
        return
    if isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            check_plain(v, f"{where}[{i}]")
        return
    raise TypeError(f"{where} is a {type(value).__module__}.{type(value).__qualname__}; a checkpoint holds only "
                    "tensors, dict / list / tuple, str, int, float, bool and None (so loading it runs no code)")


def _plain(value):
    """`value` with numpy scalars / arrays as Python numbers / tensors (the converter's cleaning)."""
    import numpy as np

    if isinstance(value, np.ndarray):
        return torch.from_numpy(value)
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return type(value)(_plain(v) for v in value)
    return value


def _numpy_globals() -> list:
    """What pickled numpy scalars and arrays name (older checkpoints held them): their reconstructors,
    ndarray, dtype and the dtype classes; nothing that can run other code."""
    import numpy as np

    core = getattr(np, "_core", None) or np.core
    dtypes = [getattr(np.dtypes, n) for n in dir(np.dtypes) if n.endswith("DType")]
    return [core.multiarray.scalar, core.multiarray._reconstruct, np.ndarray, np.dtype, *dtypes]


def convert(path: str | Path, out: str | Path | None = None) -> Path:
    """Rewrite an older checkpoint holding numpy values as a plain one that `load_checkpoint` reads;
    `out` defaults to replacing it. Read weights-only with numpy's types allowed, so even here the
    file's pickle cannot call other code."""
    path = Path(path)
    with torch.serialization.safe_globals(_numpy_globals()):  # weights-only, plus numpy's data types only
        state = _plain(torch.load(path, map_location="cpu", weights_only=True))
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise CheckpointError(f"checkpoint {str(path)!r} is not an o3f-maniskill option-policy checkpoint")
    return save_checkpoint(out or path, state)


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
                saved = self.save()
                print(f"[o3f] training failed; saved {saved} before re-raising", flush=True)
                setattr(sys.exc_info()[1], "saved_checkpoint", str(saved))  # for train.py's one-line message
            raise
        finally:
            for s, h in handlers.items():
                signal.signal(s, h)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m o3f_maniskill.agents.checkpoint",
                                description="Convert a trusted older checkpoint into one that loads without running code.")
    sub = p.add_subparsers(dest="command", required=True)
    c = sub.add_parser("convert", help="rewrite PATH (or into --out) with only tensors and plain containers")
    c.add_argument("path")
    c.add_argument("--out", default=None)
    c.add_argument("--trust", action="store_true", help="required: converting unpickles the file, which runs its code")
    args = p.parse_args(argv)
    if not args.trust:
        print("convert unpickles the file, which can run any code it holds: pass --trust only for a file from a "
              "source you trust", file=sys.stderr)
        return 2
    print(f"wrote {convert(args.path, args.out)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
