"""Statistics and tables of evaluation.py's records: per suite and checkpoint, mean +- std over
training seeds, the paper's table layout in markdown, and JSON / CSV files."""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path

STATS = ("success", "fail_dropped", "fail_table_collision", "decision_limit", "options_per_episode",
         "executor_success", "repeat_after_unreached", "episode_length")


def summarize(records: list[dict]) -> dict:
    """One suite's figures for one checkpoint: rates in [0, 1], means per episode."""
    n = len(records)
    mean = lambda key: sum(float(r[key]) for r in records) / n  # noqa: E731
    ended = sum(r["options_ended"] for r in records)
    after = sum(r["options_after_unreached"] for r in records)
    return dict(episodes=n, success=mean("success"), fail_dropped=mean("fail_dropped"),
                fail_table_collision=mean("fail_table_collision"), decision_limit=mean("decision_limit"),
                options_per_episode=mean("options"),
                executor_success=sum(r["options_reached"] for r in records) / ended if ended else None,
                repeat_after_unreached=sum(r["options_repeated"] for r in records) / after if after else None,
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
              "executor success per option (%), of the options given after one that did not reach its goal the "
              "share for that same object again (%), episode length (env steps).", ""]
    head = ["Method", "Suite", "Episodes", "Success", "Dropped", "Collision", "Decision limit", "Options/episode",
            "Executor success/option", "Same object after a miss", "Length"]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for m, v in methods.items():
        agg = v["aggregate"]
        for s in suites:
            a = agg[s]
            lines.append("| " + " | ".join([m, s, str(env_cfg["counts"][s]), _pct(a["success"]), _pct(a["fail_dropped"]),
                                            _pct(a["fail_table_collision"]), _pct(a["decision_limit"]),
                                            _num(a["options_per_episode"]), _pct(a["executor_success"]),
                                            _pct(a["repeat_after_unreached"]),
                                            _num(a["episode_length"])]) + " |")
    return "\n".join(lines) + "\n"


def to_csv(rows: list[dict]) -> str:
    buf = io.StringIO()
    if rows:
        w = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    return buf.getvalue()


def write_results(results: dict, out_dir: Path) -> dict[str, Path]:
    """results.md, results.json, summary.csv (method x suite, mean and std), runs.csv (checkpoint x
    suite), episodes.csv (one row per test episode per checkpoint) and, for option policies,
    episode_options.csv (one row per option: evaluation.OptionLog) in out_dir."""
    out_dir.mkdir(parents=True, exist_ok=True)
    summary_rows, run_rows, episode_rows, option_rows = [], [], [], []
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
            option_rows += [dict(method=m, checkpoint=ck["path"], **r) for r in ck.get("options", [])]
    paths = dict(md=out_dir / "results.md", json=out_dir / "results.json", summary_csv=out_dir / "summary.csv",
                 runs_csv=out_dir / "runs.csv", episodes_csv=out_dir / "episodes.csv")
    paths["md"].write_text(markdown(results))
    paths["json"].write_text(json.dumps(results, indent=2))
    paths["summary_csv"].write_text(to_csv(summary_rows))
    paths["runs_csv"].write_text(to_csv(run_rows))
    paths["episodes_csv"].write_text(to_csv(episode_rows))
    if option_rows:
        paths["episode_options_csv"] = out_dir / "episode_options.csv"
        paths["episode_options_csv"].write_text(to_csv(option_rows))
    return paths
