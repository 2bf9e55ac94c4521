"""O3FRunner: one rollout loop for the two-level option policy (paper IV-E, DESIGN.md).

The simulator steps at the executor's rate for all envs at once (ExecutorVecEnv). An env whose
option ended gets its next option in that same step, from the sampler (executor training) or
from the planner (`PlannerOptions`); the others keep going. Both levels are rsl-rl PPO:

- executor: one transition per executor step in rsl-rl's RolloutStorage, `dones` at option
  ends, T_max cut-offs bootstrapped through `time_outs`;
- planner: one transition per decision in a DecisionBuffer (per-env cursors), the paper's
  planner reward at the decision's end, semi-MDP advantages with gamma^k (agents/smdp.py), then
  copied into a one-step RolloutStorage of K decisions for rsl-rl's PPO.update.

Modes: `executor` (sampled options, only the executor learns), `planner` (frozen deterministic
executor, only the planner learns), `joint` (both learn from the same rollouts), `sequential`
(executor, then planner, over one step budget: the authors' schedule), and `flat` for the flat PPO
baseline: one level on a FlatVecEnv (o3f_maniskill/flat_env.py), acting every control step, with the
same rollouts, PPO, logging and checkpoints as the executor level; there is no planner.
"""

from __future__ import annotations

import contextlib
import io
import json
import time
from collections import deque
from pathlib import Path
from types import SimpleNamespace

import torch
from tensordict import TensorDict
from tqdm import tqdm

from rsl_rl.algorithms import PPO
from rsl_rl.storage import RolloutStorage
from rsl_rl.utils.logger import Logger

from o3f_maniskill.agents.checkpoint import (SavesOnStop, check_signature, load_checkpoint, newest_checkpoint,
                                             prune_checkpoints, save_checkpoint)
from o3f_maniskill.agents import distributed
from o3f_maniskill.agents.smdp import DecisionBuffer
from o3f_maniskill.options import OPTION_DIM, Option
from o3f_maniskill.rewards import planner_reward
from o3f_maniskill.vec_env import ExecutorVecEnv, SampledOptions

MODES = ("executor", "planner", "joint", "sequential", "flat")


def build_ppo(obs: TensorDict, num_envs: int, num_actions: int, level_cfg: dict, num_steps: int, device,
              multi_gpu: dict | None = None) -> PPO:
    """rsl-rl's PPO (models, storage, optimiser) for one level, from its config block; `multi_gpu`:
    rsl-rl's multi-GPU config (agents/distributed.py), which averages gradients over the ranks."""
    cfg = dict(obs_groups=dict(level_cfg["obs_groups"]), algorithm=dict(level_cfg["algorithm"]),
               actor=dict(level_cfg["actor"]), critic=dict(level_cfg["critic"]), num_steps_per_env=num_steps,
               multi_gpu=multi_gpu)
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


class PlannerOptions:
    """Options from the planner: asked for the envs whose option ended, in that step. Records each
    decision (and, at the option's end, its paper IV-C reward) in a DecisionBuffer when learning."""

    def __init__(self, actor, critic, buffer: DecisionBuffer | None, reward_cfg: dict, max_decisions: int,
                 num_envs: int, device, stochastic: bool = True):
        self.actor, self.critic, self.buffer, self.reward_cfg = actor, critic, buffer, reward_cfg
        self.options_per_episode, self.stochastic = int(max_decisions), stochastic  # paper VI-A: 16 decisions
        self.recent_rewards: deque = deque(maxlen=200)

    @torch.inference_mode()
    def next_options(self, venv: ExecutorVecEnv, obs: dict, mask: torch.Tensor, new_episode: torch.Tensor,
                     outcome: dict | None, current: Option | None) -> Option:
        envs = mask.nonzero().flatten()
        if outcome is not None and len(envs):
            out_of_decisions = outcome["decision_limit"] | outcome["truncated"]
            reward = planner_reward(self.reward_cfg, outcome["task_success"], outcome["task_failed"], out_of_decisions,
                                    outcome["task_progress"])
            self.recent_rewards.extend(reward[envs].tolist())
            if self.buffer is not None:
                self.buffer.close(envs, reward, outcome["length"], outcome["episode_over"])
        if not len(envs):
            return current
        p_obs = venv.states.planner_obs(obs)[envs]
        raw = self.actor(p_obs, stochastic_output=self.stochastic)
        if self.buffer is not None:
            self.buffer.open(envs, p_obs, raw, self.critic(p_obs).squeeze(-1), self.actor.get_output_log_prob(raw),
                             self.actor.output_distribution_params)
        unit = torch.zeros((mask.shape[0], OPTION_DIM), device=raw.device)
        unit[envs] = raw.clamp(0, 1)
        options = venv.space.low + unit * (venv.space.high - venv.space.low)  # Beta's [0, 1] -> the workspace
        option = venv.space.map(options, obs)
        return option if current is None else option.where(mask, current)


class RandomOptions:
    """Uniformly random options over the workspace (the "random planner" baseline)."""

    def __init__(self, max_decisions: int, num_envs: int, device, seed: int = 0):
        self.options_per_episode = int(max_decisions)
        self.generator = torch.Generator(device=device).manual_seed(seed)

    def next_options(self, venv, obs, mask, new_episode, outcome, current):
        unit = torch.rand((mask.shape[0], OPTION_DIM), generator=self.generator, device=mask.device)
        option = venv.space.map(venv.space.low + unit * (venv.space.high - venv.space.low), obs)
        return option if current is None else option.where(mask, current)


class O3FRunner(SavesOnStop):
    """Trains the option policy on an ExecutorVecEnv; see the module docstring for the modes."""

    def __init__(self, venv: ExecutorVecEnv, cfg: dict, log_dir: str | Path | None = None, device="cpu",
                 env_id: str = "", scripted_executor=None, ranks=None):
        if cfg["mode"] not in MODES:
            raise ValueError(f"train mode={cfg['mode']!r}; allowed: {MODES}")
        if scripted_executor is not None and cfg["mode"] != "planner":
            raise ValueError(f"a scripted executor cannot learn: it needs train.mode=planner, not {cfg['mode']!r}")
        self.scripted_executor = scripted_executor
        for key, where in (("num_steps_per_env", cfg), ("save_interval", cfg),
                           ("decisions_per_update", cfg["planner"]), ("buffer_rows_per_env", cfg["planner"])):
            if not isinstance(where[key], int) or where[key] < 1:
                raise ValueError(f"agent {key}={where[key]!r}: a positive int")
        self.venv, self.cfg, self.device, self.mode = venv, cfg, torch.device(device), cfg["mode"]
        self.log_dir = Path(log_dir) if log_dir is not None else None
        self.num_steps = int(cfg["num_steps_per_env"])
        exec_obs = venv.get_observations()
        # ranks (agents/distributed.py): one of several torchrun processes; None: the only one
        self.ranks = ranks
        multi_gpu = ranks.multi_gpu_cfg() if ranks is not None else None
        self.executor = build_ppo(exec_obs, venv.num_envs, venv.num_actions, cfg["executor"], self.num_steps, device,
                                  multi_gpu)
        self.flat = self.mode == "flat"
        p_cfg = cfg["planner"]
        self.decisions_per_update = int(p_cfg["decisions_per_update"])
        self.buffer_rows = int(p_cfg["buffer_rows_per_env"])
        self.planner = self.buffer = self.planner_source = self.sampled_source = p_obs = None
        if not self.flat:
            p_obs = venv.states.planner_obs(venv.scene_obs)
            one = p_obs[torch.zeros(self.decisions_per_update, dtype=torch.long, device=p_obs.device)]
            self.planner = build_ppo(one, self.decisions_per_update, OPTION_DIM, p_cfg, 1, device, multi_gpu)
            num_params = len(self._planner_params(p_obs[:1]))
            # Rows beyond buffer_rows_per_env absorb one rollout's decisions (at most one per step) before
            # the update at the end of the iteration empties it.
            # Only where the planner learns: on the GPU (thousands of envs, 1 cm voxels) it is large.
            self.buffer = (DecisionBuffer(p_obs, OPTION_DIM, num_params, self.buffer_rows + self.num_steps + 1, device)
                           if self.mode != "executor" else None)
            self.planner_source = PlannerOptions(self.planner.actor, self.planner.critic, self.buffer,
                                                 venv.cfg["rewards"]["planner"], venv.max_options, venv.num_envs, device)
            self.sampled_source = SampledOptions(venv.sampler, venv.cfg["sampler"]["options_per_episode"])
        self.signature = dict(env_id=env_id, num_actions=venv.num_actions, option_dim=OPTION_DIM,
                              executor_obs={k: list(v.shape[1:]) for k, v in exec_obs.items()},
                              planner_obs={k: list(v.shape[1:]) for k, v in p_obs.items()} if p_obs is not None else None,
                              executor_model=_model_signature(cfg["executor"]),
                              planner_model=_model_signature(p_cfg) if not self.flat else None)
        self.counters = dict(env_steps=0, iteration=0, planner_updates=0, decisions=0, executor_steps=0,
                             stage="executor" if self.mode == "sequential" else self.mode)
        if ranks is not None:  # every rank starts from rank 0's weights
            for alg in (self.executor, self.planner):
                if alg is not None:
                    alg.broadcast_parameters()
        self.episodes: deque = deque(maxlen=100)  # task success of the last 100 episodes
        self.options: deque = deque(maxlen=200)  # option reached of the last 200 options
        self.history: list[dict] = []
        self._stop_signal: str | None = None
        self.logger = None
        self._source_now = None

    # ------------------------------------------------------------------ stages
    def _planner_params(self, p_obs: TensorDict):
        with torch.inference_mode():
            self.planner.actor(p_obs, stochastic_output=True)
            return self.planner.actor.output_distribution_params

    def _levels_learning(self, total_steps: int) -> tuple[bool, bool]:
        if self.flat:
            self.counters["stage"] = "flat"
            return True, False
        if self.mode == "sequential":
            switch = int(self.cfg["executor_fraction"] * total_steps)
            self.counters["stage"] = "executor" if self.counters["env_steps"] < switch else "planner"
            return self.counters["stage"] == "executor", self.counters["stage"] == "planner"
        self.counters["stage"] = self.mode  # also after resuming a checkpoint saved in another mode
        return self.mode in ("executor", "joint"), self.mode in ("planner", "joint")

    def _use_source(self, source) -> None:
        if self._source_now is not source:
            self.venv.restart(source)
            self._source_now = source

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict:
        return dict(executor=self.executor.save(), planner=self.planner.save() if self.planner else None, cfg=self.cfg,
                    counters=dict(self.counters), signature=self.signature, history=self.history)

    def save(self, path: str | Path | None = None) -> Path:
        path = Path(path) if path is not None else self.log_dir / f"model_{self.counters['iteration']}.pt"
        saved = save_checkpoint(path, self.state_dict())
        if path.parent == self.log_dir:
            prune_checkpoints(self.log_dir, int(self.cfg.get("keep_checkpoints", 0)))
        return saved

    def load(self, path: str | Path, levels=None, counters: bool = True) -> dict:
        """Load both levels (default; flat: its one) or some, with optimiser states and, for a resume,
        the counters."""
        levels = levels or (("executor",) if self.flat else ("executor", "planner"))
        if self.flat and "planner" in levels:
            raise ValueError("a flat policy has no planner to load")
        state = load_checkpoint(path, self.device)
        # The executor is universal (paper V): one trained on O3FGrasp-v0 serves O3FCollect-v0 as long
        # as its observations and actions match; a planner belongs to its task.
        keys = ["num_actions", "option_dim"] + (["env_id"] if "planner" in levels or self.flat else [])
        keys += [f"{lv}_{part}" for lv in levels for part in ("obs", "model")]
        check_signature(path, state["signature"], self.signature, keys)
        for level in levels:
            alg = self.executor if level == "executor" else self.planner
            alg.load(state[level], None, strict=True)
        if counters:
            self.counters.update(state["counters"])
            self.history = list(state.get("history", []))
        return state

    def resume_from(self, run_dir: str | Path) -> Path | None:
        path = newest_checkpoint(run_dir)
        if path is not None:
            self.load(path)
        return path

    # ------------------------------------------------------------------ training
    def learn(self, total_steps: int, progress: bool = True, time_limit_s: float | None = None) -> dict:
        """Train until `total_steps` env steps (counted over all envs and both stages), `time_limit_s`
        seconds, or a signal; Ctrl-C / SIGTERM save a checkpoint and return."""
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            logger_cfg = dict(num_steps_per_env=self.num_steps, algorithm=self.cfg["executor"]["algorithm"],
                              logger=self.cfg.get("logger", "tensorboard"))
            self.logger = Logger(str(self.log_dir), logger_cfg, self.cfg, self.venv.num_envs, False, 1, 0,
                                 str(self.device))
            with self._quiet():
                self.logger.init_logging_writer()
        bar = tqdm(total=total_steps, initial=min(self.counters["env_steps"], total_steps), unit="step",
                   disable=not progress, dynamic_ncols=True, smoothing=0.1)
        start, steps0 = time.time(), self.counters["env_steps"]
        with self.stoppable(), bar:
            while True:
                if time_limit_s is not None and time.time() - start >= time_limit_s and self._stop_signal is None:
                    self._stop_signal = "time_limit"
                stop = self.counters["env_steps"] >= total_steps or self._stop_signal is not None
                if self.ranks is not None and distributed.any_rank(stop) and not stop:
                    self._stop_signal = "another rank"  # all ranks stop at the same iteration
                if stop or self._stop_signal is not None:
                    break
                before = self.counters["env_steps"]
                row = self._iteration(*self._levels_learning(total_steps))
                self.history.append(row)
                bar.update(min(self.counters["env_steps"], total_steps) - min(before, total_steps))
                bar.set_postfix(stage=self.counters["stage"], task=_fmt(row.get("task_success")),
                                option=_fmt(row.get("option_success")))
                if self.log_dir is not None and self.counters["iteration"] % int(self.cfg["save_interval"]) == 0:
                    self.save()
        elapsed = time.time() - start
        summary = self.summary(elapsed, self.counters["env_steps"] - steps0)
        if self.ranks is not None:
            nets = [m for alg in (self.executor, self.planner) if alg is not None for m in (alg.actor, alg.critic)]
            summary.update(world_size=self.ranks.world_size, ranks_in_sync=distributed.in_sync(nets))
        if self.log_dir is not None:
            summary["checkpoint"] = str(self.save())
            (self.log_dir / "summary.json").write_text(json.dumps(summary, indent=2))
            (self.log_dir / "history.json").write_text(json.dumps(self.history))
            if self.logger.writer is not None:
                self.logger.writer.flush()
        return summary

    def _iteration(self, learn_executor: bool, learn_planner: bool) -> dict:
        venv, ex = self.venv, self.executor
        if not self.flat:
            self.planner_source.stochastic = learn_planner  # before the switch: its first decisions count too
            self.planner_source.buffer = self.buffer if learn_planner else None
            self._use_source(self.sampled_source if self.counters["stage"] == "executor" else self.planner_source)
            self.planner.eval_mode()
        ex.eval_mode()  # rollouts with BatchNorm's running statistics, as SB3 (the authors' library) did
        t0 = time.time()
        obs = venv.get_observations()
        steps = 0
        planner_losses = None
        with torch.inference_mode():
            for _ in range(self.num_steps):
                if learn_executor:
                    actions = ex.act(obs)
                else:
                    actions = self.scripted_executor(venv) if self.scripted_executor else ex.actor(obs)
                obs, rewards, dones, extras = venv.step(actions)
                if learn_executor:
                    ex.process_env_step(obs, rewards, dones, extras)
                if self.logger is not None:
                    self.logger.process_env_step(rewards, dones, extras)
                self._count(extras)
                steps += 1
                if self._stop_signal is not None and self.ranks is None:  # ranks finish the rollout together
                    break
            complete = steps == self.num_steps
            if learn_executor and complete:
                ex.compute_returns(obs)
        collect = time.time() - t0
        losses = {}
        if learn_executor and complete:
            ex.train_mode()
            losses = ex.update()
        elif learn_executor:
            ex.storage.clear()  # a rollout cut short by a signal: rsl-rl's storage wants full ones
        if learn_executor and complete and self.ranks is not None:
            distributed.average_buffers([ex.actor, ex.critic])
        if learn_planner and self._planner_update_due():
            planner_losses = self._update_planner()
        learn = time.time() - t0 - collect
        self.counters["env_steps"] += steps * venv.num_envs * (self.ranks.world_size if self.ranks else 1)
        self.counters["executor_steps"] += steps
        self.counters["iteration"] += 1
        row = self._log(losses, planner_losses, collect, learn, steps)
        return row

    def _planner_update_due(self) -> bool:
        """Enough closed decisions, or a buffer about to overflow; under torchrun the ranks decide
        together (every rank's update all-reduces): when all have enough, or one is full."""
        enough = self.buffer.num_closed >= self.decisions_per_update
        full = int(self.buffer.cursor.max()) >= self.buffer_rows
        if self.ranks is None:
            return enough or full
        fewest = distributed.least(self.buffer.num_closed)  # every rank decides on the same numbers
        due = fewest >= self.decisions_per_update or distributed.any_rank(full)
        if due and fewest < 2:
            raise RuntimeError(f"the planner's update is due (a rank's decision buffer is full), but a rank closed only "
                               f"{fewest} decision(s) since the last one; raise agent.num_steps_per_env or "
                               "agent.planner.buffer_rows_per_env")
        return due

    def _update_planner(self) -> dict:
        p_cfg = self.cfg["planner"]["algorithm"]
        batch = self.buffer.batch(p_cfg.get("gamma", 0.99), p_cfg.get("lam", 0.95))
        self.buffer.restart()
        # every closed decision is trained on (decisions_per_update is the least an update waits for)
        n = batch["actions"].shape[0]
        st = RolloutStorage("rl", n, 1, batch["obs"], [OPTION_DIM], str(self.device))
        self.planner.storage = st
        st.observations[0] = batch["obs"]
        st.actions[0] = batch["actions"]
        st.values[0] = batch["values"][:, None]
        st.actions_log_prob[0] = batch["log_probs"][:, None]
        st.returns[0] = batch["returns"][:, None]
        adv = batch["advantages"][:, None]
        if not self.planner.normalize_advantage_per_mini_batch and n > 1:  # one decision has no spread
            adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        st.advantages[0] = adv
        st.distribution_params = tuple(p[None] for p in batch["params"])
        st.step = 1
        self.planner.train_mode()
        losses = self.planner.update()
        self.planner.eval_mode()
        if self.ranks is not None:
            distributed.average_buffers([self.planner.actor, self.planner.critic])
        self.counters["planner_updates"] += 1
        self.counters["decisions"] += n
        losses["decision_reward"] = float(batch["rewards"].mean())
        losses["decision_length"] = float(batch["durations"].float().mean())
        return losses

    # ------------------------------------------------------------------ statistics
    def _count(self, extras: dict) -> None:
        ep = extras["episodes"]
        if ep["ended"].any():
            self.episodes.extend(ep["success"][ep["ended"]].float().tolist())
        opt = extras["options"]
        over = opt["reached"] | opt["failed"] | opt["out_of_time"] | opt["episode_over"]
        if over.any():
            self.options.extend(opt["reached"][over].float().tolist())

    def _log(self, losses: dict, planner_losses: dict | None, collect: float, learn: float, steps: int) -> dict:
        c = self.counters
        fps = steps * self.venv.num_envs / max(collect + learn, 1e-9)
        row = dict(iteration=c["iteration"], env_steps=c["env_steps"], stage=c["stage"], steps_per_s=fps,
                   task_success=_mean(self.episodes), option_success=_mean(self.options),
                   planner_updates=c["planner_updates"])
        if planner_losses:
            row.update({f"planner_{k}": v for k, v in planner_losses.items()})
        if self.logger is not None and self.logger.writer is not None:
            w, it = self.logger.writer, c["iteration"]
            with self._quiet():  # rsl-rl's per-iteration console block goes to train.log
                self.logger.log(it=it, start_it=0, total_it=it, collect_time=collect, learn_time=learn,
                                loss_dict=losses, learning_rate=self.executor.learning_rate,
                                action_std=self._executor_std(), rnd_weight=None)
            for key in ("task_success", "option_success"):
                if row[key] is not None:
                    w.add_scalar(f"O3F/{key}", row[key], c["env_steps"])
            w.add_scalar("Perf/env_steps_per_s", fps, c["env_steps"])
            for k, v in (planner_losses or {}).items():
                w.add_scalar(f"Planner/{k}", v, c["env_steps"])
        return row

    def _executor_std(self) -> torch.Tensor:
        try:
            return self.executor.get_policy().output_std
        except AttributeError:  # a frozen, deterministic executor never sampled: no distribution yet
            return torch.full((1,), float("nan"))

    def summary(self, elapsed: float, steps: int) -> dict:
        c = self.counters
        return dict(mode=self.mode, stage=c["stage"], env_steps=c["env_steps"], iterations=c["iteration"],
                    planner_updates=c["planner_updates"], decisions=c["decisions"],
                    task_success_last_100_episodes=_mean(self.episodes), episodes_counted=len(self.episodes),
                    option_success_last_200_options=_mean(self.options), seconds=elapsed,
                    env_steps_per_s=steps / elapsed if elapsed > 0 else None, stopped_by=self._stop_signal)

    @contextlib.contextmanager
    def _quiet(self):
        path = self.log_dir / "train.log" if self.log_dir is not None else None
        with (open(path, "a") if path else contextlib.nullcontext(io.StringIO())) as f, contextlib.redirect_stdout(f):
            yield


def _model_signature(level_cfg: dict) -> dict:
    """What fixes the networks' shapes: a checkpoint only loads into the same."""
    actor, critic = level_cfg["actor"], level_cfg["critic"]
    keep = ("class_name", "hidden_dims", "activation", "encoder_cfg", "vector_latent_dim", "obs_normalization")
    return json.loads(json.dumps({"actor": {k: actor.get(k) for k in keep},
                                  "critic": {k: critic.get(k) for k in keep},
                                  "obs_groups": level_cfg["obs_groups"],
                                  "distribution": actor.get("distribution_cfg")}))


def _mean(values) -> float | None:
    return sum(values) / len(values) if len(values) else None


def _fmt(x) -> str:
    return "-" if x is None else f"{x:.2f}"
