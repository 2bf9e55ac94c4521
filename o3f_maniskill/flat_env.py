"""The task as one flat MDP, for the paper's flat PPO baseline: the policy acts every control step.

Observations are the option planner's (paper IV-C): the OET with the task's target and goal marked,
the joint state and the task info, so flat PPO and O3F see the same inputs through the same
VoxelMLPModel and the comparison isolates the option structure. Rewards (`reward=`):

- "planner" (the paper: "a reward function equivalent to that used for training the option planner"):
  the planner's terms spread over control steps, so that T_max steps add up to one decision's:
  -w_time / T_max per step; r_task as w_task * progress / T_max per step for a level (grasping: the
  target is grasped) or w_task * its change per step (collecting: the count inside); and
  w_success * (+1 success, -1 failure or the episode's limit) at its end.
- "dense": the task's ManiSkill dense reward (make the env with reward_mode="normalized_dense").
"""

from __future__ import annotations

import torch
from tensordict import TensorDict

from rsl_rl.env import VecEnv

from o3f_maniskill.config import load_o3f_config
from o3f_maniskill.states import StateBuilder
from o3f_maniskill.batched_env import BatchedEnv, check_actions
from o3f_maniskill.outcome import Outcome

REWARDS = ("planner", "dense")


class FlatVecEnv(VecEnv):
    """rsl-rl VecEnv over a BatchedEnv: `dones` at episode ends, `time_outs` at the episode limit;
    `extras["outcome"]` with episodes only (no options)."""

    def __init__(self, env: BatchedEnv, o3f_cfg: dict | None = None, seed: int = 0, reward: str = "planner"):
        if reward not in REWARDS:
            raise ValueError(f"flat reward={reward!r}; allowed: {REWARDS}")
        made_with = getattr(env, "reward_mode", "normalized_dense")
        if reward == "dense" and made_with not in ("dense", "normalized_dense"):
            raise ValueError(f"flat reward='dense' reads the task's ManiSkill dense reward, but the env was made with "
                             f"reward_mode={made_with!r}: make it with reward_mode='normalized_dense'")
        self.env, self.reward, self.seed = env, reward, seed
        self.cfg = o3f_cfg or load_o3f_config("cpu" if env.backend == "cpu" else "default")
        task = env.task_cfg
        self.num_envs, self.num_actions, self.device = env.num_envs, env.action_dim, env.device
        self.option_steps = int(task["option_steps"])
        # the O3F episode's limit: its decisions x their steps (also where a config shortens them; the
        # registered TimeLimit holds the defaults')
        self.max_episode_length = int(task["max_options"]) * self.option_steps
        self.progress_change = task.get("task_reward", "level") == "change"
        self.states = StateBuilder.from_config(self.cfg, task, env.joint_limits, env.link_names, self.device)
        self.reset()

    def reset(self) -> TensorDict:
        """New episodes in every env (seeded as at construction, or as planned on the BatchedEnv)."""
        self._obs = self.env.reset(seed=self.seed)
        self.episode_length_buf = torch.zeros(self.num_envs, dtype=torch.long, device=self.device)
        self._progress = self._obs["task_progress"].float()
        return self.get_observations()

    def scene(self) -> dict:
        """The task's scene state now (post-reset where an episode just ended)."""
        return self._obs

    def current_options(self) -> None:
        """A flat policy has no options."""
        return None

    def episode_progress(self) -> tuple[str, torch.Tensor, int]:
        """(unit, (B,) count in the running episode, its limit): control steps."""
        return "step", self.episode_length_buf, self.max_episode_length

    def get_observations(self) -> TensorDict:
        return self.states.planner_obs(self._obs)

    def step(self, actions: torch.Tensor):
        check_actions(actions, self.num_envs, self.num_actions)
        obs, env_reward, term, trunc, info, final = self.env.step(actions.clamp(-1, 1))
        self.episode_length_buf = self.episode_length_buf + 1
        cut = (self.episode_length_buf >= self.max_episode_length) & ~(term | trunc)
        if cut.any():
            obs = self.env.reset(mask=cut)
        trunc = trunc | cut
        done = term | trunc
        success = info["success"].bool() & done
        failed = info["fail"].bool() & done
        if self.reward == "dense":
            reward = env_reward
        else:
            w = self.cfg["rewards"]["planner"]
            progress = final["task_progress"].float()
            task_term = progress - self._progress if self.progress_change else progress / self.option_steps
            r_success = success.float() - (failed | (trunc & ~success)).float()
            reward = -w["time"] / self.option_steps + w["task"] * task_term + w["success"] * r_success
        self._progress = torch.where(done, obs["task_progress"].float(), final["task_progress"].float())
        zeros = torch.zeros_like(done)
        outcome = Outcome.without_options(done, success, failed, info.get("fail_dropped", zeros).bool() & done,
                                          info.get("fail_table_collision", zeros).bool() & done, trunc & ~term,
                                          self.episode_length_buf.clone())
        self.episode_length_buf = torch.where(done, 0, self.episode_length_buf)
        self._obs = obs
        extras = {"time_outs": trunc & ~term, "log": outcome.log(options=False), "outcome": outcome}
        return self.get_observations(), reward.float(), done, extras
