"""One batched torch interface over ManiSkill's two simulation backends, and the executor-level
rsl-rl VecEnv on top of it.

- physx_cuda: one ManiSkill env with num_envs sub-scenes, tensors on the GPU, partial resets.
- physx_cpu: gymnasium AsyncVectorEnv workers, one env each, numpy through the pipes, batched
  into torch here.

Both give the same thing: the task's O3F observation dict (`ClutterTableEnv.o3f_observation`,
batched tensors), auto-reset of finished envs inside `step` with the true final observation of
the step returned beside the post-reset one. Env i is seeded with seed + i on both backends.
`plan_episodes` fixes the seed and reset options of each env's next episodes instead (eval.py's
test set: the same episodes whatever the number of envs).
"""

from __future__ import annotations

import json
import signal
from dataclasses import dataclass
from functools import partial

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDict

from rsl_rl.env import VecEnv

import o3f_maniskill  # noqa: F401  (registers the env IDs)
from o3f_maniskill.config import ENV_IDS, load_o3f_config
from o3f_maniskill.options import Option, OptionSpace, others_displaced, terminated
from o3f_maniskill.physx_watch import PhysxOverflowWatch
from o3f_maniskill.rewards import distances, executor_reward, executor_reward_authors
from o3f_maniskill.sampling import OptionSampler
from o3f_maniskill.states import StateBuilder

BACKENDS = ("auto", "gpu", "cpu")
_BOOL_KEYS = ("object_active",)


class SceneObservation(gym.Wrapper):
    """Observations become the task's O3F observation dict (batched torch tensors)."""

    def reset(self, **kwargs):
        _, info = self.env.reset(**kwargs)
        return self.env.unwrapped.o3f_observation(info), info

    def step(self, action):
        _, reward, terminated_, truncated, info = self.env.step(action)
        return self.env.unwrapped.o3f_observation(info), reward, terminated_, truncated, info

    def o3f_static(self) -> dict:
        """What never changes during a run: joint limits, robot link names, the task's config."""
        u = self.env.unwrapped
        return dict(joint_limits=u.o3f_joint_limits().cpu().numpy(), link_names=list(u.link_names),
                    task_cfg=u.cfg, action_dim=int(u.single_action_space.shape[0]),
                    max_episode_steps=int(self.env.spec.max_episode_steps or 0))


def _to_numpy_unbatched(d: dict) -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, torch.Tensor):
            v = v.cpu().numpy()[0]
            out[k] = v.astype(np.uint8) if v.dtype == np.bool_ else v
    return out


class _CPUWorker(gym.Wrapper):
    """Inside an AsyncVectorEnv worker: numpy, unbatched, and its own auto-reset, so that every
    step returns the post-reset observation and, in info, the step's true final one."""

    next_episode = None  # (seed, reset options) every later reset uses instead of its arguments (plan_episodes)
    removal = None  # (N,) bool: slots `apply_removal` takes out of the scene (BatchedEnv.remove_objects)

    def __init__(self, env):
        super().__init__(SceneObservation(env))
        sample, _ = self.env.reset(seed=0)
        sample = _to_numpy_unbatched(sample)
        self.observation_space = gym.spaces.Dict(
            {k: gym.spaces.Box(-np.inf, np.inf, v.shape, v.dtype) if v.dtype.kind == "f"
             else gym.spaces.Box(np.iinfo(v.dtype).min, np.iinfo(v.dtype).max, v.shape, v.dtype)
             for k, v in sample.items()})
        self.action_space = self.env.unwrapped.single_action_space

    def reset(self, seed=None, options=None):
        if self.next_episode is not None:
            seed, options = self.next_episode[0], dict(self.next_episode[1])
        obs, info = self.env.reset(seed=seed, options=options)
        return _to_numpy_unbatched(obs), _to_numpy_unbatched(info)

    def apply_removal(self):
        if self.removal is not None:
            self.env.unwrapped.remove_objects(torch.as_tensor(np.asarray(self.removal))[None])
            self.removal = None

    def step(self, action):
        obs, reward, term, trunc, info = self.env.step(torch.as_tensor(action)[None])
        final = _to_numpy_unbatched(obs)
        term, trunc = bool(term[0]), bool(trunc[0])
        out = final
        if term or trunc:
            out, _ = self.reset()
        info = dict(_to_numpy_unbatched(info), o3f_final_obs=final)  # not "final_obs": gymnasium special-cases that key
        return out, float(reward[0]), term, trunc, info


def _make_cpu_worker(env_id: str, kwargs: dict, wrap=None) -> _CPUWorker:
    # Ctrl-C reaches the whole process group: the main process saves a checkpoint and closes the
    # workers, so they must not die of it first
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    env = gym.make(env_id, num_envs=1, sim_backend="physx_cpu", **kwargs)
    return _CPUWorker(wrap(env) if wrap is not None else env)


def _to_torch(d: dict, device) -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict) or (isinstance(v, np.ndarray) and v.dtype == object) or k.startswith("_"):
            continue
        t = torch.as_tensor(np.asarray(v), device=device)
        out[k] = t.bool() if k in _BOOL_KEYS else t
    return out


class BatchedEnv:
    """num_envs O3F task envs as one batched torch env (see module docstring). `wrap`, if given, is
    applied to each ManiSkill env (gym.make's result) first, e.g. a video recorder; on CPU workers
    it must be picklable (a module-level function or a functools.partial of one)."""

    def __init__(self, env_id: str, num_envs: int, backend: str = "auto", device=None, wrap=None,
                 in_process: bool = False, **env_kwargs):
        if env_id not in ENV_IDS:
            raise ValueError(f"unknown env id {env_id!r}; known: {', '.join(ENV_IDS)}")
        if backend not in BACKENDS:
            raise ValueError(f"backend={backend!r}; allowed: {BACKENDS}")
        if not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs={num_envs!r} must be a positive int")
        if backend == "auto":
            backend = "gpu" if torch.cuda.is_available() else "cpu"
        if backend == "gpu" and not torch.cuda.is_available():
            raise ValueError("backend='gpu' needs CUDA, which torch does not see; use backend='cpu'")
        env_kwargs.setdefault("obs_mode", "state")
        env_kwargs.setdefault("render_backend", "none")
        if in_process and backend == "cpu" and num_envs != 1:
            raise ValueError(f"in_process=True on physx_cpu runs one env in this process, not num_envs={num_envs}")
        self.env_id, self.num_envs, self.backend = env_id, num_envs, backend
        # one ManiSkill env in this process (physx_cuda's sub-scenes, or one physx_cpu scene: benchmarks),
        # or one worker process per env (physx_cpu)
        self.workers = backend == "cpu" and not in_process
        if not self.workers:
            self.device = torch.device(device or ("cuda" if backend == "gpu" else "cpu"))
            sim = "physx_cpu"
            if backend == "gpu":  # on the policy's GPU (a torchrun rank's own, cuda:<local rank>)
                sim = "physx_cuda" if self.device.index is None else f"physx_cuda:{self.device.index}"
            env = gym.make(env_id, num_envs=num_envs, sim_backend=sim, **env_kwargs)
            # GPU PhysX reports full contact buffers only on stderr: watched, raised after the step
            self._overflow = PhysxOverflowWatch.acquire() if backend == "gpu" else None
            self._env = SceneObservation(wrap(env) if wrap is not None else env)
            static = self._env.o3f_static()
        else:
            self._overflow = None
            self.device = torch.device(device or "cpu")
            self._env = gym.vector.AsyncVectorEnv([partial(_make_cpu_worker, env_id, env_kwargs, wrap)] * num_envs,
                                                  shared_memory=False,
                                                  autoreset_mode=gym.vector.AutoresetMode.DISABLED,
                                                  context="spawn")  # fork after torch/SAPIEN init deadlocks
            static = self._env.call("o3f_static")[0]
        self.task_cfg = static["task_cfg"]
        self.joint_limits = torch.as_tensor(static["joint_limits"], device=self.device)
        self.link_names = static["link_names"]
        self.action_dim = static["action_dim"]
        self.max_episode_steps = static["max_episode_steps"]
        self._last_obs: dict | None = None
        self._plan: list | None = None

    def plan_episodes(self, plan: list[tuple[int, dict]] | None) -> None:
        """From now on every reset of env i (auto-resets included) starts the episode plan[i] =
        (seed, reset options), e.g. (2**31 + 7, {"level": "hard"}), until planned again; None:
        back to seed + i and unseeded auto-resets."""
        if plan is not None:
            if len(plan) != self.num_envs:
                raise ValueError(f"plan_episodes: {len(plan)} entries for {self.num_envs} envs; give one per env")
            for entry in plan:
                if not (isinstance(entry, tuple) and len(entry) == 2 and isinstance(entry[0], int)
                        and isinstance(entry[1], dict)):
                    raise ValueError(f"plan_episodes: entry {entry!r} must be a (seed: int, reset options: dict) tuple")
            plan = [(int(s), dict(o)) for s, o in plan]
            self._plan_keys = [json.dumps(o, sort_keys=True) for _, o in plan]  # reset groups (GPU)
        self._plan = plan
        if self.workers:
            self._env.set_attr("next_episode", plan if plan is not None else [None] * self.num_envs)

    def set_wrapper_attr(self, name: str, values: list) -> None:
        """Set `name` on the wrapper that has it (e.g. a recorder's overlay) to the list of its envs'
        values: one list of all on the GPU, a list of one in each CPU worker."""
        if len(values) != self.num_envs:
            raise ValueError(f"set_wrapper_attr({name!r}): {len(values)} values for {self.num_envs} envs")
        if self.workers:
            self._env.set_attr(name, [[v] for v in values])
        else:
            self._env.env.set_wrapper_attr(name, list(values))

    def remove_objects(self, mask: torch.Tensor) -> None:
        """Park the slots in `mask` (B, N) and mark them inactive (the task's `remove_objects`); the
        observations show it from the next step on."""
        if not self.workers:
            self._env.unwrapped.remove_objects(mask.to(self.device))
        else:
            self._env.set_attr("removal", list(mask.bool().cpu().numpy()))
            self._env.call("apply_removal")

    def _in_process_reset(self, env_idx: torch.Tensor | None, seeds: list | None) -> dict:
        if self._plan is None:
            options = {} if env_idx is None else dict(env_idx=env_idx)
            return self._env.reset(seed=seeds, options=options)[0]
        # One reset per distinct options; ManiSkill takes a seed per env, also for the envs left alone
        # (their RNGs are re-seeded, and drawn from again only at their own next, planned, reset).
        ids = range(self.num_envs) if env_idx is None else env_idx.tolist()
        groups: dict[str, list[int]] = {}
        for i in ids:
            groups.setdefault(self._plan_keys[i], []).append(i)
        all_seeds = [s for s, _ in self._plan]
        if self._last_obs is None:  # ManiSkill's first reset builds the scene: it must cover all envs
            self._env.reset(seed=all_seeds)
        for key, group in groups.items():
            obs, _ = self._env.reset(seed=all_seeds, options=dict(json.loads(key), env_idx=torch.tensor(
                group, device=self.device)))
        return obs

    def reset(self, seed: int | None = None, mask: torch.Tensor | None = None) -> dict:
        """Reset all envs (env i seeded with seed + i, or as planned) or only those in `mask`; returns all obs."""
        seeds = None if seed is None else [seed + i for i in range(self.num_envs)]
        if mask is None:
            if not self.workers:
                obs = self._in_process_reset(None, seeds)
            else:
                obs, _ = self._env.reset(seed=seeds)
                obs = _to_torch(obs, self.device)
        else:
            mask = mask.to(self.device)
            if not mask.any():
                return self._last_obs
            if not self.workers:
                obs = self._in_process_reset(mask.nonzero().flatten(), None)
            else:
                fresh, _ = self._env.reset(options=dict(reset_mask=mask.cpu().numpy()))
                fresh = _to_torch(fresh, self.device)
                obs = {k: torch.where(_expand(mask, v), fresh[k], v) for k, v in self._last_obs.items()}
        self._last_obs = obs
        return obs

    def step(self, actions: torch.Tensor):
        """-> obs (post-reset for finished envs), reward, terminated, truncated, info, final_obs."""
        if not self.workers:
            final, reward, term, trunc, info = self._env.step(actions)
            if self._overflow is not None:
                self._overflow.check()
            done = term | trunc
            obs = self._in_process_reset(done.nonzero().flatten(), None) if done.any() else final
        else:
            obs, reward, term, trunc, info = self._env.step(actions.cpu().numpy())
            final = _to_torch(info["o3f_final_obs"], self.device)
            obs, info = _to_torch(obs, self.device), _to_torch(info, self.device)
            reward, term, trunc = (torch.as_tensor(x, device=self.device) for x in (reward, term, trunc))
        self._last_obs = obs
        return obs, reward.float(), term.bool(), trunc.bool(), info, final

    def close(self):
        self._env.close()
        if self._overflow is not None:
            PhysxOverflowWatch.release()
            self._overflow = None


def _expand(mask: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    return mask.view(-1, *([1] * (like.ndim - 1)))


class WithoutOptions:
    """What eval.py asks of an env without options (flat PPO's, VPG's): no option source to restart,
    and the current O3F observation dict as `scene_obs`."""

    _obs: dict

    def restart(self, source=None) -> None:
        """Nothing to restart: there are no options."""

    @property
    def scene_obs(self) -> dict:
        return self._obs


def make_vec_env(env_id: str, num_envs: int, backend: str = "auto", device=None, wrap=None, in_process: bool = False,
                 **env_kwargs) -> BatchedEnv:
    """num_envs envs of env_id on physx_cuda (one process) or physx_cpu (one worker process each;
    in_process=True: one env in this process)."""
    return BatchedEnv(env_id, num_envs, backend, device, wrap, in_process, **env_kwargs)


@dataclass
class _OptionState:
    option: Option
    start_centers: torch.Tensor  # (B, N, 3) object centres when the option began
    prev_dist: tuple  # (hand, obj) distances after the last step
    first_grasp_done: torch.Tensor  # (B,) bool, for the authors' reward
    start_progress: torch.Tensor  # (B,) the task's progress when the option began


class SampledOptions:
    """Where the executor's options come from in executor training: the sampler (sampling.py), a
    chain of `options_per_episode` options per episode (the authors' scheme), then a reset."""

    def __init__(self, sampler: OptionSampler, options_per_episode: int):
        self.sampler, self.options_per_episode = sampler, int(options_per_episode)

    def next_options(self, venv: "ExecutorVecEnv", obs: dict, mask: torch.Tensor, new_episode: torch.Tensor,
                     outcome: dict | None, current: Option | None) -> Option:
        if current is not None and not mask.any():  # most steps of a few CPU envs: every option runs on
            return current
        self.sampler.new_episodes(new_episode)
        return self.sampler.sample(obs, mask, current=current)


class ExecutorVecEnv(VecEnv):
    """The executor's MDP (paper IV-D) as an rsl-rl VecEnv: executor observations and rewards,
    `dones` at option and episode ends, `time_outs` where an option hit T_max (or the episode its
    limit) so PPO bootstraps them; `log` holds option and episode statistics.

    Options come from `source`: `SampledOptions` (the default, executor training) or the runner's
    planner (agents/runner.py). Every step, the envs whose option ended (beta, failure, T_max,
    episode end) get their next option from the source in that same step; the others keep theirs.
    A source has `options_per_episode` (episodes reset after that many options: a chain of sampled
    options, or the planner's decision limit) and answers `next_options(venv, obs, mask,
    new_episode, outcome, current)`; `outcome` says how each ended option went.
    """

    def __init__(self, env: BatchedEnv, o3f_cfg: dict | None = None, seed: int = 0, deploy: bool = False,
                 source=None):
        self.env = env
        # presets (DESIGN.md "Hardware"): 2 cm voxels on CPU workers, the paper's 1 cm on the GPU
        self.cfg = o3f_cfg or load_o3f_config("cpu" if env.backend == "cpu" else "default")
        task = env.task_cfg
        self.num_envs, self.num_actions, self.device = env.num_envs, env.action_dim, env.device
        self.max_episode_length = int(task["option_steps"])  # T_max (paper VI-A)
        self.max_options = int(task["max_options"])  # planner decisions per episode (paper VI-A)
        self.episode_length_buf = torch.zeros(self.num_envs, dtype=torch.long, device=self.device)
        self.options_in_episode = torch.zeros(self.num_envs, dtype=torch.long, device=self.device)
        self.episode_steps = torch.zeros(self.num_envs, dtype=torch.long, device=self.device)
        opt = self.cfg["options"]
        self.tolerance = opt["tolerance_deploy" if deploy else "tolerance_train"]
        self.displaced = opt["displaced_deploy" if deploy else "displaced_train"]
        self.space = OptionSpace.above_table(task["table_center"], task["table_size"], self.cfg["oet"]["height"],
                                             opt["workspace_margin"], device=self.device)
        self.states = StateBuilder.from_config(self.cfg, task, env.joint_limits, env.link_names, self.device)
        self.sampler = OptionSampler(self.cfg["sampler"], self.space, self.num_envs, self.device, seed)
        self.source = source or SampledOptions(self.sampler, self.cfg["sampler"]["options_per_episode"])
        self.reward_cfg = self.cfg["rewards"]
        # r_task (paper IV-C) is the task's progress at the option's end (grasping: the target is
        # grasped) or, for tasks that say `task_reward: change`, its change over the option (collecting)
        if task.get("task_reward", "level") not in ("level", "change"):
            raise ValueError(f"{env.env_id}: task_reward={task['task_reward']!r}; allowed: level, change")
        self.progress_change = task.get("task_reward", "level") == "change"
        self.seed = seed
        self._obs = env.reset(seed=seed)
        self._state = None
        self.restart()

    def reset(self) -> TensorDict:
        """Start new episodes in every env (seeded as at construction, or as planned on the
        BatchedEnv) and fresh options from the source; returns the executor observations."""
        self._obs = self.env.reset(seed=self.seed)
        self.episode_steps = torch.zeros_like(self.episode_steps)
        self.restart()
        return self.get_observations()

    def restart(self, source=None) -> None:
        """Begin fresh options in every env (from `source` if given, e.g. after switching from
        sampled options to the planner); episodes keep running."""
        self.source = source or self.source
        everyone = torch.ones(self.num_envs, dtype=torch.bool, device=self.device)
        option = self.source.next_options(self, self._obs, everyone, everyone, None, None)
        # out of place throughout: the runner steps under torch.inference_mode, users may not
        self.options_in_episode = torch.ones(self.num_envs, dtype=torch.long, device=self.device)
        self._state = self._begin(self._obs, option, everyone, None)

    def _begin(self, obs: dict, option: Option, mask: torch.Tensor, state: _OptionState | None) -> _OptionState:
        dist = distances(obs, option.object_index, option.goal)
        fresh = _OptionState(option, obs["object_centers"].clone(), dist, torch.zeros_like(mask),
                             obs["task_progress"].float())
        self.episode_length_buf = torch.where(mask, 0, self.episode_length_buf)
        if state is None:
            return fresh
        return _OptionState(option, torch.where(_expand(mask, fresh.start_centers), fresh.start_centers,
                                                state.start_centers),
                            tuple(torch.where(mask, f, s) for f, s in zip(dist, state.prev_dist)),
                            torch.where(mask, False, state.first_grasp_done),
                            torch.where(mask, fresh.start_progress, state.start_progress))

    @property
    def option(self) -> Option:
        return self._state.option

    @property
    def scene_obs(self) -> dict:
        """The current O3F observation dict (post-reset for envs that just reset)."""
        return self._obs

    def get_observations(self) -> TensorDict:
        return self.states.executor_obs(self._obs, self.option)

    def step(self, actions: torch.Tensor):
        check_actions(actions, self.num_envs, self.num_actions)
        obs, _, term, trunc, info, final = self.env.step(actions.clamp(-1, 1))
        st = self._state
        self.episode_length_buf = self.episode_length_buf + 1
        self.episode_steps = self.episode_steps + 1
        dist = distances(final, st.option.object_index, st.option.goal)
        # beta: the object at its goal; for the task's own move (the planner chose the target), the
        # task's success itself: being near the lift goal without the task counting it is not done
        reached = torch.where(st.option.is_task, info["success"].bool(),
                              terminated(final, st.option, self.tolerance, self.cfg["options"]["rest_speed"]))
        failed = (info["fail"].bool() | others_displaced(final, st.start_centers, st.option, self.displaced)) & ~reached
        out_of_time = (self.episode_length_buf >= self.max_episode_length) & ~reached & ~failed
        episode_over = term | trunc
        if self.reward_cfg["executor"]["variant"] == "authors":
            if "object_grasped" not in final:
                raise ValueError("rewards.executor.variant=authors needs per-object grasp flags: "
                                 "make the env with report_object_grasps=True")
            rows = torch.arange(self.num_envs, device=self.device)
            grasp_now = final["object_grasped"][rows, st.option.object_index].bool()
            first = grasp_now & ~st.first_grasp_done
            st.first_grasp_done = st.first_grasp_done | grasp_now
            reward = executor_reward_authors(self.reward_cfg["executor_authors"], st.prev_dist, dist, reached, failed,
                                             first)
        else:
            reward = executor_reward(self.reward_cfg["executor"], st.prev_dist, dist, reached, failed)
        option_over = reached | failed | out_of_time | episode_over
        # Cut-offs the executor did not cause are bootstrapped: T_max, the episode's step limit, and
        # the task ending in success mid-option (the grasp task ends once its target is lifted).
        time_outs = (out_of_time | trunc | term) & ~reached & ~failed

        # Episodes also end where the source says so (a chain of sampled options, the planner's
        # decision limit); those reset here.
        source_done = option_over & (self.options_in_episode >= self.source.options_per_episode) & ~episode_over
        if source_done.any():
            obs = self.env.reset(mask=source_done)
        new_episode = episode_over | source_done
        lengths = self.episode_length_buf.clone()
        outcome = dict(reached=reached, failed=failed, out_of_time=out_of_time, length=lengths,
                       task_success=info["success"].bool() & episode_over, task_failed=info["fail"].bool() & episode_over,
                       truncated=trunc & ~term, decision_limit=source_done, episode_over=new_episode,
                       task_progress=final["task_progress"].float() - (st.start_progress if self.progress_change else 0))
        ended_episode_options = self.options_in_episode.clone()
        self.options_in_episode = torch.where(new_episode, 0, self.options_in_episode) + option_over.long()
        option = self.source.next_options(self, obs, option_over, new_episode, outcome, st.option)
        st.prev_dist = dist
        self._state = self._begin(obs, option, option_over, st)
        self._obs = obs

        log = _rates(option_over, success=reached, failure=failed, timeout=out_of_time, prefix="/option/")
        log["/option/ended"] = option_over.float().mean()
        if option_over.any():
            log["/option/length"] = lengths[option_over].float().mean()
            if isinstance(self.source, SampledOptions):
                log["/option/no_free_spot"] = self.sampler.last_unplaced.sum() / option_over.sum()
        episodes = dict(ended=new_episode, success=outcome["task_success"], options=ended_episode_options,
                        fail_dropped=info.get("fail_dropped", torch.zeros_like(term)).bool() & episode_over,
                        fail_table_collision=info.get("fail_table_collision", torch.zeros_like(term)).bool() & episode_over,
                        decision_limit=source_done | (trunc & ~term), length=self.episode_steps.clone())
        self.episode_steps = torch.where(new_episode, 0, self.episode_steps)
        if new_episode.any():
            log.update(_rates(new_episode, prefix="/episode/", **{k: episodes[k] for k in (
                "success", "fail_dropped", "fail_table_collision", "decision_limit")}))
            log["/episode/options"] = ended_episode_options[new_episode].float().mean()
        extras = {"time_outs": time_outs, "log": log, "options": outcome, "episodes": episodes}
        return self.get_observations(), reward, option_over, extras


def check_actions(actions: torch.Tensor, num_envs: int, num_actions: int) -> None:
    """A clear error for actions of the wrong shape or with NaN / inf (which envs)."""
    if actions.shape != (num_envs, num_actions):
        raise ValueError(f"actions must have shape ({num_envs}, {num_actions}), got {tuple(actions.shape)}")
    if not torch.isfinite(actions).all():
        bad = (~torch.isfinite(actions)).any(dim=1).nonzero().flatten().tolist()
        raise ValueError(f"actions must be finite; NaN or inf in envs {bad}")


def _rates(over: torch.Tensor, prefix: str, **flags: torch.Tensor) -> dict:
    """Fraction of the `over` envs with each flag, as log entries (none when nothing is over)."""
    if not over.any():
        return {}
    n = over.sum().float()
    return {f"{prefix}{name}_rate": (flag.bool() & over).sum() / n for name, flag in flags.items()}
