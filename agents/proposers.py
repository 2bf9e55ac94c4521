"""Option proposers: where an ExecutorVecEnv's options come from.

A proposer answers `propose(scene, mask, new_episode) -> Option` for the envs in `mask` (rows
outside it are ignored), reading only the scene state the env reports (`venv.scene()`), and says
after how many options an episode ends (`options_per_episode`). It never sees the env itself,
buffers or rewards: the runner records decisions and rewards, and hands the options to the env:

    obs = give_options(venv, proposer, option_over, outcome.episode_over)
    # = venv.set_options(option_over, proposer.propose(venv.scene(), option_over, outcome.episode_over))
    #   where any option ended

- SampledOptions: the executor-training distribution (sampling.py), a chain of options per episode;
- PlannerOptions: the learned planner (Beta over [0, 1]^6, mapped onto the workspace);
- RandomOptions: uniformly random options (the random-planner baseline).
"""

from __future__ import annotations

import torch

from o3f_maniskill.options import OPTION_DIM, Option, OptionSpace, cached_arange, gather_slot, last_option_missed
from o3f_maniskill.sampling import OptionSampler


class SampledOptions:
    """The executor-training sampler: stack / dismantle / random / nearby, `options_per_episode`
    options chained in each episode (the authors' scheme)."""

    def __init__(self, sampler: OptionSampler):
        self.sampler = sampler
        self.options_per_episode = int(sampler.cfg["options_per_episode"])

    @classmethod
    def for_env(cls, venv, seed: int = 0, modes: list | None = None) -> "SampledOptions":
        """A sampler over `venv`'s workspace from its O3F config's `sampler` block (`modes`: other
        modes than the block's)."""
        cfg = dict(venv.cfg["sampler"], modes=list(modes)) if modes else venv.cfg["sampler"]
        return cls(OptionSampler(cfg, venv.option_space, venv.num_envs, venv.device, seed))

    def propose(self, scene: dict, mask: torch.Tensor, new_episode: torch.Tensor) -> Option:
        self.sampler.new_episodes(new_episode)
        return self.sampler.sample(scene, mask)

    def log(self, mask: torch.Tensor) -> dict:
        """Log entries about the last proposal (over the `mask` envs it was for)."""
        return {"/option/no_free_spot": self.sampler.last_unplaced.sum() / mask.sum()}


class PlannerOptions:
    """The planner's actor as a proposer: its observations built from the scene (`planner_obs`,
    the env's StateBuilder.planner_obs), a sample of its distribution (stochastic) or its deterministic
    output (the Beta's mean; with a select map, the most likely column's centre for select x, y),
    mapped through the option space. `last` holds the last call's (envs, observations, raw actions) for a runner that
    records decisions. Two scripted rules (ours, off by default; PLANNER_RULES), which change only the choice of
    object (the planner's observations, and the goal's resting height and free space, are the scene's as it is):
    `no_repeat`: where the episode's last option missed its goal (the scene's `last_option_object`), that object
    cannot be chosen again at once; the select point goes to the nearest other active object. `reached_within`
    (the skip-reached rule; a callable giving the env's goal tolerance now, None: off): an option whose object
    already lies at its goal is not given (`skip_reached`)."""

    def __init__(self, actor, planner_obs, space: OptionSpace, max_decisions: int, stochastic: bool = True,
                 no_repeat: bool = False, reached_within=None):
        self.actor, self.planner_obs, self.space = actor, planner_obs, space
        self.options_per_episode, self.stochastic = int(max_decisions), stochastic  # paper VI-A: 16 decisions
        self.no_repeat, self.reached_within = no_repeat, reached_within
        self.last: tuple | None = None

    @classmethod
    def for_env(cls, actor, venv, stochastic: bool = True, no_repeat: bool = False,
                skip_reached: bool = False) -> "PlannerOptions":
        """`skip_reached`: the rule reads the env's goal tolerance at each decision (a stage may change it)."""
        within = (lambda: venv.tolerance) if skip_reached else None
        return cls(actor, venv.states.planner_obs, venv.option_space, venv.max_options, stochastic, no_repeat, within)

    @property
    def skip_reached(self) -> bool:
        return self.reached_within is not None

    @torch.inference_mode()
    def propose(self, scene: dict, mask: torch.Tensor, new_episode: torch.Tensor) -> Option:
        envs = mask.nonzero().flatten()
        p_obs = self.planner_obs(scene)[envs]
        raw = self.actor(p_obs, stochastic_output=self.stochastic)
        self.last = (envs, p_obs, raw)
        unit = torch.zeros((mask.shape[0], OPTION_DIM), device=raw.device)
        unit[envs] = raw.clamp(0, 1)
        selectable = selectable_after_miss(scene) if self.no_repeat else None
        option = self.space.from_unit(unit, scene, selectable)
        if self.reached_within is not None:
            option = skip_reached(self.space, unit, scene, mask, selectable, option, self.reached_within())
        return option


# agent.planner.<rule>: PlannerOptions' scripted rules (ours, off in the paper's recipe), each a bool
PLANNER_RULES = ("no_repeat", "skip_reached")


def trained_rule(planner_cfg: dict, rule: str) -> bool:
    """agent.planner.<rule> (false where a run's config predates it): whether the planner trains, and eval.py by
    default evaluates it, under that rule of PlannerOptions."""
    if rule not in PLANNER_RULES:
        raise ValueError(f"planner rule {rule!r}; allowed: {', '.join(PLANNER_RULES)}")
    value = planner_cfg.get(rule, False)
    if not isinstance(value, bool):
        raise ValueError(f"agent.planner.{rule}={value!r}: true or false")
    return value


def skip_reached(space: OptionSpace, unit: torch.Tensor, scene: dict, mask: torch.Tensor,
                 selectable: torch.Tensor | None, option: Option, tolerance: float) -> Option:
    """The skip-reached rule: where an option's object already lies within `tolerance` of its goal (its centre;
    the option's end also asks for rest, which objects between options nearly always are: such an option ends
    at once, reached, a decision spent on nothing; the object not the task's target), the select point goes to
    the nearest other allowed object, the same planner output `unit` mapped again without it, until the object
    is not there yet or no other is left (then the last one stays, even where the no-repeat rule left the
    target out). Why: a deterministic planner that sees the scene unchanged asks for the same thing again, to
    the end of its decisions (docs/results.md, "Options that are already done"). At most N remaps of the envs
    in `mask`, each one batched map over every env (with free goals ~B x K x N work a remap; most decisions
    need none or one)."""
    allowed = scene["object_active"] if selectable is None else scene["object_active"] & selectable
    slots = cached_arange(allowed.shape[1], allowed.device)[None, :]
    for _ in range(allowed.shape[1]):
        centre = gather_slot(scene["object_centers"], option.object_index)
        there = mask & ~option.is_task & ((centre - option.goal).norm(dim=-1) <= tolerance)
        allowed = allowed & ~(there[:, None] & (slots == option.object_index[:, None]))
        there &= allowed.any(dim=1)
        if not bool(there.any()):
            return option
        option = space.from_unit(unit, scene, allowed).where(there, option)
    return option


def selectable_after_miss(scene: dict) -> torch.Tensor:
    """(B, N) bool, the no-repeat rule's choice: every slot but the object of each env's last option where
    that option missed its goal, unless no other object is active (then every slot: something is chosen)."""
    active = scene["object_active"]
    slots = cached_arange(active.shape[1], active.device)[None, :]
    drop = last_option_missed(scene)[:, None] & (slots == scene["last_option_object"][:, None])
    others = ((active & ~drop).sum(dim=1) > 0)[:, None]
    return ~drop | ~others


class RandomOptions:
    """Uniformly random options over the workspace (the "random planner" baseline)."""

    def __init__(self, space: OptionSpace, max_decisions: int, device, seed: int = 0):
        self.space, self.options_per_episode = space, int(max_decisions)
        self.generator = torch.Generator(device=device).manual_seed(seed)

    def propose(self, scene: dict, mask: torch.Tensor, new_episode: torch.Tensor) -> Option:
        unit = torch.rand((mask.shape[0], OPTION_DIM), generator=self.generator, device=mask.device)
        return self.space.from_unit(unit, scene)


def give_options(venv, proposer, mask: torch.Tensor, new_episode: torch.Tensor):
    """The envs in `mask` get their next options from `proposer`; returns the executor observations."""
    if not mask.any():
        return venv.get_observations()
    return venv.set_options(mask, proposer.propose(venv.scene(), mask, new_episode))


def start_options(venv, proposer):
    """Every env begins an option from `proposer` (its episode's first); returns the executor observations."""
    everyone = torch.ones(venv.num_envs, dtype=torch.bool, device=venv.device)
    return venv.restart(proposer.propose(venv.scene(), everyone, everyone), proposer.options_per_episode)
