"""Semi-MDP bookkeeping for the option planner (paper IV-C, IV-E).

The planner acts only when an env's option ends, so its transitions are decisions, one per option,
each lasting k executor steps. Returns and advantages then discount by gamma^k per decision:

    delta_d = R_d + gamma^{k_d} (1 - terminal_d) V(s_{d+1}) - V(s_d)
    A_d     = delta_d + gamma^{k_d} lambda (1 - terminal_d) A_{d+1}

Decisions are laid out (D, B): decision slot d of env b, `valid` marking the filled ones (envs
make different numbers of decisions in a rollout). The loop runs over decision slots, never envs.
"""

from __future__ import annotations

import torch


def smdp_advantages(rewards: torch.Tensor, durations: torch.Tensor, values: torch.Tensor, terminal: torch.Tensor,
                    valid: torch.Tensor, last_values: torch.Tensor, gamma: float, lam: float):
    """(D, B) decision rewards R_d, durations k_d (executor steps), values V(s_d), terminal flags
    and validity; last_values (B,) the value of each env's state after its last valid decision
    (the bootstrap). Returns (advantages, returns), (D, B), zero where not valid."""
    if not (rewards.shape == durations.shape == values.shape == terminal.shape == valid.shape):
        raise ValueError(f"smdp_advantages: all (D, B) inputs must share one shape, got {rewards.shape}, "
                         f"{durations.shape}, {values.shape}, {terminal.shape}, {valid.shape}")
    if (durations[valid] < 1).any():
        raise ValueError("smdp_advantages: every valid decision lasts at least one executor step")
    d_max = rewards.shape[0]
    advantages = torch.zeros_like(rewards)
    next_value = last_values.clone()  # V of the state after the decision being processed
    next_adv = torch.zeros_like(last_values)
    for d in reversed(range(d_max)):
        v = valid[d]
        discount = gamma ** durations[d].float()
        alive = (~terminal[d]).float()
        delta = rewards[d] + discount * alive * next_value - values[d]
        adv = delta + discount * lam * alive * next_adv
        advantages[d] = torch.where(v, adv, torch.zeros_like(adv))
        # an invalid slot (after an env's last decision) passes the bootstrap through untouched
        next_value = torch.where(v, values[d], next_value)
        next_adv = torch.where(v, adv, next_adv)
    returns = torch.where(valid, advantages + values, torch.zeros_like(values))
    return advantages, returns


def discounted_option_reward(step_rewards: torch.Tensor, gamma: float) -> torch.Tensor:
    """(k, B) per-step rewards within one option -> (B,) sum of gamma^i r_i (for rewards that
    accrue per executor step; the paper's planner reward is given once per decision)."""
    powers = gamma ** torch.arange(step_rewards.shape[0], dtype=step_rewards.dtype, device=step_rewards.device)
    return (powers[:, None] * step_rewards).sum(dim=0)
