"""O3FRunner: the two-level option policy (paper IV-E) on an ExecutorVecEnv.

The simulator steps at the executor's rate for all envs at once. After each step the envs whose
option ended get their next one from the stage's proposer (the sampler while the executor trains
alone, the planner otherwise). Both policies are rsl-rl PPO:

- executor: one transition per executor step in rsl-rl's RolloutStorage, `dones` at option ends,
  T_max cut-offs bootstrapped through `time_outs` (PPORunner's rollout);
- planner: one transition per decision in a DecisionBuffer (per-env cursors). The runner opens a
  decision when the planner proposes and closes it with the paper's planner reward when its option
  ends; semi-MDP advantages with gamma^k (smdp.py), copied into a one-step RolloutStorage of K
  decisions for rsl-rl's PPO.update.

Modes (agents/modes.py): `executor` (sampled options, only the executor learns), `distill`
(sampled options, or a trained planner's, frozen: `agent.distill.options`; the executor imitates
the scripted teacher with rsl-rl's Distillation: agents/distill.py), `planner` (frozen
deterministic executor, or the scripted one), `joint` (both learn from the same rollouts), `sequential` (the agent's `stages` in order over one step budget,
each a share of it: the authors' executor then planner; the CPU recipe's distill, then
planner).
"""

from __future__ import annotations

import contextlib
import time
from pathlib import Path

import torch
from tensordict import TensorDict

from rsl_rl.storage import RolloutStorage

from o3f_maniskill.agents import distributed
from o3f_maniskill.agents.checkpoint import (CheckpointError, check_signature, load_checkpoint, newest_checkpoint,
                                             save_checkpoint)
from o3f_maniskill.agents.distill import ExecutorDistillation, check_behavior, linear_decay, set_action_std
from o3f_maniskill.agents.models import check_dropout
from o3f_maniskill.agents.modes import distill_options, resolve_stages
from o3f_maniskill.agents.ppo_runner import PPORunner, build_ppo, model_signature, obs_shapes
from o3f_maniskill.agents.proposers import (PlannerOptions, SampledOptions, give_options, start_options,
                                            trained_rule)
from o3f_maniskill.agents.runner import _fmt, _mean
from o3f_maniskill.agents.select_head import check_select_frame
from o3f_maniskill.agents.smdp import DecisionBuffer
from o3f_maniskill.config import ENV_IDS
from o3f_maniskill.options import OPTION_DIM
from o3f_maniskill.outcome import Outcome
from o3f_maniskill.rewards import decision_reward

DAGGER_DATASET = "dagger_dataset.pt"  # the distill stage's labelled states, beside its checkpoints


class O3FRunner(PPORunner):
    """Trains the option policy; see the module docstring. `scripted_executor`: an oracle executor
    acting on the executor observations (planner mode), or the teacher (a distill stage, and PPO
    fine-tuning's behaviour term)."""

    def __init__(self, venv, cfg: dict, log_dir: str | Path | None = None, device="cpu", env_id: str = "",
                 scripted_executor=None, ranks=None, seed: int | None = None):
        """`scripted_executor`: acts instead of the learned executor (mode planner), or is the teacher
        the executor is distilled from (a distill stage) and whose labels PPO fine-tuning's behaviour
        term imitates (mode executor from a loaded executor)."""
        super().__init__(venv, cfg, log_dir, device, ranks)
        self.stages = resolve_stages(cfg, self.mode)
        self.teaches = teaches = "distill" in [name for name, _ in self.stages]
        self.behavior = check_behavior(cfg["finetune"])
        # mode executor from a loaded executor: the teacher of fine-tuning's behaviour term
        guides = scripted_executor is not None and self.mode == "executor" and max(self.behavior["behavior_weight"]) > 0
        if scripted_executor is not None and self.mode != "planner" and not (teaches or guides):
            raise ValueError(f"a scripted executor cannot learn: it needs train.mode=planner, not {self.mode!r}")
        if teaches and scripted_executor is None:
            raise ValueError("a distill stage needs the scripted teacher (agents/scripted.py) to distil from")
        p_cfg = cfg["planner"]
        for key in ("decisions_per_update", "buffer_rows_per_env"):
            if not isinstance(p_cfg[key], int) or p_cfg[key] < 1:
                raise ValueError(f"agent planner.{key}={p_cfg[key]!r}: a positive int")
        self.scripted_executor = scripted_executor if self.mode == "planner" else None
        self.decisions_per_update, self.buffer_rows = int(p_cfg["decisions_per_update"]), int(p_cfg["buffer_rows_per_env"])
        # distillation draws from its own sampler modes (the planner-like `unblock` among them), or
        # from a trained planner's options (agent.distill.options=planner)
        modes = cfg["distill"]["sampler_modes"] if teaches else None
        self.distill_proposer = distill_options(cfg) if teaches else "sampler"
        if teaches and not isinstance(cfg["distill"].get("planner_stochastic"), bool):
            raise ValueError(f"agent.distill.planner_stochastic={cfg['distill'].get('planner_stochastic')!r}; "
                             "allowed: true, false")
        self.sampled = SampledOptions.for_env(venv, venv.seed if seed is None else seed, modes=modes)
        # the envs begin with sampled options, whose observations the executor is built from; the first
        # iteration then begins the stage's own (the planner's, or the sampler's afresh)
        exec_obs = start_options(venv, self.sampled)
        self.executor = self.build_executor(exec_obs)
        self.distill, self._distill_dropout, self.behavior_loss = None, 0.0, None
        if teaches or guides:
            d_cfg = cfg["distill"]
            self._distill_dropout = check_dropout(d_cfg.get("latent_dropout", 0.0), "agent.distill.latent_dropout")
            if teaches:
                set_action_std(self.executor.actor, float(d_cfg["student_std"]))
            # Distillation's own rollout storage holds what the student acts on while it distils; the
            # behaviour term alone reads PPO's (one step then, unused)
            self.distill = ExecutorDistillation(self.executor.actor, scripted_executor, exec_obs, venv.num_envs,
                                                venv.num_actions, self.num_steps if teaches else 1, d_cfg, device,
                                                seed=venv.seed if seed is None else seed, multi_gpu=self.multi_gpu)
            if self.mode == "distill":
                self.executor.storage = None  # PPO's rollout storage goes unused: Distillation has its own
        p_obs = venv.planner_observations()
        one = p_obs[torch.zeros(self.decisions_per_update, dtype=torch.long, device=p_obs.device)]
        self.planner = build_ppo(one, self.decisions_per_update, OPTION_DIM, p_cfg, 1, device, self.multi_gpu)
        check_select_frame(self.planner.actor, venv)
        # the planner's options, under the scripted rules agent.planner.no_repeat / skip_reached (ours) ask for
        self.planned = PlannerOptions.for_env(self.planner.actor, venv, no_repeat=trained_rule(p_cfg, "no_repeat"),
                                              skip_reached=trained_rule(p_cfg, "skip_reached"))
        self.proposer = None  # the stage's, from the first iteration on: sampled or planned
        planner_env = self._planner_env(env_id or venv.env.env_id)
        # the planner stage's scenes and option ends, also for a distill stage whose options the planner
        # proposes (the MDP the planner asks in); every other stage: the env's own, training tolerances
        planned = {"planner"} | ({"distill"} if self.distill_proposer == "planner" else set())
        self.stage_envs = {name: planner_env if name in planned else ({}, False) for name, _ in self.stages}
        self._env_setting = None  # the stage env setting the venv has now (None: its own, as built)
        self.stage_span, self._progress_at_start = (0, 1), 0.0  # the current stage's env steps (set by _stage)
        # Rows beyond buffer_rows_per_env absorb one rollout's decisions (at most one per step) before
        # the update at the end of the iteration empties it. Only where the planner learns: on the GPU
        # (thousands of envs, 1 cm voxels) it is large.
        param_shapes = [tuple(p.shape[1:]) for p in self._planner_params(p_obs[:1])]
        self.buffer = (DecisionBuffer(p_obs, OPTION_DIM, param_shapes, self.buffer_rows + self.num_steps + 1, device)
                       if self.mode not in ("executor", "distill") else None)
        self.recording = False  # decisions go into the buffer (the planner learns this iteration)
        self.reward_cfg = venv.cfg["rewards"]["planner"]
        self.signature = dict(env_id=env_id, num_actions=venv.num_actions, option_dim=OPTION_DIM,
                              executor_obs=obs_shapes(exec_obs, cfg["executor"]),
                              planner_obs=obs_shapes(p_obs, p_cfg), executor_model=model_signature(cfg["executor"]),
                              planner_model=model_signature(p_cfg))
        self.counters.update(planner_updates=0, decisions=0, executor_steps=0,
                             stage=self.stages[0][0])
        if ranks is not None:  # every rank starts from rank 0's weights
            for alg in (self.executor, self.planner):
                alg.broadcast_parameters()

    # ------------------------------------------------------------------ options
    def _use_proposer(self, proposer) -> TensorDict:
        """Switch the stage's proposer: every env begins a fresh option from it."""
        if self.proposer is not proposer:
            self.proposer = proposer
            obs = start_options(self.venv, proposer)
            if self.distilling:
                self.distill.draw(torch.ones_like(self.distill.teacher_drives), self.stage_progress())
            return obs
        return self.venv.get_observations()

    def after_step(self, obs: TensorDict, extras: dict) -> TensorDict:
        """Close the ended decisions with the planner's reward; the ended options' envs get new ones."""
        outcome: Outcome = extras["outcome"]
        over = outcome.option_over
        if not over.any():
            return obs
        if self.recording:
            envs = over.nonzero().flatten()
            self.buffer.close(envs, decision_reward(self.reward_cfg, outcome), outcome.option_length,
                              outcome.episode_over)
        if self.distilling:
            self.distill.record(outcome)
        obs = give_options(self.venv, self.proposer, over, outcome.episode_over)
        if self.distilling:
            self.distill.draw(over, self.stage_progress())
        if self.proposer is self.sampled:
            extras["log"].update(self.sampled.log(over))
        elif self.recording:
            self._open_decisions()
        return obs

    @torch.inference_mode()
    def _open_decisions(self) -> None:
        """Record the planner's last proposal in the DecisionBuffer, with its value and log-prob."""
        envs, p_obs, raw = self.planned.last
        actor = self.planner.actor
        self.buffer.open(envs, p_obs, raw, self.planner.critic(p_obs).squeeze(-1), actor.get_output_log_prob(raw),
                         actor.output_distribution_params)

    def _planner_params(self, p_obs: TensorDict):
        with torch.inference_mode():
            self.planner.actor(p_obs, stochastic_output=True)
            return self.planner.actor.output_distribution_params

    # ------------------------------------------------------------------ one iteration
    def _stage(self, total_steps: int) -> tuple[bool, bool]:
        """(executor learns, planner learns) now; sets the counters' stage: the first of the run's
        stages whose share of `total_steps` is not used up (the last one after that). PPO fine-tuning
        right after a distill stage starts with the critic's warm-up (`updating`)."""
        end, stage = 0.0, None
        for name, share in self.stages:
            start, end = end, end + share * total_steps
            if self.counters["env_steps"] < int(round(end)):
                stage = name
                break
        if stage is None:  # past the budget: the last stage goes on
            stage = self.stages[-1][0]
        self.stage_span = (int(round(start)), int(round(end)))
        self._progress_at_start = self.stage_progress()
        if self.counters["stage"] == "distill" and stage in ("executor", "joint"):
            self.begin_fine_tuning()
        self.counters["stage"] = stage  # also after resuming a checkpoint saved in another mode
        if stage == "executor" and self.counters.get("fine_tuning"):
            self._fine_tuning_settings()  # again after a resume: PPO's checkpoint does not hold them
        return stage in ("executor", "joint", "distill"), stage in ("planner", "joint")

    def _planner_env(self, env_id: str) -> tuple[dict, bool]:
        """(gym reset options, deployment option ends?) of the planner stage's episodes, from the
        planner's `train_scenes` and `option_ends` (not `joint`'s: the executor learns there too, so
        its training MDP stays), checked."""
        p_cfg = self.cfg["planner"]
        scenes, ends = p_cfg.get("train_scenes") or {}, p_cfg.get("option_ends", "train")
        if ends not in ("train", "deploy"):
            raise ValueError(f"agent planner.option_ends={ends!r}; allowed: train, deploy")
        if not isinstance(scenes, dict) or not all(isinstance(v, dict) for v in scenes.values()):
            raise ValueError(f"agent planner.train_scenes={scenes!r}: a mapping of env id to gym reset options, "
                             "e.g. {O3FGrasp-v0: {level: easy}}; null for the envs' own scenes")
        unknown = sorted(set(scenes) - set(ENV_IDS))
        if unknown:
            raise ValueError(f"agent planner.train_scenes names {unknown}; env ids are {', '.join(ENV_IDS)}")
        return dict(scenes.get(env_id, {})), ends == "deploy"

    def _use_stage_env(self) -> None:
        """The current stage's scenes and option ends on the venv (from the first iteration on, and at
        each stage switch); where the scenes change, every env starts a new one at once, so the stage
        learns only on its own, and the switch is printed."""
        setting = self.stage_envs[self.counters["stage"]]
        if setting == self._env_setting:
            return
        first = self._env_setting is None
        self._env_setting = setting
        if self.venv.train_on(*setting):
            self.venv.reset()
            self.proposer = None  # every env begins a fresh option from the stage's proposer
        if not (first and setting == ({}, False)):
            scenes, deploy = setting
            print(f"[o3f] stage {self.counters['stage']}: episodes {scenes or 'as the env is configured'}, "
                  f"options end at the {'deployment' if deploy else 'training'} tolerance ({self.venv.tolerance} m, "
                  f"others displaced > {self.venv.displaced} m)", flush=True)

    def begin_fine_tuning(self) -> None:
        """PPO takes over a trained (distilled) executor: the critic warms up first, and PPO runs with
        `agent.finetune`'s entropy bonus and learning rate from here on."""
        self.counters["critic_warmup_left"] = int(self.cfg["finetune"]["critic_warmup_iterations"])
        self.counters["fine_tuning"] = True
        self._fine_tuning_settings()

    def _fine_tuning_settings(self) -> None:
        ft, ppo = self.cfg["finetune"], self.executor
        ppo.entropy_coef = float(ft["entropy_coef"])
        ppo.learning_rate = float(ft["learning_rate"])
        for group in ppo.optimizer.param_groups:
            group["lr"] = ppo.learning_rate

    def _executor_dropout(self) -> None:
        """The executor actor's voxel-latent dropout: `agent.distill.latent_dropout` while it imitates
        the teacher (a student of few scenes leans less on any one), none in every other stage: PPO's
        ratios need the policy it updates to be the one that acted (rollouts run in eval mode)."""
        drop = getattr(self.executor.actor, "latent_dropout", None)
        if isinstance(drop, torch.nn.Dropout):
            drop.p = self._distill_dropout if self.distilling else 0.0

    def stage_progress(self) -> float:
        """How far (0..1) the env steps are through the current stage."""
        start, end = self.stage_span
        return min(max((self.counters["env_steps"] - start) / max(end - start, 1), 0.0), 1.0)

    @property
    def distilling(self) -> bool:
        """The executor imitates the teacher now (the distill stage)."""
        return self.distill is not None and self.counters["stage"] == "distill"

    def iteration(self, total_steps: int) -> dict:
        learn_executor, learn_planner = self._stage(total_steps)
        self._use_stage_env()
        self._executor_dropout()
        stage = self.counters["stage"]
        proposer = self.sampled if stage == "executor" or (stage == "distill" and self.distill_proposer == "sampler") \
            else self.planned
        if proposer is self.planned and stage == "distill" and not self._planner_trained(self.counters):
            raise ValueError("agent.distill.options=planner: this run's planner never trained and none was loaded "
                             "(train.planner_checkpoint); a random planner would propose the distill stage's options")
        # before the switch: its first decisions count too. A planner proposing distill options samples
        # them as in its own training, or acts as deployed (agent.distill.planner_stochastic)
        self.planned.stochastic = learn_planner or (stage == "distill" and bool(self.cfg["distill"]["planner_stochastic"]))
        self.recording = learn_planner
        first = self.proposer is not proposer
        self.planner.eval_mode()  # before it proposes: BatchNorm's running statistics stay as trained
        self._use_proposer(proposer)
        # the fresh options of a switch are decisions too; a distill stage under the planner flows into a
        # planner stage without one (the same proposer and scenes): its running options are not recorded
        if first and self.recording:
            self._open_decisions()
        t0 = time.time()
        steps, losses, collect = self.rollout(learn_executor)
        if self.behavior_loss is not None:  # fine-tuning's behaviour term, after PPO's update (updating())
            losses["behavior"], self.behavior_loss = self.behavior_loss, None
        planner_losses = self._update_planner() if learn_planner and self._planner_update_due() else None
        learn = time.time() - t0 - collect
        self.count_steps(steps)
        self.counters["executor_steps"] += steps
        c = self.counters
        row = dict(iteration=c["iteration"], env_steps=c["env_steps"], stage=c["stage"],
                   steps_per_s=steps * self.venv.num_envs / max(collect + learn, 1e-9),
                   task_success=_mean(self.episodes), option_success=_mean(self.options),
                   planner_updates=c["planner_updates"])
        row.update({f"executor_{k}": float(v) for k, v in losses.items()})
        if self.distilling:
            row.update(student_option_success=_mean(self.distill.student_options),
                       teacher_option_success=_mean(self.distill.teacher_options),
                       teacher_share=self.distill.share(self._progress_at_start))  # this iteration's
        elif (weight := self.behavior_weight()) > 0:
            row.update(behavior_weight=weight)
        row.update({f"planner_{k}": v for k, v in (planner_losses or {}).items()})
        self.log_iteration(row, losses, collect, learn)
        if self.writer is not None:
            for k, v in (planner_losses or {}).items():
                self.writer.add_scalar(f"Planner/{k}", v, c["env_steps"])
            for k in ("student_option_success", "teacher_option_success", "teacher_share"):
                if row.get(k) is not None:
                    self.writer.add_scalar(f"Distill/{k}", row[k], c["env_steps"])
            if "behavior_weight" in row:
                self.writer.add_scalar("Finetune/behavior_weight", row["behavior_weight"], c["env_steps"])
        return row

    def behavior_weight(self) -> float:
        """PPO fine-tuning's behaviour term now (agents/distill.py): `finetune.behavior_weight` decaying
        over the stage; 0 where PPO does not fine-tune a loaded (or just distilled) executor, or no
        teacher is there."""
        if self.distill is None or not self.counters.get("fine_tuning") or self.counters["stage"] not in ("executor", "joint"):
            return 0.0
        return linear_decay(self.behavior["behavior_weight"], self.behavior["behavior_until"], self._progress_at_start)

    def updated_modules(self) -> list[torch.nn.Module]:
        return super().updated_modules() + [self.planner.actor, self.planner.critic]

    @contextlib.contextmanager
    def updating(self):
        """PPO fine-tuning a loaded executor: for its first `finetune.critic_warmup_iterations`
        updates only the critic learns (the actor's parameters frozen), so that an untrained
        critic's advantages cannot wreck the policy it was loaded with. After each later update the
        behaviour term's imitation steps follow (the teacher labels the warm-up's rollouts too, but
        they earn no steps: the actor is held then)."""
        warm = self.counters.get("critic_warmup_left", 0) > 0  # absent: no loaded executor to protect
        actor = self.executor.actor
        wanted = [p.requires_grad for p in actor.parameters()]
        weight = self.behavior_weight()
        if weight > 0:
            self.distill.label(self.executor.storage.observations.flatten(0, 1), owed=not warm)
        if warm:
            for p in actor.parameters():
                p.requires_grad_(False)
            actor.eval()  # BatchNorm statistics and the observation normaliser stay as loaded too
        try:
            yield
            if weight > 0 and not warm:
                self.behavior_loss = self.distill.rehearse(weight)
        finally:
            for p, w in zip(actor.parameters(), wanted):
                p.requires_grad_(w)
            if warm:
                actor.train()
                self.counters["critic_warmup_left"] -= 1

    @property
    def learner(self):
        return self.distill.alg if self.distilling else self.executor

    def act(self, obs: TensorDict, learn: bool) -> torch.Tensor:
        if self.scripted_executor is not None:
            return self.scripted_executor(obs)
        if self.distilling and learn:
            return self.distill.act(obs)
        return super().act(obs, learn)

    # ------------------------------------------------------------------ the planner's update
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
        with self.updates():
            losses = self.planner.update()
        self.planner.eval_mode()
        if self.ranks is not None:
            distributed.average_buffers([self.planner.actor, self.planner.critic])
        self.counters["planner_updates"] += 1
        self.counters["decisions"] += n
        losses["decision_reward"] = float(batch["rewards"].mean())
        losses["decision_length"] = float(batch["durations"].float().mean())
        return losses

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict:
        state = dict(executor=self.executor.save(), planner=self.planner.save())
        if self.distill is not None:  # the student is the executor's actor; its optimiser is Distillation's
            state["distill"] = dict(optimizer_state_dict=self.distill.alg.optimizer.state_dict())
        return state

    def load_state_dict(self, state: dict, path: Path, policies=("executor", "planner"), optimizer: bool = True) -> None:
        for name in policies:
            saved = state[name]
            # a shipped policy (scripts/export_pretrained.py) has no optimiser state: a fresh one then
            what = dict(actor=True, critic=True, optimizer=optimizer and "optimizer_state_dict" in saved, iteration=False)
            (self.executor if name == "executor" else self.planner).load(saved, what, strict=True)
        if self.distill is not None and "distill" in state and "executor" in policies and optimizer:
            self.distill.alg.optimizer.load_state_dict(state["distill"]["optimizer_state_dict"])

    def save(self, path: str | Path | None = None) -> Path:
        saved = super().save(path)
        dataset = saved.parent / DAGGER_DATASET
        if self.distilling or self.behavior_weight() > 0:  # DAgger's dataset beside it (one file, replaced each time): a resume keeps it
            save_checkpoint(dataset, dict(kind="dagger-dataset", dataset=self.distill.alg.dataset_state()))
        elif self.distill is not None:
            dataset.unlink(missing_ok=True)  # no more imitation: hundreds of MB nobody reads again
        return saved

    def load(self, path: str | Path, counters: bool = True) -> dict:
        state = super().load(path, counters)
        dataset = Path(path).parent / DAGGER_DATASET
        if self.distill is not None and counters and dataset.is_file():  # also if a larger budget returns to distill
            self.distill.alg.load_dataset_state(load_checkpoint(dataset, self.device)["dataset"])
        return state

    def load_executor(self, path: str | Path) -> dict:
        """Only the executor of checkpoint `path`, e.g. one trained on another task: the executor is
        universal (paper V) as long as its observations and actions match; a planner belongs to its task.
        A run folder stands for its newest checkpoint."""
        path = _checkpoint_file(path, "train.executor_checkpoint")
        state = load_checkpoint(path, self.device)
        check_signature(path, self.comparable(state["signature"]), self.signature,
                        ["num_actions", "option_dim", "executor_obs", "executor_model"])
        # a student starting from it distils with this run's optimiser and action std, not the file's
        self.load_state_dict(state, Path(path), policies=("executor",), optimizer=not self.teaches)
        if self.teaches:
            set_action_std(self.executor.actor, float(self.cfg["distill"]["student_std"]))
        if self.mode == "executor":  # PPO fine-tunes it: the critic warms up first
            self.begin_fine_tuning()
        return state

    def load_planner(self, path: str | Path) -> dict:
        """Only the planner's networks of checkpoint `path` (a run folder: its newest), to train on
        from: e.g. a trained planner over a new executor. A planner belongs to its task: the env id,
        its observations and its model must match this run's, and it must have trained. Its
        optimiser starts afresh at this run's learning rate (the file's moments and adapted rate
        belong to another run, over another executor)."""
        path = _checkpoint_file(path, "train.planner_checkpoint")
        state = load_checkpoint(path, self.device)
        check_signature(path, self.comparable(state["signature"]), self.signature,
                        ["env_id", "option_dim", "planner_obs", "planner_model"])
        if not self._planner_trained(state.get("counters", {})):
            raise CheckpointError(f"train.planner_checkpoint={str(path)!r}: its planner never trained (no planner "
                                  "updates: an executor's run?)")
        self.load_state_dict(state, Path(path), policies=("planner",), optimizer=False)
        # a planner trained elsewhere: a distill run's checkpoints say so, to propose again on resume
        self.counters["planner_from"] = str(path)
        return state

    @staticmethod
    def _planner_trained(counters: dict) -> bool:
        """The planner of these counters' run trained, here or in the run it was loaded from."""
        return bool(counters.get("planner_updates") or counters.get("planner_from"))

    def summary_fields(self, elapsed: float, steps: int) -> dict:
        c = self.counters
        extra = {}
        if self.distill is not None:
            extra = dict(student_option_success_last_200=_mean(self.distill.student_options),
                         teacher_option_success_last_200=_mean(self.distill.teacher_options))
        return dict(planner_updates=c["planner_updates"], decisions=c["decisions"],
                    option_success_last_200_options=_mean(self.options), **extra,
                    **super().summary_fields(elapsed, steps))

    def postfix(self, row: dict) -> dict:
        if self.distilling:
            return dict(stage="distill", student=_fmt(row.get("student_option_success")),
                        teacher=_fmt(row.get("teacher_option_success")), share=_fmt(row.get("teacher_share")))
        return dict(stage=self.counters["stage"], task=_fmt(row.get("task_success")),
                    option=_fmt(row.get("option_success")))


def _checkpoint_file(path: str | Path, key: str) -> Path:
    """`path`, or for a run folder its newest model_<i>.pt (`key`: the setting that named it)."""
    if not Path(path).is_dir():
        return Path(path)
    newest = newest_checkpoint(path)
    if newest is None:
        raise CheckpointError(f"{key}={str(path)!r}: a folder without any model_<i>.pt")
    return newest
