"""PPORunner: the Runner for policies that act every control step with rsl-rl's PPO (O3F's
executor, flat PPO). It owns that policy (`self.executor`), its rollout and update, and
rsl-rl's Logger; subclasses add what happens between steps (`after_step`: O3F's options).

    obs = venv.get_observations()
    for num_steps_per_env steps:
        actions = executor.act(obs)                       # or a frozen / scripted executor's
        obs, rewards, dones, extras = venv.step(actions)
        obs = after_step(obs, extras)                     # O3F: next options for ended ones
        executor.process_env_step(obs, rewards, dones, extras)
    executor.compute_returns(obs); executor.update()
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import time
from types import SimpleNamespace

import torch
from tensordict import TensorDict

from rsl_rl.algorithms import PPO
from rsl_rl.utils.logger import Logger

from o3f_maniskill.agents import distributed
from o3f_maniskill.agents.runner import Runner


def build_ppo(obs: TensorDict, num_envs: int, num_actions: int, policy_cfg: dict, num_steps: int, device,
              multi_gpu: dict | None = None) -> PPO:
    """rsl-rl's PPO (models, storage, optimiser) for one of the two policies, from its config block; `multi_gpu`:
    rsl-rl's multi-GPU config (agents/distributed.py), which averages gradients over the ranks."""
    cfg = dict(obs_groups=dict(policy_cfg["obs_groups"]), algorithm=dict(policy_cfg["algorithm"]),
               actor=dict(policy_cfg["actor"]), critic=dict(policy_cfg["critic"]), num_steps_per_env=num_steps,
               multi_gpu=multi_gpu)
    missing = sorted({g for groups in cfg["obs_groups"].values() for g in groups} - set(obs.keys()))
    if missing:
        raise ValueError(f"obs_groups name {missing}, which the env does not observe (it has {sorted(obs.keys())})"
                         + ("; oet_local needs the O3F layer's oet.local_crop, e.g. ++o3f.oet.local_crop=[7,7,7] (14 cm at 2 cm voxels)"
                            if "oet_local" in missing else ""))
    samples = num_envs * num_steps
    mini_batch = cfg["algorithm"].pop("mini_batch_size", None)
    if mini_batch:  # the authors' configs give a mini-batch size; rsl-rl wants a count
        cfg["algorithm"]["num_mini_batches"] = max(1, samples // int(mini_batch))
    largest = cfg["algorithm"].pop("max_mini_batch_size", None)
    if largest:  # more mini-batches where a rollout is large (thousands of GPU envs), to bound memory
        count = cfg["algorithm"].get("num_mini_batches", 4)  # rsl-rl's default
        cfg["algorithm"]["num_mini_batches"] = max(count, -(-samples // int(largest)))
    with contextlib.redirect_stdout(io.StringIO()):  # construct_algorithm prints the models
        return PPO.construct_algorithm(obs, SimpleNamespace(num_envs=num_envs, num_actions=num_actions), cfg, device)


def model_signature(policy_cfg: dict) -> dict:
    """What fixes the networks' shapes: a checkpoint only loads into the same."""
    actor, critic = policy_cfg["actor"], policy_cfg["critic"]
    keep = ("class_name", "hidden_dims", "activation", "encoder_cfg", "vector_latent_dim", "obs_normalization")

    def model(m):  # group_encoder_cfg, select_head only where set: checkpoints from before them keep their signature
        return {k: m.get(k) for k in keep + tuple(k for k in ("group_encoder_cfg", "select_head") if m.get(k))}

    return json.loads(json.dumps({"actor": model(actor), "critic": model(critic),
                                  "obs_groups": policy_cfg["obs_groups"],
                                  "distribution": actor.get("distribution_cfg")}))


def obs_shapes(obs: TensorDict, policy_cfg: dict) -> dict:
    """Per-sample shapes of the groups a policy's models read (other groups, e.g. a teacher's, aside)."""
    return used_groups({k: list(v.shape[1:]) for k, v in obs.items()}, policy_cfg)


def used_groups(shapes: dict | None, policy_cfg: dict) -> dict | None:
    """`shapes` (group -> shape) of only the groups the policy's models read: what a checkpoint's
    signature is compared on (a checkpoint saved with more groups, e.g. an older one, still fits)."""
    if shapes is None:
        return None
    used = {g for groups in policy_cfg["obs_groups"].values() for g in groups}
    return {k: v for k, v in shapes.items() if k in used}


class PPORunner(Runner):
    """See the module docstring; `executor`: the PPO policy that acts every control step."""

    def __init__(self, venv, cfg: dict, log_dir=None, device="cpu", ranks=None):
        super().__init__(venv, cfg, log_dir, device, ranks)
        if not isinstance(cfg["num_steps_per_env"], int) or cfg["num_steps_per_env"] < 1:
            raise ValueError(f"agent num_steps_per_env={cfg['num_steps_per_env']!r}: a positive int")
        self.num_steps = int(cfg["num_steps_per_env"])
        self.multi_gpu = ranks.multi_gpu_cfg() if ranks is not None else None
        self.logger = None

    def build_executor(self, obs: TensorDict) -> PPO:
        return build_ppo(obs, self.venv.num_envs, self.venv.num_actions, self.cfg["executor"], self.num_steps,
                         self.device, self.multi_gpu)

    @property
    def learner(self):
        """The rsl-rl algorithm that records the rollout and updates the executor (PPO here; O3F's
        distill mode: Distillation)."""
        return self.executor

    # ------------------------------------------------------------------ hooks
    def act(self, obs: TensorDict, learn: bool) -> torch.Tensor:
        return self.learner.act(obs) if learn else self.executor.actor(obs)

    def after_step(self, obs: TensorDict, extras: dict) -> TensorDict:
        """What happens between env.step and recording it (O3F: options); returns the observations."""
        return obs

    def updated_modules(self) -> list[torch.nn.Module]:
        return [self.executor.actor, self.executor.critic]

    def updating(self):
        """A context around the executor's update (O3F: the critic's warm-up before fine-tuning)."""
        return contextlib.nullcontext()

    # ------------------------------------------------------------------ rollout and update
    def rollout(self, learn: bool) -> tuple[int, dict, float]:
        """num_steps_per_env steps of all envs (fewer if a signal came); with `learn`, the executor's
        PPO update after it. Returns (steps, losses, seconds spent collecting)."""
        t0 = time.time()
        ex, venv = self.learner, self.venv
        ex.eval_mode()  # rollouts with BatchNorm's running statistics, as SB3 (the authors' library) did
        obs = venv.get_observations()
        steps = 0
        with torch.inference_mode():
            for _ in range(self.num_steps):
                obs, rewards, dones, extras = venv.step(self.act(obs, learn))
                obs = self.after_step(obs, extras)
                if learn:
                    ex.process_env_step(obs, rewards, dones, extras)
                if self.logger is not None:
                    self.logger.process_env_step(rewards, dones, extras)
                self.count(extras["outcome"])
                steps += 1
                if self._stop_signal is not None and self.ranks is None:  # ranks finish the rollout together
                    break
            complete = steps == self.num_steps
            if learn and complete:
                ex.compute_returns(obs)
        collect = time.time() - t0
        losses = {}
        if learn and complete:
            ex.train_mode()
            with self.updates(), self.updating():  # the update threads for the updating() hook's work too
                losses = ex.update()
            if self.ranks is not None:
                distributed.average_buffers([self.executor.actor, self.executor.critic])
        elif learn:
            ex.storage.clear()  # a rollout cut short by a signal: rsl-rl's storage wants full ones
        return steps, losses, collect

    def comparable(self, saved: dict) -> dict:
        out = dict(saved)
        for key, policy in (("executor_obs", "executor"), ("planner_obs", "planner")):
            if policy in self.cfg:
                out[key] = used_groups(out.get(key), self.cfg[policy])
        return out

    def summary_fields(self, elapsed: float, steps: int) -> dict:
        if self.ranks is None:
            return {}
        algs = [a for a in (self.executor, getattr(self, "planner", None)) if a is not None]
        nets = [m for alg in algs for m in (alg.actor, alg.critic)]
        return dict(world_size=self.ranks.world_size, ranks_in_sync=distributed.in_sync(nets))  # every rank calls it

    def count_steps(self, steps: int) -> None:
        self.counters["env_steps"] += steps * self.venv.num_envs * (self.ranks.world_size if self.ranks else 1)
        self.counters["iteration"] += 1

    # ------------------------------------------------------------------ logging
    def open_writer(self) -> None:
        logger_cfg = dict(num_steps_per_env=self.num_steps, algorithm=self.cfg["executor"]["algorithm"],
                          logger=self.cfg.get("logger", "tensorboard"))
        self.logger = Logger(str(self.log_dir), logger_cfg, self.cfg, self.venv.num_envs, False, 1, 0, str(self.device))
        with self.quiet():
            self.logger.init_logging_writer()
        self.writer = self.logger.writer

    def log_iteration(self, row: dict, losses: dict, collect: float, learn: float) -> None:
        """rsl-rl's iteration log (console block into train.log, TensorBoard) and the O3F tags."""
        if self.writer is None:
            return
        it, step = self.counters["iteration"], self.counters["env_steps"]
        # rsl-rl's ETA: its time per iteration since this learn() began x the iterations left at this pace
        plan = getattr(self, "plan", None) or dict(total_steps=step, start_iteration=0, start_steps=0)
        per_it = max((step - plan["start_steps"]) / max(it - plan["start_iteration"], 1), 1)
        total_it = it + max(math.ceil((plan["total_steps"] - step) / per_it), 0)
        with self.quiet():
            self.logger.log(it=it - 1, start_it=plan["start_iteration"], total_it=total_it, collect_time=collect, learn_time=learn, loss_dict=losses,
                            learning_rate=self.learner.learning_rate, action_std=self._executor_std(),
                            rnd_weight=None)
        for key in ("task_success", "option_success"):
            if row.get(key) is not None:
                self.writer.add_scalar(f"O3F/{key}", row[key], step)
        self.writer.add_scalar("Perf/env_steps_per_s", row["steps_per_s"], step)

    def _executor_std(self) -> torch.Tensor:
        try:
            return self.executor.get_policy().output_std
        except AttributeError:  # a frozen, deterministic executor never sampled: no distribution yet
            return torch.full((1,), float("nan"))
