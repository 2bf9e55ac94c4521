"""DAgger with an aggregated dataset, on rsl-rl's Distillation.

rsl-rl's Distillation regresses the student onto the teacher's labels of the last rollout only, one
time step of all envs per mini-batch, and then forgets that rollout. On 2 CPU envs a rollout of 64
steps is 128 strongly correlated states, so the student chases its latest few options and never fits
the whole state distribution (the distill-d run of docs/results.md: 1 % of options after 40k steps).
DAgger proper (Ross et al. 2011) keeps every labelled state: the dataset D grows by each rollout, and
the student is trained on D. Here D is a ring buffer of `dataset_size` states (the oldest go first
once it is full); each update adds the rollout and takes `mini_batches` gradient steps on uniform
mini-batches of `mini_batch_size` states from D. Acting, labelling, the loss, the optimiser, the
observation normaliser and checkpoints stay Distillation's.

Memory: a 2 cm OET is 25 x 35 x 17 uint8 = 15 kB, so 100,000 states take ~1.5 GB (observations keep
their dtypes: the OET stays uint8).
"""

from __future__ import annotations

import torch
from torch import nn
from tensordict import TensorDict

from rsl_rl.algorithms import Distillation


class DAggerDistillation(Distillation):
    """Distillation trained on every labelled state so far (up to `dataset_size`), not the last rollout."""

    def __init__(self, student, teacher, storage, dataset_size: int, mini_batch_size: int, mini_batches: int,
                 seed: int = 0, **kwargs):
        for name, value in (("dataset_size", dataset_size), ("mini_batch_size", mini_batch_size),
                            ("mini_batches", mini_batches)):
            if not (isinstance(value, int) and value > 0):
                raise ValueError(f"distill.algorithm.{name}={value!r}: a positive int")
        unused = sorted({"num_learning_epochs", "gradient_length"} & set(kwargs))
        if unused:
            raise ValueError(f"distill.algorithm: {unused} are rsl-rl Distillation's per-rollout epochs; DAgger trains "
                             "on its dataset instead (dataset_size, mini_batch_size, mini_batches)")
        super().__init__(student, teacher, storage, num_learning_epochs=1, gradient_length=1, **kwargs)
        self.dataset_size, self.mini_batch_size, self.mini_batches = dataset_size, mini_batch_size, mini_batches
        self.generator = torch.Generator(device=self.device).manual_seed(seed)
        self.observations: TensorDict | None = None  # allocated at the first rollout's shapes
        self.labels: torch.Tensor | None = None
        self.size = 0  # states held
        self.head = 0  # where the next state goes

    def aggregate(self, obs: TensorDict, labels: torch.Tensor) -> None:
        """Add flat (N, ...) labelled states, overwriting the oldest once full."""
        if self.observations is None:
            self.observations = obs[:1].expand(self.dataset_size).clone()
            self.labels = labels.new_zeros(self.dataset_size, *labels.shape[1:])
        n = min(labels.shape[0], self.dataset_size)
        obs, labels = obs[-n:], labels[-n:]
        idx = (self.head + torch.arange(n, device=labels.device)) % self.dataset_size
        self.observations[idx] = obs
        self.labels[idx] = labels
        self.head = (self.head + n) % self.dataset_size
        self.size = min(self.size + n, self.dataset_size)

    def update(self) -> dict[str, float]:
        """Add the rollout to the dataset, then `mini_batches` gradient steps on samples of it."""
        self.num_updates += 1
        rollout = self.storage.observations.flatten(0, 1)
        self.aggregate(rollout, self.storage.privileged_actions.flatten(0, 1))
        total = 0.0
        for _ in range(self.mini_batches):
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
        self.student.update_normalization(rollout)
        self.storage.clear()
        return {"behavior": total / self.mini_batches}

    # the dataset rides along with the checkpoints (a file of its own: agents/o3f_runner.py)
    def dataset_state(self) -> dict:
        """The held states, oldest first."""
        if self.observations is None:
            return dict(size=0)
        n = self.size
        order = (self.head + torch.arange(n, device=self.labels.device)) % n if n == self.dataset_size else slice(0, n)
        return dict(size=n, labels=self.labels[order].clone(),
                    observations={k: v[order].clone() for k, v in self.observations.items()})

    def load_dataset_state(self, state: dict) -> None:
        """Replace the dataset by a saved one (its newest `dataset_size` states, if it is larger)."""
        self.observations, self.labels, self.size, self.head = None, None, 0, 0
        n = int(state["size"])
        if n > 0:
            self.aggregate(TensorDict(state["observations"], batch_size=[n]).to(self.device),
                           state["labels"].to(self.device))
