"""VoxelMLPModel: rsl-rl's MLPModel with a Conv3d encoder for the 5-D uint8 OET groups (Fig. 3).

Each 5-D observation group (B, 1, X, Y, Z) of voxel codes is turned into floats here (scalar
codes / 6 as the authors' code, or one-hot channels), encoded by a Conv3d stack, and concatenated
with the 1-D groups (normalised and, as the authors did, passed through their own linear layer)
before rsl-rl's MLP head. Default sizes: the authors' networks (docs/sources.md "Networks");
`latent_dropout` (ours, default 0) drops voxel-latent features in training. `group_encoder_cfg`
(ours): a group's own encoder settings over `encoder_cfg`, e.g. a small unstrided stack for the few
voxels of the executor's `oet_local` window (states.py), which the whole OET's strides would shrink to one
voxel (o3f_cpu's encoder) or to nothing (the authors'). `select_head` (ours, default none): the planner's
select x, y a categorical choice of one of a voxel group's columns (agents/select_head.py), its
logits appended to the latent and passed by the MLP to the SelectMapDistribution.
"""

from __future__ import annotations

import copy
from typing import Sequence

import torch
import torch.nn as nn
from tensordict import TensorDict

from rsl_rl.models import MLPModel
from rsl_rl.modules.distribution import BetaDistribution

from o3f_maniskill.agents.select_head import (SELECT_DIMS, SELECT_HEAD_CHANNELS, SelectHead, SelectMapDistribution,
                                              SelectMapMLP)
from o3f_maniskill.oet import NUM_CODES

ENCODINGS = ("scalar", "onehot")


def voxel_codes_to_float(voxels: torch.Tensor, encoding: str, num_codes: int = NUM_CODES) -> torch.Tensor:
    """(B, 1, X, Y, Z) integer codes -> (B, C, X, Y, Z) float: codes / 6 (C = 1) or one-hot (C = 7)."""
    if encoding == "scalar":
        return voxels.float() / (num_codes - 1)  # the authors' linspace(0, 1, 7)
    return nn.functional.one_hot(voxels[:, 0].long(), num_codes).permute(0, 4, 1, 2, 3).float()


def check_dropout(p, name: str) -> float:
    """A drop probability in [0, 1), or a ValueError naming `name`."""
    if not isinstance(p, (int, float)) or isinstance(p, bool) or not 0 <= p < 1:
        raise ValueError(f"{name}={p!r}: the drop probability of the voxel latents, in [0, 1)")
    return float(p)


def _triple(v):
    return tuple(v) if isinstance(v, (list, tuple)) else v


def _input_channels(encoding: str) -> int:
    return 1 if encoding == "scalar" else NUM_CODES


class VoxelEncoder(nn.Module):
    """Conv3d (+ BatchNorm) + ReLU + MaxPool3d blocks, flattened, then Linear + ReLU."""

    def __init__(self, grid_shape: Sequence[int], encoding: str = "scalar", channels=(32, 64, 64),
                 kernels=(3, 3, (3, 3, 2)), pools=((1, 2, 2), 2, 2), padding: int = 1, batch_norm: bool = True,
                 latent_dim: int = 64, strides=None):
        super().__init__()
        if encoding not in ENCODINGS:
            raise ValueError(f"voxel encoding={encoding!r}; allowed: {ENCODINGS}")
        strides = [1] * len(channels) if strides is None else list(strides)
        if not len(channels) == len(kernels) == len(pools) == len(strides):
            raise ValueError(f"channels, kernels, pools and strides need one entry per block, got {channels}, "
                             f"{kernels}, {pools}, {strides}")
        self.encoding = encoding
        self.num_codes = NUM_CODES
        layers, c_in = [], _input_channels(encoding)
        for c_out, k, p, st in zip(channels, kernels, pools, strides):
            layers += [nn.Conv3d(c_in, c_out, _triple(k), stride=_triple(st), padding=padding)]
            layers += [nn.BatchNorm3d(c_out)] if batch_norm else []
            # a pool of 1 is the identity: nn.Identity keeps the layer indices (checkpoint keys) and skips
            # MaxPool3d's pass over the whole activation (~20 % of a CPU training step)
            unpooled = all(v == 1 for v in (_triple(p) if isinstance(p, (list, tuple)) else (p,)))
            layers += [nn.ReLU(), nn.Identity() if unpooled else nn.MaxPool3d(_triple(p))]
            c_in = c_out
        self.conv = nn.Sequential(*layers, nn.Flatten())
        try:
            with torch.no_grad():
                flat = self.conv(torch.zeros(1, _input_channels(encoding), *grid_shape)).shape[-1]
        except RuntimeError as err:  # a kernel larger than what is left of the grid
            raise ValueError(f"grid {tuple(grid_shape)} is too small for the Conv3d blocks: {err}") from None
        if flat == 0:
            raise ValueError(f"grid {tuple(grid_shape)} is too small for the Conv3d blocks (nothing left to flatten)")
        self.head = nn.Sequential(nn.Linear(flat, latent_dim), nn.ReLU())
        self.latent_dim = latent_dim

    def forward(self, voxels: torch.Tensor) -> torch.Tensor:
        return self.head(self.conv(voxel_codes_to_float(voxels, self.encoding, self.num_codes)))


class VoxelMLPModel(MLPModel):
    """rsl-rl model: Conv3d encoders for 5-D groups, a linear layer for the 1-D groups, MLP head."""

    def __init__(self, obs: TensorDict, obs_groups: dict[str, list[str]], obs_set: str, output_dim: int,
                 hidden_dims=(64, 64), activation: str = "tanh", obs_normalization: bool = False,
                 distribution_cfg: dict | None = None, encoder_cfg: dict | None = None, vector_latent_dim: int = 64,
                 latent_dropout: float = 0.0, group_encoder_cfg: dict | None = None, select_head: dict | None = None):
        check_dropout(latent_dropout, "latent_dropout")
        self._get_obs_dim(obs, obs_groups, obs_set)  # sets the 5-D group attributes first
        select_cfg = self._check_select_head(select_head, output_dim)
        encoder_cfg, own = dict(encoder_cfg or {}), dict(group_encoder_cfg or {})
        unknown = sorted(set(own) - set(self.obs_groups_3d))
        if unknown:
            raise ValueError(f"group_encoder_cfg names {unknown}, which are not voxel groups of {obs_set!r}; "
                             f"allowed: {self.obs_groups_3d}")
        encoders = {g: VoxelEncoder(shape, **{**encoder_cfg, **dict(own.get(g) or {})})
                    for g, shape in zip(self.obs_groups_3d, self.grid_shapes)}
        self._voxel_latent = sum(e.latent_dim for e in encoders.values())
        self._vector_latent = vector_latent_dim
        # with a select head the MLP gives the Beta of the other outputs only (select z, target xyz)
        super().__init__(obs, obs_groups, obs_set, output_dim - (SELECT_DIMS if select_cfg else 0), hidden_dims,
                         activation, obs_normalization, distribution_cfg)
        self.encoders = nn.ModuleDict(encoders)
        self.select_group, self.select_head = None, None
        if select_cfg:
            if not (isinstance(self.distribution, BetaDistribution)
                    and [float(v) for v in self.distribution.action_range] == [0.0, 1.0]):
                raise ValueError("select_head needs a BetaDistribution with action_range [0.0, 1.0] (the option's "
                                 f"unit box), got distribution_cfg={distribution_cfg!r}")
            self.select_group = select_cfg.pop("group")
            grid = self.grid_shapes[self.obs_groups_3d.index(self.select_group)]
            self.select_head = SelectHead(grid, select_cfg.get("channels", SELECT_HEAD_CHANNELS))
            self.distribution = SelectMapDistribution(self.distribution, grid[:2])
            self.mlp = SelectMapMLP(self.mlp, grid[0] * grid[1])  # after the Beta's own init of its last layer
        self.vector_encoder = nn.Sequential(nn.Linear(self.obs_dim, vector_latent_dim), nn.ReLU())
        # in training only (rollouts, evaluation and exports run in eval mode); the runner sets `p`
        # per stage (agent.distill.latent_dropout). No parameters: the checkpoint keys and the model
        # signature stay the same.
        self.latent_dropout = nn.Dropout(float(latent_dropout))

    def _get_obs_dim(self, obs: TensorDict, obs_groups: dict[str, list[str]], obs_set: str):
        groups_1d, dim_1d, self.obs_groups_3d, self.grid_shapes = [], 0, [], []
        for group in obs_groups[obs_set]:
            shape = obs[group].shape
            if len(shape) == 5:
                if shape[1] != 1:
                    raise ValueError(f"voxel group {group!r} must be (B, 1, X, Y, Z), got {tuple(shape)}")
                self.obs_groups_3d.append(group)
                self.grid_shapes.append(tuple(shape[2:]))
            elif len(shape) == 2:
                groups_1d.append(group)
                dim_1d += shape[-1]
            else:
                raise ValueError(f"observation group {group!r}: need (B, D) or (B, 1, X, Y, Z), got {tuple(shape)}")
        if not self.obs_groups_3d:
            raise ValueError("VoxelMLPModel needs at least one 5-D voxel group; use rsl-rl's MLPModel otherwise")
        if not groups_1d:
            raise ValueError("VoxelMLPModel needs at least one 1-D group besides the voxels")
        return groups_1d, dim_1d

    def _check_select_head(self, select_head, output_dim: int) -> dict | None:
        """select_head's settings, checked: known keys, a voxel group of this model, outputs 0 and 1 (the
        option's select x, y) to set. Its Beta on [0, 1] is checked once the distribution is built."""
        if select_head is None:
            return None
        cfg = dict(select_head)
        unknown = sorted(set(cfg) - {"group", "channels"})
        if unknown:
            raise ValueError(f"select_head: unknown keys {unknown}; allowed: group, channels")
        if cfg.get("group") not in self.obs_groups_3d:
            raise ValueError(f"select_head.group={cfg.get('group')!r}; allowed: this model's voxel groups "
                             f"{self.obs_groups_3d}")
        if output_dim <= SELECT_DIMS:
            raise ValueError(f"select_head sets outputs 0 and 1 (select x, y); output_dim={output_dim}")
        return cfg

    def _get_latent_dim(self) -> int:
        # the MLP's input; get_latent appends a select head's X * Y logits, which SelectMapMLP takes off again
        return self._voxel_latent + self._vector_latent

    def get_latent(self, obs: TensorDict, masks=None, hidden_state=None) -> torch.Tensor:
        vector = self.vector_encoder(super().get_latent(obs))
        voxels = [self.latent_dropout(self.encoders[g](obs[g])) for g in self.obs_groups_3d]
        if self.select_head is not None:  # last: SelectMapMLP takes them from there
            voxels.append(self.select_head(obs[self.select_group]))
        return torch.cat([vector, *voxels], dim=-1)

    def as_jit(self) -> nn.Module:
        return _JitVoxelModel(self)

    def as_onnx(self, verbose: bool = False) -> nn.Module:
        return _OnnxVoxelModel(self, verbose)


class _JitVoxelModel(nn.Module):
    """Deterministic inference for TorchScript: (1-D obs concatenated, [voxel groups]) -> output."""

    is_recurrent: bool = False

    def __init__(self, model: VoxelMLPModel, verbose: bool = False):
        super().__init__()
        self.verbose = verbose
        self.obs_normalizer = copy.deepcopy(model.obs_normalizer)
        self.vector_encoder = copy.deepcopy(model.vector_encoder)
        self.encoders = nn.ModuleList([copy.deepcopy(model.encoders[g]) for g in model.obs_groups_3d])
        # none or one select head (agents/select_head.py), reading voxel group `select_index`
        self.select_heads = nn.ModuleList([] if model.select_head is None else [copy.deepcopy(model.select_head)])
        self.select_index = 0 if model.select_head is None else model.obs_groups_3d.index(model.select_group)
        self.mlp = copy.deepcopy(model.mlp)
        self.deterministic_output = (model.distribution.as_deterministic_output_module()
                                     if model.distribution is not None else nn.Identity())
        self.obs_dim = model.obs_dim
        self.groups_3d = list(model.obs_groups_3d)
        self.grid_shapes = list(model.grid_shapes)

    def forward(self, obs_1d: torch.Tensor, voxels: list[torch.Tensor]) -> torch.Tensor:
        latent = [self.vector_encoder(self.obs_normalizer(obs_1d))]
        for i, encoder in enumerate(self.encoders):
            latent.append(encoder(voxels[i]))
        for head in self.select_heads:
            latent.append(head(voxels[self.select_index]))
        return self.deterministic_output(self.mlp(torch.cat(latent, dim=-1)))

    @torch.jit.export
    def reset(self) -> None:
        pass


class _OnnxVoxelModel(_JitVoxelModel):
    """Deterministic inference for ONNX: inputs (obs, <voxel group>...), uint8 voxels."""

    def forward(self, obs_1d: torch.Tensor, *voxels: torch.Tensor) -> torch.Tensor:  # noqa: D102
        return super().forward(obs_1d, list(voxels))

    def get_dummy_inputs(self):
        return (torch.zeros(1, self.obs_dim), *[torch.zeros(1, 1, *s, dtype=torch.uint8) for s in self.grid_shapes])

    @property
    def input_names(self) -> list[str]:
        return ["obs", *self.groups_3d]

    @property
    def output_names(self) -> list[str]:
        return ["actions"]
