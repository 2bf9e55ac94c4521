"""option_eval's per-option labels and its summary, on hand-made teacher groups and records."""

import torch

from o3f_maniskill.option_eval import can_turn, goal_kinds, grasp_kinds, summarize_options
from o3f_maniskill.states import TEACHER, TEACHER_BASE


def teacher_rows(*rows: dict, fields=TEACHER) -> torch.Tensor:
    """(B, 20) teacher groups (B, 34 with fields=TEACHER + TEACHER_BASE): each row's named fields set, the rest 0."""
    out = torch.zeros(len(rows), sum(k for _, k in fields))
    start = {}
    at = 0
    for name, k in fields:
        start[name] = (at, k)
        at += k
    for i, row in enumerate(rows):
        for name, value in row.items():
            a, k = start[name]
            out[i, a:a + k] = torch.as_tensor(value, dtype=torch.float32)
    return out


def test_grasp_kinds_read_the_turn_and_push_direction_fields():
    t = teacher_rows(dict(push_dir=1.0), dict(push_dir=-1.0), dict(push_dir=0.0, is_task=1.0, goal_support=0.3),
                     dict(push_dir=1.0, grasp_turn=1.0), dict(grasp_turn=1.0))
    assert grasp_kinds(t, turns=True) == ["push", "push", "direct", "turn", "turn"]  # a turn takes it: not pushed
    assert grasp_kinds(t, turns=False) == ["push", "push", "direct", "push", "direct"]  # an executor that cannot turn


def test_on_a_turning_mobile_robot_grasp_kinds_read_the_fingers_room_along_x_and_y():
    t = teacher_rows(dict(grasp_room=[0.01, -0.02]), dict(grasp_room=[-0.02, 0.01]), dict(grasp_room=[-0.01, -0.02]),
                     dict(grasp_room=[-0.01, -0.02], push_dir=1.0), dict(grasp_room=[0.01, -0.02], push_dir=1.0, grasp_turn=1.0),
                     fields=TEACHER + TEACHER_BASE)
    # a tie goes along y, as the teacher; where it pushes (push_dir, no grasp_turn) the push
    assert grasp_kinds(t, turns=True) == ["turn", "direct", "tight", "push", "turn"]
    assert grasp_kinds(t, turns=False) == ["direct", "direct", "direct", "push", "push"]  # the 9-D Fetch: the Panda's rule


def test_goal_kinds_by_hand():
    # half height 0.02; a goal at z 0.02 on the table, at 0.06 on a 0.04 top, at 0.2 over the table, a lift
    t = teacher_rows(dict(half_height=0.02, goal=[0, 0, 0.02]), dict(half_height=0.02, goal=[0, 0, 0.06], goal_support=0.04),
                     dict(half_height=0.02, goal=[0, 0, 0.2]), dict(is_task=1.0, goal=[0, 0, 0.2]))
    assert goal_kinds(t, support_gap=0.01) == ["table", "stack", "air", "lift"]


def test_summary_counts_every_option_once_per_grouping():
    records = [dict(mode="stack", goal="stack", grasp="push", result="reached", steps=40),
               dict(mode="stack", goal="table", grasp="direct", result="timeout", steps=100),
               dict(mode="random", goal="table", grasp="push", result="displaced", steps=20)]
    s = summarize_options(records)
    assert s["overall"]["options"] == 3 and abs(s["overall"]["reached_rate"] - 1 / 3) < 1e-12
    assert s["by_grasp"]["push"]["options"] == 2 and s["by_grasp"]["push"]["reached_rate"] == 0.5
    assert s["by_grasp"]["direct"]["timeout_rate"] == 1.0 and s["by_mode"]["stack"]["mean_steps"] == 70


def test_a_turning_executor_is_told_by_its_control_mode_not_its_action_size():
    from types import SimpleNamespace

    def venv(robot, mode, size):
        return SimpleNamespace(env=SimpleNamespace(task_cfg=dict(robot_uids=robot, control_mode=mode)), num_actions=size)

    assert can_turn(venv("fetch", "pd_ee_twist", 12)) and can_turn(venv("fetch", "pd_joint_delta_pos", 13))
    assert can_turn(venv("panda", "pd_ee_delta_pose", 7))
    assert not can_turn(venv("fetch", "pd_ee_delta_pos", 9)) and not can_turn(venv("fetch", "pd_ee_delta_pose", 12))
    assert not can_turn(venv("panda", "pd_ee_delta_pos", 4)) and not can_turn(venv("panda", "pd_joint_delta_pos", 8))
