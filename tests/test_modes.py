"""agents/modes.py: every rule about which mode, agent and executor go together, in one place."""

import pytest

from o3f_maniskill.agents.modes import MODES, resolve_mode

O3F, FLAT, VPG = dict(name="o3f_cpu", mode="sequential"), dict(name="ppo_cpu", mode="flat"), dict(name="vpg", mode="vpg")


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


def test_distill_learns_from_the_teacher_alone():
    for given in (dict(executor="scripted"), dict(executor_checkpoint="runs/x")):
        with pytest.raises(ValueError, match="train.mode=distill trains the executor from the scripted teacher"):
            resolve_mode(train("distill", **given), O3F)
