"""The scripted teacher (agents/scripted.py) and what it reads (states.TEACHER), on hand-built states;
the sampler's unblock mode; the distillation wrapper (agents/distill.py) around rsl-rl's Distillation."""

import math

import pytest
import torch
from tensordict import TensorDict

from o3f_maniskill.agents.distill import (ExecutorDistillation, ScriptedTeacher, check_behavior, linear_decay,
                                         set_action_std)
from o3f_maniskill.agents.scripted import CLOSE, OPEN, ScriptedExecutor
from o3f_maniskill.config import load_agent_config, load_o3f_config
from o3f_maniskill.options import Option, OptionSpace
from o3f_maniskill.primitives import closing_angle, top_down_quat
from o3f_maniskill.sampling import OptionSampler
from o3f_maniskill.states import TEACHER, StateBuilder

CFG = load_agent_config("o3f")["scripted_executor"]
ALONG_Y, ALONG_X = CFG["closing_angles"]
FINGERS = tuple(load_o3f_config()["sampler"]["finger_clearance"])
H = 0.025  # the grasp task's cubes: 5 cm


def _quat_z(yaw):
    return [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]


def _scene(centers, yaws=None, active=None, tcp=(0.0, 0.0, 0.3), fingers=0.04):
    n = len(centers)
    yaws = yaws or [0.0] * n
    return dict(object_centers=torch.tensor([centers], dtype=torch.float32),
                object_quats=torch.tensor([[_quat_z(y) for y in yaws]]),
                object_half_sizes=torch.full((1, n, 3), H),
                object_active=torch.tensor([active or [True] * n]),
                tcp_pos=torch.tensor([tcp]), tcp_quat=top_down_quat(torch.tensor([ALONG_Y])),
                qpos=torch.tensor([[0.0] * 7 + [fingers, fingers]]),
                target_index=torch.tensor([0]), task_goal=torch.tensor([[centers[0][0], centers[0][1], 0.135]]))


def _fields(vec):
    return dict(zip([n for n, _ in TEACHER], vec[0].split([k for _, k in TEACHER])))


def test_teacher_fields_heights_around_the_object_and_under_the_goal():
    # slot 0 the option object (yawed 45 deg); slot 1 a 2-high stack's top at (0.2, 0, 0.075); slot 2 parked
    scene = _scene([[0.0, 0.0, H], [0.2, 0.0, 3 * H], [0.3, 0.3, 0.5]], yaws=[math.pi / 4, 0, 0],
                   active=[True, True, False])
    on_stack = Option(torch.tensor([0]), torch.tensor([[0.2, 0.01, 5 * H + 0.002]]), torch.tensor([False]))
    t = _fields(StateBuilder.teacher(scene, on_stack, scene["object_centers"][:, 0], FINGERS))
    assert t["clear_top"].item() == pytest.approx(4 * H)  # the stack's top; the parked slot 2 does not count
    assert t["goal_support"].item() == pytest.approx(4 * H)  # the goal rests on it
    assert t["finger_width"].item() == pytest.approx(0.08)
    table = Option(torch.tensor([1]), torch.tensor([[-0.2, 0.0, H]]), torch.tensor([False]))
    t = _fields(StateBuilder.teacher(scene, table, scene["object_centers"][:, 1], FINGERS))
    assert t["goal_support"].item() == 0.0 and t["clear_top"].item() == pytest.approx(2 * H)  # slot 0's top


def _teacher_obs(tcp, obj, goal, width, clear_top=0.05, support=0.0, is_task=0.0, push_dir=0.0, closing=None,
                 grasp_turn=0.0):
    """`closing`: the world angle the fingers close along (default: along y, as ManiSkill resets the Panda)."""
    quat = top_down_quat(torch.tensor([ALONG_Y if closing is None else closing]))[0].tolist()
    vec = torch.tensor([[*tcp, *obj, H, *goal, width, is_task, clear_top, support, push_dir, *quat, grasp_turn]])
    return TensorDict(teacher=vec, batch_size=[1])


def _target(action, tcp):
    """Where the teacher heads (before the clamp): tcp + action * action_scale / gain."""
    return torch.tensor(tcp) + action[0, :3] * CFG["action_scale"] / CFG["gain"]


def test_teacher_travels_above_the_others_then_comes_down_a_funnel_and_closes_at_the_object():
    teacher = ScriptedExecutor(CFG)
    obj = [0.0, 0.0, H]
    # 5 cm away, above: heads over the object at the travel height (the others' top 0.05 + clearance)
    far = teacher(_teacher_obs([0.05, 0.0, 0.12], obj, [0.1, 0.1, H], 0.08))
    assert torch.allclose(_target(far, [0.05, 0.0, 0.12]), torch.tensor([0.0, 0.0, 0.05 + CFG["clearance"]]),
                          atol=1e-6)
    # 1 cm off in xy at the object's height: within `align` (open fingers clear the cube), it only centres
    beside = teacher(_teacher_obs([0.01, 0.0, H], obj, [0.1, 0.1, H], 0.08))
    assert beside[0, 0] < 0 and beside[0, 2] == pytest.approx(0, abs=1e-6)
    # 2.5 cm off and that low: below the funnel, near enough to centre while it rises
    nearby = teacher(_teacher_obs([0.025, 0.0, H], obj, [0.1, 0.1, H], 0.08))
    assert nearby[0, 0] < 0 and nearby[0, 2] > 0
    # 5 cm off in xy and low: straight up first (no sideways sweep through the neighbours)
    low = teacher(_teacher_obs([0.05, 0.0, H], obj, [0.1, 0.1, H], 0.08))
    assert low[0, 0] == pytest.approx(0, abs=1e-6) and low[0, 2] > 0
    # centred above it: straight down, fingers open
    above = teacher(_teacher_obs([0.001, 0.0, 0.1], obj, [0.1, 0.1, H], 0.08))
    assert above[0, 2] < 0 and abs(above[0, 0]) < 0.02 and above[0, 3].item() == OPEN
    # at the grasp point: close
    at = teacher(_teacher_obs([0.0, 0.0, H + 0.005], obj, [0.1, 0.1, H], 0.08))
    assert at[0, 3].item() == CLOSE


def test_teacher_carries_the_held_object_and_releases_on_a_resting_goal_but_holds_in_the_air():
    teacher = ScriptedExecutor(CFG)
    held_w = 2 * H  # fingers closed on the cube
    # closed on it 1.2 cm off its centre and 1.1 cm above (a student's grasp): held, carried up and away
    off = teacher(_teacher_obs([0.012, 0.0, H + 0.011], [0.0, 0.0, H], [0.2, 0.0, H], held_w))
    assert off[0, 3].item() == CLOSE and off[0, 2] > 0
    # the fingers closed beside it (2.5 cm off in xy): not held, open
    beside = teacher(_teacher_obs([0.025, 0.0, H], [0.0, 0.0, H], [0.2, 0.0, H], held_w))
    assert beside[0, 3].item() == OPEN
    # holding it over its goal at carry height: down the funnel onto the goal, still closed
    carry = teacher(_teacher_obs([0.1, 0.1, 0.15], [0.1, 0.1, 0.14], [0.1, 0.1, H], held_w))
    assert carry[0, 2] < 0 and carry[0, 3].item() == CLOSE
    # holding it, off to the side and low: up first, with the object's bottom above the others' tops
    lift = teacher(_teacher_obs([0.0, 0.0, H + 0.005], [0.0, 0.0, H], [0.2, 0.0, H], held_w))
    assert lift[0, 2] > 0 and lift[0, 0] == pytest.approx(0, abs=1e-6) and lift[0, 3].item() == CLOSE
    # at a resting goal: open and back off upwards
    placed = teacher(_teacher_obs([0.1, 0.1, H + 0.006], [0.1, 0.1, H + 0.005], [0.1, 0.1, H], held_w))
    assert placed[0, 3].item() == OPEN and placed[0, 2] > 0
    # the same place in the air (nothing under the goal): held there
    air_goal = [0.1, 0.1, 0.2]
    hold = teacher(_teacher_obs([0.1, 0.1, 0.201], [0.1, 0.1, 0.2], air_goal, held_w))
    assert hold[0, 3].item() == CLOSE
    # the task's own lift: held too, aimed task_overshoot above its goal
    task = teacher(_teacher_obs([0.0, 0.0, 0.135], [0.0, 0.0, 0.135], [0.0, 0.0, 0.135], held_w, is_task=1.0))
    assert task[0, 3].item() == CLOSE and task[0, 2] > 0


def test_teacher_opens_before_it_leaves_a_previous_object():
    teacher = ScriptedExecutor(CFG)
    # fingers closed (on the last option's cube), the new object far away: open, rise, no sideways move
    a = teacher(_teacher_obs([0.0, 0.0, 0.03], [0.2, 0.0, H], [0.1, 0.1, H], 2 * H))
    assert a[0, 3] > 0 and a[0, 0] == pytest.approx(0, abs=1e-6) and a[0, 2] > 0


def _sampler(modes, b=1):
    cfg = dict(load_o3f_config()["sampler"], modes=modes, in_air_probability=0.0)
    space = OptionSpace(torch.tensor([-0.35, -0.35, 0.0]), torch.tensor([0.15, 0.35, 0.34]))
    s = OptionSampler(cfg, space, b, "cpu", seed=0)
    s.new_episodes(torch.ones(b, dtype=torch.bool))
    return s


def test_unblock_moves_blockers_highest_free_first_then_lifts_the_target():
    reach_x, reach_y = load_o3f_config()["sampler"]["finger_clearance"]
    # target (0) with a cube on top (1); a cube beside it along y within the fingers' reach (2); one along x
    # just outside the x reach (3); one far away (4)
    centers = [[-0.1, 0.0, H], [-0.1, 0.0, 3 * H], [-0.1, 2 * H + reach_y - 0.005, H],
               [-0.1 + 2 * H + reach_x + 0.005, 0.0, H], [0.1, 0.25, H]]
    scene = _scene(centers)
    s = _sampler(["unblock"])
    everyone = torch.ones(1, dtype=torch.bool)
    first = s.sample(scene, everyone)
    assert int(first.object_index) == 1 and not bool(first.is_task)  # the top cube, the highest blocker
    scene["object_active"][0, 1] = False  # it is gone: next the side cube
    second = s.sample(scene, everyone)
    assert int(second.object_index) == 2 and not bool(second.is_task)
    scene["object_active"][0, 2] = False  # nothing in the way (cube 3 is outside the reach): the lift
    third = s.sample(scene, everyone)
    assert int(third.object_index) == 0 and bool(third.is_task)
    assert torch.allclose(third.goal, scene["task_goal"])


def test_unblock_leaves_the_cube_under_the_target_and_neighbours_along_x():
    # target (0) on a cube (1), a cube on top (2); a cube touching it along x (3): the fingers close along y
    centers = [[-0.1, 0.0, 3 * H], [-0.1, 0.0, H], [-0.1, 0.0, 5 * H], [-0.1 + 2 * H + 0.002, 0.0, H]]
    scene = _scene(centers)
    s = _sampler(["unblock"])
    everyone = torch.ones(1, dtype=torch.bool)
    assert int(s.sample(scene, everyone).object_index) == 2  # the cube on top
    scene["object_active"][0, 2] = False
    lift = s.sample(scene, everyone)
    assert int(lift.object_index) == 0 and bool(lift.is_task)  # from its pedestal, past the x neighbour


def test_unblock_without_a_target_dismantles():
    scene = _scene([[-0.1, 0.0, H], [-0.1, 0.0, 3 * H], [0.1, 0.2, H]])
    scene["target_index"] = torch.tensor([-1])  # the collect task: no target
    option = _sampler(["unblock"]).sample(scene, torch.ones(1, dtype=torch.bool))
    assert int(option.object_index) == 1 and not bool(option.is_task)  # the highest object


# ---------------------------------------------------------------------- distillation
class _Fixed:
    """A stand-in teacher: always the same action."""

    def __init__(self, action):
        self.action = torch.tensor(action)

    def __call__(self, obs):
        return self.action.expand(obs.batch_size[0], -1).clone()


def _distill(share=(1.0, 0.0), until=0.5, num_envs=4, num_steps=8):
    from rsl_rl.models import MLPModel

    torch.manual_seed(0)  # the states, the student's initial weights and its samples: the same on every run
    obs = TensorDict(policy=torch.randn(num_envs, 5), teacher=torch.zeros(num_envs, 1), batch_size=[num_envs])
    student = MLPModel(obs, {"actor": ["policy"]}, "actor", 4, hidden_dims=[32],
                       distribution_cfg={"class_name": "GaussianDistribution", "init_std": 1.0})
    cfg = dict(teacher_share=list(share), teacher_share_until=until, student_std=0.05,
               algorithm=dict(dataset_size=64, mini_batch_size=16, replay_ratio=4, learning_rate=3e-3, loss_type="mse"))
    d = ExecutorDistillation(student, _Fixed([0.5, -0.5, 0.2, 1.0]), obs, num_envs, 4, num_steps, cfg, "cpu", seed=1)
    return d, obs, student


def test_teacher_share_falls_linearly_and_options_are_drawn_per_env():
    d, _, _ = _distill(share=(1.0, 0.2), until=0.5)  # over the first half of the stage
    assert d.share(0) == 1.0 and d.share(0.25) == pytest.approx(0.6) and d.share(0.9) == pytest.approx(0.2)
    d.draw(torch.ones(4, dtype=torch.bool), 0)
    assert d.teacher_drives.all()  # share 1: the teacher drives every new option
    d.cfg["teacher_share"] = [0.0, 0.0]
    d.draw(torch.tensor([True, False, True, False]), 0)
    assert d.teacher_drives.tolist() == [False, True, False, True]  # only the drawn envs change
    with pytest.raises(ValueError, match="teacher_share"):
        _distill(share=(1.5, 0.0))
    with pytest.raises(ValueError, match="distill.student_std=0.0: .* a positive number"):
        set_action_std(_distill()[2], 0.0)


def test_distillation_acts_as_drawn_and_regresses_the_student_onto_the_teacher():
    d, obs, student = _distill()
    d.teacher_drives = torch.tensor([True, True, False, False])
    set_action_std(student, 0.05)
    actions = d.act(obs)
    label = torch.tensor([0.5, -0.5, 0.2, 1.0])
    assert torch.equal(actions[0], label) and torch.equal(actions[1], label)
    assert not torch.allclose(actions[2], label, atol=0.05)  # an untrained student's own sample
    d.alg.transition.clear()
    losses = []
    for _ in range(25):  # rollouts of num_steps steps, then rsl-rl's update
        for _ in range(8):
            d.alg.act(obs)
            d.alg.process_env_step(obs, torch.zeros(4), torch.zeros(4), {})
        losses.append(d.alg.update()["behavior"])
    assert losses[-1] < 0.02 * losses[0]
    mean = student(obs)
    assert torch.allclose(mean, label.expand(4, -1), atol=0.1)


def test_the_behaviour_term_labels_ppo_states_and_takes_weighted_steps_carrying_fractions():
    d, obs, student = _distill()  # replay_ratio 4, mini-batch 16: 4 steps per 16 new states at full weight
    steps = []
    fit = d.alg.fit
    d.alg.fit = lambda n: (steps.append(n), fit(n))[1]
    label = torch.tensor([0.5, -0.5, 0.2, 1.0])
    states = obs.expand(2, 4).reshape(8).clone()  # a PPO rollout's 8 states, flat
    assert d.rehearse(1.0) is None and steps == []  # nothing labelled yet: no steps, no loss
    d.label(states)
    assert d.alg.size == 8 and torch.equal(d.alg.labels[:8], label.expand(8, -1))  # the teacher's labels
    assert torch.equal(d.alg.observations[:8]["policy"], states["policy"])
    # weight 0.3: 0.3 x 4 x 8 / 16 = 0.6 steps -> 0 now, 0.6 carried; then 0.6 + 0.6 = 1.2 -> 1 (0.2 carried)
    assert d.rehearse(0.3) is None and steps == []
    d.label(states)
    first = d.rehearse(0.3)
    assert steps == [1] and first is not None
    losses = []
    for _ in range(40):
        d.label(states)
        losses.append(d.rehearse(1.0))  # 2 steps each
    assert steps[1:] == [2] * 40 and losses[-1] < 0.05 * first
    assert torch.allclose(student(obs), label.expand(4, -1), atol=0.1)


def test_behaviour_term_settings_are_checked_and_decay_linearly():
    assert linear_decay([1.0, 0.0], 0.5, 0.25) == pytest.approx(0.5) and linear_decay([1.0, 0.0], 0.5, 0.9) == 0.0
    assert check_behavior({}) == dict(behavior_weight=[0.0, 0.0], behavior_until=1.0)  # absent: PPO alone
    with pytest.raises(ValueError, match=r"behavior_weight=\[1.0\]: two weights >= 0"):
        check_behavior(dict(behavior_weight=[1.0]))
    with pytest.raises(ValueError, match=r"behavior_weight=\[-1, 0\]"):
        check_behavior(dict(behavior_weight=[-1, 0]))
    with pytest.raises(ValueError, match=r"behavior_until=0: a share of the fine-tuning stage, in \(0, 1\]"):
        check_behavior(dict(behavior_weight=[1, 0], behavior_until=0))


def test_scripted_teacher_has_the_model_interface_distillation_calls():
    teacher = ScriptedTeacher(_Fixed([0.0, 0.0, 0.0, 1.0]))
    obs = TensorDict(teacher=torch.zeros(3, 1), batch_size=[3])
    assert teacher(obs).shape == (3, 4)
    teacher.reset(torch.zeros(3))
    teacher.reset(hidden_state=None)
    assert teacher.get_hidden_state() is None and list(teacher.parameters()) == []


def test_dagger_dataset_keeps_the_newest_states_oldest_first_and_survives_a_round_trip():
    d, obs, _ = _distill()  # dataset_size 64
    alg, kept = d.alg, []  # kept: brute force, every state added so far
    for r in range(5):  # rollouts of 4 envs x 8 steps = 32 states: the ring wraps at the third
        for t in range(8):
            step = obs.clone()
            step["policy"][:, 0] = 100 * r + 10 * t + torch.arange(4.0)  # a unique id per state
            kept.extend(step["policy"][:, 0].tolist())
            alg.act(step)
            alg.process_env_step(step, torch.zeros(4), torch.zeros(4), {})
        alg.update()
        assert alg.size == min(len(kept), 64) and alg.labels.shape[0] == min(32 * (r + 1), 64)  # grown, not preallocated
        first = next(iter(alg.optimizer.state.values()))
        assert int(first["step"]) == 8 * (r + 1)  # replay_ratio 4 x 32 new states / mini-batches of 16
        held = sorted(alg.observations["policy"][:alg.size, 0].tolist())
        assert held == sorted(kept[-64:])  # the newest 64, the oldest overwritten first
    saved = alg.dataset_state()
    assert saved["observations"]["policy"][:, 0].tolist() == kept[-64:]  # oldest first
    assert saved["labels"].shape == (64, 4) and saved["observations"]["policy"].dtype == torch.float32
    fresh = _distill()[0].alg
    fresh.load_dataset_state(saved)
    assert fresh.size == 64 and fresh.dataset_state()["observations"]["policy"][:, 0].tolist() == kept[-64:]
    fresh.aggregate(obs[:1], torch.zeros(1, 4))  # the next state replaces the oldest
    assert fresh.dataset_state()["observations"]["policy"][:, 0].tolist()[:-1] == kept[-63:]
    with pytest.raises(ValueError, match="gradient_length.*DAgger trains on its dataset"):
        type(alg)(alg.student, alg.teacher, alg.storage, 64, 16, 8, gradient_length=8)
    with pytest.raises(ValueError, match="distill.algorithm.replay_ratio=0: a positive number"):
        type(alg)(alg.student, alg.teacher, alg.storage, 64, 16, 0)
    with pytest.raises(ValueError, match="teacher_share_until=1.5 .*in \\[0, 1\\]"):
        _distill(until=1.5)


def test_push_direction_only_for_a_cube_a_finger_cannot_get_beside_and_toward_a_clear_side():
    # the option cube (slot 1) touches the target (slot 0) on the fingers' axis, y: a finger's column is taken
    scene = _scene([[0.0, 0.0, H], [0.0, -0.052, H], [0.3, 0.3, H]])
    goal_right = Option(torch.tensor([1]), torch.tensor([[0.2, -0.2, H]]), torch.tensor([False]))
    t = _fields(StateBuilder.teacher(scene, goal_right, scene["object_centers"][:, 1], FINGERS))
    assert t["push_dir"].item() == 1.0  # +x first: from -x, where the fingers' column is free
    # the goal's side plays no part: it would flip as the pushed cube passes the goal's x
    goal_left = Option(torch.tensor([1]), torch.tensor([[-0.2, -0.2, H]]), torch.tensor([False]))
    assert _fields(StateBuilder.teacher(scene, goal_left, scene["object_centers"][:, 1], FINGERS))["push_dir"].item() == 1.0
    # a cube 8 cm ahead on the +x side, in the path: the other way, from +x toward -x
    ahead = _scene([[0.0, 0.0, H], [0.0, -0.052, H], [0.13, -0.052, H]])
    assert _fields(StateBuilder.teacher(ahead, goal_right, ahead["object_centers"][:, 1], FINGERS))["push_dir"].item() == 1.0
    ahead = _scene([[0.0, 0.0, H], [0.0, -0.052, H], [0.10, -0.052, H]])
    assert _fields(StateBuilder.teacher(ahead, goal_right, ahead["object_centers"][:, 1], FINGERS))["push_dir"].item() == -1.0
    # a cube 8 cm behind it on the -x side takes the fingers' column there and stands in the path the
    # other way (its y band, within 4 h + reach_x): no push, the ordinary grasp
    boxed = _scene([[0.0, 0.0, H], [0.0, -0.052, H], [-0.08, -0.052, H]])
    assert _fields(StateBuilder.teacher(boxed, goal_right, boxed["object_centers"][:, 1], FINGERS))["push_dir"].item() == 0.0
    # 13 cm behind: column and path clear again
    far = _scene([[0.0, 0.0, H], [0.0, -0.052, H], [-0.13, -0.052, H]])
    assert _fields(StateBuilder.teacher(far, goal_right, far["object_centers"][:, 1], FINGERS))["push_dir"].item() == 1.0
    # the same cube 6 cm from the target in x (not on the fingers' axis): grasped as it is
    aside = _scene([[0.0, 0.0, H], [0.06, 0.0, H], [0.3, 0.3, H]])
    opt = Option(torch.tensor([1]), torch.tensor([[0.2, -0.2, H]]), torch.tensor([False]))
    assert _fields(StateBuilder.teacher(aside, opt, aside["object_centers"][:, 1], FINGERS))["push_dir"].item() == 0.0
    # the task's own move is never pushed
    task = Option(torch.tensor([0]), torch.tensor([[0.0, 0.0, 0.135]]), torch.tensor([True]))
    assert _fields(StateBuilder.teacher(scene, task, scene["object_centers"][:, 0], FINGERS))["push_dir"].item() == 0.0


def test_the_teacher_pushes_with_closed_fingers_from_behind_and_grasps_once_the_cube_is_clear():
    teacher = ScriptedExecutor(CFG)
    obj = [0.0, 0.0, H]
    behind_x = -(H + CFG["push_gap"])
    low = -H + CFG["push_height"] + H  # fingertips push_height above the cube's bottom (the table)
    # at the push point: close, and aim push_ahead past it along +x, at the push height
    a = teacher(_teacher_obs([behind_x, 0.0, low], obj, [0.2, 0.0, H], 0.0, push_dir=1.0))
    assert a[0, 3].item() == CLOSE
    assert _target(a, [behind_x, 0.0, low])[0] == pytest.approx(behind_x + CFG["push_ahead"], abs=1e-4)
    # far from it, fingers open: they stay open (the last option's cube may be under them) and it heads there high
    a = teacher(_teacher_obs([0.2, 0.2, 0.15], obj, [0.2, 0.0, H], 0.08, push_dir=1.0))
    assert a[0, 3].item() == OPEN
    # at the cube's centre, low: with push_dir it first rises straight up (the funnel to the push
    # point: no sideways sweep through the cube), without it closes on the cube where it is
    a = teacher(_teacher_obs([0.0, 0.0, H + 0.005], obj, [0.2, 0.0, H], 0.08, push_dir=1.0))
    assert a[0, 0].item() == pytest.approx(0.0) and a[0, 2].item() > 0
    a = teacher(_teacher_obs([0.0, 0.0, H + 0.005], obj, [0.2, 0.0, H], 0.08, push_dir=0.0))
    assert a[0, 3].item() == CLOSE  # within grasp_radius: close on it
    # a run from before the push (no push keys): the same state is grasped, not pushed
    old = ScriptedExecutor({k: v for k, v in CFG.items() if not k.startswith("push")})
    a = old(_teacher_obs([behind_x, 0.0, low], obj, [0.2, 0.0, H], 0.0, push_dir=1.0))
    assert _target(a, [behind_x, 0.0, low])[0] != pytest.approx(behind_x + CFG["push_ahead"], abs=1e-3)


def test_grasp_turn_where_a_finger_column_along_y_is_taken_and_none_along_x():
    # the option cube (slot 1) touches the target (slot 0) on the y axis: along y a finger would go
    # between them, along x both faces are free
    on_y = _scene([[0.0, 0.0, H], [0.0, -0.052, H], [0.3, 0.3, H]])
    opt = Option(torch.tensor([1]), torch.tensor([[0.2, -0.2, H]]), torch.tensor([False]))
    assert _fields(StateBuilder.teacher(on_y, opt, on_y["object_centers"][:, 1], FINGERS))["grasp_turn"].item() == 1.0
    # touching on the x axis: the y grasp takes it as it is
    on_x = _scene([[0.0, 0.0, H], [0.052, 0.0, H], [0.3, 0.3, H]])
    assert _fields(StateBuilder.teacher(on_x, opt, on_x["object_centers"][:, 1], FINGERS))["grasp_turn"].item() == 0.0
    # touching on both axes (a neighbour on its y side and one on its x side): neither grasp, no turn
    both = _scene([[0.0, 0.0, H], [0.0, -0.052, H], [0.052, -0.052, H]])
    assert _fields(StateBuilder.teacher(both, opt, both["object_centers"][:, 1], FINGERS))["grasp_turn"].item() == 0.0
    # 10 cm apart on y: the finger fits (h_i + h_j + reach_y = 8 cm), no turn
    apart = _scene([[0.0, 0.0, H], [0.0, -0.10, H], [0.3, 0.3, H]])
    assert _fields(StateBuilder.teacher(apart, opt, apart["object_centers"][:, 1], FINGERS))["grasp_turn"].item() == 0.0
    # the task's own move turns too: the target with a cube on its y side and none on x
    task = Option(torch.tensor([0]), torch.tensor([[0.0, 0.0, 0.135]]), torch.tensor([True]))
    assert _fields(StateBuilder.teacher(on_y, task, on_y["object_centers"][:, 0], FINGERS))["grasp_turn"].item() == 1.0


def test_the_turning_teacher_turns_high_keeps_its_turn_while_holding_and_pushes_only_what_no_grasp_takes():
    teacher = ScriptedExecutor(CFG, action_dim=7)
    obj, goal, travel = [0.0, 0.0, H], [0.2, 0.0, H], 0.05 + CFG["clearance"]
    # centred 6 cm above the cube, fingers along y, grasp_turn: stays at the travel height (no descent)
    # and turns about z towards closing along x (pd_ee_delta_pose: rotation = action x rot_scale)
    a = teacher(_teacher_obs([0.0, 0.0, 0.11], obj, goal, 0.08, grasp_turn=1.0))
    assert a.shape == (1, 7) and a[0, 6].item() == OPEN
    assert _target(a, [0.0, 0.0, 0.11])[2] == pytest.approx(travel, abs=1e-5)
    turn = a[0, 3:6] * CFG["rot_scale"]  # rad about world x, y, z
    assert turn[2].item() > 0.09 and turn[:2].abs().max().item() < 1e-4  # ALONG_Y -> ALONG_X is +pi/2 about z
    # turned (within turn_tol): down the funnel, no more turning
    a = teacher(_teacher_obs([0.0, 0.0, 0.11], obj, goal, 0.08, closing=ALONG_X, grasp_turn=1.0))
    assert a[0, 2].item() < 0 and a[0, 3:6].abs().max().item() < 1e-3
    # in between the height blends: 0.2 rad left (turn_tol 0.15) raises the funnel's target a third of the way
    tol = CFG["turn_tol"]
    z = {left: _target(teacher(_teacher_obs([0.0, 0.0, H + 0.01], obj, goal, 0.08, closing=ALONG_X - left,
                                           grasp_turn=1.0)), [0.0, 0.0, H + 0.01])[2].item()
         for left in (0.0, tol + 0.05, 2 * tol + 0.01)}
    assert z[2 * tol + 0.01] == pytest.approx(travel, abs=1e-5)
    assert z[tol + 0.05] == pytest.approx(z[0.0] + (travel - z[0.0]) / 3, abs=1e-3)
    # no grasp_turn, fingers along x (the last option's turn): back along y on the way
    a = teacher(_teacher_obs([0.1, 0.1, 0.15], obj, goal, 0.08, closing=ALONG_X))
    assert (a[0, 5] * CFG["rot_scale"]).item() < -0.09
    # come down around the cube with the fingers half turned, open: goes on turning, rises at full speed
    # (open fingers do not turn among the cubes) and stays open (at the grasp point it would close),
    # the same label at its centre and beyond its edge
    half = (ALONG_Y + ALONG_X) / 2
    for x in (0.0, 0.03):
        a = teacher(_teacher_obs([x, 0.0, H], obj, goal, 0.08, closing=half, grasp_turn=1.0))
        assert (a[0, 5] * CFG["rot_scale"]).item() > 0.09 and a[0, 2].item() == pytest.approx(CFG["max_action"])
        assert a[0, 6].item() == OPEN
    # holding it (closed on it, fingers along x) after the neighbours changed (grasp_turn 0): keeps the turn
    a = teacher(_teacher_obs([0.0, 0.0, H], obj, goal, 2 * H, closing=ALONG_X, grasp_turn=0.0))
    assert a[0, 6].item() == CLOSE and a[0, 3:6].abs().max().item() < 1e-3
    # releasing it on its resting goal: keeps the turn too (no twist of open fingers around the cube)
    a = teacher(_teacher_obs([0.2, 0.0, H + 0.006], [0.2, 0.0, H + 0.005], goal, 2 * H, closing=ALONG_X))
    assert a[0, 6].item() == OPEN and a[0, 3:6].abs().max().item() < 1e-3
    # push_dir set but a grasp along x takes it: the turn, not the push (the 4-D teacher pushes it from behind at -x)
    behind = [-(H + CFG["push_gap"]), 0.0, CFG["push_height"]]
    b = ScriptedExecutor(CFG)(_teacher_obs(behind, obj, goal, 0.0, push_dir=1.0, grasp_turn=1.0))
    assert _target(b, behind)[0] == pytest.approx(behind[0] + CFG["push_ahead"], abs=1e-4)
    a = teacher(_teacher_obs(behind, obj, goal, 0.0, push_dir=1.0, grasp_turn=1.0))
    assert (a[0, 5] * CFG["rot_scale"]).item() > 0.09 and a[0, 2].item() == pytest.approx(CFG["max_action"])
    # a push (neither grasp takes it) with the fingers still along x from the last option: turned back
    # along y first, high, before it comes down behind the cube; along y it pushes as the 4-D teacher
    a = teacher(_teacher_obs(behind, obj, goal, 0.0, push_dir=1.0, closing=ALONG_X))
    assert (a[0, 5] * CFG["rot_scale"]).item() < -0.09 and a[0, 2].item() == pytest.approx(CFG["max_action"])
    a = teacher(_teacher_obs(behind, obj, goal, 0.0, push_dir=1.0))
    assert torch.allclose(a[0, [0, 1, 2, 6]], b[0], atol=1e-5)
    # a tilted gripper is turned back to pointing down
    tilt = _teacher_obs([0.1, 0.1, 0.15], obj, goal, 0.08)
    at = sum(k for name, k in TEACHER[:TEACHER.index(("tcp_quat", 4))])
    q = tilt["teacher"][0, at:at + 4]
    tilted = torch.tensor([math.cos(0.1), math.sin(0.1), 0.0, 0.0])  # 0.2 rad about world x, before it
    w1, v1, w2, v2 = tilted[0], tilted[1:], q[0], q[1:]
    tilt["teacher"][0, at:at + 4] = torch.cat([(w1 * w2 - v1 @ v2)[None], w1 * v2 + w2 * v1 + torch.linalg.cross(v1, v2)])
    assert (teacher(tilt)[0, 3] * CFG["rot_scale"]).item() < -0.09
    with pytest.raises(ValueError, match="asked for 5-D"):
        ScriptedExecutor(CFG, action_dim=5)
    with pytest.raises(ValueError, match="lacks \\['closing_angles'"):
        ScriptedExecutor({k: v for k, v in CFG.items() if k != "closing_angles"}, action_dim=7)


def test_closing_angle_reads_top_down_quat_back():
    for a in (ALONG_Y, ALONG_X, 0.7):
        assert closing_angle(top_down_quat(torch.tensor([a]))).item() == pytest.approx(a, abs=1e-5)
