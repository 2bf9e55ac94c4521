"""Semi-MDP advantages of the planner against hand-computed values: options of different lengths
in different envs, a terminal decision, padding after an env's last decision."""

import pytest
import torch

from tensordict import TensorDict

from o3f_maniskill.agents.smdp import DecisionBuffer, smdp_advantages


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


def test_bad_inputs_are_named():
    ones = torch.ones((2, 2))
    flags = torch.ones((2, 2), dtype=torch.bool)
    with pytest.raises(ValueError, match="share one shape"):
        smdp_advantages(ones, ones[:1], ones, flags, flags, torch.zeros(2), 0.9, 0.9)
    with pytest.raises(ValueError, match="at least one executor step"):
        smdp_advantages(ones, torch.zeros((2, 2)), ones, ~flags, flags, torch.zeros(2), 0.9, 0.9)


def test_decision_buffer_per_env_cursors_give_the_hand_computed_advantages():
    """The rollout of test_smdp_advantages_by_hand, fed decision by decision as the runner does:
    the envs decide at different steps, so their cursors move independently."""
    b = 2
    obs = TensorDict(task=torch.zeros(b, 3), batch_size=[b])
    buf = DecisionBuffer(obs, action_dim=6, param_shapes=[(6,), (6,)], capacity=5, device="cpu")
    both, env0, env1 = torch.tensor([0, 1]), torch.tensor([0]), torch.tensor([1])

    def open_(envs, values):
        n = len(envs)
        o = TensorDict(task=envs.float()[:, None].expand(n, 3), batch_size=[n])
        buf.open(envs, o, torch.rand(n, 6), torch.tensor(values), torch.zeros(n), (torch.ones(n, 6), torch.ones(n, 6)))

    def close(envs, reward, k, terminal=False):
        full = lambda v, dt=None: torch.full((b,), v, dtype=dt)  # noqa: E731
        buf.close(envs, full(reward), full(k, torch.long), full(terminal, torch.bool))

    open_(both, [0.5, 0.1])
    close(env0, 1.0, 2)
    open_(env0, [0.2])
    close(env1, -1.0, 3, terminal=True)
    open_(env1, [0.3])
    close(env1, 2.0, 1)
    open_(env1, [0.0])
    close(env0, 0.0, 1)
    open_(env0, [0.4])
    close(env1, 0.5, 2)
    open_(env1, [1.0])
    assert buf.num_closed == 5 and buf.cursor.tolist() == [2, 3]
    batch = buf.batch(gamma=0.9, lam=0.5)
    a01, a12 = 0.9 * 0.4 - 0.2, 0.5 + 0.81 * 1.0
    a00, a11 = 1 + 0.81 * 0.2 - 0.5 + 0.81 * 0.5 * a01, 2 - 0.3 + 0.45 * a12
    # closed decisions in (slot, env) order: (0,0) (0,1) (1,0) (1,1) (2,1)
    want = torch.tensor([a00, -1.1, a01, a11, a12])
    assert torch.allclose(batch["advantages"], want, atol=1e-6)
    assert torch.allclose(batch["returns"], want + torch.tensor([0.5, 0.1, 0.2, 0.3, 0.0]), atol=1e-6)
    assert batch["obs"]["task"][:, 0].tolist() == [0.0, 1.0, 0.0, 1.0, 1.0]  # each env's own observations
    buf.restart()
    assert buf.num_closed == 0 and buf.cursor.tolist() == [0, 0]
    assert buf.values[0].tolist() == pytest.approx([0.4, 1.0])  # the open decisions carry over


def test_decision_buffer_keeps_parameters_of_any_shape_through_batch_and_restart():
    """A select map's decisions carry (X * Y,) column log-probabilities beside the Beta's (4,) parameters."""
    obs = TensorDict(task=torch.zeros(2, 1), batch_size=[2])
    buf = DecisionBuffer(obs, action_dim=6, param_shapes=[(12,), (4,), (4,)], capacity=4, device="cpu")
    both = torch.tensor([0, 1])
    made = []
    for step in range(2):
        params = (torch.randn(2, 12), torch.rand(2, 4), torch.rand(2, 4))
        made.append(params)
        buf.open(both, obs, torch.rand(2, 6), torch.zeros(2), torch.zeros(2), params)
        if step == 0:
            buf.close(both, torch.zeros(2), torch.ones(2, dtype=torch.long), torch.zeros(2, dtype=torch.bool))
    batch = buf.batch(gamma=0.9, lam=0.9)
    assert [tuple(p.shape) for p in batch["params"]] == [(2, 12), (2, 4), (2, 4)]
    for got, want in zip(batch["params"], made[0]):  # the closed decisions are the first ones
        assert torch.equal(got, want)
    buf.restart()
    for mine, want in zip(buf.params, made[1]):  # the open ones carry over as row 0
        assert torch.equal(mine[0], want)


def test_decision_buffer_refuses_to_overflow():
    obs = TensorDict(task=torch.zeros(1, 2), batch_size=[1])
    buf = DecisionBuffer(obs, action_dim=6, param_shapes=[(6,)], capacity=2, device="cpu")
    one = torch.tensor([0])
    for _ in range(2):
        buf.open(one, obs, torch.zeros(1, 6), torch.zeros(1), torch.zeros(1), (torch.zeros(1, 6),))
        buf.close(one, torch.zeros(1), torch.ones(1, dtype=torch.long), torch.zeros(1, dtype=torch.bool))
    assert buf.cursor.tolist() == [2]  # its last row used
    with pytest.raises(RuntimeError, match="overflow"):
        buf.open(one, obs, torch.zeros(1, 6), torch.zeros(1), torch.zeros(1), (torch.zeros(1, 6),))
