"""RunLock: one train.py at a time per run folder.

Two processes writing one run folder would interleave checkpoints and prune each other's. The
lock is `fcntl.flock` on `<run>/.lock`, held while training: the OS drops it when the process
ends, however it ends (kill -9 included), so a stale lock never blocks a resume.
"""

from __future__ import annotations

import fcntl
import os
from pathlib import Path

from o3f_maniskill.agents.checkpoint import CheckpointError


class RunLock:
    def __init__(self, run_dir: str | Path):
        self.path = Path(run_dir) / ".lock"
        self._file = None

    def __enter__(self) -> "RunLock":
        self.path.parent.mkdir(parents=True, exist_ok=True)
        f = open(self.path, "a+")
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            holder = f.read().strip() or "unknown"
            f.close()
            raise CheckpointError(f"run_dir={str(self.path.parent)!r} is in use by another train.py (pid {holder}); "
                                  "wait for it to finish, or give this run another run_dir") from None
        f.seek(0)
        f.truncate()
        f.write(str(os.getpid()))
        f.flush()
        self._file = f
        return self

    def __exit__(self, *exc) -> None:
        if self._file is not None:
            fcntl.flock(self._file, fcntl.LOCK_UN)
            self._file.close()
            self._file = None
