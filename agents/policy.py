"""OptionPolicy: a trained planner + executor for inference (eval.py, videos, deployment).

    policy = OptionPolicy.load("runs/.../model_500.pt", venv)   # venv: an ExecutorVecEnv (or a run folder)
    obs = policy.begin(venv)                # new episodes; the planner picks every env's first option
    obs, rewards, option_over, extras = policy.step(venv, obs)   # the executor acts; ended options
                                            # get the planner's next (deterministic: the Beta mean,
                                            # a select map's most likely column; or sampled:
                                            # policy.begin(venv, planner_stochastic=True))

A flat policy (agent=ppo, on a FlatVecEnv) has no planner: `step` is one action per control step.
`export` writes ONNX files of both policies.
"""

from __future__ import annotations

from pathlib import Path

import torch
import torch.nn as nn
from tensordict import TensorDict

from rsl_rl.utils import resolve_class

from o3f_maniskill.agents.checkpoint import CheckpointError, check_signature, load_checkpoint, newest_checkpoint
from o3f_maniskill.agents.ppo_runner import obs_shapes, used_groups
from o3f_maniskill.agents.proposers import PlannerOptions, give_options, start_options, trained_rule
from o3f_maniskill.agents.select_head import check_select_frame
from o3f_maniskill.executor_env import ExecutorVecEnv
from o3f_maniskill.options import OPTION_DIM, Option


def _build_actor(policy_cfg: dict, obs: TensorDict, num_actions: int) -> nn.Module:
    actor_class, actor_cfg = resolve_class(dict(policy_cfg["actor"]))
    return actor_class(obs, dict(policy_cfg["obs_groups"]), "actor", num_actions, **actor_cfg)


class OptionPolicy:
    """A checkpoint's planner and executor actors, acting deterministically unless asked to sample
    (`begin(venv, planner_stochastic=True)`; `step(venv, obs, policy.act(obs, stochastic=True))`)."""

    def __init__(self, executor: nn.Module, planner: nn.Module | None, cfg: dict, device):
        # executor None: a planner loaded alone (planner_only), over a scripted executor
        self.executor = executor.eval() if executor is not None else None
        self.cfg, self.device = cfg, torch.device(device)
        self.planner = planner.eval() if planner is not None else None  # None: a flat policy (agent=ppo)
        self._proposer = None  # begin() makes it for its venv

    @classmethod
    def load(cls, path: str | Path, venv: ExecutorVecEnv, device=None, planner_only: bool = False) -> "OptionPolicy":
        """Both policies of checkpoint `path` (a model_<i>.pt, or a run folder: its newest) (a flat
        policy's one), built for `venv`'s observations (checked against it): an ExecutorVecEnv, or a
        FlatVecEnv for a flat policy. `planner_only`: the planner alone, for a scripted executor to
        carry out its options (eval.executor=scripted): the saved executor, unused, is not checked
        against `venv`, whose actions may differ from those it was trained with."""
        device = device or venv.device
        if Path(path).is_dir():
            newest = newest_checkpoint(path)
            if newest is None:
                raise CheckpointError(f"{str(path)!r}: a folder without any model_<i>.pt")
            path = newest
        state = load_checkpoint(path, device)
        cfg = state["cfg"]
        flat = cfg["mode"] == "flat"
        p_obs = None if flat else venv.planner_observations()
        exec_obs = venv.get_observations() if flat else venv.states.executor_obs(venv.scene(), _any_option(venv))
        shapes = dict(env_id=venv.env.env_id, num_actions=venv.num_actions, option_dim=OPTION_DIM,
                      executor_obs=obs_shapes(exec_obs, cfg["executor"]),
                      planner_obs=None if flat else obs_shapes(p_obs, cfg["planner"]))
        saved = dict(state["signature"], executor_obs=used_groups(state["signature"].get("executor_obs"), cfg["executor"]))
        if not flat:
            saved["planner_obs"] = used_groups(saved.get("planner_obs"), cfg["planner"])
        if planner_only and flat:
            raise ValueError(f"planner_only: checkpoint {str(path)!r} is a flat policy, with no planner")
        checked = sorted(set(shapes) - ({"num_actions", "executor_obs"} if planner_only else set()))
        check_signature(path, saved, shapes, checked)
        executor = None
        if not planner_only:
            executor = _build_actor(cfg["executor"], exec_obs, venv.num_actions).to(device)
            executor.load_state_dict(state["executor"]["actor_state_dict"])
        planner = None
        if not flat:
            planner = _build_actor(cfg["planner"], p_obs, OPTION_DIM).to(device)
            planner.load_state_dict(state["planner"]["actor_state_dict"])
            check_select_frame(planner, venv)
        return cls(executor, planner, cfg, device)

    def proposer(self, venv: ExecutorVecEnv, stochastic: bool = False, no_repeat: bool | None = None,
                 skip_reached: bool | None = None) -> PlannerOptions:
        """The planner as an option proposer for `venv`: deterministic (the Beta mean; a select map's most
        likely column), or `stochastic`: options sampled from its distribution, as in training (the
        authors' success figures are training episodes'); `no_repeat`, `skip_reached`: PlannerOptions' scripted
        rules (ours), None: as the planner trained (agent.planner.<rule>)."""
        if self.planner is None:
            raise ValueError("a flat policy (agent=ppo) has no planner: it proposes no options")
        no_repeat = trained_rule(self.cfg["planner"], "no_repeat") if no_repeat is None else no_repeat
        skip_reached = trained_rule(self.cfg["planner"], "skip_reached") if skip_reached is None else skip_reached
        return PlannerOptions.for_env(self.planner, venv, stochastic=stochastic, no_repeat=no_repeat,
                                      skip_reached=skip_reached)

    def begin(self, venv, planner_stochastic: bool = False, no_repeat: bool | None = None,
              skip_reached: bool | None = None) -> TensorDict:
        """New episodes in every env and, for an option policy, the planner's first options (sampled
        if `planner_stochastic`; the rules: see `proposer`); returns the observations the executor
        (or flat policy) acts on."""
        if self.planner is None:
            if planner_stochastic or no_repeat or skip_reached:
                raise ValueError(f"planner_stochastic={planner_stochastic}, no_repeat={no_repeat}, skip_reached="
                                 f"{skip_reached}: a flat policy (agent=ppo) has no planner to sample or to rule")
            return venv.reset()
        venv.reset()
        self._proposer = self.proposer(venv, planner_stochastic, no_repeat, skip_reached)
        return start_options(venv, self._proposer)

    def step(self, venv, obs: TensorDict, actions: torch.Tensor | None = None):
        """One control step: the executor acts (or `actions`, e.g. a scripted executor's), the envs
        whose option ended get the planner's next. -> (obs, rewards, dones, extras), as venv.step."""
        if self.planner is not None and self._proposer is None:
            raise RuntimeError("OptionPolicy.step before begin(venv): the planner has not proposed options yet")
        obs, rewards, dones, extras = venv.step(self.act(obs) if actions is None else actions)
        if self.planner is not None:
            obs = give_options(venv, self._proposer, dones, extras["outcome"].episode_over)
        return obs, rewards, dones, extras

    @torch.inference_mode()
    def act(self, obs: TensorDict, stochastic: bool = False) -> torch.Tensor:
        """Executor actions for executor observations: the Gaussian's mean, or a sample from it."""
        if self.executor is None:
            raise RuntimeError("this OptionPolicy was loaded planner_only: it has no executor to act with")
        return self.executor(obs.to(self.device), stochastic_output=stochastic)

    def export(self, out_dir: str | Path, venv: ExecutorVecEnv, opset: int = 18) -> dict[str, Path]:
        """executor.onnx and planner.onnx in out_dir (inputs: concatenated 1-D groups as `obs`, then
        each uint8 voxel group by name; output `actions`; the planner's in [0, 1], see OptionSpace)."""
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        paths = {}
        for name, model in (("executor", self.executor), ("planner", self.planner)):
            if model is None:
                continue
            onnx_model = model.as_onnx().cpu().eval()  # its dummy inputs are CPU tensors
            path = out_dir / f"{name}.onnx"
            torch.onnx.export(onnx_model, onnx_model.get_dummy_inputs(), str(path), input_names=onnx_model.input_names,
                              output_names=onnx_model.output_names, opset_version=opset,
                              dynamic_axes={n: {0: "batch"} for n in [*onnx_model.input_names, "actions"]},
                              dynamo=False)
            paths[name] = path
        return paths


def _any_option(venv: ExecutorVecEnv):
    """Some option per env (each env's first object, no goal move), to build observations of the
    right shapes before the planner has chosen."""
    scene = venv.scene()
    zero = torch.zeros(venv.num_envs, dtype=torch.long, device=venv.device)
    return Option(zero, scene["object_centers"][:, 0], torch.zeros_like(zero, dtype=torch.bool))
