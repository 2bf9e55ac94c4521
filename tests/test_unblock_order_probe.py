"""scripts/probe_unblock_order.py: the greedy unblock order on hand-built scenes and on the real tasks."""

import pytest
import torch

from conftest import load_script

CLEAR = [0.015, 0.03]


@pytest.fixture(scope="module")
def probe_module():
    return load_script("probe_unblock_order")


def _scene(centres, half=0.025):
    c = torch.tensor(centres, dtype=torch.float32)[None]
    return c, torch.full_like(c, half), torch.ones(1, c.shape[1], dtype=torch.bool)


def test_a_target_with_cubes_on_its_y_faces_needs_the_turn_or_their_removal(probe_module):
    # 5 cm cubes touching the target at +-y (2 mm gaps): along y the fingers have no room, along x they do
    c, h, a = _scene([[0, 0, 0.025], [0, 0.052, 0.025], [0, -0.052, 0.025]])
    assert probe_module.unblock_order(c, h, a, (1, 0), CLEAR) == []
    # along y only: the side cubes themselves are blocked on y by the target, so nothing can be taken
    assert probe_module.unblock_order(c, h, a, (1,), CLEAR) is None
    # one side cube with open space beyond it along y still cannot go: its inner face touches the target
    c, h, a = _scene([[0, 0, 0.025], [0, 0.052, 0.025]])
    assert probe_module.unblock_order(c, h, a, (1,), CLEAR) is None


def test_a_stack_is_taken_from_the_top_down(probe_module):
    c, h, a = _scene([[0, 0, 0.025], [0, 0, 0.075], [0, 0, 0.125]])  # two cubes stacked on the target
    assert probe_module.unblock_order(c, h, a, (1,), CLEAR) == [2, 1]


def test_on_the_tasks_the_turn_only_adds_reachable_scenes(probe_module):
    for env_id, level in (("O3FMobileGrasp-v0", None), ("O3FGrasp-v0", "hard")):
        r = probe_module.probe(env_id, 6, level)
        y, yx = r["axes"]["y"], r["axes"]["y_or_x"]
        assert 0 <= y["reachable"] <= yx["reachable"] <= 6 and y["at_once"] <= yx["at_once"]
        assert y["at_once"] == 0  # the tasks block the target along y by construction (side blockers)
        assert set(y) == {"reachable", "at_once", "mean_taken_first"}


def test_by_outcome_groups_an_evaluations_episodes_by_the_scene_their_seed_builds(probe_module, tmp_path):
    import gymnasium as gym

    from o3f_maniskill.batched_env import make_vec_env
    from o3f_maniskill.config import load_env_config
    from o3f_maniskill.evaluation import build_test_set

    env_id = "O3FMobileGrasp-v0"
    test_set = build_test_set(load_env_config(env_id), 0, 3, 1, ["random", "scene1"])  # eval.py's seeds
    random_eps, scene1 = test_set[:3], test_set[3]
    # the probe's gym.make reset builds the scene eval.py's batched env builds for a planned episode
    env = gym.make(env_id, num_envs=1, sim_backend="physx_cpu", render_backend="none")
    vec = make_vec_env(env_id, 1, backend="cpu", in_process=True)
    u, expect = env.unwrapped, []
    try:
        for ep in (random_eps[1], scene1):
            vec.plan_episodes([(ep.seed, dict(ep.reset))])
            planned = vec.reset()["object_centers"]
            env.reset(seed=ep.seed, options=dict(ep.reset))
            assert torch.allclose(u.object_poses()[0], planned, atol=1e-5), ep
        for ep in random_eps:
            env.reset(seed=ep.seed)
            c, _ = u.object_poses()
            expect.append(probe_module.takeable(c, u.object_half_sizes[None], u.object_active, 0, (1, 0),
                                                u.cfg["finger_clearance"]))
    finally:
        vec.close()
        env.close()
    head = "method,checkpoint,suite,index,seed,success\n"
    rows = [f"m,c.pt,random,{ep.index},{ep.seed},{ok}" for ep, ok in zip(random_eps, ("True", "False", "False"))]
    (tmp_path / "episodes.csv").write_text(head + "\n".join(rows + [f"m,c.pt,scene1,0,{scene1.seed},True"]) + "\n")
    opts = "suite,index,task\nrandom,1,False\nrandom,1,False\nrandom,1,True\nrandom,2,True\nscene1,0,False\n"
    (tmp_path / "episode_options.csv").write_text(opts)
    r = probe_module.by_outcome(env_id, str(tmp_path))
    t = r["takeable"]
    assert r["checkpoint"] == "c.pt"
    assert t["at_once"]["episodes"] == sum(expect) and t["not_at_once"]["episodes"] == 3 - sum(expect)
    assert t["at_once"]["success"] + t["not_at_once"]["success"] == 1  # the scene1 row is another suite's
    failures = {}
    for free, n in ((expect[1], "2"), (expect[2], "0")):  # episode 1 gave two obstacle options, episode 2 none
        name = "at_once" if free else "not_at_once"
        failures.setdefault(name, {})[n] = failures.get(name, {}).get(n, 0) + 1
    for name in t:
        assert t[name]["failures_by_obstacle_options"] == failures.get(name, {})
    with pytest.raises(ValueError, match=r"suite='hard': O3FMobileGrasp-v0's test suites are \['random', 'scene1'"):
        probe_module.by_outcome(env_id, str(tmp_path), suite="hard")
    (tmp_path / "episodes.csv").write_text(head + "\n".join(rows + ["m,d.pt,random,0,5,True"]) + "\n")
    with pytest.raises(ValueError, match=r"2 checkpoints .* this probe reads one"):
        probe_module.by_outcome(env_id, str(tmp_path))
