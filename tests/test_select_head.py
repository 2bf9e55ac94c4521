"""The planner's select map (agents/select_head.py): column centres and features by hand, the
categorical-and-Beta distribution by hand and by sampling, the model with it (gradients, export, bad
settings), that policy gradient teaches it to pick the cube outside the area, and the frame check."""

import pytest
import torch
from tensordict import TensorDict

from rsl_rl.modules.distribution import BetaDistribution

from o3f_maniskill.agents.models import VoxelMLPModel
from o3f_maniskill.agents.select_head import (SelectHead, SelectMapDistribution, _column_of, check_select_frame,
                                              column_units)
from o3f_maniskill.oet import Code

GRID = (25, 35, 17)
BETA = {"class_name": "rsl_rl.modules.distribution:BetaDistribution", "action_range": [0.0, 1.0]}
GROUPS = {"actor": ["oet", "joints", "task"]}
CPU_ENCODER = dict(channels=[8, 16, 16], kernels=[3, 3, 3], strides=[2, 2, 1], pools=[1, 1, 2], batch_norm=False)


def planner_obs(b=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    return TensorDict(oet=torch.randint(0, 7, (b, 1, *GRID), generator=g, dtype=torch.uint8),
                      joints=torch.rand((b, 9), generator=g), task=torch.rand((b, 5), generator=g), batch_size=[b])


def test_column_units_are_the_columns_centres_by_hand():
    u = column_units((2, 4, 3))
    assert u.shape == (2, 4, 2)
    assert torch.allclose(u[0, 0], torch.tensor([0.25, 0.125])) and torch.allclose(u[1, 3], torch.tensor([0.75, 0.875]))
    assert torch.allclose(u[1, 2], torch.tensor([0.75, 0.625]))


def test_features_are_each_columns_codes_and_top_height_by_hand():
    head = SelectHead((3, 2, 4))
    v = torch.zeros((1, 1, 3, 2, 4), dtype=torch.uint8)
    v[0, 0, 1, 0, 2] = int(Code.OTHER_OBJECT)  # third voxel of four from the bottom
    v[0, 0, 2, 1, :2] = int(Code.ARM)
    f = head.features(v)[0]  # channels: codes 1..6 present, top height, u, v
    assert f.shape == (6 + 1 + 2, 3, 2)
    assert f[Code.OTHER_OBJECT - 1, 1, 0] == 1 and f[Code.OTHER_OBJECT - 1].sum() == 1
    assert f[Code.ARM - 1, 2, 1] == 1 and f[Code.ARM - 1].sum() == 1
    assert torch.allclose(f[6], torch.tensor([[0.0, 0.0], [0.75, 0.0], [0.0, 0.5]]))
    assert torch.allclose(f[7:].permute(1, 2, 0), column_units((3, 2, 4)))


def test_the_head_starts_uniform_and_a_code_favouring_layer_picks_that_codes_columns():
    head = SelectHead(GRID)
    v = planner_obs(b=2)["oet"]
    assert head(v).shape == (2, GRID[0] * GRID[1]) and torch.equal(head(v), torch.zeros(2, GRID[0] * GRID[1]))
    pick = torch.nn.Conv2d(9, 1, 1)  # one logit a column: "an OTHER_OBJECT stands here"
    with torch.no_grad():
        pick.weight.zero_()
        pick.bias.zero_()
        pick.weight[0, Code.OTHER_OBJECT - 1] = 1.0
        pick.weight[0, 7] = 0.01  # ties go to larger x (channel 7: the columns' u)
    head.column = pick
    v = torch.zeros((1, 1, *GRID), dtype=torch.uint8)
    v[0, 0, 3:5, 20:23, :3] = int(Code.OTHER_OBJECT)  # a cube over columns x 3-4, y 20-22
    v[0, 0, 12, 10, :2] = int(Code.OPTION_OBJECT)
    column = int(head(v).argmax())
    assert divmod(column, GRID[1]) in [(4, 20), (4, 21), (4, 22)]


def test_a_column_is_found_again_from_its_centre_and_edges_clamp_in():
    units = column_units((3, 4, 1)).reshape(-1, 2)
    assert torch.equal(_column_of(units, (3, 4)), torch.arange(12))
    assert _column_of(torch.tensor([[0.0, 0.0], [1.0, 1.0], [0.34, 0.49]]), (3, 4)).tolist() == [0, 11, 5]


def beta_raw(b, d=4, seed=0):
    return torch.randn((b, 2, d), generator=torch.Generator().manual_seed(seed))


def test_the_select_map_distribution_by_hand():
    grid = (2, 3)
    dist = SelectMapDistribution(BetaDistribution(4, action_range=(0.0, 1.0)), grid)
    logits = torch.tensor([[0.0, 1.0, 2.0, 0.5, -1.0, 0.0]])
    raw = beta_raw(1)
    out = torch.cat([logits, raw.flatten(1)], dim=1)
    assert dist.input_dim == 6 + 8
    dist.update(out)
    reference = BetaDistribution(4, action_range=(0.0, 1.0))
    reference.update(raw)
    action = torch.tensor([[0.75, 1 / 6, 0.3, 0.4, 0.5, 0.6]])  # column (1, 0): index 3
    want = torch.log_softmax(logits, dim=1)[0, 3] + reference.log_prob(action[:, 2:])[0]
    assert torch.allclose(dist.log_prob(action)[0], want)
    p = torch.softmax(logits, dim=1)[0]
    assert torch.allclose(dist.entropy[0], -(p * p.log()).sum() + reference.entropy[0])
    units = column_units((2, 3, 1)).reshape(-1, 2)
    mean = p @ units
    assert torch.allclose(dist.mean[0, :2], mean) and torch.allclose(dist.mean[0, 2:], reference.mean[0])
    assert torch.allclose(dist.std[0, :2], (p @ units.square() - mean.square()).sqrt())
    assert torch.allclose(dist.deterministic_output(out)[0], torch.cat([units[2], reference.mean[0]]))  # argmax: 2
    params = dist.params
    assert [tuple(t.shape) for t in params] == [(1, 6), (1, 4), (1, 4)]
    assert torch.allclose(dist.kl_divergence(params, params), torch.zeros(1), atol=1e-6)
    other = SelectMapDistribution(BetaDistribution(4, action_range=(0.0, 1.0)), grid)
    other.update(torch.cat([logits.flip(1), raw.flatten(1)], dim=1))
    kl = dist.kl_divergence(params, other.params)[0]
    q = torch.softmax(logits.flip(1), dim=1)[0]
    assert torch.allclose(kl, (p * (p.log() - q.log())).sum(), atol=1e-6)  # the Betas are equal


def test_samples_are_column_centres_drawn_with_the_columns_probabilities():
    grid = (2, 3)
    dist = SelectMapDistribution(BetaDistribution(4, action_range=(0.0, 1.0)), grid)
    logits = torch.tensor([0.0, 1.0, 2.0, 0.5, -1.0, 0.0]).expand(4000, -1)
    torch.manual_seed(0)
    dist.update(torch.cat([logits, beta_raw(4000).flatten(1)], dim=1))
    s = dist.sample()
    units = column_units((2, 3, 1)).reshape(-1, 2)
    hits = (s[:, None, :2] == units[None]).all(dim=-1)
    assert hits.any(dim=1).all()  # every sample's select x, y is a column's centre
    freq = hits.float().mean(dim=0)
    assert torch.allclose(freq, torch.softmax(logits[0], dim=0), atol=0.03)
    assert ((s[:, 2:] > 0) & (s[:, 2:] < 1)).all()


def test_a_model_with_a_select_head_trains_it_and_exports_it(tmp_path):
    x = planner_obs()
    model = VoxelMLPModel(x, GROUPS, "actor", 6, distribution_cfg=BETA, encoder_cfg=CPU_ENCODER,
                          select_head={"group": "oet", "channels": [4, 4]})
    sample = model(x, stochastic_output=True)
    assert sample.shape == (3, 6) and ((sample >= 0) & (sample <= 1)).all()
    (-model.get_output_log_prob(sample).mean()).backward()
    assert model.select_head.column[-1].weight.grad.abs().sum() > 0  # the chosen columns' logits learn
    assert model.encoders["oet"].conv[0].weight.grad.abs().sum() > 0  # and the Beta's encoder
    with torch.no_grad():
        model.select_head.column[-1].weight.normal_()  # a head that is no longer uniform
    model.eval()
    with torch.no_grad():
        want = model(x)
        jit = torch.jit.script(model.as_jit())
        got = jit(torch.cat([x["joints"], x["task"]], dim=-1), [x["oet"]])
        onnx_model = model.as_onnx()
        onnx_model.eval()
        got_onnx = onnx_model(torch.cat([x["joints"], x["task"]], dim=-1), x["oet"])
    assert torch.allclose(got, want, atol=1e-6) and torch.allclose(got_onnx, want, atol=1e-6)
    ort = pytest.importorskip("onnxruntime")
    path = tmp_path / "planner.onnx"
    torch.onnx.export(onnx_model, onnx_model.get_dummy_inputs(), str(path), input_names=onnx_model.input_names,
                      output_names=onnx_model.output_names, opset_version=18,
                      dynamic_axes={n: {0: "batch"} for n in onnx_model.input_names + onnx_model.output_names},
                      dynamo=False)  # as OptionPolicy.export
    feeds = {"obs": torch.cat([x["joints"], x["task"]], dim=-1).numpy(), "oet": x["oet"].numpy()}
    assert torch.allclose(torch.from_numpy(ort.InferenceSession(str(path)).run(None, feeds)[0]), want, atol=1e-5)
    plain = VoxelMLPModel(x, GROUPS, "actor", 6, distribution_cfg=BETA, encoder_cfg=CPU_ENCODER)
    assert not any(k.startswith("select_head") for k in plain.state_dict())  # off: the checkpoint keys as before


@pytest.mark.parametrize("setting,dist,dim,message", [
    ({"group": "joints"}, BETA, 6, "voxel groups"),
    ({"group": "oet", "size": 3}, BETA, 6, "unknown keys"),
    ({"group": "oet"}, {"class_name": "rsl_rl.modules.distribution:GaussianDistribution", "init_std": 1.0}, 6,
     "BetaDistribution"),
    ({"group": "oet"}, dict(BETA, action_range=[-1.0, 1.0]), 6, "action_range"),
    ({"group": "oet", "channels": [8]}, BETA, 6, "two positive ints"),
    ({"group": "oet"}, BETA, 2, "output_dim=2"),
])
def test_bad_select_head_settings_are_named(setting, dist, dim, message):
    with pytest.raises(ValueError, match=message):
        VoxelMLPModel(planner_obs(), GROUPS, "actor", dim, distribution_cfg=dist, encoder_cfg=CPU_ENCODER,
                      select_head=setting)


@pytest.fixture
def one_thread():
    """Small convolutions: one thread is ~20x faster than two contending with a training run beside the tests."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def test_the_head_learns_to_point_at_the_cube_outside_the_area(one_thread):
    """Two cubes a scene, one inside a central square, one outside it at random: trained by policy
    gradient on 64 scenes (reward: the chosen column is nearer the outside cube), the most likely column
    lies nearer the outside cube in held-out scenes (the choice O3FCollect-v0's planner has to make).
    A small grid (12 x 16 x 4, 2 x 2 x 2 voxel cubes) keeps it quick."""
    grid = (12, 16, 4)
    g = torch.Generator().manual_seed(0)

    def scenes(n):
        v = torch.zeros((n, 1, *grid), dtype=torch.uint8)
        outside, inside = torch.zeros((n, 2)), torch.zeros((n, 2))
        for k in range(n):
            i0, j0 = 5 + int(torch.randint(0, 2, (1,), generator=g)), 7 + int(torch.randint(0, 2, (1,), generator=g))
            while True:  # the outside cube: anywhere clear of the square around the inside one's spots
                i1 = int(torch.randint(0, grid[0] - 1, (1,), generator=g))
                j1 = int(torch.randint(0, grid[1] - 1, (1,), generator=g))
                if not (3 <= i1 <= 8 and 5 <= j1 <= 10):
                    break
            for (i, j), centre in (((i0, j0), inside[k]), ((i1, j1), outside[k])):
                v[k, 0, i:i + 2, j:j + 2, :2] = int(Code.OTHER_OBJECT)
                centre.copy_(torch.tensor([(i + 1) / grid[0], (j + 1) / grid[1]]))
        return v, outside, inside

    torch.manual_seed(0)
    head = SelectHead(grid)
    dist = SelectMapDistribution(BetaDistribution(4, action_range=(0.0, 1.0)), grid[:2])
    opt = torch.optim.Adam(head.parameters(), lr=1e-2)
    train_v, train_out, train_in = scenes(64)
    zeros = torch.zeros((64, 8))
    for _ in range(150):  # REINFORCE: reward 1 where the sampled point is nearer the outside cube
        dist.update(torch.cat([head(train_v), zeros], dim=1))
        with torch.no_grad():
            point = dist.sample()[:, :2]
            reward = ((point - train_out).norm(dim=-1) < (point - train_in).norm(dim=-1)).float()
        loss = -((reward - reward.mean()) * dist.log_prob(torch.cat([point, torch.full((64, 4), 0.5)], 1))).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    test_v, test_out, test_in = scenes(32)
    with torch.no_grad():
        point = dist.deterministic_output(torch.cat([head(test_v), torch.zeros((32, 8))], dim=1))[:, :2]
    nearer_outside = (point - test_out).norm(dim=-1) < (point - test_in).norm(dim=-1)
    assert nearer_outside.float().mean() >= 0.9, f"{int(nearer_outside.sum())} of 32 held-out scenes"


class FakeVenv:
    def __init__(self, units, margin=0.0):
        self.units, self.cfg = units, {"options": {"workspace_margin": margin}}

    def oet_column_units(self):
        return self.units


def test_the_runner_refuses_a_select_head_whose_columns_are_not_the_option_box():
    x = planner_obs()
    model = VoxelMLPModel(x, GROUPS, "actor", 6, distribution_cfg=BETA, encoder_cfg=CPU_ENCODER,
                          select_head={"group": "oet"})
    check_select_frame(model, FakeVenv(column_units(GRID)))  # the same frame: fine
    lower, span = 0.02 / 0.5, 1 - 2 * 0.02 / 0.5  # a 2 cm margin: the box is smaller than the grid's footprint
    with pytest.raises(ValueError, match="workspace_margin=0.02"):
        check_select_frame(model, FakeVenv((column_units(GRID) - lower) / span, margin=0.02))
    check_select_frame(VoxelMLPModel(x, GROUPS, "actor", 6, distribution_cfg=BETA, encoder_cfg=CPU_ENCODER),
                       FakeVenv(None))  # no head: nothing to check
