"""VoxelMLPModel: shapes, encodings, gradients into the encoder, JIT and ONNX export."""

import pytest
import torch
from tensordict import TensorDict

from o3f_maniskill.agents.models import VoxelEncoder, VoxelMLPModel, voxel_codes_to_float

GRID = (25, 35, 17)
GROUPS = {"actor": ["oet", "joints", "option"], "critic": ["oet", "joints", "option"]}
GAUSSIAN = {"class_name": "rsl_rl.modules.distribution:GaussianDistribution", "init_std": 1.0}


def obs(b=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    return TensorDict(oet=torch.randint(0, 7, (b, 1, *GRID), generator=g, dtype=torch.uint8),
                      joints=torch.rand((b, 9), generator=g) * 2 - 1, option=torch.rand((b, 7), generator=g),
                      batch_size=[b])


def test_actor_outputs_and_stochastic_sampling():
    model = VoxelMLPModel(obs(), GROUPS, "actor", 4, distribution_cfg=GAUSSIAN)
    out = model(obs())
    assert out.shape == (3, 4)
    sample = model(obs(), stochastic_output=True)
    assert sample.shape == (3, 4) and not torch.equal(sample, out)
    assert model.get_output_log_prob(sample).shape[0] == 3


def test_the_voxels_matter_and_gradients_reach_the_encoder():
    model = VoxelMLPModel(obs(), GROUPS, "critic", 1)
    model.eval()
    a, b = obs(seed=1), obs(seed=1)
    b["oet"] = torch.zeros_like(b["oet"])
    assert not torch.allclose(model(a), model(b))
    model.train()
    model(obs()).sum().backward()
    conv = model.encoders["oet"].conv[0]
    assert conv.weight.grad is not None and conv.weight.grad.abs().sum() > 0


@pytest.mark.parametrize("encoding,channels", [("scalar", 1), ("onehot", 7)])
def test_code_encodings(encoding, channels):
    v = torch.tensor([0, 3, 6], dtype=torch.uint8).view(1, 1, 3, 1, 1)
    f = voxel_codes_to_float(v, encoding)
    assert f.shape == (1, channels, 3, 1, 1)
    if encoding == "scalar":
        assert torch.allclose(f.flatten(), torch.tensor([0.0, 0.5, 1.0]))
    else:
        assert f[0, :, 1, 0, 0].argmax() == 3 and f.sum() == 3
    enc = VoxelEncoder(GRID, encoding=encoding)
    assert enc(obs()["oet"]).shape == (3, 64)


def test_one_centimetre_grid_builds_too():
    big = TensorDict(oet=torch.zeros((2, 1, 50, 70, 34), dtype=torch.uint8), joints=torch.zeros(2, 9),
                     option=torch.zeros(2, 7), batch_size=[2])
    assert VoxelMLPModel(big, GROUPS, "actor", 4)(big).shape == (2, 4)


def test_bad_inputs_are_named():
    bad = obs()
    bad["oet"] = torch.zeros((3, 2, *GRID), dtype=torch.uint8)
    with pytest.raises(ValueError, match="must be \\(B, 1, X, Y, Z\\)"):
        VoxelMLPModel(bad, GROUPS, "actor", 4)
    with pytest.raises(ValueError, match="at least one 5-D"):
        VoxelMLPModel(obs(), {"actor": ["joints"]}, "actor", 4)
    with pytest.raises(ValueError, match="encoding='bits'"):
        VoxelEncoder(GRID, encoding="bits")
    with pytest.raises(ValueError, match="too small"):
        VoxelEncoder((2, 2, 2), padding=0)
    with pytest.raises(ValueError, match="latent_dropout=1.0"):
        VoxelMLPModel(obs(), GROUPS, "actor", 4, latent_dropout=1.0)


def test_latent_dropout_drops_voxel_features_in_training_only_and_keeps_the_checkpoint_keys():
    plain = VoxelMLPModel(obs(), GROUPS, "actor", 4)
    torch.manual_seed(0)
    dropped = VoxelMLPModel(obs(), GROUPS, "actor", 4, latent_dropout=0.5)
    assert list(dropped.state_dict()) == list(plain.state_dict())  # loads the same checkpoints
    dropped.load_state_dict(plain.state_dict())
    x = obs(64)
    latent = plain.encoders["oet"](x["oet"])  # (B, 64) after a ReLU: the features dropout acts on
    dropped.train()
    got = dropped.get_latent(x)[:, -latent.shape[1]:]
    kept = got != 0
    assert torch.allclose(got[kept], 2 * latent[kept])  # inverted dropout: survivors scaled by 1 / (1 - p)
    live = latent != 0
    assert 0.35 < (kept & live).sum() / live.sum() < 0.65  # about half of the live features survive
    assert torch.equal(dropped.get_latent(x)[:, :-latent.shape[1]], plain.get_latent(x)[:, :-latent.shape[1]])
    plain.eval(), dropped.eval()
    assert torch.equal(dropped(x), plain(x))  # rollouts, evaluation and exports: no dropout


def test_jit_and_onnx_exports_include_the_encoder(tmp_path):
    model = VoxelMLPModel(obs(), GROUPS, "actor", 4, distribution_cfg=GAUSSIAN)
    model.eval()
    x = obs(b=2, seed=5)
    want = model(x)
    flat = torch.cat([x["joints"], x["option"]], dim=-1)
    jit = torch.jit.script(model.as_jit())
    assert torch.allclose(jit(flat, [x["oet"]]), want, atol=1e-5)
    onnx_model = model.as_onnx()
    onnx_model.eval()
    assert torch.allclose(onnx_model(flat, x["oet"]), want, atol=1e-5)
    path = tmp_path / "actor.onnx"
    torch.onnx.export(onnx_model, onnx_model.get_dummy_inputs(), str(path), input_names=onnx_model.input_names,
                      output_names=onnx_model.output_names, opset_version=18)
    assert path.stat().st_size > 10_000  # the Conv3d weights are in the file


BETA = {"class_name": "rsl_rl.modules.distribution:BetaDistribution", "action_range": [0.0, 1.0]}
PLANNER_GROUPS = {"actor": ["oet", "joints", "task"], "critic": ["oet", "joints", "task"]}


def planner_obs(b=4, seed=0):
    g = torch.Generator().manual_seed(seed)
    return TensorDict(oet=torch.randint(0, 7, (b, 1, *GRID), generator=g, dtype=torch.uint8),
                      joints=torch.rand((b, 9), generator=g), task=torch.rand((b, 7), generator=g), batch_size=[b])


def test_planner_option_head_is_bounded_and_trains_through_the_encoder():
    cpu_encoder = dict(channels=[8, 16, 16], kernels=[3, 3, 3], strides=[2, 2, 1], pools=[1, 1, 2], batch_norm=False)
    model = VoxelMLPModel(planner_obs(), PLANNER_GROUPS, "actor", 6, distribution_cfg=BETA, encoder_cfg=cpu_encoder)
    x = planner_obs()
    mean = model(x)
    sample = model(x, stochastic_output=True)
    assert mean.shape == sample.shape == (4, 6)
    assert ((sample >= 0) & (sample <= 1)).all() and ((mean > 0) & (mean < 1)).all()
    loss = -model.get_output_log_prob(sample).mean()
    loss.backward()
    assert model.encoders["oet"].conv[0].weight.grad.abs().sum() > 0
    assert len(model.output_distribution_params) == 2  # Beta's alpha and beta: what PPO's KL needs


def test_strides_per_block_shrink_the_encoder_input():
    plain = VoxelEncoder(GRID, channels=(8, 16, 16), kernels=(3, 3, 3), pools=(1, 1, 2))
    strided = VoxelEncoder(GRID, channels=(8, 16, 16), kernels=(3, 3, 3), pools=(1, 1, 2), strides=(2, 2, 1))
    assert strided.head[0].in_features < plain.head[0].in_features
    with pytest.raises(ValueError, match="strides need one entry per block"):
        VoxelEncoder(GRID, strides=(2, 2))


def test_a_pool_of_one_is_skipped_with_the_same_outputs_and_checkpoint_keys():
    enc = VoxelEncoder(GRID, channels=(8, 16, 16), kernels=(3, 3, 3), pools=(1, [1, 1, 1], 2), strides=(2, 2, 1),
                       batch_norm=False)
    kinds = [type(m).__name__ for m in enc.conv]
    assert kinds.count("Identity") == 2 and kinds.count("MaxPool3d") == 1
    # the brute-force reference: every block pooled, as before the skip
    ref = torch.nn.Sequential(*[torch.nn.MaxPool3d(1) if isinstance(m, torch.nn.Identity) else m for m in enc.conv])
    assert [k for k in ref.state_dict()] == [k for k in enc.conv.state_dict()]  # old checkpoints still load
    x = voxel_codes_to_float(obs(2)["oet"], "scalar")
    assert torch.equal(enc.conv(x), ref(x))


def test_a_voxel_group_can_have_its_own_encoder_and_unknown_groups_are_named():
    local = obs()
    local["oet_local"] = torch.randint(0, 7, (3, 1, 7, 7, 7), dtype=torch.uint8)
    groups = {"actor": ["oet", "oet_local", "joints", "option"]}
    strided = dict(channels=[8, 16, 16], kernels=[3, 3, 3], pools=[1, 1, 2], strides=[2, 2, 1], batch_norm=False)
    own = {"oet_local": dict(encoding="onehot", channels=[16, 16], kernels=[3, 3], strides=[1, 1], pools=[1, 2])}
    model = VoxelMLPModel(local, groups, "actor", 4, encoder_cfg=strided, group_encoder_cfg=own)
    big, small = model.encoders["oet"], model.encoders["oet_local"]
    assert big.encoding == "scalar" and big.conv[0].stride == (2, 2, 2) and big.conv[0].in_channels == 1
    assert small.encoding == "onehot" and small.conv[0].stride == (1, 1, 1) and small.conv[0].in_channels == 7
    assert small.conv[0].out_channels == 16 and small.head[0].in_features == 16 * 3 * 3 * 3  # 7 -> pooled to 3
    assert not any(isinstance(m, torch.nn.BatchNorm3d) for m in small.conv)  # batch_norm: false, shared
    model.eval()
    other = local.clone()
    other["oet_local"] = torch.zeros_like(other["oet_local"])
    assert not torch.allclose(model(local), model(other))  # the window is read
    with pytest.raises(ValueError, match=r"group_encoder_cfg names \['oet_locale'\].*allowed: \['oet', 'oet_local'\]"):
        VoxelMLPModel(local, groups, "actor", 4, group_encoder_cfg={"oet_locale": {}})
