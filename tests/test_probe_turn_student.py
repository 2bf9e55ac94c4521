"""scripts/probe_turn_student.py: the agreement it reports, by hand (docs/results.md, "The turning teacher")."""

import math

import torch

from conftest import load_script


def _module():
    return load_script("probe_turn_student")


def _actions(yaws):
    a = torch.zeros(len(yaws), 7)
    a[:, 5] = torch.tensor(yaws)
    return a


def test_agreement_counts_only_the_teachers_turns_and_wants_the_same_sign_and_size():
    probe = _module()
    teacher = _actions([-1.0, -1.0, 1.0, 0.6, 0.3, 0.0])  # the last two: no turn (|yaw| <= 0.5), not counted
    student = _actions([-0.9, 0.9, 0.2, 0.3, 0.0, -1.0])  # right; wrong way; too small (<= 0.25); right
    assert probe.agreement(student, teacher) == (4, 0.5)
    count, share = probe.agreement(student, _actions([0.0, 0.1, -0.2, 0.5, 0.0, 0.0]))
    assert count == 0 and math.isnan(share)  # no turn to agree with
