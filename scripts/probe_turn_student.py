"""Probe: does a student distilled from the turning teacher turn its fingers where the teacher does?

docs/results.md ("The turning teacher ..."): the student of the turning teacher (agents/scripted.py,
`pd_ee_delta_pose`) reached 0 of 9 turn options. Two measurements say where it departs from its teacher:

- `rollout`: the student drives held-out hard-scene unblock options (seeded like the test set, as
  `eval.options`), the teacher labels every state it visits. Per option: its grasp kind
  (option_eval.grasp_kinds), how it ended, the fingers' closing angle (world, rad) every 10 steps, and
  on the steps where the teacher turns (|its yaw command| > 0.5) the share where the student turns
  the same way (its yaw command of the same sign and > 0.25).
- `fit`: the same agreement on the distill stage's own labelled states (its `dagger_dataset.pt`),
  by what the teacher says there: turn to close along x, turn back to close along y, or no turn.
  A student that agrees on its own data and not on held-out scenes has not generalised the turn.

`python scripts/probe_turn_student.py rollout --checkpoint runs/O3FGrasp-v0/distill-turn --turn-options 4`
`python scripts/probe_turn_student.py fit --checkpoint runs/O3FGrasp-v0/distill-turn`
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

YAW = 5  # pd_ee_delta_pose's action: xyz, the rotation's world x y z, the gripper


def agreement(student: torch.Tensor, teacher: torch.Tensor) -> tuple[int, float]:
    """Over the states where the teacher turns (|yaw| > 0.5): how many, and the share where the student
    turns the same way (its yaw of the same sign, > 0.25)."""
    turning = teacher[:, YAW].abs() > 0.5
    same = (student[turning, YAW] * teacher[turning, YAW].sign()) > 0.25
    return int(turning.sum()), float(same.float().mean()) if turning.any() else float("nan")


def rollout(args) -> None:
    from o3f_maniskill.agents.policy import OptionPolicy
    from o3f_maniskill.agents.proposers import SampledOptions, give_options, start_options
    from o3f_maniskill.agents.scripted import scripted_executor_for
    from o3f_maniskill.batched_env import make_vec_env
    from o3f_maniskill.evaluation import TEST_SEED_BASE, load_run, resolve_checkpoints
    from o3f_maniskill.executor_env import ExecutorVecEnv
    from o3f_maniskill.option_eval import grasp_kinds, outcome_kinds
    from o3f_maniskill.primitives import closing_angle
    from o3f_maniskill.states import teacher_fields

    path = resolve_checkpoints(args.checkpoint, "O3FGrasp-v0")[0]
    run = load_run(path, "O3FGrasp-v0", None, "learned")
    o3f = dict(run.o3f, sampler=dict(run.o3f["sampler"], modes=["unblock"]))
    env = make_vec_env("O3FGrasp-v0", 2, backend="cpu", device="cpu", level="hard", control_mode="pd_ee_delta_pose")
    try:
        venv = ExecutorVecEnv(env, o3f, seed=TEST_SEED_BASE, deploy=True)
        teacher, student = scripted_executor_for(run.agent, venv), OptionPolicy.load(path, venv).act
        proposer = SampledOptions.for_env(venv, seed=TEST_SEED_BASE)
        obs = start_options(venv, proposer)
        kinds = grasp_kinds(obs["teacher"], True)
        steps = [[] for _ in range(2)]  # per env: (student action, teacher label, closing angle) of its option
        turns, ended = 0, 0
        with torch.inference_mode():
            while turns < args.turn_options and ended < args.max_options:
                act, label = student(obs), teacher(obs)
                angle = closing_angle(teacher_fields(obs["teacher"])["tcp_quat"])
                for e in range(2):
                    steps[e].append((act[e], label[e], float(angle[e])))
                obs, _, over, extras = venv.step(act)
                for e, result in enumerate(outcome_kinds(extras["outcome"])):
                    if result is None:
                        continue
                    a, lab, ang = zip(*steps[e])
                    n, same = agreement(torch.stack(a), torch.stack(lab))
                    print(f"{kinds[e]:6s} {result:15s} {len(a):3d} steps; teacher turns on {n:3d}, student the same way on "
                          f"{100 * same:5.1f} %; closing angle every 10 steps: {[round(x, 2) for x in ang[::10]]}")
                    turns += kinds[e] == "turn"
                    ended += 1
                    steps[e] = []
                if over.any():
                    obs = give_options(venv, proposer, over, extras["outcome"].episode_over)
                    fresh = grasp_kinds(obs["teacher"], True)
                    kinds = [fresh[e] if over[e] else kinds[e] for e in range(2)]
    finally:
        env.close()


def fit(args) -> None:
    from tensordict import TensorDict

    from o3f_maniskill.agents.checkpoint import load_checkpoint, newest_checkpoint
    from o3f_maniskill.agents.o3f_runner import DAGGER_DATASET
    from o3f_maniskill.agents.policy import _build_actor

    run = Path(args.checkpoint)
    path = newest_checkpoint(run) if run.is_dir() else run
    data = load_checkpoint(path.parent / DAGGER_DATASET)["dataset"]
    n, labels = int(data["size"]), data["labels"]
    obs = TensorDict(data["observations"], batch_size=[n]).exclude("teacher")
    state = load_checkpoint(path)
    actor = _build_actor(state["cfg"]["executor"], obs[:2], labels.shape[1])
    actor.load_state_dict(state["executor"]["actor_state_dict"])
    with torch.inference_mode():
        pred = torch.cat([actor.eval()(obs[i:i + 512]) for i in range(0, n, 512)])
    print(f"{path}: {n} labelled states")
    for name, mask in (("turn to close along x", labels[:, YAW] < -0.5), ("turn back to close along y", labels[:, YAW] > 0.5)):
        count, same = agreement(pred[mask], labels[mask])
        print(f"teacher: {name}: {count} states, student the same way on {100 * same:.1f} %")
    still = labels[:, YAW].abs() < 0.1
    print(f"teacher: no turn: {int(still.sum())} states, student turns (|yaw| > 0.25) on "
          f"{100 * float((pred[still, YAW].abs() > 0.25).float().mean()):.1f} %")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="what", required=True)
    r = sub.add_parser("rollout", help="the student on held-out hard-scene unblock options")
    r.add_argument("--checkpoint", required=True, help="a pd_ee_delta_pose distill run (folder or model_<i>.pt)")
    r.add_argument("--turn-options", type=int, default=4, help="stop once this many turn options have ended")
    r.add_argument("--max-options", type=int, default=200, help="or once this many options have ended")
    f = sub.add_parser("fit", help="the student on its distill stage's labelled states")
    f.add_argument("--checkpoint", required=True, help="a distill run folder (its dagger_dataset.pt) or a model_<i>.pt in it")
    args = parser.parse_args()
    torch.set_num_threads(1)
    (rollout if args.what == "rollout" else fit)(args)


if __name__ == "__main__":
    main()
