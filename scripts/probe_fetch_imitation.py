"""How well can the executor's model imitate the Fetch teacher, on joint deltas and on its twist?

The Fetch teacher (agents/scripted_fetch.py, joint mode) drives `--steps` steps on each of 2 physx_cpu
workers (the CPU recipe's option modes, o3f_cpu_mobile's sampler_modes); every state is recorded with
two labels of the same action: the 13-D pd_joint_delta_pos action it sends, and the 12-D pd_ee_twist
action that sends the same deltas through the env's IK (o3f_maniskill/arm_twist.py: its twist before
the IK, over arm_twist.scale). The observations are the recipe's own (the cpu preset with
o3f_cpu_mobile's `o3f` block: the gripper group with its fine offsets). Then one model per label set,
the recipe's executor actor (VoxelMLPModel, the student's observation groups: OET, joints, option,
gripper), regresses the standardised labels on the first 80 % of the states (Adam, `--iters`
mini-batches of 256) and is scored on the last 20 % (other scenes: the episodes run in order): R^2
per action column, 1 - mse / variance; the model's observation normaliser is set from the fit's states
first, as training sets it (the first printout, docs/results/fetch_teacher_twist/imitation_probe.txt,
was fit without: its R^2 are not comparable). The twist is fit three times, the gripper group cut to its
plain 6 columns (tcp, the object's offset), + the object's fine offset, + the goal's
(states.fine_offset): what each adds to how well the teacher can be imitated.

    python scripts/probe_fetch_imitation.py [--steps 30000] [--iters 3000]

Prints one line per fit; ~4 min of teacher steps and ~2-3 min a fit on 2 cores.
"""

from __future__ import annotations

import argparse
import time

import torch

from o3f_maniskill.agents.policy import _build_actor
from o3f_maniskill.agents.proposers import SampledOptions, give_options, start_options
from o3f_maniskill.agents.scripted import scripted_executor_for
from o3f_maniskill.batched_env import make_vec_env
from o3f_maniskill.config import deep_update, load_agent_config, load_o3f_config, task_defaults
from o3f_maniskill.executor_env import ExecutorVecEnv

ENV = "O3FMobileGrasp-v0"
ARM = 7  # the Fetch arm's joints: the first columns of a pd_joint_delta_pos action
# the gripper group's columns: tcp and the object's offset (6), + its fine offset (9), + the goal's (12)
GRIPPER_CUTS = (("plain gripper group", 6), ("+ the object's fine offset", 9), ("+ the goal's fine offset", 12))


def collect(agent: dict, steps: int, seed: int) -> tuple:
    """(student observations, joint labels (S, 13), twist labels (S, 12)) of the teacher's own states."""
    env = make_vec_env(ENV, 2, backend="cpu", control_mode="pd_joint_delta_pos")
    try:
        venv = ExecutorVecEnv(env, recipe_o3f(agent), seed=seed)
        teacher = scripted_executor_for(agent, venv)
        lin, ang = task_defaults(ENV, {})["arm_twist"]["scale"]
        scale = torch.tensor([lin] * 3 + [ang] * 3)
        asked = {}
        ik = teacher.ik

        def recording_ik(q, twist):  # the twist the teacher hands its IK this step
            asked["twist"] = twist
            return ik(q, twist)

        teacher.ik = recording_ik
        proposer = SampledOptions.for_env(venv, seed=seed, modes=agent["distill"]["sampler_modes"])
        groups = agent["executor"]["obs_groups"]["actor"]
        obs, states, joints, twists = start_options(venv, proposer), [], [], []
        for _ in range(steps):
            action = teacher(obs)
            states.append(obs.select(*groups).clone())
            joints.append(action)
            twists.append(torch.cat([asked["twist"] / scale, action[:, ARM:]], dim=1))
            obs, _, over, extras = venv.step(action)
            obs = give_options(venv, proposer, over, extras["outcome"].episode_over)
        return torch.cat(states), torch.cat(joints), torch.cat(twists)
    finally:
        env.close()


def recipe_o3f(agent: dict) -> dict:
    """The O3F config the recipe trains with: the cpu preset with the agent's own `o3f` block over it (as
    agents/launch.py merges them); both fine offsets must be on, for `cut_gripper`'s columns."""
    o3f = deep_update(load_o3f_config("cpu"), agent.get("o3f") or {})
    if not (o3f["states"].get("gripper_fine_range") and o3f["states"].get("goal_fine_range")):
        raise ValueError(f"this probe cuts the gripper group's fine offsets; the recipe's states block has "
                         f"gripper_fine_range={o3f['states'].get('gripper_fine_range')!r}, "
                         f"goal_fine_range={o3f['states'].get('goal_fine_range')!r}: both lengths needed")
    if o3f["states"].get("gripper_axis"):  # a 13th-15th column its cuts (GRIPPER_CUTS) would drop unsaid
        raise ValueError("this probe cuts the gripper group at 6 / 9 / 12 columns; the recipe's states block has "
                         "gripper_axis=True (3 more columns): turn it off for this probe")
    return o3f


def cut_gripper(obs, columns: int):
    """The observations with the gripper group's first `columns` columns only."""
    out = obs.clone(recurse=False)
    out["gripper"] = obs["gripper"][:, :columns]
    return out


def fit_r2(agent: dict, obs, labels: torch.Tensor, iters: int, seed: int) -> torch.Tensor:
    """(A,) held-out R^2 per label column of the executor's actor fit on the first 80 % (module docstring)."""
    torch.manual_seed(seed)
    cut = int(0.8 * labels.shape[0])
    mean, std = labels[:cut].mean(0), labels[:cut].std(0).clamp(min=1e-6)
    z = (labels - mean) / std
    actor = _build_actor(agent["executor"], obs[:2], z.shape[1])
    actor.update_normalization(obs[:cut])  # as the student's normaliser does in training (the fit's states only)
    opt = torch.optim.Adam(actor.parameters(), lr=1e-3)
    for _ in range(iters):
        idx = torch.randint(0, cut, (256,))
        loss = ((actor(obs[idx]) - z[idx]) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        pred = torch.cat([actor(obs[i:i + 2048]) for i in range(cut, labels.shape[0], 2048)])
    return 1 - ((pred - z[cut:]) ** 2).mean(0) / z[cut:].var(0).clamp(min=1e-12)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=30000, help="teacher steps per worker (2 workers)")
    parser.add_argument("--iters", type=int, default=3000, help="mini-batches of 256 per fit")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    agent = load_agent_config("o3f_cpu_mobile")
    start = time.time()
    obs, joints, twists = collect(agent, args.steps, args.seed)
    print(f"{joints.shape[0]} teacher states in {time.time() - start:.0f} s", flush=True)
    plain = GRIPPER_CUTS[0][1]  # the joint fit sees the plain group, as the first printout's (before the fine offsets) did
    fits = [(f"joint deltas (pd_joint_delta_pos), {GRIPPER_CUTS[0][0]}", cut_gripper(obs, plain), joints,
             [f"j{i + 1}" for i in range(ARM)])]
    fits += [(f"twist (pd_ee_twist), {cut}", cut_gripper(obs, n), twists, ["vx", "vy", "vz", "wx", "wy", "wz"])
             for cut, n in GRIPPER_CUTS]
    for name, seen, labels, columns in fits:
        r2 = fit_r2(agent, seen, labels, args.iters, args.seed)[:len(columns)]
        print(f"{name}: held-out R^2 on the arm's columns: " + ", ".join(f"{c} {v:.2f}" for c, v in zip(columns, r2)),
              flush=True)


if __name__ == "__main__":
    main()
