"""The O3F layer's cost: env steps/s of each O3F task with the layer (scene state, OET, option
bookkeeping and rewards: ExecutorVecEnv.step) against the same task's plain ManiSkill step, and
ManiSkill's PickCube-v1, in one run on one backend. JSON out (stdout and --out).

The layer as a learned executor runs it (no teacher group: eval, training over a learned
executor, PPO without the behaviour term), and, as `layer_share_with_teacher`, with the scripted
teacher's privileged group (states.TEACHER) that distillation and the scripted executor add: its
own rounds, alternating with the others in the same process (--no-teacher skips them).

The two are timed on the same env, in alternating rounds (median over rounds), so that machine
noise hits both alike; each env runs in its own process (one GPU PhysX scene per process). The
layer's share is also measured inside the O3F rounds themselves (`layer_share_in_step`, what the
target is checked on): a wrapper around the ManiSkill env times its step and reset calls, and the
rest of each O3F step is the layer (`layer_ms_per_step`: its milliseconds in one step of all the
envs together). That share compares times within the same steps, so noise between rounds (another
process waking up) does not enter it. Every round runs under torch.inference_mode, as the runners'
rollouts do.

    python benchmarks/sim_throughput.py [--backend physx_cpu|physx_cuda] [--num-envs N] [--steps S]
"""

from __future__ import annotations

import argparse
import functools
import json
import multiprocessing as mp
import platform
import statistics
import time
from pathlib import Path

import gymnasium as gym
import torch

TASKS = {  # env id -> gym.make kwargs (the hard level: the most objects, the most contacts)
    "O3FGrasp-v0": dict(level="hard"),
    "O3FCollect-v0": dict(object_count=[6, 6]),
    "O3FMobileGrasp-v0": {},
}
LAYER_TARGET = 0.10  # issue 8: the O3F layer costs at most 10% of a step


class StepTimer(gym.Wrapper):
    """Around a ManiSkill env: the seconds its step and reset calls took since `seconds` was zeroed.
    `cuda`: the GPU is synchronised before and after each call, so that kernels the layer queued
    count as the layer's, and the env's own as the env's."""

    def __init__(self, env, cuda: bool = False):
        super().__init__(env)
        self.seconds, self.cuda = 0.0, cuda

    def _timed(self, call, *args, **kwargs):
        if self.cuda:
            torch.cuda.synchronize()
        start = time.perf_counter()
        try:
            return call(*args, **kwargs)
        finally:
            if self.cuda:
                torch.cuda.synchronize()
            self.seconds += time.perf_counter() - start

    def step(self, action):
        return self._timed(self.env.step, action)

    def reset(self, **kwargs):
        return self._timed(self.env.reset, **kwargs)


def _raw_round(env, steps: int) -> float:
    """Seconds for `steps` plain ManiSkill steps (random actions drawn beforehand, finished envs reset)."""
    u = env.unwrapped
    actions = [u.action_space.sample() for _ in range(steps)]
    start = time.perf_counter()
    for action in actions:
        _, _, term, trunc, _ = env.step(action)
        done = term | trunc
        if done.any():
            env.reset(options=dict(env_idx=done.nonzero().flatten()))
    return time.perf_counter() - start


def _measure(env_id: str, backend: str, num_envs: int, steps: int, rounds: int, kwargs: dict, teacher: bool,
             queue) -> None:
    """`teacher`: also time rounds with the teacher group on."""
    import mani_skill.envs  # noqa: F401  (PickCube-v1)

    from o3f_maniskill.batched_env import make_vec_env
    from o3f_maniskill.agents.proposers import SampledOptions, give_options, start_options
    from o3f_maniskill.executor_env import ExecutorVecEnv

    try:
        gpu = backend == "physx_cuda"
        if env_id.startswith("O3F"):
            env = make_vec_env(env_id, num_envs, backend="gpu" if gpu else "cpu", in_process=True,
                               wrap=functools.partial(StepTimer, cuda=gpu),
                               **kwargs)
            venv = ExecutorVecEnv(env, seed=0, teacher_state=False)
            proposer = SampledOptions.for_env(venv)
            start_options(venv, proposer)
            maniskill = env._env.env  # under the SceneObservation wrapper: the plain ManiSkill env, timed
        else:
            maniskill = gym.make(env_id, num_envs=num_envs, sim_backend=backend, obs_mode="state",
                                 render_backend="none", control_mode="pd_ee_delta_pos", **kwargs)
            maniskill.reset(seed=0)
            venv = None
        low = torch.as_tensor(maniskill.unwrapped.single_action_space.low)
        high = torch.as_tensor(maniskill.unwrapped.single_action_space.high)
        device = maniskill.unwrapped.device

        def o3f_round(with_teacher: bool = False) -> tuple[float, float]:
            """(seconds, the share of them outside ManiSkill's step and reset: the layer's)."""
            venv.set_teacher_state(with_teacher)
            actions = [(low + torch.rand(num_envs, len(low)) * (high - low)).to(device) for _ in range(steps)]
            maniskill.seconds = 0.0
            if gpu:
                torch.cuda.synchronize()
            start = time.perf_counter()
            for action in actions:
                _, _, over, extras = venv.step(action)
                give_options(venv, proposer, over, extras["outcome"].episode_over)
            if gpu:
                torch.cuda.synchronize()
            seconds = time.perf_counter() - start
            return seconds, (seconds - maniskill.seconds) / seconds

        with torch.inference_mode():  # as the runners' rollouts step
            _raw_round(maniskill, 5)  # warm-up
            if venv is not None:
                o3f_round()
                if teacher:
                    o3f_round(with_teacher=True)
            raw, o3f, o3f_teacher = [], [], []
            for _ in range(rounds):
                raw.append(_raw_round(maniskill, steps))
                if venv is not None:
                    o3f.append(o3f_round())
                    if teacher:
                        o3f_teacher.append(o3f_round(with_teacher=True))
        row = dict(env_id=env_id, kwargs=kwargs, raw_env_steps_per_s=steps * num_envs / statistics.median(raw))
        if o3f:
            t_raw, t_o3f = statistics.median(raw), statistics.median(t for t, _ in o3f)
            row.update(o3f_env_steps_per_s=steps * num_envs / t_o3f, layer_share_of_step=(t_o3f - t_raw) / t_o3f,
                       layer_share_in_step=statistics.median(share for _, share in o3f),
                       layer_ms_per_step=statistics.median(t * share for t, share in o3f) * 1e3 / steps)
        if o3f_teacher:
            t_teacher = statistics.median(t for t, _ in o3f_teacher)
            row.update(o3f_env_steps_per_s_with_teacher=steps * num_envs / t_teacher,
                       layer_share_with_teacher=(t_teacher - t_raw) / t_teacher,
                       layer_share_in_step_with_teacher=statistics.median(share for _, share in o3f_teacher))
        maniskill.close()
        queue.put(row)
    except Exception as err:  # reported by the parent, which names the env
        queue.put(dict(env_id=env_id, error=f"{type(err).__name__}: {err}"))


def measure(env_id: str, backend: str, num_envs: int, steps: int, rounds: int, kwargs: dict,
            teacher: bool = False) -> dict:
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    proc = ctx.Process(target=_measure, args=(env_id, backend, num_envs, steps, rounds, kwargs, teacher, queue))
    proc.start()
    row = queue.get()
    proc.join()
    if "error" in row:
        raise RuntimeError(f"sim_throughput: {env_id} on {backend} failed: {row['error']}")
    return row


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--backend", default="physx_cuda" if torch.cuda.is_available() else "physx_cpu",
                   choices=["physx_cpu", "physx_cuda"])
    p.add_argument("--num-envs", type=int, default=None, help="default: 1 on physx_cpu, 1024 on physx_cuda")
    p.add_argument("--steps", type=int, default=100, help="steps per round")
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--tasks", nargs="+", default=list(TASKS), choices=list(TASKS))
    p.add_argument("--no-teacher", action="store_true", help="skip the rounds with the teacher group")
    p.add_argument("--out", type=Path, default=Path("benchmarks/results/sim_throughput.json"))
    args = p.parse_args()
    num_envs = args.num_envs or (1 if args.backend == "physx_cpu" else 1024)
    if args.backend == "physx_cpu" and num_envs != 1:
        p.error(f"--num-envs={num_envs}: physx_cpu runs one env per process (allowed: 1)")

    ref = measure("PickCube-v1", args.backend, num_envs, args.steps, args.rounds, {})
    tasks = {}
    for env_id in args.tasks:
        row = measure(env_id, args.backend, num_envs, args.steps, args.rounds, TASKS[env_id], not args.no_teacher)
        row["o3f_over_pickcube"] = row["o3f_env_steps_per_s"] / ref["raw_env_steps_per_s"]
        row["layer_target_met"] = row["layer_share_in_step"] <= LAYER_TARGET
        tasks[env_id] = row
    result = dict(
        benchmark="sim_throughput", backend=args.backend, num_envs=num_envs, steps=args.steps, rounds=args.rounds,
        machine=dict(cpu=platform.processor() or platform.machine(), torch=torch.__version__,
                     cuda=torch.cuda.get_device_name() if torch.cuda.is_available() else None),
        pick_cube=ref, tasks=tasks,
        targets={"o3f_layer_at_most_10pct_of_a_step": all(r["layer_target_met"] for r in tasks.values())},
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2))
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
