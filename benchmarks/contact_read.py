"""The two contact reads of each O3F task's evaluate() on physx_cpu against what they replace, side
by side in one process, alternating rounds:
- the failure check's robot-table read (`robot_table_contact_force`) against ManiSkill's pairwise read
  (one `get_pairwise_contact_forces` per robot link: each fetches and walks the whole contact list);
- the grasp check (`grasping`, which calls the agent's `is_grasping` only where both fingers press on
  the object) against `is_grasping` itself, on slot 0 (the target; Collect's first cube).
First `--warmup` steps of random actions with the arm commanded down (and the Fetch's base forward),
so that the robot presses on the table: both pairs are compared on every one of those steps (an
error if they differ, or if no step had a robot-table contact; the steps where both fingers pressed
on slot 0, the pre-check passing the call on, are counted). The step times are gym.make's
defaults (state obs, dense reward). One JSON.

    python benchmarks/contact_read.py [--calls 100] [--rounds 7] [--out benchmarks/results/contact_read.json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import gymnasium as gym
import torch

ARM_Z = 2  # the arm's z delta in pd_ee_delta_pos, the Panda's and the Fetch's
FETCH_BASE_FORWARD = 7  # the Fetch's base forward velocity
TASKS = {"O3FGrasp-v0": dict(level="hard"), "O3FCollect-v0": dict(object_count=[6, 6]), "O3FMobileGrasp-v0": {}}


def pairwise_read(u) -> torch.Tensor:
    """ManiSkill's read: the largest force over one pairwise query a robot link."""
    table = u.table_scene.table
    forces = [u.scene.get_pairwise_contact_forces(link, table).norm(dim=-1) for link in u._collision_links]
    return torch.stack(forces, dim=1).max(dim=1).values


def _seconds_per_call(read, calls: int) -> float:
    start = time.perf_counter()
    for _ in range(calls):
        read()
    return (time.perf_counter() - start) / calls


def measure(env_id: str, kwargs: dict, calls: int, rounds: int, warmup: int) -> dict:
    import o3f_maniskill  # noqa: F401  (registers the env ids)

    env = gym.make(env_id, num_envs=1, sim_backend="physx_cpu", render_backend="none", **kwargs)
    try:
        env.reset(seed=0)
        env.action_space.seed(0)
        u = env.unwrapped
        touching = pressed = 0  # steps with a robot-table contact; with both fingers pressing on slot 0
        fingers = [u.agent.finger1_link, u.agent.finger2_link]
        for _ in range(warmup):
            action = torch.as_tensor(env.action_space.sample())
            action[..., ARM_Z] = -1.0  # down onto the objects and the table
            if u.agent.uid == "fetch":
                action[..., FETCH_BASE_FORWARD] = 1.0  # and the base into the table's edge
            env.step(action)
            force = u.robot_table_contact_force()
            if not torch.equal(pairwise_read(u), force):
                raise AssertionError(f"{env_id}: the one-walk read differs from ManiSkill's pairwise read")
            if not torch.equal(u.grasping(u.objects[0]), u.agent.is_grasping(u.objects[0])):
                raise AssertionError(f"{env_id}: the grasp check differs from the agent's is_grasping")
            touching += int(force.item() > 0)
            pressed += int(bool((u._cpu_contact_forces(u.objects[0], fingers) >= u._grasp_min_force).all()))
        if touching == 0:
            raise AssertionError(f"{env_id}: no step of the {warmup} had a robot-table contact: nothing was compared")
        pairwise, one_walk, is_grasping, grasping = [], [], [], []
        obj = u.objects[0]
        timed_state = dict(contacts=len(u.scene.px.get_contacts()), held=bool(u.agent.is_grasping(obj)))  # what is timed
        for _ in range(rounds):
            pairwise.append(_seconds_per_call(lambda: pairwise_read(u), calls))
            one_walk.append(_seconds_per_call(u.robot_table_contact_force, calls))
            is_grasping.append(_seconds_per_call(lambda: u.agent.is_grasping(obj), calls))
            grasping.append(_seconds_per_call(lambda: u.grasping(obj), calls))
        steps = [_seconds_per_call(lambda: env.step(env.action_space.sample()), calls) for _ in range(3)]
        p, o, step = statistics.median(pairwise), statistics.median(one_walk), statistics.median(steps)
        return dict(env_id=env_id, kwargs=kwargs, links=len(u._collision_links), contacts=timed_state["contacts"],
                    warmup_steps_with_table_contact=touching, warmup_steps_with_both_fingers_pressing=pressed,
                    pairwise_ms=p * 1e3, one_walk_ms=o * 1e3, speedup=p / o,
                    saved_share_of_step=(p - o) / step, step_ms_now=step * 1e3,
                    held_when_timed=timed_state["held"], is_grasping_ms=statistics.median(is_grasping) * 1e3,
                    grasping_ms=statistics.median(grasping) * 1e3,
                    grasp_saved_share_of_step=(statistics.median(is_grasping) - statistics.median(grasping)) / step)
    finally:
        env.close()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--calls", type=int, default=100)
    p.add_argument("--rounds", type=int, default=7)
    p.add_argument("--warmup", type=int, default=40, help="steps pressing down before timing, both reads compared on each")
    p.add_argument("--out", default="benchmarks/results/contact_read.json")
    args = p.parse_args()
    rows = [measure(env_id, kw, args.calls, args.rounds, args.warmup) for env_id, kw in TASKS.items()]
    result = dict(backend="physx_cpu", calls=args.calls, rounds=args.rounds, warmup=args.warmup, rows=rows)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2))
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
