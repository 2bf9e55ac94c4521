"""A learned Fetch executor's rollout with the teacher's label beside each of its actions.

The checkpoint's executor (its mean action) drives sampled options on one in-process env, with the
control mode it trained with; at every step the Fetch teacher (agents/scripted_fetch.py) labels the
same state, as DAgger does. Every `--every` steps a line gives the tcp's height, the option object's
offset from the tcp, the option goal's offset from the object, and both actions: the arm's as the tcp
motion each asks for (its twist: with pd_joint_delta_pos, the arm Jacobian times the joint step), the
arm's turn of the tcp about z (the base's turn, the last column, not counted), the gripper and the
base's forward command. Where the two part is where the student goes wrong. The env is made with the
run's own env.task settings (config.yaml).

    python scripts/probe_student_beside_teacher.py pretrained/O3FMobileGrasp-v0 [--options 4] [--seed 3]
    python scripts/probe_student_beside_teacher.py pretrained/O3FMobileGrasp-v0 --test-episode 6

`--test-episode K`: the first option is the bottle's own lift in random test episode K of eval.py's
test set (test seed 0: the scene its seed builds), as a planner that lifts at once gives it, ending at
the deployment tolerances as eval.py's options do (eval.py also steps the env once before its first
reset, so the rollout is close to eval's, not the same step for step); the options after it are sampled.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch
import yaml

from o3f_maniskill.agents.policy import OptionPolicy
from o3f_maniskill.agents.proposers import SampledOptions, give_options, start_options
from o3f_maniskill.agents.scripted import scripted_executor_for
from o3f_maniskill.arm_twist import JOINT_MODE, TWIST_MODE
from o3f_maniskill.batched_env import make_vec_env
from o3f_maniskill.config import load_env_config
from o3f_maniskill.evaluation import build_test_set
from o3f_maniskill.executor_env import ExecutorVecEnv
from o3f_maniskill.options import Option
from o3f_maniskill.states import teacher_fields

ENV = "O3FMobileGrasp-v0"
ARM, GRIP, FORWARD = 7, -6, -2  # action columns: the arm's joints (joint mode), the gripper, the base's forward


def asked_twist(action: torch.Tensor, teacher, q: torch.Tensor, mode: str, scale: torch.Tensor) -> torch.Tensor:
    """(B, 6) the tcp motion an action asks for: a twist action times its scale, or J(q) times the joint step."""
    if mode == TWIST_MODE:
        return action[:, :6].clamp(-1, 1) * scale  # as the env clips it
    return (teacher.ik.jacobian(q) @ (action[:, :ARM] * teacher.cfg["joint_scale"])[..., None])[..., 0]


def episode_seed(k: int) -> int:
    """The seed of random test episode k (eval.py's test set, test seed 0)."""
    if not 0 <= k < 10_000:
        raise ValueError(f"--test-episode={k}: a random test episode's index, 0..9999 (eval.episodes is 100 by default)")
    return build_test_set(load_env_config(ENV), 0, k + 1, 0, ["random"])[k].seed


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", help="a run folder or model_<i>.pt of O3FMobileGrasp-v0")
    parser.add_argument("--options", type=int, default=4)
    parser.add_argument("--seed", type=int, default=3,
                        help="the episodes' seed, or with --test-episode the sampler's only")
    parser.add_argument("--every", type=int, default=6, help="print every this many steps")
    parser.add_argument("--modes", default="unblock", help="sampler modes, comma-separated")
    parser.add_argument("--test-episode", type=int, default=None,
                        help="start with the bottle's lift in this random test episode (eval.py, test seed 0)")
    args = parser.parse_args()
    folder = Path(args.checkpoint) if Path(args.checkpoint).is_dir() else Path(args.checkpoint).parent
    cfg = yaml.safe_load((folder / "config.yaml").read_text())
    mode = cfg["env"]["task"]["control_mode"]
    if mode not in (TWIST_MODE, JOINT_MODE):
        raise ValueError(f"{args.checkpoint}: trained with control_mode={mode!r}; this probe reads {TWIST_MODE} or {JOINT_MODE}")
    env = make_vec_env(ENV, 1, backend="cpu", in_process=True, **cfg["env"]["task"])  # as it trained
    try:
        seed = args.seed if args.test_episode is None else episode_seed(args.test_episode)
        venv = ExecutorVecEnv(env, cfg["o3f"], seed=seed, deploy=args.test_episode is not None, teacher_state=True)
        teacher = scripted_executor_for(cfg["agent"], venv)
        scale = teacher.twist_scale if mode == TWIST_MODE else None  # the run's own arm_twist.scale
        proposer = SampledOptions.for_env(venv, seed=args.seed, modes=args.modes.split(","))
        if args.test_episode is None:
            obs = start_options(venv, proposer)
        else:  # the task's own option, as eval.py's planner maps one that picks the bottle
            scene = venv.scene()
            obs = venv.restart(Option(scene["target_index"], scene["task_goal"], torch.ones(1, dtype=torch.bool)))
        policy = OptionPolicy.load(args.checkpoint, venv)
        done, step = 0, 0
        while done < args.options:
            label, act = teacher(obs), policy.act(obs)
            s = teacher_fields(obs["teacher"])
            if step % args.every == 0:
                t_tw, s_tw = (asked_twist(a, teacher, s["arm_qpos"], mode, scale)[0] for a in (label, act))
                off = (s["object"] - s["tcp"])[0] * 100
                to_goal = (s["goal"] - s["object"])[0] * 100
                mm = lambda v: " ".join(f"{float(x) * 1000:+5.0f}" for x in v)  # noqa: E731
                print(f"option {done} step {step:3d}  tcp z {float(s['tcp'][0, 2]):.3f}  object - tcp "
                      f"{float(off[0]):+5.1f} {float(off[1]):+5.1f} {float(off[2]):+5.1f} cm  goal - object "
                      f"{float(to_goal[0]):+5.1f} {float(to_goal[1]):+5.1f} {float(to_goal[2]):+5.1f} cm | move (mm) teacher "
                      f"{mm(t_tw[:3])} student {mm(s_tw[:3])} | arm's yaw (mrad) {mm(t_tw[5:])} / {mm(s_tw[5:])} | "
                      f"grip {float(label[0, GRIP]):+.2f} / "
                      f"{float(act[0, GRIP]):+.2f} | forward {float(label[0, FORWARD]):+.2f} / {float(act[0, FORWARD]):+.2f}",
                      flush=True)
            obs, _, over, extras = venv.step(act)
            step += 1
            if over.any():
                print(f"--- option {done} ended at step {step}: reached {bool(extras['outcome'].option_reached[0])}")
                done, step = done + 1, 0
            obs = give_options(venv, proposer, over, extras["outcome"].episode_over)
    finally:
        env.close()


if __name__ == "__main__":
    main()
