"""agents/modes.py: every rule about which mode, agent and executor go together, in one place."""

import pytest

from o3f_maniskill.agents.modes import MODES, distill_options, resolve_mode, resolve_stages

O3F, FLAT, VPG = dict(name="o3f_cpu", mode="sequential", stages=[["distill", 0.2], ["executor", 0.3], ["planner", 0.5]]), dict(name="ppo_cpu", mode="flat"), dict(name="vpg", mode="vpg")


def train(mode, **kw):
    return dict(dict(mode=mode, executor="learned", executor_checkpoint=None, distributed=False), **kw)


def test_each_agent_kind_trains_in_its_own_modes_only():
    for mode, kind in MODES.items():
        for agent, own in ((O3F, "o3f"), (FLAT, "flat"), (VPG, "vpg")):
            if kind == own:
                assert resolve_mode(train(mode), agent) == mode
            else:
                with pytest.raises(ValueError, match=f"with agent '{agent['name']}'.*this agent trains in"):
                    resolve_mode(train(mode), agent)


def test_unknown_values_are_named_with_what_is_allowed():
    with pytest.raises(ValueError, match="train.mode='dance'; allowed: executor, distill, planner"):
        resolve_mode(train("dance"), O3F)
    with pytest.raises(ValueError, match="train.executor='magic'; allowed: learned, scripted"):
        resolve_mode(train("planner", executor="magic"), O3F)


def test_a_given_executor_leaves_only_the_planner_to_train():
    assert resolve_mode(train("sequential", executor="scripted"), O3F) == "planner"
    assert resolve_mode(train("sequential", executor_checkpoint="x/model_1.pt"), O3F) == "planner"
    assert resolve_mode(train("joint", executor_checkpoint="x/model_1.pt"), O3F) == "joint"  # fine-tunes it
    with pytest.raises(ValueError, match="scripted executor cannot learn: it needs train.mode=planner, not 'joint'"):
        resolve_mode(train("joint", executor="scripted"), O3F)
    for agent in (FLAT, VPG):
        with pytest.raises(ValueError, match=f"agent '{agent['name']}' has no option executor"):
            resolve_mode(train(agent["mode"], executor="scripted"), agent)


def test_vpg_trains_in_one_process():
    with pytest.raises(ValueError, match="agent 'vpg' trains in one process"):
        resolve_mode(train("vpg", distributed=True), VPG)
    assert resolve_mode(train("flat", distributed=True), FLAT) == "flat"


def test_a_planner_checkpoint_only_where_a_planner_trains():
    for mode in ("planner", "joint", "sequential"):
        resolve_mode(train(mode, executor_checkpoint="x/model_1.pt", planner_checkpoint="y"), O3F)
    for mode in ("executor", "distill"):
        with pytest.raises(ValueError, match=f"train.planner_checkpoint .* not '{mode}'"):
            resolve_mode(train(mode, planner_checkpoint="y"), O3F)
    no_planner = dict(O3F, stages=[["distill", 0.5], ["executor", 0.5]])
    with pytest.raises(ValueError, match="not 'sequential' with stages"):
        resolve_mode(train("sequential", planner_checkpoint="y"), no_planner)


def test_distill_learns_from_the_teacher_alone():
    with pytest.raises(ValueError, match="train.mode=distill trains the executor from the scripted teacher"):
        resolve_mode(train("distill", executor="scripted"), O3F)
    # a trained executor is the student's start
    assert resolve_mode(train("distill", executor_checkpoint="runs/x"), O3F) == "distill"


def test_a_planner_checkpoint_proposes_a_distill_stages_options_only_when_asked_to():
    planned = dict(O3F, distill=dict(options="planner"))
    assert resolve_mode(train("distill", planner_checkpoint="y"), planned) == "distill"
    with pytest.raises(ValueError, match="or a distill stage with agent.distill.options=planner, not 'distill'"):
        resolve_mode(train("distill", planner_checkpoint="y"), dict(O3F, distill=dict(options="sampler")))
    with pytest.raises(ValueError, match="agent.distill.options='oracle'; allowed: sampler, planner"):
        resolve_mode(train("distill", planner_checkpoint="y"), dict(O3F, distill=dict(options="oracle")))
    assert distill_options(O3F) == "sampler"  # the default
    from o3f_maniskill.config import load_agent_config
    assert distill_options(load_agent_config("o3f_cpu")) == "sampler"


def test_sequential_runs_the_agents_stages_and_refuses_malformed_ones():
    assert resolve_stages(O3F, "sequential") == [("distill", 0.2), ("executor", 0.3), ("planner", 0.5)]
    assert resolve_stages(O3F, "joint") == [("joint", 1.0)]  # any other mode is its own single stage
    from o3f_maniskill.config import load_agent_config
    for name in ("o3f", "o3f_cpu", "o3f_authors"):  # the shipped recipes are well formed
        stages = resolve_stages(load_agent_config(name), "sequential")
        assert stages[-1][0] == "planner" and isinstance(load_agent_config(name)["total_steps"], int)
    assert [n for n, _ in resolve_stages(load_agent_config("o3f_cpu"), "sequential")] == ["distill", "planner"]
    for bad in ([["distill", 0.5], ["planner", 0.4]],  # shares must sum to 1
                [["planner", 0.5], ["planner", 0.5]],  # each stage once
                [["dance", 1.0]], [["planner", 0]], [["planner"]], "planner", []):
        with pytest.raises(ValueError, match="agent.stages.*a list of \\[stage, share\\] pairs, each stage one of "
                                             "distill, executor, planner, joint"):
            resolve_mode(train("sequential"), dict(O3F, stages=bad))


def test_the_start_up_line_adds_up_each_stages_expected_rate_into_hours():
    from o3f_maniskill.agents.launch import expected_text

    per_worker = dict(cpu_per_worker=dict(distill=12.5, planner=25, executor=None), gpu=None)
    stages = resolve_stages(dict(O3F, stages=[["distill", 0.4], ["planner", 0.6]]), "sequential")
    # 100,000 steps at 25/s (4000 s) + 150,000 at 50/s (3000 s) on 2 workers = 7000 s
    assert expected_text(per_worker, "cpu", 2, stages, 250_000) == \
        "expected ~25 env steps/s (distill), ~50 env steps/s (planner): ~1.9 h"
    assert expected_text(per_worker, "cpu", 2, [("executor", 1.0)], 1000).endswith("unmeasured")  # null
    assert expected_text(per_worker, "gpu", 1024, stages, 1000).endswith("unmeasured")
    assert expected_text(dict(gpu=5000), "gpu", 1024, [("executor", 1.0)], 36_000_000) == \
        "expected ~5000 env steps/s (executor): ~2.0 h"  # one figure for every mode, not scaled by envs
    assert expected_text(dict(gpu=5000), "gpu", 1024, [("executor", 1.0)], 36_000_000, world=2).startswith(
        "expected ~10000 env steps/s")  # torchrun's ranks
    assert expected_text(dict(cpu_per_worker=dict(distill=0)), "cpu", 2, [("distill", 1.0)], 10).endswith("unmeasured")
