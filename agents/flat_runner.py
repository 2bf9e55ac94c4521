"""FlatRunner: the flat PPO baseline (paper VI-B): one rsl-rl PPO policy acting every control step on
a FlatVecEnv, with the same rollouts, PPO, logging and checkpoints as O3F's executor; no
options, no planner. Its checkpoint keeps the policy in the `executor` slot (the policy that acts
every control step), so eval.py and OptionPolicy read both kinds alike."""

from __future__ import annotations

import time
from pathlib import Path

from o3f_maniskill.agents.ppo_runner import PPORunner, model_signature, obs_shapes
from o3f_maniskill.agents.runner import _mean
from o3f_maniskill.options import OPTION_DIM


class FlatRunner(PPORunner):
    def __init__(self, venv, cfg: dict, log_dir: str | Path | None = None, device="cpu", env_id: str = "",
                 ranks=None):
        super().__init__(venv, cfg, log_dir, device, ranks)
        obs = venv.get_observations()
        self.executor = self.build_executor(obs)
        self.signature = dict(env_id=env_id, num_actions=venv.num_actions, option_dim=OPTION_DIM,
                              executor_obs=obs_shapes(obs, cfg["executor"]), planner_obs=None,
                              executor_model=model_signature(cfg["executor"]), planner_model=None)
        self.counters.update(planner_updates=0, decisions=0, executor_steps=0)
        if ranks is not None:  # every rank starts from rank 0's weights
            self.executor.broadcast_parameters()

    def iteration(self, total_steps: int) -> dict:
        t0 = time.time()
        steps, losses, collect = self.rollout(learn=True)
        learn = time.time() - t0 - collect
        self.count_steps(steps)
        self.counters["executor_steps"] += steps
        c = self.counters
        row = dict(iteration=c["iteration"], env_steps=c["env_steps"], stage=c["stage"],
                   steps_per_s=steps * self.venv.num_envs / max(collect + learn, 1e-9), task_success=_mean(self.episodes))
        row.update({f"executor_{k}": float(v) for k, v in losses.items()})
        self.log_iteration(row, losses, collect, learn)
        return row

    def state_dict(self) -> dict:
        return dict(executor=self.executor.save(), planner=None)

    def load_state_dict(self, state: dict, path: Path) -> None:
        self.executor.load(state["executor"], None, strict=True)
