"""GPU PhysX's contact buffers overflow silently: the simulation goes on with contacts missing
(objects sink into each other, grasps slip, collisions go unreported) and the only trace is a
line PhysX writes to stderr. `PhysxOverflowWatch` routes the process's stderr (file descriptor 2)
through a pipe, forwards every byte to where it went before, and remembers those lines, so that
BatchedEnv can raise `ContactBufferOverflow` after the step that overflowed (or the next: the pipe
is read by a thread) instead of training on wrong physics. Used on physx_cuda only (physx_cpu has no fixed buffers).
"""

from __future__ import annotations

import atexit
import os
import re
import threading

# PhysX 5's GPU messages: "Contact buffer overflow detected, please increase its size to at least N
# in the scene desc!", the same for the patch buffer, and "The application needs to increase
# PxgDynamicsMemoryConfig::foundLostPairsCapacity to N, otherwise, the simulation will miss interactions".
OVERFLOW = re.compile(r"buffer overflow detected|PxgDynamicsMemoryConfig|will miss interactions", re.IGNORECASE)
HINT = ("raise the task's GPU buffers: gym.make(..., sim_config=dict(gpu_memory_config=dict(max_rigid_contact_count=..., "
        "max_rigid_patch_count=..., found_lost_pairs_capacity=...))) (tasks/table.py sets the defaults), or use fewer "
        "envs per GPU")


class ContactBufferOverflow(RuntimeError):
    """PhysX dropped contacts this step: the simulation is no longer trustworthy."""


class PhysxOverflowWatch:
    """One per process (`acquire` / `release` count its users: stderr has one owner)."""

    _shared: "PhysxOverflowWatch | None" = None
    _users = 0

    @classmethod
    def acquire(cls) -> "PhysxOverflowWatch":
        if cls._shared is None:
            cls._shared = cls().start()
        cls._users += 1
        return cls._shared

    @classmethod
    def release(cls) -> None:
        cls._users = max(0, cls._users - 1)
        if cls._users == 0 and cls._shared is not None:
            cls._shared.stop()
            cls._shared = None

    def __init__(self):
        self.messages: list[str] = []
        self._saved = self._read = None  # the original stderr (a dup of fd 2), the pipe's read end
        self._thread = None
        self._lock = threading.Lock()

    def start(self) -> "PhysxOverflowWatch":
        if self._saved is not None:
            return self
        self._saved = self._forward = os.dup(2)
        self._read, write = os.pipe()
        os.dup2(write, 2)
        os.close(write)
        self._thread = threading.Thread(target=self._pump, name="physx-stderr-watch", daemon=True)
        self._thread.start()
        atexit.register(self.stop)  # a traceback printed at exit still reaches the terminal
        return self

    def _pump(self) -> None:
        pending = b""
        while True:
            chunk = os.read(self._read, 65536)
            if not chunk:
                break
            try:
                os.write(self._forward, chunk)
            except OSError:  # the original stderr is gone (a closed pipe): keep draining, keep watching
                pass
            pending += chunk
            *lines, pending = pending.split(b"\n")
            found = [text for text in (line.decode(errors="replace") for line in lines) if OVERFLOW.search(text)]
            if found:
                with self._lock:
                    self.messages.extend(found)
        if pending and OVERFLOW.search(pending.decode(errors="replace")):
            with self._lock:
                self.messages.append(pending.decode(errors="replace"))

    def check(self) -> None:
        """Raise ContactBufferOverflow if PhysX reported an overflow since the last check."""
        if not self.messages:
            return
        with self._lock:
            found, self.messages = self.messages, []
        raise ContactBufferOverflow("GPU PhysX ran out of contact buffer space, so contacts were dropped: "
                                    f"{found[0].strip()!r}; {HINT}")

    def stop(self) -> None:
        """Give stderr back and forward what is left in the pipe."""
        if self._saved is None:
            return
        saved, self._saved = self._saved, None
        os.dup2(saved, 2)  # closes our pipe's write end: the pump reads to its end and stops
        self._thread.join(timeout=5)
        os.close(saved)
        os.close(self._read)
        atexit.unregister(self.stop)
