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
from tensordict import TensorDict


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


class DecisionBuffer:
    """The planner's decisions as a (capacity, B) table with one write cursor per env (rsl-rl's
    RolloutStorage has one cursor for all envs, and the planner decides at different times in
    different envs). Each env always has one open decision, at its cursor: made, its option still
    running. `close` fills in its reward, duration and terminal flag and moves the cursor on.
    `batch` turns the closed ones into flat PPO samples with semi-MDP advantages; `restart` keeps
    only the open decisions, as row 0, for the next round.
    """

    def __init__(self, obs: TensorDict, action_dim: int, param_shapes, capacity: int, device):
        """`param_shapes`: one per-decision shape per distribution parameter: a Beta's alpha and beta
        [(6,), (6,)]; with a select map (agents/select_head.py) [(X * Y,), (4,), (4,)], its columns'
        log-probabilities then the Beta's."""
        b = obs.batch_size[0]
        if capacity < 2:
            raise ValueError(f"DecisionBuffer capacity={capacity}: need at least 2 decisions per env")
        self.capacity, self.num_envs, self.device = capacity, b, device
        self.obs = TensorDict({k: torch.zeros(capacity, *v.shape, dtype=v.dtype, device=device) for k, v in obs.items()},
                              batch_size=[capacity, b], device=device)
        self.actions = torch.zeros(capacity, b, action_dim, device=device)
        self.params = tuple(torch.zeros(capacity, b, *shape, device=device) for shape in param_shapes)
        self.values, self.log_probs, self.rewards = (torch.zeros(capacity, b, device=device) for _ in range(3))
        self.durations = torch.zeros(capacity, b, dtype=torch.long, device=device)
        self.terminal = torch.zeros(capacity, b, dtype=torch.bool, device=device)
        self.closed = torch.zeros(capacity, b, dtype=torch.bool, device=device)
        self.cursor = torch.zeros(b, dtype=torch.long, device=device)
        self.has_open = torch.zeros(b, dtype=torch.bool, device=device)

    @property
    def num_closed(self) -> int:
        return int(self.closed.sum())

    def open(self, envs: torch.Tensor, obs: TensorDict, actions, values, log_probs, params) -> None:
        """Record new decisions of envs `envs` (index tensor); obs etc. are rows for those envs."""
        rows = self.cursor[envs]
        if (rows >= self.capacity).any():
            raise RuntimeError("DecisionBuffer overflow: batch() and restart() it before more decisions")
        for k in self.obs.keys():
            self.obs[k][rows, envs] = obs[k]
        self.actions[rows, envs] = actions
        self.values[rows, envs] = values
        self.log_probs[rows, envs] = log_probs
        for mine, p in zip(self.params, params):
            mine[rows, envs] = p
        self.has_open[envs] = True

    def close(self, envs: torch.Tensor, rewards, durations, terminal) -> None:
        """The open decisions of envs `envs` ended (their option is over); rewards, durations and
        terminal are (B,) tensors, read at `envs`."""
        envs = envs[self.has_open[envs]]
        if len(envs) == 0:
            return
        rows = self.cursor[envs]
        self.rewards[rows, envs] = rewards[envs].float()
        self.durations[rows, envs] = durations[envs].long()
        self.terminal[rows, envs] = terminal[envs].bool()
        self.closed[rows, envs] = True
        self.has_open[envs] = False
        self.cursor[envs] += 1

    def batch(self, gamma: float, lam: float) -> dict:
        """Closed decisions, flat (K = num_closed), with semi-MDP advantages and returns. The value
        of each env's open decision bootstraps its last closed one."""
        last_values = self.values[self.cursor.clamp(max=self.capacity - 1), torch.arange(self.num_envs, device=self.device)]
        adv, ret = smdp_advantages(self.rewards, self.durations.clamp(min=1), self.values, self.terminal, self.closed,
                                   last_values, gamma, lam)
        d, b = self.closed.nonzero(as_tuple=True)
        return dict(obs=self.obs[d, b], actions=self.actions[d, b], values=self.values[d, b],
                    log_probs=self.log_probs[d, b], params=tuple(p[d, b] for p in self.params),
                    advantages=adv[d, b], returns=ret[d, b], rewards=self.rewards[d, b],
                    durations=self.durations[d, b], terminal=self.terminal[d, b])

    def restart(self) -> None:
        """Drop the closed decisions; each env's open one becomes row 0."""
        envs = torch.arange(self.num_envs, device=self.device)
        rows = self.cursor.clamp(max=self.capacity - 1)
        for t in [*self.obs.values(), self.actions, *self.params, self.values, self.log_probs]:
            t[0] = t[rows, envs]
        self.closed.zero_()
        self.terminal.zero_()
        self.cursor.zero_()
