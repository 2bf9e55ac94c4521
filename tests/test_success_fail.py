"""Success and every failure reason of O3FGrasp-v0, from scripted motions and constructed states."""

import sapien
import torch

from conftest import hold_action, make_grasp_env, move_tcp, settle


def _clear_target(env, target_xy=(-0.12, 0.0)):
    """Move every obstacle to the table's edge so the target stands alone."""
    u = env.unwrapped
    cx, cy = u.cfg["table_center"]
    sx, sy = u.cfg["table_size"]
    active = u.object_active[0]
    for k, i in enumerate(range(1, u.num_slots)):
        if active[i]:
            x = cx - sx / 2 + 0.05 + 0.06 * k
            u.objects[i].set_pose(sapien.Pose([x, cy + sy / 2 - 0.05, 0.025]))
    u.target.set_pose(sapien.Pose([target_xy[0], target_xy[1], 0.025]))
    settle(env, 3)


def test_scripted_top_down_pick_of_an_unblocked_target_succeeds():
    env = make_grasp_env(level="easy")
    try:
        env.reset(seed=3)
        _clear_target(env)
        u = env.unwrapped
        target = u.target.pose.p[0].clone()
        info = move_tcp(env, target + torch.tensor([0, 0, 0.1]), gripper=1, steps=60)
        info = move_tcp(env, target, gripper=1, steps=60)
        assert not info["success"].item() and not info["fail"].item()
        # the CPU pre-check of `grasping` against ManiSkill's own is_grasping: open around it, then step by step
        answers = [(u.grasping(u.target), u.agent.is_grasping(u.target))]
        for _ in range(15):
            a = hold_action(env)
            a[..., -1] = -1
            _, _, _, _, info = env.step(a)
            answers.append((u.grasping(u.target), u.agent.is_grasping(u.target)))
        assert info["grasped"].item() and not info["success"].item()  # held, not yet lifted
        success_seen = False
        for _ in range(30):
            _, _, terminated, _, info = env.step(torch.tensor([[0.0, 0.0, 0.3, -1.0]]))
            answers.append((u.grasping(u.target), u.agent.is_grasping(u.target)))
            if info["success"].item():
                success_seen = True
                assert terminated.item()
                break
        assert success_seen
        assert all(torch.equal(ours, theirs) for ours, theirs in answers)
        assert {bool(ours) for ours, _ in answers} == {False, True}  # closing: not yet, then held
        assert u.target.pose.p[0, 2] - 0.025 >= u.cfg["lift_height"]
        # the next episode starts clean: no grasp carried over from the last physics step
        _, info = env.reset(seed=4)
        assert not info["grasped"].item() and not info["success"].item()
        assert u.o3f_observation(info)["task_info"][0, -1].item() == 0.0
    finally:
        env.close()


def test_teleported_lift_without_grasp_is_not_success(grasp_env):
    grasp_env.reset(seed=0)
    u = grasp_env.unwrapped
    _clear_target(grasp_env)
    u.target.set_pose(sapien.Pose([-0.12, 0.0, 0.3]))
    info = u.evaluate()
    assert info["lifted"].item() and not info["grasped"].item()
    assert not info["success"].item()


def test_object_off_the_table_is_a_drop_failure(grasp_env):
    grasp_env.reset(seed=0)
    u = grasp_env.unwrapped
    assert not u.evaluate()["fail"].item()
    obstacle = int(u.object_active[0, 1:].nonzero()[0, 0]) + 1
    cx, cy = u.cfg["table_center"]
    u.objects[obstacle].set_pose(sapien.Pose([cx, cy + u.cfg["table_size"][1] / 2 + 0.05, 0.025]))
    info = u.evaluate()
    assert info["fail"].item() and info["fail_dropped"].item() and not info["fail_table_collision"].item()
    _, _, terminated, _, _ = grasp_env.step(hold_action(grasp_env))
    assert terminated.item()


def test_object_sinking_below_the_table_top_is_a_drop(grasp_env):
    grasp_env.reset(seed=0)
    u = grasp_env.unwrapped
    cx, cy = u.cfg["table_center"]
    u.target.set_pose(sapien.Pose([cx, cy, -u.cfg["drop_below"] - 0.005]))
    assert u.evaluate()["fail_dropped"].item()


def test_parked_slots_never_count_as_dropped(grasp_env):
    for seed in range(5):
        grasp_env.reset(seed=seed)
        u = grasp_env.unwrapped
        if not u.object_active.all():
            break
    assert not u.object_active.all()
    # parked slots lie on the floor, far off the table, and still no failure
    assert not u.evaluate()["fail"].item()


def test_arm_driven_into_the_table_is_a_collision_failure():
    env = make_grasp_env(layout=1)  # cubes at y = -0.12 and +0.08 only: the far corner is empty
    try:
        env.reset(seed=0)
        move_tcp(env, [0.05, 0.25, 0.1], gripper=1, steps=60)
        fail_step = None
        for k in range(30):
            _, _, terminated, _, info = env.step(torch.tensor([[0.0, 0.0, -1.0, 1.0]]))
            if info["fail"].item():
                fail_step = k
                break
        assert fail_step is not None
        assert info["fail_table_collision"].item() and not info["fail_dropped"].item() and terminated.item()
        assert env.unwrapped.robot_table_contact_force().item() > env.unwrapped.cfg["table_collision_force"]
    finally:
        env.close()


def test_dense_rewards_rank_grasp_above_reach(grasp_env):
    grasp_env.reset(seed=0)
    u = grasp_env.unwrapped
    info = u.evaluate()
    far = u.compute_dense_reward(None, None, info)
    near_info = dict(info, grasped=torch.tensor([True]))
    near = u.compute_dense_reward(None, None, near_info)
    assert (near > far).all()
    assert torch.allclose(u.compute_normalized_dense_reward(None, None, info), far / 5.0)
    assert u.compute_dense_reward(None, None, dict(info, fail=torch.tensor([True]))).item() == -1.0
