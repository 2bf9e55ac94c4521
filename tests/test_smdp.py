"""Semi-MDP advantages of the planner against hand-computed values: options of different lengths
in different envs, a terminal decision, padding after an env's last decision."""

import pytest
import torch

from o3f_maniskill.agents.smdp import discounted_option_reward, smdp_advantages


def test_smdp_advantages_by_hand():
    # env 0: two decisions (k = 2, 1) then padding; env 1: three decisions, the first ends its episode
    rewards = torch.tensor([[1.0, -1.0], [0.0, 2.0], [0.0, 0.5]])
    durations = torch.tensor([[2, 3], [1, 1], [1, 2]])
    values = torch.tensor([[0.5, 0.1], [0.2, 0.3], [9.0, 0.0]])  # 9.0 sits in a padding slot: ignored
    terminal = torch.tensor([[False, True], [False, False], [False, False]])
    valid = torch.tensor([[True, True], [True, True], [False, True]])
    last = torch.tensor([0.4, 1.0])
    adv, ret = smdp_advantages(rewards, durations, values, terminal, valid, last, gamma=0.9, lam=0.5)
    # env 0: d1 = 0 + 0.9 * 0.4 - 0.2;  d0 = 1 + 0.81 * 0.2 - 0.5 + 0.81 * 0.5 * A1
    a01 = 0.9 * 0.4 - 0.2
    a00 = 1 + 0.81 * 0.2 - 0.5 + 0.81 * 0.5 * a01
    # env 1: d2 = 0.5 + 0.81 * 1.0;  d1 = 2 + 0.9 * 0.0 - 0.3 + 0.9 * 0.5 * A2;  d0 terminal = -1 - 0.1
    a12 = 0.5 + 0.81 * 1.0
    a11 = 2 - 0.3 + 0.45 * a12
    a10 = -1.1
    want = torch.tensor([[a00, a10], [a01, a11], [0.0, a12]])
    assert torch.allclose(adv, want, atol=1e-6)
    assert torch.allclose(ret, torch.where(valid, want + values, torch.zeros(1)), atol=1e-6)


def test_discount_per_executor_step_within_an_option():
    r = torch.tensor([[1.0, 0.0], [1.0, 0.0], [1.0, 2.0]])
    assert torch.allclose(discounted_option_reward(r, 0.5), torch.tensor([1.75, 0.5]))


def test_bad_inputs_are_named():
    ones = torch.ones((2, 2))
    flags = torch.ones((2, 2), dtype=torch.bool)
    with pytest.raises(ValueError, match="share one shape"):
        smdp_advantages(ones, ones[:1], ones, flags, flags, torch.zeros(2), 0.9, 0.9)
    with pytest.raises(ValueError, match="at least one executor step"):
        smdp_advantages(ones, torch.zeros((2, 2)), ones, ~flags, flags, torch.zeros(2), 0.9, 0.9)
