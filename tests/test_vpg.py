"""The VPG baseline (agent=vpg): its primitives in the real simulator, the Q-network's shapes and
rotations, the action decoding, one DQN update, and train.py -> eval.py."""

import math
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch
import yaml

sys.path.insert(0, str(Path(__file__).parent))
from test_eval import TINY_EVAL, compose_cfg  # noqa: E402

from o3f_maniskill.agents.vpg import (PushGraspQNet, VPGLearner, decode, encode, greedy,  # noqa: E402
                                      rotation_grids)
from o3f_maniskill.config import load_o3f_config, task_defaults  # noqa: E402
from o3f_maniskill.primitives import GRASP, PUSH, PrimitiveVecEnv, closing_angle, top_down_quat  # noqa: E402
from o3f_maniskill.batched_env import make_vec_env  # noqa: E402

VPG_CFG = yaml.safe_load((Path(__file__).parents[1] / "configs" / "agent" / "vpg.yaml").read_text())
# easy scenes with nothing on the target and one free, unturned obstacle
ONE_FREE = dict(task_defaults("O3FGrasp-v0", {})["levels"],
                easy={"on_top": [0, 0], "sides": [0, 0], "under": [0, 0], "free": [1, 1]})
TINY_VPG = ["agent=vpg", "train.num_envs=1", "train.backend=cpu", "train.progress=false", "env.task.level=easy",
            "env.task.max_options=2", *[f"agent.primitives.phase_steps.{p}=2" for p in
                                        ("rise", "over", "down", "act", "lift", "settle")],
            "agent.network.channels=[4]", "agent.network.dilations=[1]", "agent.dqn.learning_starts=1",
            "agent.dqn.batch_size=2", "agent.save_interval=1"]


@pytest.fixture(scope="module")
def venv():
    env = make_vec_env("O3FGrasp-v0", 2, backend="cpu", control_mode="pd_ee_delta_pose", level="easy",
                       levels=ONE_FREE, free_yaw=False)
    try:
        yield PrimitiveVecEnv(env, load_o3f_config("cpu"), VPG_CFG["primitives"], seed=5)
    finally:
        env.close()


def pixel_of(venv, xy: torch.Tensor) -> torch.Tensor:
    lo = torch.tensor(venv.heightmaps.grid.lower[:2])
    return ((xy - lo) / venv.heightmaps.voxel_size).floor().long()


def test_heightmap_marks_cube_tops_and_the_target(venv):
    hm = venv.get_observations()["heightmap"]
    assert hm.shape == (2, 2, 25, 35) and hm.dtype == torch.uint8
    obs = venv.scene()
    for e in range(2):
        i, j = pixel_of(venv, obs["object_centers"][e, 0, :2]).tolist()
        # a 5 cm cube on the table: its top voxel (2 cm, centred at 5 cm) is the third
        assert int(hm[e, 0, i, j]) == 3 and int(hm[e, 1, i, j]) == 1
        i2, j2 = pixel_of(venv, obs["object_centers"][e, 1, :2]).tolist()
        assert int(hm[e, 0, i2, j2]) == 3 and int(hm[e, 1, i2, j2]) == 0
    assert int((hm[:, 0] > 0).sum()) < 2 * 2 * 16  # two cubes an env, a few pixels each


def test_push_moves_the_cube_it_hits_and_grasp_lifts_an_unblocked_cube(venv):
    venv.reset()
    obs = venv.scene()
    target0, free0 = obs["object_centers"][:, 0].clone(), obs["object_centers"][:, 1].clone()
    # env 0 pushes its target along +x (rotation 0), env 1 its free obstacle along +y (rotation 4)
    rot = torch.tensor([0, 4])
    angle = rot.float() * 2 * math.pi / 16
    direction = torch.stack([angle.cos(), angle.sin()], dim=1)
    hit = torch.stack([target0[0, :2], free0[1, :2]]) - 0.07 * direction
    ij = pixel_of(venv, hit)
    _, reward, done, extras = venv.step(torch.stack([torch.full((2,), PUSH), rot, ij[:, 0], ij[:, 1]], dim=1))
    moved = torch.stack([venv.scene()["object_centers"][0, 0] - target0[0],
                         venv.scene()["object_centers"][1, 1] - free0[1]])
    along = (moved[:, :2] * direction).sum(dim=1)
    assert (along > 0.03).all(), along  # pushed along the direction (10 cm push from 7 cm off: 3 cm of contact)
    assert (moved[:, :2] - along[:, None] * direction).norm(dim=1).max() < 0.02
    assert reward.tolist() == [VPG_CFG["primitives"]["rewards"]["push"]] * 2 and not done.any()
    assert not extras["outcome"].fail_table_collision.any()

    # env 0 grasps its target (rotation 0: the closing axis along x), env 1 its free obstacle across y
    obs = venv.scene()
    ij = pixel_of(venv, torch.stack([obs["object_centers"][0, 0, :2], obs["object_centers"][1, 1, :2]]))
    _, reward, done, extras = venv.step(torch.stack([torch.full((2,), GRASP), torch.tensor([0, 4]), ij[:, 0], ij[:, 1]],
                                                    dim=1))
    w = VPG_CFG["primitives"]["rewards"]
    assert bool(extras["outcome"].success[0]) and bool(done[0]) and float(reward[0]) == w["grasp"]
    assert int(extras["outcome"].episode_options[0]) == 2  # the push and the grasp
    # the obstacle was lifted, so it left the scene: parked and inactive
    assert bool(extras["obstacle_removed"][1]) and float(reward[1]) == w["obstacle_grasp"] and not done[1]
    assert not bool(venv.scene()["object_active"][1, 1]) and float(venv.scene()["object_centers"][1, 1, 2]) < 0
    # env 1's gripper ended at the planned closing angle (mod pi): 90 degrees
    assert abs(math.remainder(float(closing_angle(venv.scene()["tcp_quat"])[1]) - math.pi / 2, math.pi)) < 0.1


def test_the_decision_limit_resets_without_paying_for_the_new_scene(venv):
    """A push into thin air on the last allowed decision: the episode ends (truncated, bootstrapped
    from the heightmap it ended on), and the reset's new scene is not mistaken for a moved object."""
    venv.reset()
    limit = venv.max_decisions
    try:
        venv.max_decisions = int(venv.decisions.max()) + 1
        before = venv.get_observations()["heightmap"]
        corner = torch.tensor([[PUSH, 8, 0, 0], [PUSH, 8, 0, 0]])  # from the far corner, away from the cubes
        obs, reward, done, extras = venv.step(corner)
    finally:
        venv.max_decisions = limit
    assert done.all() and extras["time_outs"].all() and not extras["terminal"].any()
    assert reward.tolist() == [0.0, 0.0] and not extras["pushed_moved"].any()
    assert torch.equal(extras["final_obs"][:, 1], before[:, 1])  # the old scene's target, not the new one's
    assert not torch.equal(obs["heightmap"], extras["final_obs"])  # the new episodes' scenes


def test_top_down_orientation_and_closing_angle_agree():
    angles = torch.tensor([0.0, 0.7, -2.0, 3.0])
    q = top_down_quat(angles)
    assert torch.allclose(closing_angle(q), angles, atol=1e-5)
    z = torch.tensor([0.0, 0.0, -1.0])
    from mani_skill.utils.geometry.rotation_conversions import quaternion_to_matrix
    assert torch.allclose(quaternion_to_matrix(q)[:, :, 2], z.expand(4, 3), atol=1e-6)  # pointing down


def test_primitive_env_refuses_other_controllers_and_bad_actions(venv):
    fake = SimpleNamespace(task_cfg=dict(robot_uids="panda", control_mode="pd_ee_delta_pos"), action_dim=4,
                           env_id="O3FGrasp-v0")
    with pytest.raises(ValueError, match="pd_ee_delta_pose"):
        PrimitiveVecEnv(fake, load_o3f_config("cpu"), VPG_CFG["primitives"])
    with pytest.raises(ValueError, match=r"rotation in 0\.\.15"):
        venv.step(torch.tensor([[0, 16, 0, 0], [0, 0, 0, 0]]))
    with pytest.raises(ValueError, match="integers"):
        venv.step(torch.zeros(2, 4))


def test_q_net_shapes_and_the_single_rotation_pass_agree():
    torch.manual_seed(0)
    net = PushGraspQNet((25, 35), 16, [4, 4], [1, 2], 0.05, 0.02)
    maps = torch.randint(0, 4, (3, 2, 25, 35), dtype=torch.uint8)
    q = net(maps)
    assert q.shape == (3, 2, 16, 25, 35)
    rot = torch.tensor([0, 5, 15])
    one = net(maps, rotation=rot)
    assert one.shape == (3, 2, 25, 35)
    assert torch.allclose(one, q[torch.arange(3), :, rot], atol=1e-5)
    with pytest.raises(ValueError, match=r"heightmap must be \(B, 2, 25, 35\)"):
        net(maps[:, :1])


def test_rotation_grids_turn_world_directions_onto_the_nets_x_axis():
    import torch.nn.functional as F
    from o3f_maniskill.agents.vpg import _pad_to_canvas, canvas_size

    shape, d = (25, 35), canvas_size((25, 35))
    world = torch.zeros(1, 1, *shape)
    world[0, 0, 12, 17 + 8] = 1.0  # 8 pixels from the centre along world +y (angle pi/2)
    padded, _ = _pad_to_canvas(world, d)
    grids = rotation_grids(shape, 16, inverse=False)
    turned = F.grid_sample(padded, grids[4:5], align_corners=False)  # rotation 4: pi/2
    peak = divmod(int(turned.flatten().argmax()), d)
    centre = (d - 1) / 2
    assert (peak[0] - centre, peak[1] - centre) == pytest.approx((8, 0), abs=1)  # now along the net's +x
    back = F.grid_sample(turned, rotation_grids(shape, 16, inverse=True)[4:5], align_corners=False)
    assert divmod(int(back.flatten().argmax()), d) == divmod(int(padded.flatten().argmax()), d)


def test_greedy_decodes_the_argmax_to_primitive_rotation_and_pixel():
    q = torch.zeros(2, 2, 16, 25, 35)
    q[0, GRASP, 3, 10, 20] = 5.0
    q[1, PUSH, 15, 24, 0] = 1.0
    assert greedy(q).tolist() == [[GRASP, 3, 10, 20], [PUSH, 15, 24, 0]]
    actions = torch.tensor([[1, 3, 10, 20], [0, 15, 24, 0], [1, 0, 0, 34]])
    assert torch.equal(decode(encode(actions, 16, (25, 35)), 16, (25, 35)), actions)


def test_one_dqn_update_lowers_the_td_error_on_a_fixed_batch():
    torch.manual_seed(0)
    cfg = dict(VPG_CFG, network=dict(channels=[8, 8], dilations=[1, 2], height_scale=0.05),
               dqn=dict(VPG_CFG["dqn"], optimizer="sgd", learning_rate=0.05, weight_decay=0.0, target_update=100))
    fake = SimpleNamespace(num_rotations=16, map_shape=(25, 35), heightmaps=SimpleNamespace(voxel_size=0.02))
    learner = VPGLearner(fake, cfg, "cpu")
    batch = dict(obs=torch.randint(0, 4, (8, 2, 25, 35), dtype=torch.uint8),
                 next_obs=torch.randint(0, 4, (8, 2, 25, 35), dtype=torch.uint8),
                 actions=torch.stack([torch.randint(2, (8,)), torch.randint(16, (8,)), torch.randint(25, (8,)),
                                      torch.randint(35, (8,))], dim=1),
                 rewards=torch.tensor([1.0, 0.5, 0, 0, 0.5, 1.0, 0, 0.5]), terminal=torch.rand(8) < 0.3)

    def td_error():
        with torch.no_grad():
            return float((learner.q_taken(batch) - learner.td_targets(batch)).abs().mean())

    before = td_error()
    learner.update(batch)
    assert td_error() < before
    # targets: r + 0.5 * max Q(s') from the target net, nothing after a terminal transition
    with torch.no_grad():
        future = learner.target(batch["next_obs"]).flatten(1).amax(dim=1)
    expected = batch["rewards"] + 0.5 * future * (~batch["terminal"]).float()
    assert torch.allclose(learner.td_targets(batch), expected)


def test_vpg_trains_through_train_py_resumes_and_evaluates_per_level(tmp_path):
    from o3f_maniskill.agents.checkpoint import load_checkpoint
    from o3f_maniskill.agents.launch import train
    from o3f_maniskill.evaluation import evaluate

    run = tmp_path / "vpg"
    first = train(compose_cfg("train", [*TINY_VPG, "train.total_steps=24", f"run_dir={run}"]))
    assert first["mode"] == "vpg" and first["decisions"] == 2 and first["env_steps"] == 24 and first["updates"] >= 1
    state = load_checkpoint(first["checkpoint"])
    assert state["kind"] == "vpg" and (run / "replay.pt").is_file()
    again = train(compose_cfg("train", [*TINY_VPG, "train.total_steps=36", f"run_dir={run}", "resume=true"]))
    assert again["env_steps"] == 36 and again["decisions"] == 3  # went on from 24 steps, with the replay kept
    res = evaluate(compose_cfg("eval", [*TINY_EVAL, "eval.num_envs=1", f"checkpoint={again['checkpoint']}",
                                        "eval.episodes=1", "eval.suites=[easy,medium,hard]", "eval.video=true",
                                        "eval.video_episodes=1", "eval.video_suites=[easy]", "eval.video_size=[64,64]",
                                        f"eval.out_dir={tmp_path / 'eval'}"]))
    md = (tmp_path / "eval" / "results.md").read_text()
    assert "| VPG |" in md and "| *VPG (paper)* | *45 ± 5.93* |" in md  # our row above the paper's
    ckpt = res["results"]["methods"]["VPG"]["checkpoints"][0]
    assert {s: v["episodes"] for s, v in ckpt["suites"].items()} == {"easy": 1, "medium": 1, "hard": 1}
    assert all(1 <= r["options"] <= 2 and r["options_ended"] == r["options"] >= r["options_reached"]
               for r in ckpt["episodes"])  # every decision is one "option"
    assert (tmp_path / "eval" / "oet_hard.png").is_file()  # the scene pictures as for O3F
    assert len(list((tmp_path / "eval" / "videos").glob("easy_ep000_*.mp4"))) == 1  # the primitives, rendered


def test_vpg_mode_only_with_the_vpg_agent(tmp_path):
    from o3f_maniskill.agents.launch import train

    with pytest.raises(ValueError, match="with agent 'vpg' .*this agent trains in vpg"):
        train(compose_cfg("train", [*TINY_VPG, "train.mode=joint", f"run_dir={tmp_path}"]))
    with pytest.raises(ValueError, match="agent 'vpg' has no option executor"):
        train(compose_cfg("train", [*TINY_VPG, "train.executor=scripted", f"run_dir={tmp_path}"]))
