"""Executor distillation (train.mode=distill): rsl-rl's Distillation with the scripted teacher.

DAgger, as rsl-rl implements it: the student (the executor's actor, the very network PPO later
fine-tunes) acts, sampling from its Gaussian; the teacher (agents/scripted.py, reading the
privileged `teacher` observation group, which no learned model is given) labels every visited
state; every labelled state joins a dataset, on which the student's mean action is regressed onto
the labels after each rollout (agents/dagger.py: rsl-rl's Distillation, which trains on the last
rollout only, with the aggregated dataset of DAgger proper).

beta-DAgger on top (ours): a share of the options is driven by the teacher itself, so early on the
student sees options completed before its own states dominate. The share falls linearly from
`teacher_share[0]` to `teacher_share[1]` over the first `teacher_share_until` of the distill stage's
env steps (a share of the stage, so the schedule means the same for 2 CPU envs and 2048 GPU envs,
and for any budget). Who drives is drawn
per option, so each option's trajectory is one policy's, and the log says how each does
(`Distill/student_option_success`, `Distill/teacher_option_success`); every step is labelled and
learned from either way.

PPO fine-tuning's behaviour term (ours; agents/o3f_runner.py): once PPO takes the distilled student
over, the teacher goes on labelling the states PPO's rollouts visit, and after each PPO update the
student takes `behavior_weight` x the distill stage's gradient steps (replay_ratio draws per new
state) of the same imitation loss on the dataset. PPO alone forgot the student (0.83 -> 0.19 of its
own options in 20k steps, docs/results.md "PPO fine-tuning"). The weight is a number of steps, not
a loss factor: this optimiser is Adam, which normalises a constant factor away.
"""

from __future__ import annotations

from collections import deque

import torch
from torch import nn
from tensordict import TensorDict

from rsl_rl.storage import RolloutStorage

from o3f_maniskill.agents.dagger import DAggerDistillation

from o3f_maniskill.outcome import Outcome


class ScriptedTeacher(nn.Module):
    """A scripted executor with the model interface rsl-rl's Distillation calls on its teacher
    (call, reset, hidden state): no parameters, no memory."""

    def __init__(self, executor):
        super().__init__()
        self.executor = executor

    def forward(self, obs: TensorDict, **_) -> torch.Tensor:
        return self.executor(obs)

    def reset(self, dones=None, hidden_state=None) -> None:
        pass

    def get_hidden_state(self):
        return None

    def detach_hidden_state(self, dones=None) -> None:
        pass


def set_action_std(actor, std: float) -> None:
    """Set a Gaussian actor's state-independent action std (rsl-rl's scalar or log parameter)."""
    if not std > 0:
        raise ValueError(f"distill.student_std={std!r}: the student's action std, a positive number")
    dist = getattr(actor, "distribution", None)
    if hasattr(dist, "std_param"):
        dist.std_param.data.fill_(std)
    elif hasattr(dist, "log_std_param"):
        dist.log_std_param.data.fill_(float(torch.tensor(std).log()))
    else:
        raise ValueError(f"distill.student_std: the executor's actor has no Gaussian std to set ({type(dist).__name__})")


class ExecutorDistillation:
    """Distillation of `student` (the executor's actor) from `teacher`, with the teacher driving a
    decaying share of the options; see the module docstring. `cfg`: the agent's `distill` block."""

    def __init__(self, student, teacher, obs: TensorDict, num_envs: int, num_actions: int, num_steps: int,
                 cfg: dict, device, seed: int = 0, multi_gpu: dict | None = None):
        lo, hi = cfg["teacher_share"]
        if not (0 <= hi <= 1 and 0 <= lo <= 1) or not 0 <= float(cfg["teacher_share_until"]) <= 1:
            raise ValueError(f"distill.teacher_share={cfg['teacher_share']!r} (two shares in [0, 1]) and "
                             f"teacher_share_until={cfg['teacher_share_until']!r} (a share of the stage, in [0, 1])")
        self.cfg, self.device = cfg, torch.device(device)
        storage = RolloutStorage("distillation", num_envs, num_steps, obs, [num_actions], str(device))
        self.alg = DAggerDistillation(student, ScriptedTeacher(teacher), storage, device=str(device),
                                      multi_gpu_cfg=multi_gpu, seed=seed, **cfg["algorithm"])
        self.alg.teacher_loaded = True  # nothing to load: the teacher is a script
        self.generator = torch.Generator(device=self.device).manual_seed(seed)
        self.teacher_drives = torch.zeros(num_envs, dtype=torch.bool, device=self.device)
        self.student_options: deque = deque(maxlen=200)  # option reached, student-driven options
        self.teacher_options: deque = deque(maxlen=200)
        self._unrehearsed, self._carry = 0, 0.0  # PPO fine-tuning's behaviour term: new states, steps owed

    def share(self, progress: float) -> float:
        """The teacher's share of the options drawn `progress` (0..1) into the distill stage."""
        return linear_decay(self.cfg["teacher_share"], float(self.cfg["teacher_share_until"]), progress)

    def draw(self, mask: torch.Tensor, progress: float) -> None:
        """Who drives the options beginning in the `mask` envs."""
        drive = torch.rand(mask.shape[0], generator=self.generator, device=self.device) < self.share(progress)
        self.teacher_drives = torch.where(mask, drive, self.teacher_drives)

    def act(self, obs: TensorDict) -> torch.Tensor:
        """The actions to step with: the student's sample, or the teacher's label where it drives;
        both are recorded for the update."""
        student = self.alg.act(obs)
        label = self.alg.transition.privileged_actions
        return torch.where(self.teacher_drives[:, None], label, student)

    def label(self, obs: TensorDict, owed: bool = True) -> None:
        """The teacher labels flat (N, ...) states (PPO's rollout); they join the dataset. `owed`:
        they earn the next rehearse() its steps (not during the critic's warm-up, whose states would
        otherwise come due all at once after it)."""
        with torch.no_grad():
            self.alg.aggregate(obs.exclude("teacher"), self.alg.teacher(obs))  # the labels carry what it said
        if owed:
            self._unrehearsed += obs.shape[0]

    def rehearse(self, weight: float) -> float | None:
        """PPO fine-tuning's behaviour term after a PPO update (see the module docstring): `weight` x
        the gradient steps the distill stage takes for the states labelled (owed) since the last call.
        The fraction of a step carries over to the next call (not into checkpoints: less than a step).
        The mean loss, or None."""
        self._carry += weight * self.alg.replay_ratio * self._unrehearsed / self.alg.mini_batch_size
        self._unrehearsed = 0
        steps = int(self._carry)
        self._carry -= steps
        return self.alg.fit(steps) if steps else None

    def record(self, outcome: Outcome) -> None:
        """The ended options' results, by who drove them."""
        over = outcome.option_over
        for drives, log in ((~self.teacher_drives, self.student_options), (self.teacher_drives, self.teacher_options)):
            ended = over & drives
            if ended.any():
                log.extend(outcome.option_reached[ended].float().tolist())


def linear_decay(values, until: float, progress: float) -> float:
    """values[0] at progress 0, falling (or rising) linearly to values[1] at `until`, held after it."""
    start, end = values
    frac = min(progress / until, 1.0) if until > 0 else 1.0
    return start + (end - start) * frac


def check_behavior(finetune: dict) -> dict:
    """`agent.finetune`'s behaviour term settings, checked: behavior_weight (two weights >= 0, at the
    stage's start and from behavior_until on) and behavior_until (a share of the stage, in (0, 1])."""
    weight, until = finetune.get("behavior_weight", [0.0, 0.0]), finetune.get("behavior_until", 1.0)
    number = lambda v: isinstance(v, (int, float)) and not isinstance(v, bool)  # noqa: E731
    if not (isinstance(weight, (list, tuple)) and len(weight) == 2 and all(number(w) and w >= 0 for w in weight)):
        raise ValueError(f"agent.finetune.behavior_weight={weight!r}: two weights >= 0 (the stage's start, and from "
                         "behavior_until on), e.g. [1.0, 0.0]; [0, 0] fine-tunes with PPO alone")
    if not (number(until) and 0 < until <= 1):
        raise ValueError(f"agent.finetune.behavior_until={until!r}: a share of the fine-tuning stage, in (0, 1]")
    return dict(behavior_weight=[float(w) for w in weight], behavior_until=float(until))
