"""Outcome: the one record of what happened in a step, per env, made by all three MDPs.

ExecutorVecEnv (O3F's executor level), FlatVecEnv (flat PPO) and PrimitiveVecEnv (VPG) return it
as `extras["outcome"]`; runners, the logger and evaluation read its fields by name. An MDP without
options (flat PPO) reports no option ever ending; VPG's MDP reports each decision as one option.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch


@dataclass
class Outcome:
    """All fields are (B,) tensors; the episode fields are set only where `episode_over`. Read-only:
    fields may share one tensor (e.g. the episode flags of a step where no episode ended) or the
    scene state's."""

    option_over: torch.Tensor  # bool: the option ended here (any reason below, or its episode ended)
    option_reached: torch.Tensor  # bool: beta(s, o), the object at its goal (VPG: an effective primitive)
    option_failed: torch.Tensor  # bool: another object displaced, an object dropped, ...
    option_out_of_time: torch.Tensor  # bool: T_max executor steps without reaching or failing
    option_length: torch.Tensor  # long: executor steps the option ran
    option_progress: torch.Tensor  # float: r_task, the task's progress (or its change) over the option
    episode_over: torch.Tensor  # bool: the episode ended here; the env has reset
    success: torch.Tensor  # bool: the task succeeded
    failure: torch.Tensor  # bool: the task failed (any reason)
    fail_dropped: torch.Tensor  # bool: an object left the table
    fail_table_collision: torch.Tensor  # bool: the robot hit the table (mobile task)
    decision_limit: torch.Tensor  # bool: out of decisions (or control steps): truncated, not terminal
    episode_length: torch.Tensor  # long: control steps of the ended episode
    episode_options: torch.Tensor  # long: options (decisions) the ended episode made

    @classmethod
    def without_options(cls, episode_over, success, failure, fail_dropped, fail_table_collision, decision_limit,
                        episode_length) -> "Outcome":
        """A flat policy's step: episodes only, no option ever ends."""
        no = torch.zeros_like(episode_over)
        zero = torch.zeros_like(episode_length)
        return cls(no, no, no, no, zero, torch.zeros_like(episode_length, dtype=torch.float), episode_over, success,
                   failure, fail_dropped, fail_table_collision, decision_limit, episode_length, zero)

    def to(self, device) -> "Outcome":
        return Outcome(**{f.name: getattr(self, f.name).to(device) for f in fields(self)})

    def log(self, options: bool = True) -> dict:
        """Rates over the envs whose option / episode ended, as rsl-rl's logger averages them."""
        log = {}
        if options:
            log["/option/ended"] = self.option_over.float().mean()
            log.update(rates(self.option_over, "/option/", success=self.option_reached, failure=self.option_failed,
                             timeout=self.option_out_of_time))
            if self.option_over.any():
                log["/option/length"] = self.option_length[self.option_over].float().mean()
        over = self.episode_over
        log.update(rates(over, "/episode/", success=self.success, fail_dropped=self.fail_dropped,
                         fail_table_collision=self.fail_table_collision, decision_limit=self.decision_limit))
        if options and over.any():
            log["/episode/options"] = self.episode_options[over].float().mean()
        return log


def rates(over: torch.Tensor, prefix: str, **flags: torch.Tensor) -> dict:
    """Fraction of the `over` envs with each flag, as log entries (none when nothing is over)."""
    if not over.any():
        return {}
    n = over.sum().float()
    return {f"{prefix}{name}_rate": (flag.bool() & over).sum() / n for name, flag in flags.items()}
