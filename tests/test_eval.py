"""eval.py: the test set, the tables, reproducibility, videos with the options drawn in, plots."""

import json
import math
import subprocess
import sys
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_module
from omegaconf import OmegaConf

from o3f_maniskill.config import load_env_config
from o3f_maniskill.evaluation import TEST_SEED_BASE, build_test_set, evaluate
from o3f_maniskill.tables import aggregate, markdown, mean_std, summarize
from o3f_maniskill.oet import Code
from o3f_maniskill.video import MARKER_COLOR

REPO = Path(__file__).resolve().parents[1]
TINY_AGENT = [
    "agent=o3f_cpu", "train.num_envs=1", "train.backend=cpu", "train.progress=false", "agent.num_steps_per_env=8",
    "env.task.option_steps=4", "env.task.level=easy", "agent.planner.decisions_per_update=2",
    "agent.planner.buffer_rows_per_env=4", "train.mode=joint", "train.total_steps=8",
    *[f"agent.{lv}.{part}.encoder_cfg.channels=[2,2,2]" for lv in ("executor", "planner") for part in ("actor", "critic")],
    *[f"agent.{lv}.{part}.hidden_dims=[16]" for lv in ("executor", "planner") for part in ("actor", "critic")],
    *[f"++agent.{lv}.algorithm.num_learning_epochs=1" for lv in ("executor", "planner")],
]
# short episodes: 2 options x 4 executor steps
TINY_EVAL = ["env.task.max_options=2", "env.task.option_steps=4", "eval.progress=false", "eval.num_envs=2"]


def compose_cfg(name, overrides):
    with initialize_config_module(config_module="o3f_maniskill.configs", version_base=None):
        return OmegaConf.to_container(compose(name, overrides=overrides), resolve=True)


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory):
    """Two barely trained policies (one iteration each, training seeds 0 and 1), as train.py writes them."""
    from o3f_maniskill.agents.launch import train

    root = tmp_path_factory.mktemp("runs")
    paths = []
    for seed in (0, 1):
        summary = train(compose_cfg("train", [*TINY_AGENT, f"seed={seed}", f"run_dir={root / f'seed{seed}'}"]))
        paths.append(Path(summary["checkpoint"]))
    return paths


# ---------------------------------------------------------------------- the test set
def test_test_episodes_are_seeded_apart_from_training_and_from_each_other():
    env_cfg = load_env_config("O3FGrasp-v0")
    eps = build_test_set(env_cfg, seed=0, episodes=5, fixed_episodes=2)
    suites = list(env_cfg["test_suites"])
    assert [e.suite for e in eps] == [s for s in suites for _ in range(2 if env_cfg["test_suites"][s].get("fixed") else 5)]
    seeds = [e.seed for e in eps]
    assert len(set(seeds)) == len(seeds) and min(seeds) >= TEST_SEED_BASE and max(seeds) < 2**32
    assert eps[0].reset == {"level": "easy"} and [e for e in eps if e.suite == "layout3"][0].reset == {"layout": 3}
    other = build_test_set(env_cfg, seed=1, episodes=5, fixed_episodes=2)
    assert not set(seeds) & {e.seed for e in other}
    # a suite's episodes do not depend on which other suites are evaluated
    hard_only = build_test_set(env_cfg, seed=0, episodes=5, fixed_episodes=2, suites=["hard"])
    assert hard_only == [e for e in eps if e.suite == "hard"]


@pytest.mark.parametrize("kwargs, match", [
    (dict(suites=["insane"]), "unknown.*insane.*allowed"),
    (dict(seed=-1), "seed=-1"),
    (dict(seed=10**6), "seed=1000000"),
    (dict(episodes=0, fixed_episodes=0), "empty"),
    (dict(episodes=20000), "eval.episodes=20000"),
])
def test_bad_test_set_settings_are_named(kwargs, match):
    args = dict(seed=0, episodes=3, fixed_episodes=1) | kwargs
    suites = args.pop("suites", None)
    with pytest.raises(ValueError, match=match):
        build_test_set(load_env_config("O3FGrasp-v0"), suites=suites, **args)


def test_training_seeds_must_stay_below_the_test_seeds():
    from o3f_maniskill.agents.launch import train

    with pytest.raises(ValueError, match="seed=2147483647.*training seeds"):
        train(compose_cfg("train", [*TINY_AGENT, "seed=2147483647"]))


# ---------------------------------------------------------------------- statistics and tables
def _records(suite, successes, length=10):
    return [dict(suite=suite, level=suite, index=i, seed=i, success=bool(s), fail_dropped=not s, fail_table_collision=False,
                 decision_limit=False, options=2, length=length, options_reached=int(s), options_failed=1 - int(s),
                 options_timed_out=0, options_ended=2, options_after_unreached=1 - int(s),
                 options_repeated=(1 - int(s)) * (i % 2)) for i, s in enumerate(successes)]


def test_a_learned_policy_is_evaluated_in_the_control_mode_it_trained_with(capsys):
    from o3f_maniskill.evaluation import Run, env_kwargs

    env_cfg = dict(task=dict(level="hard", control_mode="pd_ee_delta_pos"))  # env/O3FGrasp-v0.yaml's default
    run = lambda executor, mode, agent=None: Run(Path("r/model_1.pt"), "O3F", {}, executor,  # noqa: E731
                                                 dict(mode="joint", **(agent or {})), mode)
    turned = env_kwargs(env_cfg, run("learned", "pd_ee_delta_pose"), False)
    assert turned["control_mode"] == "pd_ee_delta_pose" and turned["level"] == "hard"
    assert "r/model_1.pt: its learned policy acts with pd_ee_delta_pose" in capsys.readouterr().out
    assert env_kwargs(env_cfg, run("learned", "pd_ee_delta_pos"), False)["control_mode"] == "pd_ee_delta_pos"
    assert capsys.readouterr().out == ""  # the same mode: nothing to say
    # a scripted executor drives what it is asked to (eval's own line says where that is not the run's)
    assert env_kwargs(env_cfg, run("scripted", "pd_ee_delta_pose"), False)["control_mode"] == "pd_ee_delta_pos"
    assert env_kwargs(env_cfg, run("learned", None), False)["control_mode"] == "pd_ee_delta_pos"  # older runs
    vpg = run("learned", "pd_ee_delta_pos", dict(control_mode="pd_ee_delta_pose"))  # VPG's primitives' own
    assert env_kwargs(env_cfg, vpg, False)["control_mode"] == "pd_ee_delta_pose"


def test_a_held_orientation_taken_from_the_run_says_so_where_it_cannot_apply(capsys):
    from o3f_maniskill.evaluation import Run, env_kwargs

    held = Run(Path("r/model_1.pt"), "O3F", {}, "scripted", dict(mode="joint"), "pd_ee_delta_pos",
               actions=dict(hold_orientation=True))
    turned = dict(task=dict(level="hard", robot_uids="panda", control_mode="pd_ee_delta_pose", hold_orientation=None))
    with pytest.raises(ValueError, match="pose. .hold_orientation as the run trained: env.task.hold_orientation="
                                         "false turns it off.: hold_orientation=true needs control_mode=pd_ee_delta_pos"):
        env_kwargs(turned, held, False)  # the scripted teacher drives pd_ee_delta_pose, where the hold cannot act
    asked = dict(task=dict(level="hard", robot_uids="panda", control_mode="pd_ee_delta_pose", hold_orientation=True))
    with pytest.raises(ValueError, match="needs control_mode=pd_ee_delta_pos") as err:
        env_kwargs(asked, held, False)
    assert "as the run trained" not in str(err.value)  # asked for on the command line: nothing inherited
    plain = dict(task=dict(level="hard", robot_uids="panda", control_mode="pd_ee_delta_pos", hold_orientation=False))
    assert env_kwargs(plain, held, False)["hold_orientation"] is False
    assert "env.task.hold_orientation=false here; its run trained with true" in capsys.readouterr().out


def test_summary_mean_std_and_the_papers_average():
    runs = []
    for easy, hard in (([1, 1, 1, 0], [0, 0, 0, 1]), ([1, 1, 0, 0], [0, 0, 0, 0])):
        runs.append({"easy": summarize(_records("easy", easy)), "hard": summarize(_records("hard", hard))})
    assert runs[0]["easy"]["success"] == 0.75 and runs[0]["easy"]["fail_dropped"] == 0.25
    assert runs[0]["easy"]["executor_success"] == 3 / 8 and runs[0]["easy"]["options_per_episode"] == 2
    # after a miss: hard [0, 0, 0, 1] misses in episodes 0-2, asked for the same object again in 1 (odd i)
    assert runs[0]["hard"]["repeat_after_unreached"] == 1 / 3 and runs[1]["easy"]["repeat_after_unreached"] == 0.5
    assert summarize(_records("easy", [1, 1]))["repeat_after_unreached"] is None  # no miss: nothing to share out
    agg = aggregate(runs, ["easy", "hard"])
    assert agg["easy"]["success"]["mean"] == pytest.approx(0.625)
    assert agg["easy"]["success"]["std"] == pytest.approx(math.sqrt(2 * 0.125**2))  # sample std, ddof 1
    assert agg["average"]["success"]["mean"] == pytest.approx(((0.75 + 0.25) / 2 + (0.5 + 0) / 2) / 2)
    assert "average" not in aggregate(runs, ["easy", "medium", "hard"])  # not every level evaluated
    assert mean_std([0.5])["std"] is None

    results = dict(env_id="O3FGrasp-v0", seed=0, methods={"O3F": dict(checkpoints=[{}, {}], aggregate=agg)},
                   test_set=dict(suites=["easy", "hard"], columns=["easy", "hard"], fixed={"easy": False, "hard": False},
                                 levels={"easy": "easy", "hard": "hard"}, counts={"easy": 4, "hard": 4}))
    results["paper"] = {"O3F": {"easy": [87.8, 1.57], "hard": [60.6, 4.78], "average": [72.4, None]}}
    md = markdown(results)
    assert "| Method | Easy | Hard | Average |" in md
    assert "| *O3F (paper)* | *87.8 ± 1.57* | *60.6 ± 4.78* | *72.4* |" in md
    assert "| O3F | 62.5 ± 17.7 | 12.5 ± 17.7 | 37.5 ± 17.7 |" in md
    assert aggregate(runs, [], ["easy", "hard"])["average_fixed"]["success"]["mean"] == pytest.approx(0.375)


# ---------------------------------------------------------------------- eval end to end
def test_eval_of_fresh_policies_gives_the_tables_per_level_and_is_reproducible(checkpoints, tmp_path):
    overrides = [*TINY_EVAL, "eval.episodes=3", "eval.fixed_episodes=2", "eval.suites=[easy,medium,hard,layout4]",
                 "eval.oet_pictures=true"]
    cfg = compose_cfg("eval", [*overrides, f"checkpoint=[{checkpoints[0]},{checkpoints[1]}]", f"eval.out_dir={tmp_path / 'a'}"])
    out = evaluate(cfg)
    res = out["results"]
    assert list(res["methods"]) == ["O3F"] and len(res["methods"]["O3F"]["checkpoints"]) == 2
    for ck in res["methods"]["O3F"]["checkpoints"]:
        assert {s: v["episodes"] for s, v in ck["suites"].items()} == {"easy": 3, "medium": 3, "hard": 3, "layout4": 2}
        for r in ck["episodes"]:  # 2 options x 4 steps at most, and every episode ends for one reason
            assert 1 <= r["length"] <= 8 and 1 <= r["options"] <= 2
            assert r["success"] or r["fail_dropped"] or r["fail_table_collision"] or r["decision_limit"]
    md = (tmp_path / "a" / "results.md").read_text()
    assert "| Method | Easy | Medium | Hard | Average |" in md and "| O3F |" in md and "layout4 (hard)" in md
    rows = (tmp_path / "a" / "episodes.csv").read_text().splitlines()
    assert len(rows) == 1 + 2 * 11
    # episode_options.csv: one row per option in test-set order, numbered in its episode, ending as
    # the episode's counts say, the last one with the episode's end; a task option's goal is its
    # object lifted straight up from where the option found it (the row's start: when it began)
    options = [o for ck in res["methods"]["O3F"]["checkpoints"] for o in ck["options"]]
    assert len((tmp_path / "a" / "episode_options.csv").read_text().splitlines()) == 1 + len(options)
    for ck in res["methods"]["O3F"]["checkpoints"]:
        assert [(o["suite"], o["index"]) for o in ck["options"]] == \
            [(r["suite"], r["index"]) for r in ck["episodes"] for _ in range(r["options_ended"])]
        for r in ck["episodes"]:
            mine = [o for o in ck["options"] if (o["suite"], o["index"]) == (r["suite"], r["index"])]
            assert [o["option"] for o in mine] == list(range(1, r["options_ended"] + 1))
            for k in ("reached", "failed", "timed_out"):
                assert sum(o["outcome"] == k for o in mine) == r[f"options_{k}"]
            # the repeat counts (read from the env's last option) against the episode's own option rows
            after = [(a, b) for a, b in zip(mine, mine[1:]) if a["outcome"] != "reached"]
            assert r["options_after_unreached"] == len(after)
            assert r["options_repeated"] == sum(a["object"] == b["object"] for a, b in after)
            end = next(k for k in ("success", "fail_dropped", "fail_table_collision", "decision_limit") if r[k])
            assert mine[-1]["episode_end"] == end and all(o["episode_end"] == "" for o in mine[:-1])
    assert sum(r["options_after_unreached"] for ck in res["methods"]["O3F"]["checkpoints"] for r in ck["episodes"]) > 0
    task = [o for o in options if o["task"]]  # untrained planners: maybe none (test_option_log_... has some)
    assert all(o["object"] == 0 for o in task) and all(o["object"] != 0 for o in options if not o["task"])
    assert all(abs(o["goal_x"] - o["start_x"]) < 1e-3 and abs(o["goal_y"] - o["start_y"]) < 1e-3 for o in task)
    assert (tmp_path / "a" / "summary.csv").read_text().startswith("method,suite,checkpoints,success_mean")
    assert json.loads((tmp_path / "a" / "results.json").read_text())["test_set"]["counts"]["layout4"] == 2
    assert all((tmp_path / "a" / f"oet_{s}.png").stat().st_size > 10_000 for s in ("easy", "medium", "hard", "layout4"))

    again = evaluate(compose_cfg("eval", [*overrides, f"checkpoint={checkpoints[0]}", f"eval.out_dir={tmp_path / 'b'}"]))
    first = res["methods"]["O3F"]["checkpoints"][0]["episodes"]
    assert again["results"]["methods"]["O3F"]["checkpoints"][0]["episodes"] == first  # same checkpoint + seed
    other_seed = evaluate(compose_cfg("eval", [*overrides, f"checkpoint={checkpoints[0]}", "seed=1",
                                               f"eval.out_dir={tmp_path / 'c'}", "eval.oet_pictures=false"]))
    assert [r["seed"] for r in other_seed["results"]["methods"]["O3F"]["checkpoints"][0]["episodes"]] != \
        [r["seed"] for r in first]


def test_sampled_options_are_seeded_by_the_test_set_seed_and_labelled(checkpoints, tmp_path):
    """eval.planner_stochastic: the planner's options drawn from its distribution (as in training),
    the same draws on a rerun whatever torch's generator held before, and the row says so; the
    deterministic planner's options differ from them on the same scenes; bad settings are named
    before any env is built."""
    from o3f_maniskill.evaluation import Run, _out_dir, check_sampling, sampling_seed

    overrides = [*TINY_EVAL, "eval.episodes=2", "eval.suites=[hard]", "eval.oet_pictures=false", f"checkpoint={checkpoints[0]}"]

    def options(*extra, before=0):
        torch.manual_seed(before)  # what a caller left in the generator must not matter
        res = evaluate(compose_cfg("eval", [*overrides, *extra, f"eval.out_dir={tmp_path / str(len(list(tmp_path.iterdir())))}"]))
        (method,) = res["results"]["methods"]
        rows = res["results"]["methods"][method]["checkpoints"][0]["options"]
        return method, [(r["index"], r["option"], r["object"], r["goal_x"], r["goal_y"], r["goal_z"]) for r in rows]

    label, sampled = options("eval.planner_stochastic=true")
    assert label == "O3F (sampled options)"
    assert options("eval.planner_stochastic=true", before=7) == (label, sampled)
    label, mean = options()
    # each episode's first option: the planner's alone on the reset scene, before the executor acts
    first = lambda rows: [r for r in rows if r[1] == 1]  # noqa: E731
    assert label == "O3F" and len(first(mean)) == 2 and first(mean) != first(sampled)
    # the generator is seeded inside a fork: the caller's state comes back
    state = torch.get_rng_state()
    with sampling_seed(3):
        assert torch.equal(torch.rand(2), (torch.manual_seed(3), torch.rand(2))[1])
    assert torch.equal(torch.get_rng_state(), state)
    # a sampled evaluation's default folder is not the deterministic one's
    runs = [Run(Path("r/model_1.pt"), "O3F", {}, "learned", dict(mode="joint"))]
    ev = dict(out_dir=None, stochastic=False, planner_stochastic=False, planner_no_repeat=None)
    assert _out_dir(ev, runs, "O3FGrasp-v0", 0) == Path("r/eval/model_1-seed0")
    assert _out_dir(ev | dict(planner_stochastic=True), runs, "O3FGrasp-v0", 0) == Path("r/eval/model_1-seed0-sampled")
    assert _out_dir(ev | dict(stochastic=True), runs, "O3FGrasp-v0", 0) == Path("r/eval/model_1-seed0-stochastic")

    run = lambda mode: Run(Path("r/model_1.pt"), "VPG", {}, "learned", dict(mode=mode))  # noqa: E731
    with pytest.raises(ValueError, match="eval.planner_stochastic='yes': true or false"):
        check_sampling(dict(stochastic=False, planner_stochastic="yes", planner_no_repeat=None), run("joint"))
    for mode in ("vpg", "flat"):
        with pytest.raises(ValueError, match=f"r/model_1.pt is a {mode} policy, with no option planner"):
            check_sampling(dict(stochastic=False, planner_stochastic=True, planner_no_repeat=None), run(mode))
    with pytest.raises(ValueError, match="with eval.options=N"):
        evaluate(compose_cfg("eval", [*overrides, "eval.planner_stochastic=true", "eval.options=4"]))


def test_the_no_repeat_rule_never_asks_again_for_a_missed_object_and_is_labelled(checkpoints, tmp_path):
    """eval.planner_no_repeat (ours, scripted): after an option that missed its goal the next option is for
    another object (options of 4 steps miss nearly always, so the untrained planner meets the rule); the row
    and its folder say so; a flat policy has no planner to keep from repeating."""
    from o3f_maniskill.evaluation import Run, _out_dir, check_sampling

    overrides = [*TINY_EVAL, "eval.episodes=3", "eval.suites=[hard]", "eval.oet_pictures=false", f"checkpoint={checkpoints[0]}",
                 "eval.planner_no_repeat=true", f"eval.out_dir={tmp_path}"]
    res = evaluate(compose_cfg("eval", overrides))["results"]
    (method,) = res["methods"]
    assert method == "O3F (no-repeat rule, scripted)"
    ck = res["methods"][method]["checkpoints"][0]
    assert sum(r["options_after_unreached"] for r in ck["episodes"]) > 0
    assert sum(r["options_repeated"] for r in ck["episodes"]) == 0
    assert res["methods"][method]["aggregate"]["hard"]["repeat_after_unreached"]["mean"] == 0.0
    # the same planner without the rule: its near-constant mean output picks the missed object again
    plain = evaluate(compose_cfg("eval", [*overrides[:-2], f"eval.out_dir={tmp_path / 'plain'}"]))["results"]
    assert sum(r["options_repeated"] for r in plain["methods"]["O3F"]["checkpoints"][0]["episodes"]) > 0
    runs = [Run(Path("r/model_1.pt"), "O3F", {}, "learned", dict(mode="joint"))]
    ev = dict(out_dir=None, stochastic=False, planner_stochastic=False, planner_no_repeat=True)
    assert _out_dir(ev, runs, "O3FGrasp-v0", 0) == Path("r/eval/model_1-seed0-no_repeat")
    with pytest.raises(ValueError, match="eval.planner_no_repeat=true: r/model_1.pt is a flat policy, with no option planner"):
        check_sampling(ev, Run(Path("r/model_1.pt"), "PPO", {}, "learned", dict(mode="flat")))
    assert _out_dir(ev | dict(planner_no_repeat=False), runs, "O3FGrasp-v0", 0) == Path("r/eval/model_1-seed0-repeats")
    with pytest.raises(ValueError, match="eval.planner_no_repeat=1: null .as the run trained., true or false"):
        check_sampling(ev | dict(planner_no_repeat=1), runs[0])
    with pytest.raises(ValueError, match="eval.planner_no_repeat=true with eval.options=N"):
        evaluate(compose_cfg("eval", [*overrides, "eval.options=4"]))


def test_a_planner_trained_under_the_no_repeat_rule_is_evaluated_under_it_unless_told_otherwise(checkpoints, tmp_path):
    """A run whose config says agent.planner.no_repeat=true (the runner trains under it: tests/test_runner.py):
    eval.py's default (eval.planner_no_repeat=null) keeps the rule, says so in the row and in results.json;
    eval.planner_no_repeat=false turns it off (repeats again, the row unlabelled, its own folder); with
    several checkpoints each gets its own; a flat policy or eval.options=N take only null."""
    import shutil
    from types import SimpleNamespace

    import yaml
    from o3f_maniskill.agents.policy import OptionPolicy
    from o3f_maniskill.evaluation import Run, apply_rule, check_sampling

    ruled = tmp_path / "ruled"
    shutil.copytree(checkpoints[0].parent, ruled)
    cfg = yaml.safe_load((ruled / "config.yaml").read_text())
    cfg["agent"]["planner"]["no_repeat"] = True
    (ruled / "config.yaml").write_text(yaml.safe_dump(cfg))
    ruled_ck = ruled / checkpoints[0].name
    overrides = [*TINY_EVAL, "eval.episodes=3", "eval.suites=[hard]", "eval.oet_pictures=false"]
    both = evaluate(compose_cfg("eval", [*overrides, f"checkpoint=[{ruled_ck},{checkpoints[0]}]",
                                         f"eval.out_dir={tmp_path / 'both'}"]))["results"]
    assert list(both["methods"]) == ["O3F (no-repeat rule, scripted)", "O3F"]
    ruled_res, plain_res = (both["methods"][m]["checkpoints"][0] for m in both["methods"])
    assert ruled_res["no_repeat"] is True and plain_res["no_repeat"] is False
    assert sum(r["options_after_unreached"] for r in ruled_res["episodes"]) > 0
    assert sum(r["options_repeated"] for r in ruled_res["episodes"]) == 0
    off = evaluate(compose_cfg("eval", [*overrides, f"checkpoint={ruled_ck}", "eval.planner_no_repeat=false"]))
    assert list(off["results"]["methods"]) == ["O3F"] and off["out_dir"].endswith("-repeats")
    assert sum(r["options_repeated"] for r in off["results"]["methods"]["O3F"]["checkpoints"][0]["episodes"]) > 0
    # what each value gives, for option policies trained with and without the rule and for a flat policy
    trained = lambda mode, rule: Run(Path("r/model_1.pt"), "O3F", {}, "learned",  # noqa: E731
                                     dict(mode=mode, planner=dict(no_repeat=rule)))
    for want, rule, expect in ((None, True, True), (None, False, False), (False, True, False), (True, False, True)):
        assert apply_rule(dict(planner_no_repeat=want), trained("joint", rule), "no_repeat") is expect
    assert apply_rule(dict(planner_no_repeat=None), Run(Path("r/m.pt"), "O3F", {}, "learned", dict(mode="joint")),
                      "no_repeat") is False
    assert apply_rule(dict(planner_no_repeat=None), trained("flat", True), "no_repeat") is False
    with pytest.raises(ValueError, match="r/model_1.pt's config: agent.planner.no_repeat='yes': true or false"):
        apply_rule(dict(planner_no_repeat=None), trained("joint", "yes"), "no_repeat")
    ev = dict(stochastic=False, planner_stochastic=False, planner_no_repeat=False)
    with pytest.raises(ValueError, match="eval.planner_no_repeat=false: r/model_1.pt is a flat policy, with no option "
                                         "planner; leave it null"):
        check_sampling(ev, trained("flat", False))
    with pytest.raises(ValueError, match="eval.planner_no_repeat=false with eval.options=N"):
        evaluate(compose_cfg("eval", [*overrides, f"checkpoint={ruled_ck}", "eval.planner_no_repeat=false",
                                      "eval.options=4"]))
    # deployed through OptionPolicy, the planner proposes as it trained unless told otherwise
    venv = SimpleNamespace(states=SimpleNamespace(planner_obs=None), option_space=None, max_options=2)  # for_env reads these
    policy = OptionPolicy(None, torch.nn.Identity(), dict(planner=dict(no_repeat=True)), "cpu")
    assert policy.proposer(venv).no_repeat is True and policy.proposer(venv, no_repeat=False).no_repeat is False


def test_the_skip_reached_rule_gives_no_option_already_done_and_is_labelled(checkpoints, tmp_path, monkeypatch):
    """eval.planner_skip_reached (ours, scripted; what it does: the test above): the row, the folder and
    results.json say so; a run whose config says agent.planner.skip_reached=true is evaluated under it, and
    OptionPolicy proposes as it trained, the rule reading the env's tolerance."""
    from types import SimpleNamespace

    from o3f_maniskill.agents.policy import OptionPolicy
    from o3f_maniskill.evaluation import Run, apply_rule, check_sampling, load_run, rule_tags

    import o3f_maniskill.agents.proposers as proposers

    calls, rule = [], proposers.skip_reached
    monkeypatch.setattr(proposers, "skip_reached", lambda *a: calls.append(a[-1]) or rule(*a))  # the decisions it saw
    overrides = [*TINY_EVAL, "eval.episodes=2", "eval.suites=[easy]", "eval.oet_pictures=false", f"checkpoint={checkpoints[0]}"]
    evaluate(compose_cfg("eval", [*overrides, f"eval.out_dir={tmp_path / 'plain'}"]))
    assert calls == []  # off unless asked for (or trained with)
    ruled = evaluate(compose_cfg("eval", [*overrides, "eval.planner_skip_reached=true"]))
    deploy = load_run(checkpoints[0], "O3FGrasp-v0").o3f["options"]["tolerance_deploy"]
    assert len(calls) >= 2 and set(calls) == {deploy}  # each proposal (batched over the envs asking), at deployment
    assert list(ruled["results"]["methods"]) == ["O3F (skip-reached rule, scripted)"]
    both_rules = Run(Path("r/model_1.pt"), "O3F", {}, "learned", dict(mode="joint"), no_repeat=True, skip_reached=True)
    assert rule_tags(both_rules) == ["no-repeat and skip-reached rules, scripted"]
    assert ruled["out_dir"].endswith("-seed0-skip_reached")
    assert ruled["results"]["methods"]["O3F (skip-reached rule, scripted)"]["checkpoints"][0]["skip_reached"] is True
    # a run trained under it, evaluated as it trained, or without it where told
    trained = lambda mode, rule: Run(Path("r/model_1.pt"), "O3F", {}, "learned",  # noqa: E731
                                     dict(mode=mode, planner=dict(skip_reached=rule)))
    for want, rule, expect in ((None, True, True), (None, False, False), (False, True, False), (True, False, True)):
        assert apply_rule(dict(planner_skip_reached=want), trained("joint", rule), "skip_reached") is expect
    assert apply_rule(dict(planner_skip_reached=None), trained("vpg", True), "skip_reached") is False
    with pytest.raises(ValueError, match="eval.planner_skip_reached=true: r/model_1.pt is a flat policy"):
        check_sampling(dict(stochastic=False, planner_stochastic=False, planner_no_repeat=None,
                            planner_skip_reached=True), trained("flat", False))
    with pytest.raises(ValueError, match="eval.planner_skip_reached=false with eval.options=N"):
        evaluate(compose_cfg("eval", [*overrides, "eval.planner_skip_reached=false", "eval.options=4"]))
    with pytest.raises(ValueError, match="agent.planner.skip_reached=1: true or false"):
        apply_rule(dict(planner_skip_reached=None), trained("joint", 1), "skip_reached")
    venv = SimpleNamespace(states=SimpleNamespace(planner_obs=None), option_space=None, max_options=2, tolerance=0.05)
    policy = OptionPolicy(None, torch.nn.Identity(), dict(planner=dict(skip_reached=True)), "cpu")
    assert policy.proposer(venv).skip_reached and policy.proposer(venv).reached_within() == 0.05
    assert not policy.proposer(venv, skip_reached=False).skip_reached
    assert not OptionPolicy(None, torch.nn.Identity(), dict(planner={}), "cpu").proposer(venv).skip_reached


def test_the_gripper_floor_and_the_held_orientation_are_named_in_rows_and_folders(checkpoints):
    """env.task.gripper_floor (ours, scripted: o3f_maniskill/gripper_floor.py, tested there) and hold_orientation
    change the task's actions: test-set rows and the executor's option table say so, and their default folders
    are not the plain ones."""
    floored = [*TINY_EVAL, "eval.episodes=1", "eval.suites=[hard]", "eval.oet_pictures=false",
               f"checkpoint={checkpoints[0]}", "env.task.gripper_floor=0.005"]
    out = evaluate(compose_cfg("eval", floored))
    assert list(out["results"]["methods"]) == ["O3F (gripper floor 0.005 m, scripted)"]
    assert out["out_dir"].endswith("-seed0-gripper_floor0.005")
    options = evaluate(compose_cfg("eval", [*floored, "eval.options=2"]))
    assert "(gripper floor 0.005 m, scripted)" in Path(options["out_dir"], "options.md").read_text()
    assert options["out_dir"].endswith("-options-seed0-gripper_floor0.005")
    # a bad floor is named before any env is built, row labelled or folder named
    with pytest.raises(ValueError, match=r"O3FGrasp-v0 \(.*\.pt's pd_ee_delta_pos\): gripper_floor='abc'; allowed"):
        evaluate(compose_cfg("eval", [*floored[:-1], "env.task.gripper_floor=abc"]))
    # env.task.hold_orientation (ours: o3f_maniskill/held_orientation.py, tested there) too, alone and with the floor
    held = evaluate(compose_cfg("eval", [*floored[:-1], "env.task.hold_orientation=true"]))
    assert list(held["results"]["methods"]) == ["O3F (held orientation)"] and held["out_dir"].endswith("-seed0-held")
    both = evaluate(compose_cfg("eval", [*floored, "env.task.hold_orientation=true", "eval.options=2"]))
    assert "(held orientation) (gripper floor 0.005 m, scripted)" in Path(both["out_dir"], "options.md").read_text()
    assert both["out_dir"].endswith("-options-seed0-held-gripper_floor0.005")


def test_a_run_trained_with_the_held_orientation_is_evaluated_with_it_unless_told(checkpoints, tmp_path, capsys):
    """env.task.hold_orientation null (the env configs' default): as the run trained, as the control mode is;
    true / false override it, with a line that says so and a folder that says which."""
    import shutil

    import yaml

    from o3f_maniskill.evaluation import load_run

    run = tmp_path / "held"
    shutil.copytree(checkpoints[0].parent, run, ignore=shutil.ignore_patterns("eval"))
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    cfg["env"]["task"]["hold_orientation"] = True  # as train.py writes a run trained with it
    (run / "config.yaml").write_text(yaml.safe_dump(cfg))
    tiny = [*TINY_EVAL, "eval.episodes=1", "eval.suites=[hard]", "eval.oet_pictures=false", f"checkpoint={run}"]
    held = evaluate(compose_cfg("eval", tiny))
    assert list(held["results"]["methods"]) == ["O3F (held orientation)"] and held["out_dir"].endswith("-seed0-held")
    assert "its run trained with" not in capsys.readouterr().out
    plain = evaluate(compose_cfg("eval", [*tiny, "env.task.hold_orientation=false"]))
    assert list(plain["results"]["methods"]) == ["O3F"] and plain["out_dir"].endswith("-seed0-not_held")
    assert "env.task.hold_orientation=false here; its run trained with true" in capsys.readouterr().out
    options = evaluate(compose_cfg("eval", [*tiny, "eval.options=2"]))
    assert options["out_dir"].endswith("-options-seed0-held")
    options = evaluate(compose_cfg("eval", [*tiny, "eval.options=2", "env.task.hold_orientation=false"]))
    assert options["out_dir"].endswith("-options-seed0-not_held")
    # a run that trained before the setting (or with null) evaluates without it
    assert load_run(checkpoints[0], "O3FGrasp-v0").actions["hold_orientation"] is False
    # one row label over checkpoints evaluated differently is refused (a row is one setting's seeds)
    both = [*tiny[:-1], f"checkpoint=[{checkpoints[0]},{run}]"]
    with pytest.raises(ValueError, match=r"eval.method=O3F puts .* \(no additions\) and .* \(held orientation\) in one row"):
        evaluate(compose_cfg("eval", [*both, "eval.method=O3F"]))
    rows = evaluate(compose_cfg("eval", [*both, f"eval.out_dir={tmp_path / 'rows'}"]))["results"]["methods"]  # two rows
    assert list(rows) == ["O3F", "O3F (held orientation)"]
    # a planner trained over that executor without the held orientation: train.py says so
    from o3f_maniskill.agents.launch import executor_held, train

    assert executor_held(run) is True and executor_held(checkpoints[0]) is False and executor_held(tmp_path) is None
    train(compose_cfg("train", [*TINY_AGENT, "train.mode=planner", f"train.executor_checkpoint={run}",
                                f"run_dir={tmp_path / 'planner'}"]))
    assert "that executor trained with env.task.hold_orientation=true; this run: false" in capsys.readouterr().out
    # a resume goes on as the run trained: null takes the run's setting, another value is refused
    from o3f_maniskill.agents.launch import resume_held

    task = dict(hold_orientation=None)
    resume_held(task, run)
    assert task["hold_orientation"] is True
    with pytest.raises(ValueError, match=r"env.task.hold_orientation=false: run .* trained with true; resume it"):
        resume_held(dict(hold_orientation=False), run)
    resume_held(untouched := dict(hold_orientation=None), tmp_path)  # no config.yaml there: nothing to follow
    assert untouched["hold_orientation"] is None


def test_the_table_collision_probe_traces_test_episodes_in_one_process(checkpoints):
    """scripts/probe_table_collisions.py: episode ranges, and a traced run of eval.py's test episodes whose
    counts agree with its own list (the tilt it reads: tests/test_held_orientation.py)."""
    from conftest import load_script

    probe = load_script("probe_table_collisions")
    assert probe.episode_range("2-4") == [2, 3, 4] and probe.episode_range("3,7") == [3, 7]
    out = probe.trace(str(checkpoints[0]), "hard", [0, 1], [*TINY_EVAL[:2], "eval.progress=false"])
    assert out["episodes"] == 2 and out["success"] + out["dropped"] + out["table_collisions"] <= 2
    for hit in out["collisions"]:  # each names links above the collision threshold, and the hand before the step
        assert hit["links"] and min(hit["links"].values()) > 20.0 and 0.0 <= hit["tilt_deg"] <= 180.0
    assert (out["tilt_deg_median"] is None) == (out["table_collisions"] == 0)


def test_selectable_after_miss_leaves_out_only_a_missed_object_and_never_the_last_active_one():
    """The rule's choice against brute force: env 0 missed slot 1 (left out), env 1 reached slot 0 (kept),
    env 2 has no last option, env 3 missed its only active object (every slot: something must be chosen)."""
    from o3f_maniskill.agents.proposers import selectable_after_miss

    active = torch.tensor([[True, True, True], [True, True, False], [True, False, True], [False, True, False]])
    scene = dict(object_active=active, last_option_object=torch.tensor([1, 0, -1, 1]),
                 last_option_reached=torch.tensor([False, True, False, False]))
    expected = torch.ones(4, 3, dtype=torch.bool)
    expected[0, 1] = False
    assert torch.equal(selectable_after_miss(scene), expected)


def test_skip_reached_remaps_only_options_already_done_to_the_next_nearest_object():
    """The skip-reached rule against hand-worked cases (tolerance 0.05 m; slot 0 the target, at the origin;
    slot 1 at (-0.2, -0.2), slot 2 at (-0.1, -0.15), all on the table): the planner's select point on slot 1.
    env 0: its goal 0.5 cm from slot 1 -> slot 2 (the next nearest), the same goal; env 1: the goal far -> slot 1;
    env 2: the select point on the target -> the task's own move, kept; env 3: slot 1 the only active object ->
    kept (something is chosen); env 4: not asked (mask) -> untouched; env 5: slots 1 and 2 both at the goal ->
    the target, the next nearest left; env 6: slot 2 not selectable (the no-repeat rule's choice) -> the target."""
    from o3f_maniskill.agents.proposers import skip_reached
    from o3f_maniskill.options import OptionSpace

    lower, upper = torch.tensor([-0.35, -0.35, 0.0]), torch.tensor([0.15, 0.35, 0.34])
    space = OptionSpace(lower, upper)
    b, h = 7, 0.025
    centers = torch.tensor([[0.0, 0.0, h], [-0.2, -0.2, h], [-0.1, -0.15, h]]).repeat(b, 1, 1)
    centers[5, 1, :2] = torch.tensor([-0.17, -0.18])
    centers[5, 2, :2] = torch.tensor([-0.13, -0.17])
    active = torch.ones(b, 3, dtype=torch.bool)
    active[3, [0, 2]] = False
    task_goal = torch.tensor([0.0, 0.0, 0.135]).repeat(b, 1)
    scene = dict(object_centers=centers, object_active=active, target_index=torch.zeros(b, dtype=torch.long),
                 task_goal=task_goal)
    select = centers[:, 1].clone()
    select[2] = centers[2, 0]
    goal = torch.tensor([-0.195, -0.2, 0.03]).repeat(b, 1)
    goal[1] = torch.tensor([0.1, 0.3, 0.03])
    goal[5] = torch.tensor([-0.15, -0.175, 0.03])
    world = torch.cat([select, goal], dim=1)
    unit = (world - torch.cat([lower, lower])) / torch.cat([upper - lower, upper - lower])
    mask = torch.ones(b, dtype=torch.bool)
    mask[4] = False
    selectable = torch.ones(b, 3, dtype=torch.bool)
    selectable[6, 2] = False
    first = space.from_unit(unit, scene, selectable)
    assert first.object_index.tolist() == [1, 1, 0, 1, 1, 1, 1]  # the planner's own choice
    out = skip_reached(space, unit, scene, mask, selectable, first, 0.05)
    assert out.object_index.tolist() == [2, 1, 0, 1, 1, 0, 0]
    assert out.is_task.tolist() == [False, False, True, False, False, True, True]
    assert torch.allclose(out.goal[[0, 1, 3, 4]], goal[[0, 1, 3, 4]], atol=1e-6)  # the goal as asked
    assert torch.allclose(out.goal[[2, 5, 6]], task_goal[[2, 5, 6]])  # the target: the task's goal
    assert skip_reached(space, unit, scene, mask, None, first, 0.001).object_index.tolist() == first.object_index.tolist()
    # PlannerOptions applies it where it is on, at the tolerance the env has at that decision
    from o3f_maniskill.agents.proposers import PlannerOptions

    tolerance = [0.05]
    planner = PlannerOptions(lambda obs, stochastic_output: unit, lambda sc: torch.zeros(b, 1), space, 16,
                             stochastic=False, reached_within=lambda: tolerance[0])
    assert planner.propose(scene, torch.ones(b, dtype=torch.bool), mask).object_index.tolist() == [2, 1, 0, 1, 2, 0, 2]
    tolerance[0] = 0.001
    assert planner.propose(scene, torch.ones(b, dtype=torch.bool), mask).object_index.tolist() == first.object_index.tolist()
    planner.reached_within = None
    assert planner.propose(scene, torch.ones(b, dtype=torch.bool), mask).object_index.tolist() == first.object_index.tolist()


def test_free_goals_turned_on_or_off_at_evaluation_are_labelled_and_bad_settings_named(checkpoints, tmp_path,
                                                                                        monkeypatch):
    """eval.free_goals: null keeps the run's option space, true/false override it (a run without the
    block gets the default one), the row and the default folder say so, and settings that have no
    option space to change are refused before any env is built."""
    from o3f_maniskill.config import load_o3f_config
    from o3f_maniskill.evaluation import Run, _out_dir, apply_free_goals

    default = load_o3f_config()["options"]["free_goals"]
    run = lambda mode="joint", block=None: Run(  # noqa: E731
        Path("r/model_1.pt"), "O3F", {"options": {} if block is None else {"free_goals": dict(block)}}, "learned",
        dict(mode=mode))
    assert apply_free_goals({}, run()) is False  # null, and no block: the paper's option space
    on = run(block=dict(default, enabled=True, clearance=0.5))
    assert apply_free_goals(dict(free_goals=None), on) is True and on.o3f["options"]["free_goals"]["clearance"] == 0.5
    assert apply_free_goals(dict(free_goals=False), on) is False  # off, the run's own settings kept
    assert on.o3f["options"]["free_goals"] == dict(default, enabled=False, clearance=0.5)
    old = run()  # a run from before the block: the default's settings
    assert apply_free_goals(dict(free_goals=True), old) is True and old.o3f["options"]["free_goals"] == dict(default, enabled=True)
    with pytest.raises(ValueError, match="eval.free_goals='yes': null"):
        apply_free_goals(dict(free_goals="yes"), run())
    for mode in ("vpg", "flat"):
        with pytest.raises(ValueError, match=f"is a {mode} policy, with no option space"):
            apply_free_goals(dict(free_goals=True), run(mode))
        assert apply_free_goals(dict(free_goals=None), run(mode)) is False
    ev = dict(out_dir=None, stochastic=False, planner_stochastic=True, planner_no_repeat=None)
    assert _out_dir(ev | dict(free_goals=True), [run()], "O3FGrasp-v0", 0) == Path("r/eval/model_1-seed0-sampled-free_goals")
    assert _out_dir(ev | dict(free_goals=False), [run()], "O3FGrasp-v0", 0) == Path("r/eval/model_1-seed0-sampled-no_free_goals")

    with pytest.raises(ValueError, match=r"r/model_1.pt with eval.free_goals=true: options.free_goals has keys"):
        apply_free_goals(dict(free_goals=True), run(block=dict(enabled=False, spacing=0.01)))  # a stale block, named

    # end to end: the env's option space projects the planner's goals exactly when asked, and the row says so
    from o3f_maniskill.free_goals import FreeGoals
    calls = []
    project = FreeGoals.project
    monkeypatch.setattr(FreeGoals, "project", lambda self, *a: (calls.append(1), project(self, *a))[1])
    overrides = [*TINY_EVAL, "eval.episodes=1", "eval.suites=[hard]", "eval.oet_pictures=false", f"checkpoint={checkpoints[0]}"]
    res = evaluate(compose_cfg("eval", [*overrides, "eval.free_goals=true", "eval.planner_stochastic=true",
                                        f"eval.out_dir={tmp_path / 'a'}"]))
    (label,) = res["results"]["methods"]
    assert label == "O3F (free goals, sampled options)" and calls
    assert res["results"]["methods"][label]["checkpoints"][0]["free_goals"] is True
    calls.clear()
    res = evaluate(compose_cfg("eval", [*overrides, "eval.free_goals=false", f"eval.out_dir={tmp_path / 'b'}"]))
    assert list(res["results"]["methods"]) == ["O3F"] and not calls
    res = evaluate(compose_cfg("eval", [*overrides, "eval.free_goals=true", "eval.executor=scripted",
                                        f"eval.out_dir={tmp_path / 'c'}"]))
    assert list(res["results"]["methods"]) == ["O3F (scripted executor, free goals)"] and calls
    for value in ("true", "false"):
        with pytest.raises(ValueError, match=f"eval.free_goals={value} with eval.options=N"):
            evaluate(compose_cfg("eval", [*overrides, f"eval.free_goals={value}", "eval.options=4"]))


def test_eval_stochastic_samples_the_executor_on_sampled_options_and_is_refused_where_nothing_samples(
        checkpoints, tmp_path, monkeypatch):
    """eval.stochastic with eval.options=N: the learned executor's actions sampled (not silently its
    mean), seeded so that a rerun gives the same options whatever the caller's generator held; the
    scripted teacher and VPG, with nothing to sample, refuse it."""
    from o3f_maniskill.agents.policy import OptionPolicy
    from o3f_maniskill.evaluation import Run, check_sampling

    asked = []  # (stochastic, the actions returned), call by call
    act = OptionPolicy.act

    def recorded(self, obs, stochastic=False):
        actions = act(self, obs, stochastic)
        asked.append((stochastic, actions.clone()))
        return actions

    monkeypatch.setattr(OptionPolicy, "act", recorded)
    overrides = [*TINY_EVAL, "eval.options=4", f"checkpoint={checkpoints[0]}"]

    def options(*extra, before=0):
        asked.clear()
        torch.manual_seed(before)  # what a caller left in the generator must not matter
        res = evaluate(compose_cfg("eval", [*overrides, *extra, f"eval.out_dir={tmp_path / str(len(list(tmp_path.iterdir())))}"]))
        return res["summary"]["executor"], list(asked)

    title, sampled = options("eval.stochastic=true")
    assert sampled and all(s for s, _ in sampled) and "sampled actions" in title
    _, again = options("eval.stochastic=true", before=5)
    assert len(again) == len(sampled) and all(torch.equal(a, b) for (_, a), (_, b) in zip(again, sampled))
    title, mean = options()
    assert mean and not any(s for s, _ in mean) and "sampled actions" not in title
    assert not torch.equal(mean[0][1], sampled[0][1])  # the first step: the same observations, other actions
    with pytest.raises(ValueError, match="checkpoint=scripted: the scripted teacher has no action distribution"):
        evaluate(compose_cfg("eval", [*TINY_EVAL, "eval.options=4", "checkpoint=scripted", "eval.stochastic=true"]))
    with pytest.raises(ValueError, match="is a VPG policy, which acts greedily"):
        check_sampling(dict(stochastic=True, planner_stochastic=False, planner_no_repeat=None),
                       Run(Path("r/model_1.pt"), "VPG", {}, "learned", dict(mode="vpg")))
    with pytest.raises(ValueError, match="over the scripted executor .eval.executor=scripted., which has no action"):
        check_sampling(dict(stochastic=True, planner_stochastic=False, executor="scripted", planner_no_repeat=None),
                       Run(Path("r/model_1.pt"), "O3F", {}, "scripted", dict(mode="planner")))
    with pytest.raises(ValueError, match="eval.executor='scripted' with eval.options=N"):
        evaluate(compose_cfg("eval", [*overrides, "eval.executor=scripted"]))


def test_option_log_rows_keep_each_option_as_it_began_and_name_how_it_ended():
    """OptionLog on hand-made options and outcomes, 3 envs: env 0's option reaches its goal while
    env 1's goes on, then env 1's episode fails by a table collision mid-option (a failed option, as
    the env reports it) and env 0's is truncated (out of control steps); env 2 runs a spare episode."""
    from o3f_maniskill.evaluation import EvalEpisode, OptionLog
    from o3f_maniskill.options import Option
    from o3f_maniskill.outcome import Outcome

    class Venv:
        option = Option(torch.tensor([0, 2, 1]), torch.tensor([[0.1, 0.2, 0.3], [0.4, 0.5, 0.0], [0.0, 0.0, 0.0]]),
                        torch.tensor([True, False, False]))
        centers = torch.zeros(3, 3, 3)
        centers[0, 0] = torch.tensor([0.1, 0.2, 0.025])
        centers[1, 2] = torch.tensor([-0.1, 0.3, 0.075])

        def current_options(self):
            return self.option

        def scene(self):
            return {"object_centers": self.centers}

    def outcome(over, reached=(0, 0, 0), failed=(0, 0, 0), collision=(0, 0, 0), limit=(0, 0, 0), length=(5, 9, 2)):
        b, no = lambda v: torch.tensor(v, dtype=torch.bool), torch.zeros(3, dtype=torch.bool)
        episode = b(collision) | b(limit)
        return Outcome(b(over), b(reached), b(failed), no, torch.tensor(length), torch.zeros(3), episode, no,
                       b(collision), no, b(collision), b(limit), torch.tensor(length), torch.ones(3, dtype=torch.long))

    venv = Venv()
    log = OptionLog(venv)  # the first options, given at the episodes' start
    running = [EvalEpisode("easy", "easy", 0, 1, {}), EvalEpisode("hard", "hard", 3, 2, {}), None]
    venv.option = Option(torch.tensor([1, 1, 1]), torch.zeros(3, 3), torch.tensor([False, False, False]))
    venv.centers = venv.centers + 1.0  # the scene moves on; the planner's next proposals
    log.end(outcome([1, 0, 1], reached=[1, 0, 1]), running, torch.tensor([1, 1, 1]))
    log.begin(torch.tensor([True, False, True]))  # env 0 begins its 2nd option, env 1 keeps its 1st
    log.end(outcome([1, 1, 0], failed=[0, 1, 0], collision=[0, 1, 0], limit=[1, 0, 0], length=(3, 14, 2)), running,
            torch.tensor([2, 1, 1]))
    assert log.rows == [
        dict(suite="easy", index=0, option=1, object=0, task=True, start_x=0.1, start_y=0.2, start_z=0.025,
             goal_x=0.1, goal_y=0.2, goal_z=0.3, outcome="reached", steps=5, episode_end=""),
        dict(suite="easy", index=0, option=2, object=1, task=False, start_x=1.0, start_y=1.0, start_z=1.0,
             goal_x=0.0, goal_y=0.0, goal_z=0.0, outcome="episode_ended", steps=3, episode_end="decision_limit"),
        dict(suite="hard", index=3, option=1, object=2, task=False, start_x=-0.1, start_y=0.3, start_z=0.075,
             goal_x=0.4, goal_y=0.5, goal_z=0.0, outcome="failed", steps=14, episode_end="fail_table_collision")]


def test_planned_episodes_start_the_same_scene_in_any_env():
    from o3f_maniskill.batched_env import make_vec_env

    env = make_vec_env("O3FGrasp-v0", 2, backend="cpu")
    try:
        env.plan_episodes([(TEST_SEED_BASE + 5, {"level": "hard"}), (TEST_SEED_BASE + 6, {"layout": 2})])
        a = env.reset()
        env.plan_episodes([(TEST_SEED_BASE + 6, {"layout": 2}), (TEST_SEED_BASE + 5, {"level": "hard"})])
        b = env.reset()
        for key in ("object_centers", "object_active", "qpos"):
            assert torch.equal(a[key][0], b[key][1]) and torch.equal(a[key][1], b[key][0]), key
        assert int(a["object_active"][0].sum()) >= 6  # hard: target, 2 on top, 3-4 sides
        with pytest.raises(ValueError, match="one per env"):
            env.plan_episodes([(1, {})])
        with pytest.raises(ValueError, match="seed: int, reset options: dict"):
            env.plan_episodes([(1, {}), ("x", {})])
    finally:
        env.close()


def test_eval_py_names_bad_checkpoints_in_one_line(checkpoints, tmp_path):
    for args, match in ((["checkpoint=/nope.pt"], "no such file"),
                        ([f"checkpoint={tmp_path}"], "without any model_"),
                        ([f"checkpoint={checkpoints[0]}", "eval.suites=[insane]"], "unknown")):
        res = subprocess.run([sys.executable, str(REPO / "eval.py"), *args], capture_output=True, text=True, cwd=REPO)
        lines = [line for line in res.stderr.splitlines() if line.strip()]
        assert res.returncode == 2 and len(lines) == 1 and match in lines[0], res.stderr[-2000:]


# ---------------------------------------------------------------------- videos
def test_video_is_a_valid_mp4_with_the_option_marker_drawn(checkpoints, tmp_path):
    cfg = compose_cfg("eval", [*TINY_EVAL, f"checkpoint={checkpoints[0]}", "eval.suites=[easy]", "eval.episodes=1",
                               "eval.video=true", "eval.video_episodes=1", "eval.video_suites=[easy]",
                               "eval.video_size=[160,128]", "eval.oet_pictures=false", f"eval.out_dir={tmp_path}"])
    res = evaluate(cfg)["results"]
    (video,) = res["videos"]
    (record,) = video["episodes"]
    path = tmp_path / "videos" / video["file"]
    outcome = "success" if record["success"] else "fail_dropped" if record["fail_dropped"] else \
        "fail_collision" if record["fail_table_collision"] else "decision_limit"
    assert video["file"] == f"easy_ep000_{outcome}.mp4"
    frames = iio.imread(path)  # decodes, so it is a valid mp4
    assert frames.shape == (record["length"] + 1, 128, 160, 3)  # the reset frame, then one per step
    r, g, b = (frames[..., i].astype(int) for i in range(3))
    magenta = (abs(r - MARKER_COLOR[0]) < 70) & (g < 110) & (abs(b - MARKER_COLOR[2]) < 70)
    assert (magenta.reshape(len(frames), -1).sum(axis=1) >= 8).all()  # the goal's star in every frame
    # and only the marker makes those pixels: the same scene without overlay has next to none
    from o3f_maniskill.batched_env import make_vec_env

    env = make_vec_env("O3FGrasp-v0", 1, backend="cpu", render_mode="rgb_array", render_backend="gpu",
                       human_render_camera_configs=dict(width=160, height=128))
    try:
        env.plan_episodes([(record["seed"], {"level": "easy"})])
        env.reset()
        plain = env._env.call("render")[0]
        plain = np.asarray(plain)[0] if np.asarray(plain).ndim == 4 else np.asarray(plain)
    finally:
        env.close()
    r, g, b = (plain[..., i].astype(int) for i in range(3))
    assert ((abs(r - 255) < 70) & (g < 110) & (abs(b - 255) < 70)).sum() < 3


# ---------------------------------------------------------------------- plots
def test_the_shipped_policy_evaluates_with_its_learned_executor_and_records_a_video(tmp_path):
    from o3f_maniskill.agents.checkpoint import load_checkpoint

    shipped = REPO / "pretrained" / "O3FGrasp-v0"
    (ckpt,) = shipped.glob("model_*.pt")
    assert ckpt.stat().st_size < 5e6  # a few MB in the repo
    state = load_checkpoint(ckpt)
    assert not any("optimizer_state_dict" in state[p] for p in ("executor", "planner"))
    saved = json.loads((shipped / "source.json").read_text())
    assert saved["checkpoint"] == ckpt.name and len(saved["git_commit"]) == 40 and (shipped / "command.txt").is_file()
    cfg = compose_cfg("eval", [*TINY_EVAL, f"checkpoint={shipped}", "eval.suites=[easy]", "eval.episodes=2",
                               "eval.video=true", "eval.video_episodes=1", "eval.video_suites=[easy]",
                               "eval.video_size=[160,128]", "eval.oet_pictures=false", f"eval.out_dir={tmp_path}"])
    res = evaluate(cfg)["results"]
    (method,) = res["methods"]
    assert method == "O3F"  # the learned executor: a scripted one would be labelled so
    assert res["methods"]["O3F"]["checkpoints"][0]["suites"]["easy"]["episodes"] == 2
    (video,) = res["videos"]
    assert iio.imread(tmp_path / "videos" / video["file"]).shape[1:] == (128, 160, 3)


def test_the_shipped_collect_planner_drives_the_grasping_executor_unchanged(tmp_path, monkeypatch):
    """pretrained/O3FCollect-v0: a planner trained over the frozen O3FGrasp-v0 executor (paper V:
    one universal executor), so its executor weights are the grasping policy's own; trained with free
    goals, it is evaluated with them, and labelled so."""
    from o3f_maniskill.agents.checkpoint import load_checkpoint

    (grasp,) = (REPO / "pretrained" / "O3FGrasp-v0").glob("model_*.pt")
    shipped = REPO / "pretrained" / "O3FCollect-v0"
    (ckpt,) = shipped.glob("model_*.pt")
    assert ckpt.stat().st_size < 5e6
    mine, theirs = load_checkpoint(ckpt)["executor"]["actor_state_dict"], load_checkpoint(grasp)["executor"]["actor_state_dict"]
    assert mine.keys() == theirs.keys() and all(torch.equal(mine[k], theirs[k]) for k in mine)
    cfg = compose_cfg("eval", ["env=O3FCollect-v0", *TINY_EVAL, f"checkpoint={shipped}", "eval.episodes=2",
                               "eval.oet_pictures=false", f"eval.out_dir={tmp_path}"])
    res = evaluate(cfg)["results"]
    assert list(res["methods"]) == ["O3F (free goals)"]  # it trained with them: its row says so
    assert res["methods"]["O3F (free goals)"]["checkpoints"][0]["suites"]["collect"]["episodes"] == 2
    # turned off, its goals go through no projection (the paper's option space)
    from o3f_maniskill.free_goals import FreeGoals
    calls = []
    project = FreeGoals.project
    monkeypatch.setattr(FreeGoals, "project", lambda self, *a: (calls.append(1), project(self, *a))[1])
    cfg["eval"]["free_goals"], cfg["eval"]["out_dir"] = False, str(tmp_path / "off")
    res = evaluate(cfg)["results"]
    assert list(res["methods"]) == ["O3F"] and not calls


def test_the_shipped_fetch_policy_acts_with_arm_twists_on_table_i_scenes(tmp_path, capsys):
    """pretrained/O3FMobileGrasp-v0: both levels learned by the Fetch's CPU recipe (o3f_cpu_mobile) on the arm's
    twist; eval.py takes its control mode from its config (the task's default is pd_ee_delta_pos), so the env
    gets the twist wrapper, and prints Table I's columns with the paper's row; its planner trained with resting
    goals (options.rest_goals, ours), and its row says so."""
    shipped = REPO / "pretrained" / "O3FMobileGrasp-v0"
    (ckpt,) = shipped.glob("model_*.pt")
    assert ckpt.stat().st_size < 5e6
    cfg = compose_cfg("eval", ["env=O3FMobileGrasp-v0", *TINY_EVAL, f"checkpoint={shipped}", "eval.fixed_episodes=1",
                               "eval.suites=[scene2]", "eval.oet_pictures=false", f"eval.out_dir={tmp_path}"])
    res = evaluate(cfg)["results"]
    assert "acts with pd_ee_twist, the control mode it trained with" in capsys.readouterr().out
    assert list(res["methods"]) == ["O3F (rest goals)"]
    suite = res["methods"]["O3F (rest goals)"]["checkpoints"][0]["suites"]["scene2"]
    assert suite["episodes"] == 1
    table = (tmp_path / "results.md").read_text()
    assert "scene2 (Table I)" in table and "*O3F (paper)*" in table


def test_plot_turns_tensorboard_logs_into_curves_with_a_band(tmp_path):
    from torch.utils.tensorboard import SummaryWriter

    from o3f_maniskill.plot import learning_curves

    runs = []
    for seed, offset in ((0, 0.0), (1, 0.2)):
        run = tmp_path / f"run{seed}"
        w = SummaryWriter(str(run))
        for step in range(0, 1001, 100):
            w.add_scalar("O3F/task_success", step / 1000 * 0.5 + offset, step)
        w.close()
        (run / "config.yaml").write_text("agent: {name: o3f_cpu, method: O3F}\n")
        runs.append(run)
    out = tmp_path / "curves.png"
    curves = learning_curves(runs, out, points=11)
    assert list(curves) == ["O3F"] and curves["O3F"]["runs"] == 2
    assert curves["O3F"]["mean"][-1] == pytest.approx(0.6) and curves["O3F"]["std"][0] == pytest.approx(0.2 / math.sqrt(2))
    assert out.stat().st_size > 10_000
    res = subprocess.run([sys.executable, "-m", "o3f_maniskill.plot", str(runs[0]), "--tag", "Nope/x", "-o",
                          str(tmp_path / "x.png")], capture_output=True, text=True, cwd=REPO)
    assert res.returncode != 0 and "O3F/task_success" in res.stderr  # names the tags it has


def test_oet_picture_of_a_known_scene(tmp_path):
    import matplotlib.image as mpimg

    from o3f_maniskill.plot import oet_figure, scene_oet

    oet, voxel = scene_oet("O3FGrasp-v0", seed=0, layout=1)
    # layout 1: target + 3 cubes of 5 cm; at 2 cm voxels each cube covers 2-3 voxels per axis
    objects = int((oet >= Code.OPTION_OBJECT).sum())  # the target is marked as the planner sees it
    assert voxel == 0.02 and 4 * 8 <= objects <= 4 * 27
    path = oet_figure(oet, voxel, tmp_path / "oet.png", "layout 1")
    img = mpimg.imread(path)
    assert img.shape[0] > 400 and img.std() > 0.05


def test_planned_in_process_resets_go_in_groups_of_equal_options_with_a_seed_per_env():
    """BatchedEnv's physx_cuda reset logic against a stand-in for the ManiSkill env (no GPU here):
    one reset per distinct reset options, over just those envs, each with every env's planned seed."""
    from o3f_maniskill.batched_env import BatchedEnv

    calls = []

    class StandIn:
        def reset(self, seed=None, options=None):
            calls.append((seed, dict(options or {})))
            return {"obs": torch.zeros(3)}, {}

    env = BatchedEnv.__new__(BatchedEnv)
    env.backend, env.num_envs, env.device, env._env, env._last_obs = "gpu", 3, torch.device("cpu"), StandIn(), None
    env.workers = False
    env.plan_episodes([(10, {"level": "easy"}), (11, {"layout": 4}), (12, {"level": "easy"})])
    env.reset()
    seeds = [10, 11, 12]
    assert calls[0] == (seeds, {})  # the very first reset builds the scene: all envs at once
    groups = {json.dumps({k: v for k, v in o.items() if k != "env_idx"}): (s, o["env_idx"].tolist()) for s, o in calls[1:]}
    assert groups == {'{"level": "easy"}': (seeds, [0, 2]), '{"layout": 4}': (seeds, [1])}
    calls.clear()
    env._in_process_reset(torch.tensor([1]), None)  # an auto-reset of env 1 alone
    assert len(calls) == 1 and calls[0][0] == seeds and calls[0][1]["layout"] == 4
    assert calls[0][1]["env_idx"].tolist() == [1]


def test_grid_video_freezes_finished_envs_and_writes_one_mp4(tmp_path):
    """OptionRecorder's several-env mode (what physx_cuda gives) against a stand-in env: the goal's
    star lands where the camera projects it, an env whose episode ended holds its last frame with
    the outcome, finish_grid writes one tiled mp4."""
    import gymnasium as gym

    from o3f_maniskill.video import OptionRecorder, outcome_of, project

    flags = dict(success=torch.tensor([False, True]), fail_dropped=torch.tensor([True, False]))
    assert [outcome_of(flags, 0), outcome_of(flags, 1), outcome_of(None, 0)] == \
        ["failed: dropped", "success", "decision limit"]

    class Camera:  # at the origin looking down +z: (x, y, 1) lands on pixel (32 + 50 x, 32 + 50 y)
        def get_intrinsic_matrix(self):
            return torch.tensor([[50.0, 0, 32], [0, 50, 32], [0, 0, 1]]).expand(2, 3, 3)

        def get_extrinsic_matrix(self):
            return torch.cat([torch.eye(3), torch.zeros(3, 1)], dim=1).expand(2, 3, 4)

    class StandIn(gym.Env):
        num_envs, render_mode, object_half_sizes = 2, "rgb_array", torch.tensor([[0.05, 0.05, 0.05]])
        observation_space = action_space = gym.spaces.Box(-1, 1, (2, 1))

        def __init__(self):
            self._human_render_cameras = {"render_camera": type("C", (), {"camera": Camera()})()}
            self.t = 0

        def object_poses(self):
            return torch.tensor([[[0.2, 0.2, 1.0]]] * 2), torch.tensor([[[1.0, 0, 0, 0]]] * 2)

        def render(self):  # a grey that changes every step
            return torch.full((2, 64, 64, 3), 20 + 10 * self.t, dtype=torch.uint8)

        def reset(self, seed=None, options=None):
            return torch.zeros(2, 1), {"reconfigure": False}

        def step(self, action):
            self.t += 1
            info = {"success": torch.tensor([False, self.t == 3]), "fail_dropped": torch.zeros(2, dtype=torch.bool)}
            return torch.zeros(2, 1), torch.zeros(2), torch.zeros(2, dtype=torch.bool), torch.zeros(2, dtype=torch.bool), info

    assert project(torch.tensor([[[0.1, -0.2, 1.0]]]).expand(2, 1, 3), Camera().get_intrinsic_matrix(),
                   Camera().get_extrinsic_matrix())[0, 0].tolist() == pytest.approx([37.0, 22.0, 1.0])
    rec = OptionRecorder(StandIn(), str(tmp_path), fps=10)
    rec.overlay = [dict(goal=[0.0, 0.0, 1.0], object_index=0, caption=f"env {i}", name=f"ep{i}") for i in range(2)]
    rec.reset()
    for _ in range(3):
        rec.step(torch.zeros(2, 1))
    rec.reset(options=dict(env_idx=torch.tensor([1])))  # env 1's episode ended in success
    before = rec.render_images[-1][:, 64:].copy()
    for _ in range(2):
        rec.step(torch.zeros(2, 1))
    held = rec.render_images[-1][:, 64:]
    assert (held == rec.render_images[-2][:, 64:]).all()  # env 1 holds its last frame ...
    assert not (held == before).all() and (held[20:] == before[20:]).all()  # ... re-captioned with the outcome
    assert not (rec.render_images[-1][:, :64] == rec.render_images[-2][:, :64]).all()  # env 0 goes on
    assert rec.finish_grid("grid") == "grid.mp4" and rec.saved == ["grid.mp4"]
    frames = iio.imread(tmp_path / "grid.mp4")
    assert frames.shape == (1 + 3 + 2, 64, 128, 3)  # reset frame + 5 steps, two envs side by side
    r, g, b = (frames[-1, 26:39, 26:39, i].astype(int) for i in range(3))  # around the star at (32, 32)
    assert ((r > 150) & (g < 110) & (b > 150)).sum() >= 4
