"""The executor alone on sampled options: `python eval.py env=O3FGrasp-v0 checkpoint=<run | scripted>
eval.options=300`.

No planner: the executor-training sampler (sampling.py; modes from `eval.option_modes`, else the
run's O3F config) draws the options on held-out scenes (seeded like the test set, never a training
seed), and the executor acts deterministically (`eval.stochastic=true`: its actions sampled, seeded
with the test-set seed; not for the scripted teacher); each env's first ceil(N / envs) options count (so
N rounded up to a multiple of the env count: counting the first N to end anywhere would favour
the quick ones). Reported,
overall, per sampler mode, per goal kind (table spot, stack top, in the air, the task's own
lift) and per grasp kind (when the option began, `turn`, for an executor that turns its gripper
(a Panda on pd_ee_delta_pose): a neighbour stood in a finger's column of the grasp closing along
y, and none in those of the grasp along x: states.grasp_turn; `push`: the grasp along y (and, for
a turning executor, the one along x) could not take it, and a side to push it from was free: the
teacher's push_dir, states.push_direction; `direct`: the rest, including blocked objects with no free side and the
task's own lift; for the turning Fetch (pd_joint_delta_pos, pd_ee_twist) `push` where its teacher pushes, `tight`
where neither axis leaves its fingers room (states.finger_room), `turn` where x has more room than
y, `direct` the rest): option success (beta reached), failures by reason (another object displaced, an object
dropped off the table, the robot hitting the table), time-outs (T_max steps), options cut short by
their episode ending for another reason (the task completing mid-option), and steps per option.
`checkpoint=scripted` evaluates the scripted teacher (agents/scripted.py) on the same options.
"""

from __future__ import annotations

import functools
import json
from collections import Counter, defaultdict
from pathlib import Path

import torch

from o3f_maniskill.arm_twist import JOINT_MODE, TWIST_MODE
from o3f_maniskill.states import teacher_fields

RESULTS = ("reached", "displaced", "dropped", "table_collision", "timeout", "cut")


def outcome_kinds(outcome) -> list[str | None]:
    """Per env, how its option ended (one of RESULTS), None where it has not."""
    kinds: list[str | None] = [None] * outcome.option_over.shape[0]
    for e in outcome.option_over.nonzero().flatten().tolist():  # only the ended ones: few per step
        if outcome.option_reached[e]:
            kinds[e] = "reached"
        elif outcome.option_failed[e]:
            kinds[e] = ("dropped" if outcome.fail_dropped[e] else
                        "table_collision" if outcome.fail_table_collision[e] else "displaced")
        else:
            kinds[e] = "timeout" if outcome.option_out_of_time[e] else "cut"
    return kinds


def goal_kinds(teacher: torch.Tensor, support_gap: float) -> list[str]:
    """Per env, the kind of its option's goal from the executor observation's teacher group: lift
    (the task's own move), air (more than `support_gap` above what is under it), stack (resting on
    another object's top) or table."""
    s = teacher_fields(teacher)
    lift = s["is_task"][:, 0] > 0.5
    bottom, support = s["goal"][:, 2] - s["half_height"][:, 0], s["goal_support"][:, 0]
    air = bottom > support + support_gap
    stack = (support > 0) & ((bottom - support).abs() <= support_gap)
    return ["lift" if li else "air" if a else "stack" if st else "table"
            for li, a, st in zip(lift.tolist(), air.tolist(), stack.tolist())]


def grasp_kinds(teacher: torch.Tensor, turns: bool) -> list[str]:
    """Per env, from the teacher group: for an executor that can turn its gripper (`turns`) `turn` where
    a grasp closing along x takes the option's object and one along y cannot (grasp_turn); else `push`
    where push_dir is set (the y grasp cannot take it as it stands, and a side to push it from is
    free); else `direct`. On a mobile robot that turns (its group has grasp_room): `push` where the
    teacher pushes (push_dir set, grasp_turn not), else `tight` where neither axis leaves the fingers
    room (finger_room < 0 both ways), else `turn` where x has more room than y (the Fetch teacher
    closes along x), else `direct`."""
    s = teacher_fields(teacher)
    if turns and "grasp_room" in s:
        pushed = ((s["push_dir"][:, 0] != 0) & (s["grasp_turn"][:, 0] < 0.5)).tolist()
        return ["push" if p else "tight" if max(rx, ry) < 0 else "turn" if rx > ry else "direct"
                for p, (rx, ry) in zip(pushed, s["grasp_room"].tolist())]
    return ["turn" if turns and t > 0.5 else "push" if p != 0 else "direct"
            for t, p in zip(s["grasp_turn"][:, 0].tolist(), s["push_dir"][:, 0].tolist())]


TURNING_MODES = {"panda": ("pd_ee_delta_pose",), "fetch": (JOINT_MODE, TWIST_MODE)}


def can_turn(venv) -> bool:
    """Whether `venv`'s executor can turn its gripper, by its control mode: a Panda on pd_ee_delta_pose, a
    Fetch on pd_joint_delta_pos or pd_ee_twist (its teacher's two turning modes)."""
    robot, mode = venv.env.task_cfg.get("robot_uids"), venv.env.task_cfg.get("control_mode")
    return mode in TURNING_MODES.get(robot, ())


def run_options(venv, act, proposer, per_env: int, support_gap: float, progress=None) -> list[dict]:
    """Step `venv` with `act(obs) -> actions` on `proposer`'s options until every env has ended
    `per_env` options; one record per option (env, sampler mode, goal kind, grasp kind, result,
    steps), each env's first `per_env`."""
    from o3f_maniskill.agents.proposers import give_options, start_options
    from o3f_maniskill.sampling import SAMPLER_MODES

    turns = can_turn(venv)

    def labels(obs):
        modes = [SAMPLER_MODES[int(m)] for m in proposer.sampler.episode_mode]
        return list(zip(modes, goal_kinds(obs["teacher"], support_gap), grasp_kinds(obs["teacher"], turns)))

    records: list[dict] = []
    counted = [0] * venv.num_envs
    obs = start_options(venv, proposer)
    current = labels(obs)
    with torch.inference_mode():
        while min(counted) < per_env:
            obs, _, over, extras = venv.step(act(obs))
            outcome = extras["outcome"]
            for e, kind in enumerate(outcome_kinds(outcome)):
                if kind is not None and counted[e] < per_env:
                    counted[e] += 1
                    records.append(dict(env=e, mode=current[e][0], goal=current[e][1], grasp=current[e][2],
                                        result=kind, steps=int(outcome.option_length[e])))
                    if progress is not None:
                        progress.update(1)
            if over.any():
                obs = give_options(venv, proposer, over, outcome.episode_over)
                fresh = labels(obs)
                current = [fresh[e] if over[e] else current[e] for e in range(len(current))]
    return records


def summarize_options(records: list[dict]) -> dict:
    """Rates of each result overall, per sampler mode, per goal kind and per grasp kind."""
    def rates(rows):
        n = len(rows)
        counts = Counter(r["result"] for r in rows)
        out = {f"{k}_rate": counts[k] / n for k in RESULTS} if n else {}
        out.update(options=n, mean_steps=sum(r["steps"] for r in rows) / n if n else None)
        return out

    groups = {"mode": defaultdict(list), "goal": defaultdict(list), "grasp": defaultdict(list)}
    for r in records:
        for key, rows in groups.items():
            rows[r[key]].append(r)
    return dict(overall=rates(records), **{f"by_{k}": {name: rates(rows) for name, rows in sorted(v.items())}
                                             for k, v in groups.items()})


def markdown_options(summary: dict, title: str) -> str:
    head = "| options | n | reached | displaced | dropped | table coll. | time-out | cut | steps |"
    lines = [f"### {title}", "", head, "|" + "---|" * 9]

    def row(name, r):
        cells = [f"{100 * r[f'{k}_rate']:.1f}" for k in RESULTS]
        return f"| {name} | {r['options']} | " + " | ".join(cells) + f" | {r['mean_steps']:.1f} |"

    lines.append(row("**all**", summary["overall"]))
    for key in ("by_mode", "by_goal", "by_grasp"):
        for name, r in summary[key].items():
            lines.append(row(f"{key[3:]}: {name}", r))
    return "\n".join(lines)


def evaluate_options(cfg: dict) -> dict:
    """eval.py with eval.options=N: see the module docstring. Writes options.json, options.md,
    options.csv into the out folder."""
    from tqdm import tqdm

    from o3f_maniskill.agents.launch import resolve_backend
    from o3f_maniskill.agents.proposers import SampledOptions
    from o3f_maniskill.agents.scripted import scripted_executor_for
    from o3f_maniskill.batched_env import make_vec_env
    from o3f_maniskill.config import load_o3f_config, load_agent_config
    from o3f_maniskill.evaluation import (RULE_SWITCHES, TEST_SEED_BASE, SET_STRIDE, check_action_settings,
                                          check_switches, env_kwargs, load_run, resolve_checkpoints, sampling_seed,
                                          spelled)
    from o3f_maniskill.executor_env import ExecutorVecEnv
    from o3f_maniskill.tables import to_csv

    env_cfg, ev, seed = cfg["env"], cfg["eval"], cfg["seed"]
    env_id, n = env_cfg["env_id"], ev["options"]
    if not isinstance(n, int) or n < 1:
        raise ValueError(f"eval.options={n!r}: a positive number of options (or null for the task's test set)")
    tolerance = ev["option_tolerance"]
    if tolerance not in ("train", "deploy"):
        raise ValueError(f"eval.option_tolerance={tolerance!r}; allowed: train, deploy")
    backend, num_envs, device = resolve_backend(ev)
    num_envs = min(num_envs, n)
    per_env = -(-n // num_envs)
    scripted = cfg["checkpoint"] == "scripted"
    if ev.get("executor", "auto") not in ("auto", "learned"):
        raise ValueError(f"eval.executor={ev['executor']!r} with eval.options=N: a checkpoint's learned executor is "
                         "evaluated (auto or learned); the scripted teacher is checkpoint=scripted")
    check_switches(ev)
    if ev.get("free_goals") is not None:  # the sampler's goals go through no planner's option map
        raise ValueError(f"eval.free_goals={str(ev['free_goals']).lower()} with eval.options=N: the executor alone, "
                         "on sampled options, has no planner whose goals to project; leave it null")
    if ev["planner_stochastic"]:
        raise ValueError("eval.planner_stochastic=true with eval.options=N: the executor alone, on sampled options, "
                         "has no planner; leave one of them out")
    for key in RULE_SWITCHES:
        if ev.get(key) is not None:
            raise ValueError(f"eval.{key}={spelled(ev[key])} with eval.options=N: the executor alone, on sampled "
                             "options, has no planner; leave it null")
    if scripted and ev["stochastic"]:
        raise ValueError("eval.stochastic=true with checkpoint=scripted: the scripted teacher has no action "
                         "distribution to sample; leave one of them out")
    if scripted:
        agent, o3f = load_agent_config("o3f"), load_o3f_config("cpu" if backend == "cpu" else "default")
        title, out_dir = "Scripted teacher", Path(ev["out_dir"] or Path("runs") / env_id / "eval" / "scripted")
        kwargs = dict(env_cfg["task"])
        check_action_settings(kwargs, f"{env_id} (the scripted teacher's {kwargs.get('control_mode')})")
    else:
        paths = resolve_checkpoints(cfg["checkpoint"], cfg["env"]["env_id"])
        if len(paths) != 1:
            raise ValueError(f"eval.options evaluates one executor: checkpoint={cfg['checkpoint']!r} names {len(paths)}")
        path = paths[0]
        run = load_run(path, env_id, ev.get("method"), "learned")
        if run.agent["mode"] in ("flat", "vpg") or run.executor == "scripted":
            raise ValueError(f"checkpoint {str(path)!r} (mode {run.agent['mode']}, executor {run.executor}) has no "
                             "learned option executor: eval.options wants an O3F run with a learned executor, "
                             "or checkpoint=scripted")
        agent, o3f = run.agent, run.o3f
        title = f"{run.method} executor ({path.parent.name}/{path.name})" + ", sampled actions" * ev["stochastic"]
        out_dir = Path(ev["out_dir"] or path.parent / "eval" /
                       f"{path.stem}-options-seed{seed}{'-stochastic' * ev['stochastic']}")
        kwargs = env_kwargs(env_cfg, run, o3f["rewards"]["executor"]["variant"] == "authors")
    if kwargs.get("hold_orientation"):  # ours: the hand turned back (o3f_maniskill/held_orientation.py; env_kwargs: as trained)
        title += " (held orientation)"
        out_dir = out_dir if ev["out_dir"] else out_dir.with_name(f"{out_dir.name}-held")
    elif not scripted and run.actions.get("hold_orientation"):  # trained with it, evaluated without
        out_dir = out_dir if ev["out_dir"] else out_dir.with_name(f"{out_dir.name}-not_held")
    floor = env_cfg["task"].get("gripper_floor")  # ours, a safety limit the task applies (o3f_maniskill/gripper_floor.py)
    if floor is not None:
        title += f" (gripper floor {floor:g} m, scripted)"
        out_dir = out_dir if ev["out_dir"] else out_dir.with_name(f"{out_dir.name}-gripper_floor{floor:g}")
    if ev["option_modes"]:
        o3f = dict(o3f, sampler=dict(o3f["sampler"], modes=list(ev["option_modes"])))
    env = make_vec_env(env_id, num_envs, backend=backend, device=device, **kwargs)
    try:
        held_out = TEST_SEED_BASE + seed * SET_STRIDE  # the test set's seed range: no training seed
        venv = ExecutorVecEnv(env, o3f, seed=held_out, deploy=tolerance == "deploy")
        if scripted:
            act = scripted_executor_for(agent, venv)
        else:
            from o3f_maniskill.agents.policy import OptionPolicy
            act = functools.partial(OptionPolicy.load(path, venv).act, stochastic=ev["stochastic"])
        proposer = SampledOptions.for_env(venv, seed=held_out)
        title += f", {venv.env.task_cfg.get('control_mode')} ({venv.num_actions}-D actions)"
        print(f"[o3f] executor on sampled options, {env_id}: {title}, {per_env * num_envs} options ({per_env} per "
              f"env), modes {o3f['sampler']['modes']}, {tolerance} tolerance ({venv.tolerance} m), {num_envs} envs; "
              f"out {out_dir}")
        with tqdm(total=per_env * num_envs, desc="options", unit="option", disable=not ev["progress"]) as bar, \
                sampling_seed(seed):  # eval.stochastic's draws
            records = run_options(venv, act, proposer, per_env, load_agent_config("o3f")["scripted_executor"]["support_gap"],
                                  progress=bar)
    finally:
        env.close()
    summary = dict(env_id=env_id, executor=title, seed=seed, tolerance=tolerance, tolerance_m=venv.tolerance,
                   modes=list(o3f["sampler"]["modes"]), **summarize_options(records))
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "options.json").write_text(json.dumps(summary, indent=2))
    (out_dir / "options.csv").write_text(to_csv(records))
    text = markdown_options(summary, f"{title}: {env_id}, {tolerance} tolerance, seed {seed}")
    (out_dir / "options.md").write_text(text + "\n")
    print(text)
    return dict(summary=summary, out_dir=str(out_dir))
