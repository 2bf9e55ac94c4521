"""Runner: the one training loop every agent shares, rsl-rl style.

    while steps < total_steps and nothing asked to stop:
        row = runner.iteration(total_steps)     # the agent's own: rollout, then its updates
        history.append(row); progress bar; every save_interval iterations a checkpoint (pruned)
    summary.json, history.json, a last checkpoint

Subclasses give `iteration`, `state_dict` / `load_state_dict`, `signature` and their summary
fields: O3FRunner (o3f_runner.py: planner and executor), FlatRunner (flat_runner.py: flat PPO) and
VPGRunner (vpg.py). Signals (Ctrl-C, SIGTERM) and exceptions save a checkpoint (SavesOnStop);
under torchrun (`ranks`) every rank stops at the same iteration and only rank 0 writes.
"""

from __future__ import annotations

import abc
import contextlib
import io
import json
import time
from collections import deque
from pathlib import Path

import torch
from tqdm import tqdm

from o3f_maniskill.agents import distributed
from o3f_maniskill.agents.checkpoint import (SavesOnStop, check_signature, load_checkpoint, newest_checkpoint,
                                             prune_checkpoints, save_checkpoint)
from o3f_maniskill.outcome import Outcome


class Runner(SavesOnStop, abc.ABC):
    """See the module docstring. `cfg`: the agent config (save_interval, keep_checkpoints, ...)."""

    signature: dict

    def __init__(self, venv, cfg: dict, log_dir: str | Path | None = None, device="cpu", ranks=None):
        if not isinstance(cfg["save_interval"], int) or cfg["save_interval"] < 1:
            raise ValueError(f"agent save_interval={cfg['save_interval']!r}: a positive int")
        self.venv, self.cfg, self.device, self.ranks = venv, cfg, torch.device(device), ranks
        self.log_dir = Path(log_dir) if log_dir is not None else None
        self.mode = cfg["mode"]
        self.counters = dict(env_steps=0, iteration=0, stage=self.mode)
        self.episodes: deque = deque(maxlen=100)  # task success of the last 100 episodes
        self.options: deque = deque(maxlen=200)  # option reached of the last 200 options
        self.history: list[dict] = []
        self.writer = None  # TensorBoard, once learn() opened the run folder
        self._stop_signal: str | None = None
        self.update_threads: int | None = None  # learn() sets it: see updates()

    # ------------------------------------------------------------------ what an agent gives
    @abc.abstractmethod
    def iteration(self, total_steps: int) -> dict:
        """One rollout and its updates; counts env steps; returns the history row."""

    @abc.abstractmethod
    def state_dict(self) -> dict:
        """The learned parts to checkpoint (the skeleton adds cfg, counters, signature, history)."""

    @abc.abstractmethod
    def load_state_dict(self, state: dict, path: Path) -> None:
        """The learned parts of checkpoint `state` (read from `path`, for error messages)."""

    def comparable(self, saved: dict) -> dict:
        """A checkpoint's signature as this runner's is compared with it."""
        return saved

    def check_kind(self, state: dict, path: Path) -> None:
        """Refuse a checkpoint of another agent kind before comparing signatures."""

    def summary_fields(self, elapsed: float, steps: int) -> dict:
        return {}

    def postfix(self, row: dict) -> dict:
        return dict(task=_fmt(row.get("task_success")))

    def open_writer(self) -> None:
        from torch.utils.tensorboard import SummaryWriter

        self.writer = SummaryWriter(str(self.log_dir))

    # ------------------------------------------------------------------ checkpoints
    def save(self, path: str | Path | None = None) -> Path:
        path = Path(path) if path is not None else self.log_dir / f"model_{self.counters['iteration']}.pt"
        saved = save_checkpoint(path, dict(self.state_dict(), cfg=self.cfg, counters=dict(self.counters),
                                           signature=self.signature, history=self.history))
        if path.parent == self.log_dir:
            prune_checkpoints(self.log_dir, int(self.cfg.get("keep_checkpoints", 0)))
        return saved

    def load(self, path: str | Path, counters: bool = True) -> dict:
        """The checkpoint's learned parts and, for a resume, its counters and history."""
        state = load_checkpoint(path, self.device)
        self.check_kind(state, Path(path))
        check_signature(path, self.comparable(state["signature"]), self.signature)
        self.load_state_dict(state, Path(path))
        if counters:
            self.counters.update(state["counters"])
            self.history = list(state.get("history", []))
        return state

    def resume_from(self, run_dir: str | Path) -> Path | None:
        path = newest_checkpoint(run_dir)
        if path is not None:
            self.load(path)
        return path

    # ------------------------------------------------------------------ the loop
    def learn(self, total_steps: int, progress: bool = True, time_limit_s: float | None = None,
              update_threads: int | None = None) -> dict:
        """Train until `total_steps` env steps (all envs), `time_limit_s` seconds or a signal (which saves).
        `update_threads`: torch's intra-op threads inside the policy updates (`updates()`), None: unchanged."""
        c = self.counters
        self.update_threads = update_threads
        self.plan = dict(total_steps=total_steps, start_iteration=c["iteration"], start_steps=c["env_steps"])
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            self.open_writer()
        bar = tqdm(total=total_steps, initial=min(c["env_steps"], total_steps), unit="step", disable=not progress,
                   dynamic_ncols=True, smoothing=0.1)
        start, steps0 = time.time(), c["env_steps"]
        with self.stoppable(), bar:
            while True:
                if time_limit_s is not None and time.time() - start >= time_limit_s and self._stop_signal is None:
                    self._stop_signal = "time_limit"
                stop = c["env_steps"] >= total_steps or self._stop_signal is not None
                if self.ranks is not None and distributed.any_rank(stop) and not stop:
                    self._stop_signal = "another rank"  # all ranks stop at the same iteration
                if stop or self._stop_signal is not None:
                    break
                before = c["env_steps"]
                row = self.iteration(total_steps)
                self.history.append(row)
                bar.update(min(c["env_steps"], total_steps) - min(before, total_steps))
                bar.set_postfix(**self.postfix(row))
                if self.log_dir is not None and c["iteration"] % int(self.cfg["save_interval"]) == 0:
                    self.save()
        elapsed = time.time() - start
        summary = dict(mode=self.mode, stage=c["stage"], env_steps=c["env_steps"], iterations=c["iteration"],
                       task_success_last_100_episodes=_mean(self.episodes), episodes_counted=len(self.episodes),
                       seconds=elapsed, env_steps_per_s=(c["env_steps"] - steps0) / elapsed if elapsed > 0 else None,
                       stopped_by=self._stop_signal, worker_restarts=self.venv.env.worker_restarts,
                       **self.summary_fields(elapsed, c["env_steps"] - steps0))
        if self.log_dir is not None:
            summary["checkpoint"] = str(self.save())
            (self.log_dir / "summary.json").write_text(json.dumps(summary, indent=2))
            (self.log_dir / "history.json").write_text(json.dumps(self.history))
            if self.writer is not None:
                self.writer.flush()
                self.writer.close()
        return summary

    def count(self, outcome: Outcome) -> None:
        """The success of ended episodes and options, for the progress bar and the summary."""
        if outcome.episode_over.any():
            self.episodes.extend(outcome.success[outcome.episode_over].float().tolist())
        if outcome.option_over.any():
            self.options.extend(outcome.option_reached[outcome.option_over].float().tolist())

    def updated_modules(self) -> list[torch.nn.Module]:
        """The networks the policy updates train (their Conv3d layers change layout in `updates`)."""
        return []

    @contextlib.contextmanager
    def updates(self):
        """torch runs the policy updates on `update_threads` threads, then goes back to what it had.
        CPU sim workers wait while the main process updates, so an update may use every core that
        acting leaves to them (train.torch_threads=1): 1.45x faster on 2 cores (docs/design.md).
        On the CPU the networks' Conv3d weights are channels-last inside: oneDNN then runs the
        batched forward and backward faster (1.33x for o3f_cpu's actor at 256 samples); acting on a
        few samples a step gains nothing from it (0.98x) and each Conv3d layer is slower, so they go
        back after (docs/benchmarks.md); torchrun's ranks keep the default layout."""
        before = torch.get_num_threads()
        if self.update_threads:
            torch.set_num_threads(int(self.update_threads))
        # not under torchrun: rsl-rl's gradient all-reduce views each grad flat, which a
        # channels-last tensor refuses
        nets = self.updated_modules() if self.device.type == "cpu" and self.ranks is None else []
        convs = [m for net in nets for m in net.modules() if isinstance(m, torch.nn.Conv3d)]
        for conv in convs:
            conv.to(memory_format=torch.channels_last_3d)  # its 5-D weight (and grad): the same Parameter
        try:
            yield
        finally:
            for conv in convs:
                conv.to(memory_format=torch.contiguous_format)
            torch.set_num_threads(before)

    @contextlib.contextmanager
    def quiet(self):
        """stdout into the run folder's train.log (rsl-rl prints a block per iteration)."""
        path = self.log_dir / "train.log" if self.log_dir is not None else None
        with (open(path, "a") if path else contextlib.nullcontext(io.StringIO())) as f, contextlib.redirect_stdout(f):
            yield


def _mean(values) -> float | None:
    values = list(values)
    return sum(values) / len(values) if values else None


def _fmt(x) -> str:
    return "-" if x is None else f"{x:.2f}"
