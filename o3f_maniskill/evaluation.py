"""Evaluation (what `python eval.py` runs): a seeded test set kept apart from training, batched
episodes, the paper's tables (Tables I-III) with mean +- std over training seeds.

Test set. `env/<ID>.yaml` names the task's test suites (for O3FGrasp-v0 the levels easy / medium /
hard, random scenes, and the authors' six fixed layouts) as reset options. Episode k of suite s
(its position in that list) under test-set seed `seed` starts from episode seed

    2**31 + seed * 100_000 + s * 10_000 + k

ManiSkill draws every training episode seed from [0, 2**31) (each env's main RNG; train.py seeds
env i with seed + i, checked to stay below 2**31), so no training episode can be a test episode.
Every episode is its own seeded reset (`BatchedEnv.plan_episodes`), whichever env runs it, so its
scene is the same for any number of envs. Same checkpoint + same test-set seed + same num_envs and
backend = the same numbers, exactly. With another num_envs an episode follows another history in
its env, and PhysX carries solver state over resets (measured: 2e-5 apart after 60 steps of the
same actions from the same reset), so lengths can differ by a few steps and, rarely, outcomes.
Episodes are handed to envs as they free up and each planned episode is counted once, so short
episodes are not over-represented.

The policies act deterministically (the planner's Beta mean, the executor's Gaussian mean) with the
deployment tolerance of the option layer (options.tolerance_deploy).
"""

from __future__ import annotations

import csv
import datetime
import io
import json
import math
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import torch
import yaml

TEST_SEED_BASE = 2**31  # ManiSkill's training episode seeds are < 2**31
SUITE_STRIDE = 10_000  # episodes per suite at most
SET_STRIDE = 100_000  # one test-set seed spans up to 10 suites
MAX_TEST_SEED = (2**32 - 1 - TEST_SEED_BASE) // SET_STRIDE - 1  # numpy seeds must stay below 2**32
SPARE_SEED = 2**32 - 1  # envs with no test episode left run this one (minus the env index), uncounted
STATS = ("success", "fail_dropped", "fail_table_collision", "decision_limit", "options_per_episode",
         "executor_success", "episode_length")


@dataclass(frozen=True)
class EvalEpisode:
    suite: str  # e.g. "hard" or "layout3"
    level: str
    index: int  # within its suite
    seed: int
    options: dict = field(compare=False)  # the reset options, e.g. {"level": "hard"}


def build_test_set(env_cfg: dict, seed: int, episodes: int, fixed_episodes: int, suites: list | None = None
                  ) -> list[EvalEpisode]:
    """The test set: `episodes` per random suite, `fixed_episodes` per fixed scene, in suite order."""
    all_suites = env_cfg["test_suites"]
    names = list(all_suites) if suites is None else list(suites)
    unknown = [s for s in names if s not in all_suites]
    if unknown:
        raise ValueError(f"eval.suites: unknown {unknown}; allowed: {list(all_suites)}")
    if not isinstance(seed, int) or not 0 <= seed <= MAX_TEST_SEED:
        raise ValueError(f"seed={seed!r}: the test-set seed must be an int in 0..{MAX_TEST_SEED}")
    for key, n in (("eval.episodes", episodes), ("eval.fixed_episodes", fixed_episodes)):
        if not isinstance(n, int) or not 0 <= n <= SUITE_STRIDE:
            raise ValueError(f"{key}={n!r}: an int in 0..{SUITE_STRIDE}")
    out = []
    for name in names:
        s = list(all_suites).index(name)
        spec = all_suites[name]
        count = fixed_episodes if spec.get("fixed") else episodes
        out += [EvalEpisode(name, spec["level"], k, TEST_SEED_BASE + seed * SET_STRIDE + s * SUITE_STRIDE + k,
                            dict(spec["reset"])) for k in range(count)]
    if not out:
        raise ValueError("the test set is empty: raise eval.episodes / eval.fixed_episodes or list eval.suites")
    return out


# ---------------------------------------------------------------------- running episodes
class O3FAgent:
    """An option policy for `run_episodes`: the checkpoint's planner picks options; its executor (or
    the scripted one it was trained over) moves the robot. A flat policy (agent=ppo, on a FlatVecEnv)
    has no planner: its one level acts every control step."""

    def __init__(self, policy, scripted=None, stochastic: bool = False):
        self.policy, self.scripted, self.stochastic = policy, scripted, stochastic

    def begin(self, venv) -> None:
        if self.policy.planner is not None:
            venv.restart(self.policy.options(venv))

    def act(self, venv, obs):
        return self.scripted(venv) if self.scripted is not None else self.policy.act(obs, self.stochastic)


def run_episodes(venv, agent, episodes: list[EvalEpisode], progress=None, before_step=None) -> list[dict]:
    """Run every test episode once on `venv` (an ExecutorVecEnv) with `agent`; one record each, in
    test-set order. `before_step(venv, running)` is called before each step (videos)."""
    env, n = venv.env, venv.num_envs
    queue = iter(episodes)
    running = [next(queue, None) for _ in range(n)]
    upcoming = [next(queue, None) for _ in range(n)]

    def plan(eps):
        return [(e.seed, dict(e.options)) if e is not None else (SPARE_SEED - i, {}) for i, e in enumerate(eps)]

    # A PhysX scene that has never stepped steps differently (2e-5 after 60 steps, measured) from one
    # that has: one step first, so that no test episode is the odd one out for running first.
    env.step(torch.zeros(n, env.action_dim, device=venv.device))
    env.plan_episodes(plan(running))
    agent.begin(venv)
    obs = venv.reset()
    env.plan_episodes(plan(upcoming))
    counts = {k: torch.zeros(n, dtype=torch.long, device=venv.device) for k in ("reached", "failed", "timed_out", "ended")}
    records = []
    while any(e is not None for e in running):
        if before_step is not None:
            before_step(venv, running)
        obs, _, option_over, extras = venv.step(agent.act(venv, obs))
        o = extras["options"]
        # VPG's env returns episode ends as dones: each of its decisions ends an "option" (o["ended"])
        for key, flag in (("reached", o["reached"]), ("failed", o["failed"]), ("timed_out", o["out_of_time"]),
                          ("ended", o.get("ended", option_over))):
            counts[key] = counts[key] + flag.long()
        ep = extras["episodes"]
        if not ep["ended"].any():
            continue
        ep = {k: v.cpu() for k, v in ep.items()}
        c = {k: v.cpu() for k, v in counts.items()}
        for i in ep["ended"].nonzero().flatten().tolist():
            if running[i] is not None:
                records.append(dict(suite=running[i].suite, level=running[i].level, index=running[i].index,
                                    seed=running[i].seed, success=bool(ep["success"][i]),
                                    fail_dropped=bool(ep["fail_dropped"][i]),
                                    fail_table_collision=bool(ep["fail_table_collision"][i]),
                                    decision_limit=bool(ep["decision_limit"][i]), options=int(ep["options"][i]),
                                    length=int(ep["length"][i]), options_reached=int(c["reached"][i]),
                                    options_failed=int(c["failed"][i]), options_timed_out=int(c["timed_out"][i]),
                                    options_ended=int(c["ended"][i])))
                if progress is not None:
                    progress.update(1)
            running[i], upcoming[i] = upcoming[i], next(queue, None)
        ended = extras["episodes"]["ended"]
        counts = {k: torch.where(ended, 0, v) for k, v in counts.items()}
        env.plan_episodes(plan(upcoming))
    order = {(e.suite, e.index): j for j, e in enumerate(episodes)}
    return sorted(records, key=lambda r: order[(r["suite"], r["index"])])


# ---------------------------------------------------------------------- statistics
def summarize(records: list[dict]) -> dict:
    """One suite's figures for one checkpoint: rates in [0, 1], means per episode."""
    n = len(records)
    mean = lambda key: sum(float(r[key]) for r in records) / n  # noqa: E731
    ended = sum(r["options_ended"] for r in records)
    return dict(episodes=n, success=mean("success"), fail_dropped=mean("fail_dropped"),
                fail_table_collision=mean("fail_table_collision"), decision_limit=mean("decision_limit"),
                options_per_episode=mean("options"),
                executor_success=sum(r["options_reached"] for r in records) / ended if ended else None,
                episode_length=mean("length"))


def mean_std(values: list) -> dict:
    """Mean and sample standard deviation (ddof 1; None for a single value) over training seeds."""
    values = [v for v in values if v is not None]
    if not values:
        return dict(mean=None, std=None, n=0)
    m = sum(values) / len(values)
    std = math.sqrt(sum((v - m) ** 2 for v in values) / (len(values) - 1)) if len(values) > 1 else None
    return dict(mean=m, std=std, n=len(values))


def aggregate(per_run: list[dict], columns: list[str], fixed: list[str] = ()) -> dict:
    """Per suite and stat, mean +- std over the runs (checkpoints) of one method; `average` is the
    success averaged over the table's columns in each run (the paper's Average, Table II), then over
    runs; `average_fixed` the same over the fixed scenes given (Table I's Average over its scenes)."""
    suites = list(per_run[0])
    out = {s: {k: mean_std([r[s][k] for r in per_run]) for k in STATS} for s in suites}
    for key, cols in (("average", list(columns)), ("average_fixed", list(fixed))):
        if cols and all(c in suites for c in cols):  # an average over some of the levels would mislead
            out[key] = {"success": mean_std([sum(r[c]["success"] for c in cols) / len(cols) for r in per_run])}
    return out


# ---------------------------------------------------------------------- tables
def _pct(ms: dict) -> str:
    if ms["mean"] is None:
        return "-"
    return f"{100 * ms['mean']:.1f}" + (f" ± {100 * ms['std']:.1f}" if ms["std"] is not None else "")


def _paper(cell) -> str:
    if cell is None:
        return "-"
    mean, std = cell
    return f"*{mean:g}*" if std is None else f"*{mean:g} ± {std:g}*"


def _num(ms: dict) -> str:
    if ms["mean"] is None:
        return "-"
    return f"{ms['mean']:.1f}" + (f" ± {ms['std']:.1f}" if ms["std"] is not None else "")


def markdown(results: dict) -> str:
    """The tables people paste: success per level (Table II's format), per fixed scene, and the counts."""
    env_cfg, methods = results["test_set"], results["methods"]
    suites = env_cfg["suites"]
    fixed = [s for s in suites if env_cfg["fixed"][s]]
    columns = [c for c in env_cfg["columns"] if c in suites]
    runs = {m: len(v["checkpoints"]) for m, v in methods.items()}
    over = ", ".join(f"{m}: {n} checkpoint{'s' * (n > 1)}" for m, n in runs.items())
    lines = [f"### {results['env_id']}: success rate (%), test-set seed {results['seed']}, mean ± std over "
             f"training seeds ({over})", ""]

    def table(cols, title_cols, average):
        head = ["Method", *title_cols] + (["Average"] if average else [])
        rows = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for m, v in methods.items():
            agg = v["aggregate"]
            cells = [_pct(agg[c]["success"]) if c in agg else "-" for c in cols]
            if average:
                cells.append(_pct(agg[average]["success"]) if average in agg else "-")
            rows.append("| " + " | ".join([m, *cells]) + " |")
        for name, row in (results.get("paper") or {}).items():  # the paper's own figures, for comparison
            if any(c in row for c in cols):
                cells = [_paper(row.get(c)) for c in cols] + ([_paper(row.get(average))] if average else [])
                rows.append("| " + " | ".join([f"*{name} (paper)*", *cells]) + " |")
        return rows

    if columns:
        n = {env_cfg["counts"][c] for c in columns}
        lines += [f"Random scenes per level: {', '.join(map(str, sorted(n)))} episodes each.", ""]
        average = "average" if columns == list(env_cfg["columns"]) else None
        lines += table(columns, [c.capitalize() for c in columns], average) + [""]
    if fixed:
        lines += [f"Fixed scenes: {env_cfg['counts'][fixed[0]]} episodes each (the same scene; what the task "
                  "randomises around it varies: the robot's start, object offsets).", ""]
        lines += table(fixed, [f"{s} ({env_cfg['levels'][s]})" for s in fixed], "average_fixed") + [""]
    lines += ["Counts per suite: failure reasons and decision limit (% of episodes), options per episode, "
              "executor success per option (%), episode length (env steps).", ""]
    head = ["Method", "Suite", "Episodes", "Success", "Dropped", "Collision", "Decision limit", "Options/episode",
            "Executor success/option", "Length"]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for m, v in methods.items():
        agg = v["aggregate"]
        for s in suites:
            a = agg[s]
            lines.append("| " + " | ".join([m, s, str(env_cfg["counts"][s]), _pct(a["success"]), _pct(a["fail_dropped"]),
                                            _pct(a["fail_table_collision"]), _pct(a["decision_limit"]),
                                            _num(a["options_per_episode"]), _pct(a["executor_success"]),
                                            _num(a["episode_length"])]) + " |")
    return "\n".join(lines) + "\n"


def _csv(rows: list[dict]) -> str:
    buf = io.StringIO()
    if rows:
        w = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    return buf.getvalue()


def write_results(results: dict, out_dir: Path) -> dict[str, Path]:
    """results.md, results.json, summary.csv (method x suite, mean and std), runs.csv (checkpoint x
    suite) and episodes.csv (one row per test episode per checkpoint) in out_dir."""
    out_dir.mkdir(parents=True, exist_ok=True)
    summary_rows, run_rows, episode_rows = [], [], []
    for m, v in results["methods"].items():
        for s, stats in v["aggregate"].items():
            row = dict(method=m, suite=s, checkpoints=len(v["checkpoints"]))
            for k in STATS:
                if k in stats:
                    row[f"{k}_mean"], row[f"{k}_std"] = stats[k]["mean"], stats[k]["std"]
                else:
                    row[f"{k}_mean"] = row[f"{k}_std"] = None
            summary_rows.append(row)
        for ck in v["checkpoints"]:
            run_rows += [dict(method=m, checkpoint=ck["path"], suite=s, **stats) for s, stats in ck["suites"].items()]
            episode_rows += [dict(method=m, checkpoint=ck["path"], **r) for r in ck["episodes"]]
    paths = dict(md=out_dir / "results.md", json=out_dir / "results.json", summary_csv=out_dir / "summary.csv",
                 runs_csv=out_dir / "runs.csv", episodes_csv=out_dir / "episodes.csv")
    paths["md"].write_text(markdown(results))
    paths["json"].write_text(json.dumps(results, indent=2))
    paths["summary_csv"].write_text(_csv(summary_rows))
    paths["runs_csv"].write_text(_csv(run_rows))
    paths["episodes_csv"].write_text(_csv(episode_rows))
    return paths


# ---------------------------------------------------------------------- eval.py
@dataclass
class Run:
    """One checkpoint and what its run folder says about how it was trained."""

    path: Path
    method: str
    o3f: dict
    executor: str  # learned | scripted
    agent: dict


def resolve_checkpoints(spec) -> list[Path]:
    """checkpoint=PATH or [PATH, ...]; a run folder stands for its newest model_<i>.pt."""
    from o3f_maniskill.agents.checkpoint import CheckpointError, newest_checkpoint

    if spec is None or spec == "???" or spec == []:
        raise ValueError("checkpoint=PATH is required: a model_<i>.pt, a run folder, or a list [a,b,...] "
                         "(one per training seed)")
    paths = []
    for item in spec if isinstance(spec, (list, tuple)) else [spec]:
        p = Path(str(item))
        if p.is_dir():
            newest = newest_checkpoint(p)
            if newest is None:
                raise CheckpointError(f"checkpoint={str(item)!r}: a folder without any model_<i>.pt")
            p = newest
        elif not p.is_file():
            raise CheckpointError(f"checkpoint={str(item)!r}: no such file or folder")
        paths.append(p)
    return paths


def load_run(path: Path, env_id: str, method: str | None = None, executor: str = "auto") -> Run:
    """`executor`: auto (as the run trained: train.executor), learned or scripted."""
    from o3f_maniskill.agents.checkpoint import CheckpointError

    if executor not in ("auto", "learned", "scripted"):
        raise ValueError(f"eval.executor={executor!r}; allowed: auto, learned, scripted")
    cfg_path = path.parent / "config.yaml"
    if not cfg_path.is_file():
        raise CheckpointError(f"checkpoint {str(path)!r}: its run folder has no config.yaml (train.py writes one); "
                              "eval needs it for the O3F state layer the policy was trained with")
    cfg = yaml.safe_load(cfg_path.read_text())
    if cfg["env"]["env_id"] != env_id:
        raise CheckpointError(f"checkpoint {str(path)!r} was trained on {cfg['env']['env_id']}, not env={env_id}")
    agent = cfg["agent"]
    if executor == "auto":
        executor = cfg["train"].get("executor", "learned")
    if method is None:
        method = agent.get("method", agent["name"])
        if executor == "scripted":  # its planner's numbers say nothing about a learned executor
            method += " (scripted executor)"
    return Run(path, method, cfg["o3f"], executor, agent)


def _make_agent(run: Run, venv, ev: dict, env_id: str):
    from o3f_maniskill.agents.policy import OptionPolicy
    from o3f_maniskill.agents.scripted import ScriptedExecutor
    from o3f_maniskill.agents.vpg import VPGAgent

    if run.agent["mode"] == "vpg":
        return VPGAgent.load(run.path, venv, run.agent, env_id)

    policy = OptionPolicy.load(run.path, venv)  # venv: _make_venv's
    scripted = ScriptedExecutor(run.agent["scripted_executor"]).check(venv) if run.executor == "scripted" else None
    return O3FAgent(policy, scripted, bool(ev["stochastic"]))


def _make_venv(run: Run, env, seed: int):
    """The MDP the run's policy acts on: an ExecutorVecEnv (O3F), a FlatVecEnv (flat PPO), a
    PrimitiveVecEnv (VPG)."""
    from o3f_maniskill.flat_env import FlatVecEnv
    from o3f_maniskill.primitives import PrimitiveVecEnv
    from o3f_maniskill.vec_env import ExecutorVecEnv

    if run.agent["mode"] == "vpg":
        return PrimitiveVecEnv(env, run.o3f, run.agent["primitives"], seed=seed)
    if run.agent["mode"] == "flat":
        return FlatVecEnv(env, run.o3f, seed=seed, reward=run.agent.get("flat_reward", "planner"))
    return ExecutorVecEnv(env, run.o3f, seed=seed, deploy=True)


def _env_kwargs(env_cfg: dict, run: Run, report_grasps: bool) -> dict:
    kwargs = dict(env_cfg["task"], report_object_grasps=report_grasps)
    if run.agent.get("control_mode"):
        kwargs["control_mode"] = run.agent["control_mode"]
    return kwargs


def _out_dir(ev: dict, runs: list[Run], env_id: str, seed: int) -> Path:
    if ev["out_dir"]:
        return Path(ev["out_dir"])
    if len(runs) == 1:
        return runs[0].path.parent / "eval" / f"{runs[0].path.stem}-seed{seed}"
    return Path("runs") / env_id / "eval" / datetime.datetime.now().strftime("%Y%m%d-%H%M%S")


def evaluate(cfg: dict) -> dict:
    """eval.py: every checkpoint on the same test set; tables, JSON and CSV (and videos, OET pictures)."""
    from tqdm import tqdm

    from o3f_maniskill.agents.launch import resolve_backend
    from o3f_maniskill.vec_env import make_vec_env

    env_cfg, ev, seed = cfg["env"], cfg["eval"], cfg["seed"]
    env_id = env_cfg["env_id"]
    runs = [load_run(p, env_id, ev.get("method"), ev["executor"]) for p in resolve_checkpoints(cfg["checkpoint"])]
    episodes = build_test_set(env_cfg, seed, ev["episodes"], ev["fixed_episodes"], ev.get("suites"))
    backend, num_envs, device = resolve_backend(ev)
    num_envs = min(num_envs, len(episodes))
    out_dir = _out_dir(ev, runs, env_id, seed)
    report_grasps = any(r.o3f["rewards"]["executor"]["variant"] == "authors" for r in runs)
    print(f"[o3f] eval {env_id}: {len(runs)} checkpoint(s), {len(episodes)} test episodes each, backend {backend}, "
          f"{num_envs} envs; out {out_dir}")
    suite_names = list(dict.fromkeys(e.suite for e in episodes))
    methods: dict[str, dict] = {}
    env, env_kwargs = None, None
    try:
        for run in runs:
            kwargs = _env_kwargs(env_cfg, run, report_grasps)
            if kwargs != env_kwargs:  # VPG's primitives need another controller than O3F's executor
                if env is not None:
                    env.close()
                env, env_kwargs = make_vec_env(env_id, num_envs, backend=backend, device=device, **kwargs), kwargs
            venv = _make_venv(run, env, seed)
            agent = _make_agent(run, venv, ev, env_id)
            with tqdm(total=len(episodes), desc=f"eval {run.path.parent.name}/{run.path.name}", unit="ep",
                      disable=not ev.get("progress", True)) as bar:
                records = run_episodes(venv, agent, episodes, progress=bar)
            per_suite = {s: summarize([r for r in records if r["suite"] == s]) for s in suite_names}
            methods.setdefault(run.method, dict(checkpoints=[]))["checkpoints"].append(
                dict(path=str(run.path), executor=run.executor, suites=per_suite, episodes=records))
            if ev.get("oet_pictures") and run is runs[0]:
                _oet_pictures(venv, episodes, out_dir)
    finally:
        if env is not None:
            env.close()
    columns = list(env_cfg.get("table_columns", []))
    fixed = [s for s in suite_names if env_cfg["test_suites"][s].get("fixed")]
    for v in methods.values():
        v["aggregate"] = aggregate([ck["suites"] for ck in v["checkpoints"]], columns, fixed)
    results = dict(env_id=env_id, seed=seed, backend=backend, num_envs=num_envs, methods=methods,
                   test_set=dict(suites=suite_names, columns=columns,
                                 fixed={s: bool(env_cfg["test_suites"][s].get("fixed")) for s in suite_names},
                                 levels={s: env_cfg["test_suites"][s]["level"] for s in suite_names},
                                 counts={s: sum(e.suite == s for e in episodes) for s in suite_names},
                                 seed_formula=f"{TEST_SEED_BASE} + seed * {SET_STRIDE} + suite * {SUITE_STRIDE} + k"),
                   paper=env_cfg.get("paper_results") if ev.get("paper_rows", True) else None,
                   config=dict(eval=ev, task=env_cfg["task"]))
    if ev.get("video"):
        results["videos"] = record_videos(cfg, runs[0], out_dir / "videos", backend, device, num_envs)
    paths = write_results(results, out_dir)
    print(markdown(results))
    print(f"[o3f] wrote {', '.join(str(p) for p in paths.values())}")
    return dict(results=results, out_dir=str(out_dir), paths={k: str(p) for k, p in paths.items()})


def _oet_pictures(venv, episodes: list[EvalEpisode], out_dir: Path) -> None:
    """oet_<suite>.png: the planner's OET of each suite's first test scene (what the policy sees)."""
    from o3f_maniskill.plot import oet_figure

    firsts = list({e.suite: e for e in reversed(episodes)}.values())[::-1]
    voxel = venv.states.grid.voxel_size
    for start in range(0, len(firsts), venv.num_envs):
        batch = firsts[start:start + venv.num_envs]
        plan = [(e.seed, dict(e.options)) for e in batch] + [(SPARE_SEED - i, {}) for i in range(venv.num_envs - len(batch))]
        venv.env.plan_episodes(plan)
        venv.reset()
        oet = venv.states.planner_obs(venv.scene_obs)["oet"][:, 0].cpu()
        for i, e in enumerate(batch):
            oet_figure(oet[i], voxel, out_dir / f"oet_{e.suite}.png", f"{e.suite}: test episode 0 (seed {e.seed})")
    venv.env.plan_episodes(None)


def record_videos(cfg: dict, run: Run, video_dir: Path, backend: str, device: str, num_envs: int) -> list[dict]:
    """The first `eval.video_episodes` test episodes of each video suite, rendered with the options
    drawn in: one mp4 per episode on CPU workers, a grid of envs per suite on the GPU."""
    from o3f_maniskill.video import option_recorder
    from o3f_maniskill.vec_env import make_vec_env

    env_cfg, ev = cfg["env"], cfg["eval"]
    suites = ev.get("video_suites") or list(env_cfg.get("table_columns", [])) or list(env_cfg["test_suites"])
    per_suite = int(ev["video_episodes"])
    episodes = build_test_set(env_cfg, cfg["seed"], per_suite, per_suite, suites)
    n = per_suite if backend == "gpu" else min(per_suite, num_envs)
    width, height = ev["video_size"]
    wrap = partial(option_recorder, output_dir=str(video_dir), fps=int(ev["video_fps"]))
    env_kwargs = _env_kwargs(env_cfg, run, run.o3f["rewards"]["executor"]["variant"] == "authors")
    env = make_vec_env(env_cfg["env_id"], n, backend=backend, device=device, wrap=wrap, render_mode="rgb_array",
                       render_backend="gpu",  # Vulkan: the GPU's, or Mesa's lavapipe on CPU machines
                       human_render_camera_configs=dict(width=int(width), height=int(height)), **env_kwargs)
    videos = []
    try:
        venv = _make_venv(run, env, cfg["seed"])
        agent = _make_agent(run, venv, ev, env_cfg["env_id"])
        for suite in suites:
            records = run_episodes(venv, agent, [e for e in episodes if e.suite == suite], before_step=_overlay)
            env.set_wrapper_attr("overlay", [None] * n)  # what runs until the next suite is not kept
            if backend == "gpu":
                name = env._env.env.finish_grid(f"{suite}_grid")
                videos.append(dict(suite=suite, file=name, episodes=records))
            else:
                for r in records:
                    stem = f"{suite}_ep{r['index']:03d}"
                    files = sorted(p.name for p in video_dir.glob(f"{stem}_*.mp4"))
                    videos.append(dict(suite=suite, file=files[-1] if files else None, episodes=[r]))
    finally:
        env.close()
    return videos


def _overlay(venv, running: list) -> None:
    option = getattr(venv, "option", None)  # a flat policy's or VPG's env has none: caption only
    n = venv.num_envs
    goal = option.goal.cpu().tolist() if option is not None else [None] * n
    obj = option.object_index.cpu().tolist() if option is not None else [None] * n
    vpg = hasattr(venv, "decisions")
    count = (venv.options_in_episode if option is not None else venv.decisions + 1 if vpg
             else venv.episode_length_buf).cpu().tolist()
    overlays = []
    for i, e in enumerate(running):
        if e is None:
            overlays.append(dict(goal=goal[i], object_index=obj[i], caption=None, name=None))
            continue
        scene = e.suite if e.suite == e.level else f"{e.suite} ({e.level})"
        where = (f"option {count[i]}/{venv.max_options}" if option is not None else
                 f"decision {count[i]}/{venv.max_decisions}" if vpg else f"step {count[i]}")
        caption = f"{scene} ep {e.index} | {where}"
        overlays.append(dict(goal=goal[i], object_index=obj[i], caption=caption, name=f"{e.suite}_ep{e.index:03d}"))
    venv.env.set_wrapper_attr("overlay", overlays)

