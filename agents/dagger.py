"""DAgger with an aggregated dataset, on rsl-rl's Distillation.

rsl-rl's Distillation regresses the student onto the teacher's labels of the last rollout only, one
time step of all envs per mini-batch, and then forgets that rollout. On 2 CPU envs a rollout of 64
steps is 128 strongly correlated states, so the student chases its latest few options and never fits
the whole state distribution (the distill-d run of docs/results.md: 1 % of options after 40k steps).
DAgger proper (Ross et al. 2011) keeps every labelled state: the dataset D grows by each rollout, and
the student is trained on D. Here D is a ring buffer of `dataset_size` states (the oldest go first
once it is full); each update adds the rollout and takes replay_ratio x (its states) /
mini_batch_size gradient steps on uniform mini-batches of `mini_batch_size` states from D: the
updates draw `replay_ratio` samples per state collected, whatever the number of envs. Acting,
labelling, the loss, the optimiser, the observation normaliser and checkpoints stay Distillation's.

Memory: a 2 cm OET is 25 x 35 x 17 uint8 = 15 kB, so 100,000 states take ~1.5 GB (observations keep
their dtypes: the OET stays uint8). The buffer grows by doubling as states arrive.
"""

from __future__ import annotations

import torch
from torch import nn
from tensordict import TensorDict

from rsl_rl.algorithms import Distillation


class DAggerDistillation(Distillation):
    """Distillation trained on every labelled state so far (up to `dataset_size`), not the last rollout."""

    def __init__(self, student, teacher, storage, dataset_size: int, mini_batch_size: int, replay_ratio: float,
                 seed: int = 0, **kwargs):
        for name, value in (("dataset_size", dataset_size), ("mini_batch_size", mini_batch_size)):
            if not (isinstance(value, int) and not isinstance(value, bool) and value > 0):
                raise ValueError(f"distill.algorithm.{name}={value!r}: a positive int")
        if not (isinstance(replay_ratio, (int, float)) and not isinstance(replay_ratio, bool) and replay_ratio > 0):
            raise ValueError(f"distill.algorithm.replay_ratio={replay_ratio!r}: a positive number (draws per new state)")
        unused = sorted({"num_learning_epochs", "gradient_length"} & set(kwargs))
        if unused:
            raise ValueError(f"distill.algorithm: {unused} are rsl-rl Distillation's per-rollout epochs; DAgger trains "
                             "on its dataset instead (dataset_size, mini_batch_size, replay_ratio)")
        super().__init__(student, teacher, storage, num_learning_epochs=1, gradient_length=1, **kwargs)
        self.dataset_size, self.mini_batch_size, self.replay_ratio = dataset_size, mini_batch_size, float(replay_ratio)
        self.generator = torch.Generator(device=self.device).manual_seed(seed)
        self.observations: TensorDict | None = None  # grown as states arrive, up to dataset_size
        self.labels: torch.Tensor | None = None
        self.size = 0  # states held
        self.head = 0  # where the next state goes

    def _grow(self, obs: TensorDict, labels: torch.Tensor, needed: int) -> None:
        """Room for `needed` states (at most dataset_size): doubling, so a short run never holds the
        full buffer and copies stay amortised O(1) a state."""
        held = 0 if self.labels is None else self.labels.shape[0]
        if needed <= held:
            return
        cap = min(max(2 * held, needed), self.dataset_size)
        grown_obs = obs[:1].expand(cap).clone()
        grown_labels = labels.new_zeros(cap, *labels.shape[1:])
        if self.size:
            grown_obs[:self.size] = self.observations[:self.size]
            grown_labels[:self.size] = self.labels[:self.size]
        self.observations, self.labels = grown_obs, grown_labels

    def aggregate(self, obs: TensorDict, labels: torch.Tensor) -> None:
        """Add flat (N, ...) labelled states, overwriting the oldest once full."""
        n = min(labels.shape[0], self.dataset_size)
        obs, labels = obs[-n:], labels[-n:]
        if self.size < self.dataset_size:  # still filling: the states sit in [0, size), head == size
            self._grow(obs, labels, min(self.size + n, self.dataset_size))
        cap = self.labels.shape[0]
        idx = (self.head + torch.arange(n, device=labels.device)) % cap
        self.observations[idx] = obs
        self.labels[idx] = labels
        self.head = (self.head + n) % self.dataset_size  # while filling, head + n <= cap <= dataset_size
        self.size = min(self.size + n, cap)

    def update(self) -> dict[str, float]:
        """Add the rollout to the dataset, then replay_ratio x its states / mini_batch_size gradient steps on it."""
        self.num_updates += 1
        rollout = self.storage.observations.flatten(0, 1)
        self.aggregate(rollout, self.storage.privileged_actions.flatten(0, 1))
        loss = self.fit(self.steps_for(rollout.shape[0]))
        self.student.update_normalization(rollout)
        self.storage.clear()
        return {"behavior": loss}

    def steps_for(self, new_states: int) -> int:
        """Gradient steps after `new_states` fresh labelled states: replay_ratio draws per state (at least one step)."""
        return max(1, round(self.replay_ratio * new_states / self.mini_batch_size))

    def fit(self, steps: int) -> float | None:
        """`steps` gradient steps of the student's mean action onto the labels, on uniform mini-batches
        of the dataset; the mean loss (None for no steps)."""
        total = 0.0
        for _ in range(steps):
            idx = torch.randint(self.size, (self.mini_batch_size,), generator=self.generator, device=self.labels.device)
            with torch.amp.autocast(device_type=torch.device(self.device).type, enabled=self.use_mixed_precision,
                                    dtype=torch.bfloat16):
                loss = self.loss_fn(self.student(self.observations[idx]), self.labels[idx])
            self.optimizer.zero_grad()
            loss.backward()
            if self.is_multi_gpu:
                self.reduce_parameters()
            if self.max_grad_norm:
                nn.utils.clip_grad_norm_(self.student.parameters(), self.max_grad_norm)
            self.optimizer.step()
            total += loss.item()
        return total / steps if steps else None

    # the dataset rides along with the checkpoints (a file of its own: agents/o3f_runner.py)
    def dataset_state(self) -> dict:
        """The held states, oldest first."""
        if self.observations is None:
            return dict(size=0)
        n = self.size
        if n == self.dataset_size:  # full: the oldest state sits at head
            order = (self.head + torch.arange(n, device=self.labels.device)) % n
            return dict(size=n, labels=self.labels[order], observations={k: v[order] for k, v in self.observations.items()})
        return dict(size=n, labels=self.labels[:n].clone(),
                    observations={k: v[:n].clone() for k, v in self.observations.items()})

    def load_dataset_state(self, state: dict) -> None:
        """Replace the dataset by a saved one (its newest `dataset_size` states, if it is larger)."""
        self.observations, self.labels, self.size, self.head = None, None, 0, 0
        n = int(state["size"])
        if n > 0:  # datasets saved before push_dir joined it hold a (narrower) teacher group: no model reads it
            self.aggregate(TensorDict(state["observations"], batch_size=[n]).exclude("teacher").to(self.device),
                           state["labels"].to(self.device))
