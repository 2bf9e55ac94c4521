"""BatchedEnv: one batched torch interface over ManiSkill's two simulation backends.

- physx_cuda: one ManiSkill env with num_envs sub-scenes, tensors on the GPU, partial resets.
- physx_cpu: gymnasium AsyncVectorEnv workers, one env each, numpy through the pipes, batched
  into torch here.

Both give the same thing: the task's O3F observation dict (`ClutterTableEnv.o3f_observation`,
batched tensors), auto-reset of finished envs inside `step` with the true final observation of
the step returned beside the post-reset one. Env i is seeded with seed + i on both backends. A task
whose config says control_mode=pd_ee_twist gets o3f_maniskill.arm_twist's wrapper (its actions a twist),
one that says hold_orientation o3f_maniskill.held_orientation's (the hand turned back, the same actions).
`plan_episodes` fixes the seed and reset options of each env's next episodes instead (eval.py's
test set: the same episodes whatever the number of envs).

A physx_cpu worker that dies (killed, crashed) is survived up to `max_worker_restarts` times:
gymnasium's AsyncVectorEnv restarts only as a whole, so every worker starts afresh (reseeded from
the run's seed) and every env's running episode ends in that step as truncated, with
`info["worker_restart"]`; past the limit the step raises WorkerDied naming the worker and how it
ended. The workers ignore SIGINT and SIGTERM: the main process saves and closes them.
"""

from __future__ import annotations

import json
import signal
import sys
from functools import partial

import gymnasium as gym
import numpy as np
import torch

import o3f_maniskill  # noqa: F401  (registers the env IDs)
from o3f_maniskill import arm_twist, held_orientation
from o3f_maniskill.config import ENV_IDS
from o3f_maniskill.physx_watch import PhysxOverflowWatch

BACKENDS = ("auto", "gpu", "cpu")
_WORKER_GONE = (EOFError, BrokenPipeError, ConnectionResetError)  # what a pipe to a dead worker raises


class WorkerDied(RuntimeError):
    """A physx_cpu worker process died and no restart is left (BatchedEnv max_worker_restarts)."""
_BOOL_KEYS = ("object_active",)
# what a task's evaluate() reads into info for the O3F observation (get_scene_state, the task info), so
# that it is read once a step: the poses, and where evaluate needs them too, the velocities and inside flags
READ_ONCE_INFO_KEYS = ("object_centers", "object_quats", "object_velocities", "object_inside")


class SceneObservation(gym.Wrapper):
    """Observations become the task's O3F observation dict (batched torch tensors)."""

    def reset(self, **kwargs):
        _, info = self.env.reset(**kwargs)
        return self._observe(info), info

    def step(self, action):
        _, reward, terminated_, truncated, info = self.env.step(action)
        return self._observe(info), reward, terminated_, truncated, info

    def _observe(self, info: dict) -> dict:
        obs = self.env.unwrapped.o3f_observation(info)
        for key in READ_ONCE_INFO_KEYS:  # evaluate()'s reads, now in obs: not sent through the worker pipes again
            info.pop(key, None)
        return obs

    def o3f_static(self) -> dict:
        """What never changes during a run: joint limits, robot link names, the task's config."""
        u = self.env.unwrapped
        return dict(joint_limits=u.o3f_joint_limits().cpu().numpy(), link_names=list(u.link_names),
                    task_cfg=u.cfg, action_dim=int(self.env.get_wrapper_attr("single_action_space").shape[0]),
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
    reset_options: dict = {}  # options every later unplanned reset starts with (set_reset_options)
    removal = None  # (N,) bool: slots `apply_removal` takes out of the scene (BatchedEnv.remove_objects)

    def __init__(self, env):
        super().__init__(SceneObservation(env))
        sample, _ = self.env.reset(seed=0)
        sample = _to_numpy_unbatched(sample)
        self.observation_space = gym.spaces.Dict(
            {k: gym.spaces.Box(-np.inf, np.inf, v.shape, v.dtype) if v.dtype.kind == "f"
             else gym.spaces.Box(np.iinfo(v.dtype).min, np.iinfo(v.dtype).max, v.shape, v.dtype)
             for k, v in sample.items()})
        self.action_space = self.env.get_wrapper_attr("single_action_space")  # ArmTwistActions' where it is on

    def reset(self, seed=None, options=None):
        if self.next_episode is not None:
            seed, options = self.next_episode[0], dict(self.next_episode[1])
        else:
            options = {**self.reset_options, **(options or {})}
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


def _action_wrappers(env: gym.Env) -> gym.Env:
    """The task's own action wrappers, as its config asks: the twist (pd_ee_twist), the held orientation."""
    return held_orientation.for_task(arm_twist.for_task(env))


def _make_cpu_worker(env_id: str, kwargs: dict, wrap=None) -> _CPUWorker:
    # Ctrl-C and a job's SIGTERM reach the whole process group: the main process saves a checkpoint
    # and closes the workers, so they must not die of it first (BatchedEnv.close kills, never
    # terminates, a worker that does not answer; a worker whose parent died sees its pipe close)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    env = _action_wrappers(gym.make(env_id, num_envs=1, sim_backend="physx_cpu", **kwargs))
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
                 in_process: bool = False, max_worker_restarts: int = 0, **env_kwargs):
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
        # ManiSkill's own observation is dropped (SceneObservation returns the O3F dict instead):
        # "none" spares computing it, ~1 ms of a one-env physx_cpu step (benchmarks/sim_throughput.py)
        env_kwargs.setdefault("obs_mode", "none")
        # and ManiSkill's dense reward (the O3F layer computes its own; ~0.5 ms of a Grasp step): only
        # flat PPO's `flat_reward: dense` asks for it, with reward_mode="normalized_dense"
        env_kwargs.setdefault("reward_mode", "none")
        self.reward_mode = env_kwargs["reward_mode"]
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
            env = _action_wrappers(gym.make(env_id, num_envs=num_envs, sim_backend=sim, **env_kwargs))
            # GPU PhysX reports full contact buffers only on stderr: watched, raised after the step
            self._overflow = PhysxOverflowWatch.acquire() if backend == "gpu" else None
            self._env = SceneObservation(wrap(env) if wrap is not None else env)
            static = self._env.o3f_static()
        else:
            self._overflow = None
            self.device = torch.device(device or "cpu")
            self._worker_fns = [partial(_make_cpu_worker, env_id, env_kwargs, wrap)] * num_envs
            self._env = self._start_workers()
            static = self._env.call("o3f_static")[0]
        self.task_cfg = static["task_cfg"]
        self.joint_limits = torch.as_tensor(static["joint_limits"], device=self.device)
        self.link_names = static["link_names"]
        self.action_dim = static["action_dim"]
        self.max_episode_steps = static["max_episode_steps"]
        self._last_obs: dict | None = None
        self._plan: list | None = None
        self._reset_options: dict = {}
        if not isinstance(max_worker_restarts, int) or max_worker_restarts < 0:
            raise ValueError(f"max_worker_restarts={max_worker_restarts!r}: an int >= 0")
        self.max_worker_restarts, self.worker_restarts = max_worker_restarts, 0
        self._seed = 0  # the last seed all envs were reset with: restarted workers are seeded from it

    def _start_workers(self) -> gym.vector.AsyncVectorEnv:
        # AsyncVectorEnv builds one env in this process to read the spaces, with the workers' own
        # function, which ignores SIGINT and SIGTERM: this process keeps its handlers (without this it
        # ignored Ctrl-C and `kill` from then on)
        handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
        try:
            return gym.vector.AsyncVectorEnv(self._worker_fns, shared_memory=False,
                                             autoreset_mode=gym.vector.AutoresetMode.DISABLED,
                                             context="spawn")  # fork after torch/SAPIEN init deadlocks
        finally:
            for sig, handler in handlers.items():
                if handler is not None:  # None: installed from C, which Python cannot put back
                    signal.signal(sig, handler)

    def _restart_workers(self, err: Exception) -> dict:
        """A worker died: all workers start afresh (gymnasium's pool restarts as a whole) and every env
        begins a new episode, its running one ending as truncated; at most max_worker_restarts times."""
        for process in self._env.processes:
            process.join(timeout=0.5)  # a dying worker's exit status may not be in yet
        dead = [f"worker {i} ({_exit_reason(p.exitcode)})" for i, p in enumerate(self._env.processes)
                if p.exitcode is not None]
        what = ", ".join(dead) or f"a worker ({type(err).__name__})"
        self._kill_workers()
        if self.worker_restarts >= self.max_worker_restarts:
            raise WorkerDied(f"sim {what} died; {self.worker_restarts} restart(s) done of the "
                             f"{self.max_worker_restarts} allowed (train.max_worker_restarts)") from None
        self.worker_restarts += 1
        print(f"[o3f] sim {what} died: restarting the {self.num_envs} workers (restart {self.worker_restarts} of at "
              f"most {self.max_worker_restarts}); every env's running episode ends here as truncated",
              file=sys.stderr, flush=True)
        self._env = self._start_workers()
        if self._plan is not None:
            self._env.set_attr("next_episode", self._plan)
        if self._reset_options:
            self._env.set_attr("reset_options", [dict(self._reset_options)] * self.num_envs)
        # fresh training seeds below 2**31 (eval's test seeds lie above), apart from the earlier ones
        seeds = [(self._seed + self.worker_restarts * 7919 * self.num_envs + i) % 2**31 for i in range(self.num_envs)]
        obs, _ = self._env.reset(seed=seeds)
        return _to_torch(obs, self.device)

    def _kill_workers(self) -> None:
        for process in self._env.processes:
            if process.is_alive():
                process.kill()  # SIGKILL: the workers ignore SIGTERM (_make_cpu_worker)
            process.join(timeout=10)
        self._env.closed = True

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

    def set_reset_options(self, options: dict) -> None:
        """From now on every reset that `plan_episodes` does not plan (auto-resets included) passes
        these gym reset options, e.g. {"level": "easy"}; {}: the task's configured scenes. The task
        checks the values at the next reset."""
        if not isinstance(options, dict) or not all(isinstance(k, str) for k in options):
            raise ValueError(f"set_reset_options: {options!r} must be a dict of gym reset options, e.g. {{'level': 'easy'}}")
        self._reset_options = dict(options)
        if self.workers:
            try:
                self._env.set_attr("reset_options", [dict(options)] * self.num_envs)
            except _WORKER_GONE:
                pass  # the next reset or step restarts the workers, which get the options (_restart_workers)

    @property
    def reset_options(self) -> dict:
        """The gym reset options of every unplanned reset (set_reset_options; {} as built)."""
        return dict(self._reset_options)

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
            with torch.inference_mode():  # as _in_process_reset
                self._env.unwrapped.remove_objects(mask.to(self.device))
        else:
            self._env.set_attr("removal", list(mask.bool().cpu().numpy()))
            self._env.call("apply_removal")

    # ManiSkill's controllers keep the tensors their first steps made and write them in place later.
    # In this process (physx_cuda's layout) the runner steps in inference mode, so the env's tensors
    # become inference tensors, which a reset or step outside that mode may not write: every call into
    # the in-process env runs in inference mode, whatever the caller's mode (what it returns is then
    # read-only, as the runner and ExecutorVecEnv treat it). The CPU workers' tensors are their own.
    @torch.inference_mode()
    def _in_process_reset(self, env_idx: torch.Tensor | None, seeds: list | None) -> dict:
        if self._plan is None:
            options = dict(self._reset_options) if env_idx is None else dict(self._reset_options, env_idx=env_idx)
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
        """Reset all envs (env i seeded with seed + i, or as planned) or only those in `mask`; returns all obs.
        With the envs in this process they are inference tensors (see _in_process_reset): read-only,
        never saved for backward; the workers' are normal tensors. Callers treat both as read-only."""
        seeds = None if seed is None else [seed + i for i in range(self.num_envs)]
        if seed is not None:
            self._seed = seed
        if mask is None:
            if not self.workers:
                obs = self._in_process_reset(None, seeds)
            else:
                try:
                    obs, _ = self._env.reset(seed=seeds)
                    obs = _to_torch(obs, self.device)
                except _WORKER_GONE as err:
                    obs = self._restart_workers(err)
        else:
            mask = mask.to(self.device)
            if not mask.any():
                return self._last_obs
            if not self.workers:
                obs = self._in_process_reset(mask.nonzero().flatten(), None)
            else:
                try:
                    fresh, _ = self._env.reset(options=dict(reset_mask=mask.cpu().numpy()))
                    fresh = _to_torch(fresh, self.device)
                    obs = {k: torch.where(_expand(mask, v), fresh[k], v) for k, v in self._last_obs.items()}
                except _WORKER_GONE as err:
                    obs = self._restart_workers(err)  # every env restarted: all fresh
        self._last_obs = obs
        return obs

    def step(self, actions: torch.Tensor):
        """-> obs (post-reset for finished envs), reward, terminated, truncated, info, final_obs; read-only
        (inference tensors with the envs in this process, as `reset`'s)."""
        if not self.workers:
            with torch.inference_mode():  # as _in_process_reset
                final, reward, term, trunc, info = self._env.step(actions)
            if self._overflow is not None:
                self._overflow.check()
            done = term | trunc
            obs = self._in_process_reset(done.nonzero().flatten(), None) if done.any() else final
        else:
            try:
                obs, reward, term, trunc, info = self._env.step(actions.cpu().numpy())
            except _WORKER_GONE as err:
                return self._lost_step(err)
            final = _to_torch(info["o3f_final_obs"], self.device)
            obs, info = _to_torch(obs, self.device), _to_torch(info, self.device)
            reward, term, trunc = (torch.as_tensor(x, device=self.device) for x in (reward, term, trunc))
        self._last_obs = obs
        return obs, reward.float(), term.bool(), trunc.bool(), info, final

    def worker_pids(self) -> list[int]:
        """The physx_cpu worker processes' ids, env i's at i (none in process)."""
        return [p.pid for p in self._env.processes] if self.workers else []

    def _lost_step(self, err: Exception):
        """The step a worker died in: every env restarted (truncated, nothing gained); its final
        observation is the last one seen, so no reward or success comes from the lost step."""
        obs = self._restart_workers(err)
        final = self._last_obs
        self._last_obs = obs
        no = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)
        info = dict(success=no, fail=no, worker_restart=~no)
        return obs, torch.zeros(self.num_envs, device=self.device), no, ~no, info, final

    def close(self):
        if not self.workers:
            self._env.close()
        else:
            try:
                self._env.close(timeout=60)
            except (OSError, EOFError, TimeoutError):  # a worker already gone (killed, crashed): end the rest
                for process in self._env.processes:
                    if process.is_alive():
                        process.kill()  # SIGKILL: the workers ignore SIGTERM (_make_cpu_worker)
                    process.join(timeout=10)
                self._env.closed = True
        if self._overflow is not None:
            PhysxOverflowWatch.release()
            self._overflow = None


def _exit_reason(code: int | None) -> str:
    if code is None:
        return "running"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"


def _expand(mask: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    return mask.view(-1, *([1] * (like.ndim - 1)))


def make_vec_env(env_id: str, num_envs: int, backend: str = "auto", device=None, wrap=None, in_process: bool = False,
                 max_worker_restarts: int = 0, **env_kwargs) -> BatchedEnv:
    """num_envs envs of env_id on physx_cuda (one process) or physx_cpu (one worker process each;
    in_process=True: one env in this process)."""
    return BatchedEnv(env_id, num_envs, backend, device, wrap, in_process, max_worker_restarts, **env_kwargs)


def check_actions(actions: torch.Tensor, num_envs: int, num_actions: int) -> None:
    """A clear error for actions of the wrong shape or with NaN / inf (which envs)."""
    if actions.shape != (num_envs, num_actions):
        raise ValueError(f"actions must have shape ({num_envs}, {num_actions}), got {tuple(actions.shape)}")
    if not torch.isfinite(actions).all():
        bad = (~torch.isfinite(actions)).any(dim=1).nonzero().flatten().tolist()
        raise ValueError(f"actions must be finite; NaN or inf in envs {bad}")
