"""OptionPolicy: a trained planner + executor for inference (eval.py, videos, deployment).

    policy = OptionPolicy.load("runs/.../model_500.pt", venv)   # venv: an ExecutorVecEnv
    venv.restart(policy.options(venv))      # the planner, deterministic, picks every env's option
    obs = venv.get_observations()
    obs, _, _, extras = venv.step(policy.act(obs))   # envs whose option ended ask the planner again

The env keeps each env's current option and asks `policy.options()` only for the envs whose option
ended (beta, failure, T_max, episode reset). `export` writes ONNX files of both levels.
"""

from __future__ import annotations

from pathlib import Path

import torch
import torch.nn as nn
from tensordict import TensorDict

from rsl_rl.utils import resolve_class

from o3f_maniskill.agents.checkpoint import check_signature, load_checkpoint
from o3f_maniskill.agents.runner import PlannerOptions
from o3f_maniskill.options import OPTION_DIM
from o3f_maniskill.vec_env import ExecutorVecEnv


def _build_actor(level_cfg: dict, obs: TensorDict, num_actions: int) -> nn.Module:
    actor_class, actor_cfg = resolve_class(dict(level_cfg["actor"]))
    return actor_class(obs, dict(level_cfg["obs_groups"]), "actor", num_actions, **actor_cfg)


class OptionPolicy:
    """Deterministic planner and executor actors from one checkpoint."""

    def __init__(self, executor: nn.Module, planner: nn.Module | None, cfg: dict, device):
        self.executor, self.cfg, self.device = executor.eval(), cfg, torch.device(device)
        self.planner = planner.eval() if planner is not None else None  # None: a flat policy (agent=ppo)

    @classmethod
    def load(cls, path: str | Path, venv: ExecutorVecEnv, device=None) -> "OptionPolicy":
        """Both levels of checkpoint `path` (a flat policy's one), built for `venv`'s observations
        (checked against it): an ExecutorVecEnv, or a FlatVecEnv for a flat policy."""
        device = device or venv.device
        state = load_checkpoint(path, device)
        cfg = state["cfg"]
        flat = cfg["mode"] == "flat"
        exec_obs = venv.get_observations()
        p_obs = None if flat else venv.states.planner_obs(venv.scene_obs)
        shapes = dict(env_id=venv.env.env_id, num_actions=venv.num_actions, option_dim=OPTION_DIM,
                      executor_obs={k: list(v.shape[1:]) for k, v in exec_obs.items()},
                      planner_obs=None if flat else {k: list(v.shape[1:]) for k, v in p_obs.items()})
        check_signature(path, state["signature"], shapes, sorted(shapes))
        executor = _build_actor(cfg["executor"], exec_obs, venv.num_actions).to(device)
        executor.load_state_dict(state["executor"]["actor_state_dict"])
        planner = None
        if not flat:
            planner = _build_actor(cfg["planner"], p_obs, OPTION_DIM).to(device)
            planner.load_state_dict(state["planner"]["actor_state_dict"])
        return cls(executor, planner, cfg, device)

    def options(self, venv: ExecutorVecEnv) -> PlannerOptions:
        """The planner as the env's option source: deterministic (Beta mean), nothing recorded."""
        if self.planner is None:
            raise ValueError("a flat policy (agent=ppo) has no planner: it needs no option source")
        return PlannerOptions(self.planner, None, None, venv.cfg["rewards"]["planner"], venv.max_options,
                              venv.num_envs, self.device, stochastic=False)

    @torch.inference_mode()
    def act(self, obs: TensorDict, stochastic: bool = False) -> torch.Tensor:
        """Executor actions for executor observations: the Gaussian's mean, or a sample from it."""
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
