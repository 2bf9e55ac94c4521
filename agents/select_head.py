"""The select map (ours): the planner picks its select point as one of the OET's voxel columns.

The paper's planner regresses its select point (which object to move) from a flattened Conv3d
latent, as a Beta mean per coordinate. To point at one particular cube, the MLP has to carry that
cube's position from the latent, and PPO learns that slowly. The earlier O3FCollect-v0 planner (the
paper's head), after 5k decisions, picked nearly the same point whatever the scene: mostly a cube
already in the area
(docs/results.md "O3FCollect-v0 test set"). A soft-argmax over the columns as the Beta's mean did
no better in its first 2.4k decisions (docs/results.md "The select map"): its point stayed at the
table's centre, because PPO's gradient reaches a Beta's mean only in proportion to its
concentration, and a wrong mean keeps that low. So the select point becomes a categorical choice,
as VPG's pixel-wise action maps are:

    h_ij  = per column (i, j): which codes stand in it, its top height, its unit centre (u_i, v_j)
    l_ij  = three 3 x 3 Conv2d layers over h (a 7 x 7 column field, 14 cm at 2 cm voxels)
    (i, j) ~ Categorical(softmax(l)),   select x, y = (u_i, v_j) = ((i + 0.5) / X, (j + 0.5) / Y)

and the option's other four coordinates (select z, target xyz) stay rsl-rl's Beta from the MLP.
A chosen column's logit gets the policy gradient directly (d log p_ij / d l_ij = 1 - p_ij), and a
column's score depends on what stands there and where, so "a cube outside the area" is one
small function of it. The last layer starts at zero: the first choices are uniform over the table
(and an untrained head's deterministic choice, argmax over equal logits, is column 0, a corner).

Entropy and KL count columns, not objects: many columns map to the same (nearest) object, so an
entropy bonus spreads probability over empty columns too (o3f_cpu's planner has none), and the
logged entropy is ~log(X * Y) higher than a Beta's alone. PPO stores the X * Y log-probabilities
with each decision: 3.5k floats at 1 cm voxels, ~3.7 GB for 2048 envs x 129 buffer rows on a GPU.

(u_i, v_j) is the option's unit box only where the OET grid spans the option box exactly
(workspace_margin 0); `check_select_frame` refuses anything else. The action stored for PPO is the
6-D option with the column's centre: `log_prob` finds the column again as (floor(x X), floor(y Y)).
"""

from __future__ import annotations

import copy
from typing import Sequence

import torch
import torch.nn as nn
from torch.distributions import Categorical

from rsl_rl.modules.distribution import BetaDistribution, Distribution

from o3f_maniskill.oet import NUM_CODES

SELECT_DIMS = 2  # the option's select x and y (OptionSpace: select xyz, then target xyz)
SELECT_HEAD_CHANNELS = (16, 16)  # ours: the widths of the head's first two Conv2d layers


def column_units(grid_shape: Sequence[int]) -> torch.Tensor:
    """(X, Y, 2): the centre of voxel column (i, j) in the grid's unit box, ((i + 0.5) / X, (j + 0.5) / Y)."""
    x, y = int(grid_shape[0]), int(grid_shape[1])
    u = (torch.arange(x, dtype=torch.float32) + 0.5) / x
    v = (torch.arange(y, dtype=torch.float32) + 0.5) / y
    return torch.stack(torch.meshgrid(u, v, indexing="ij"), dim=-1)


class SelectHead(nn.Module):
    """(B, 1, X, Y, Z) voxel codes -> (B, X * Y) logits, one a column (row-major: column i * Y + j).

    A column's features: which non-air codes stand anywhere in it (one channel each), the height of
    its highest filled voxel (0 empty, 1 the grid's top) and its unit centre. Columns, not voxels:
    picking an object is a choice in the plane, and a 2-D stack costs ~1 % of a Conv3d over the grid."""

    def __init__(self, grid_shape: Sequence[int], channels: Sequence[int] = SELECT_HEAD_CHANNELS):
        super().__init__()
        if len(grid_shape) != 3 or min(grid_shape) < 1:
            raise ValueError(f"select_head: grid_shape={tuple(grid_shape)!r}; need (X, Y, Z), each >= 1")
        if not (len(channels) == 2 and all(isinstance(c, int) and not isinstance(c, bool) and c > 0 for c in channels)):
            raise ValueError(f"select_head.channels={list(channels)!r}; allowed: two positive ints "
                             "(the widths of the first two 3 x 3 Conv2d layers)")
        self.num_codes = NUM_CODES
        c_in = (NUM_CODES - 1) + 1 + SELECT_DIMS  # code presence, top height, coordinates
        self.column = nn.Sequential(nn.Conv2d(c_in, channels[0], 3, padding=1), nn.ReLU(),
                                    nn.Conv2d(channels[0], channels[1], 3, padding=1), nn.ReLU(),
                                    nn.Conv2d(channels[1], 1, 3, padding=1))
        nn.init.zeros_(self.column[-1].weight)  # uniform over the columns at first
        nn.init.zeros_(self.column[-1].bias)
        units = column_units(grid_shape)
        z = int(grid_shape[2])
        self.register_buffer("planes", units.permute(2, 0, 1).contiguous(), persistent=False)  # (2, X, Y)
        self.register_buffer("levels", torch.arange(1, z + 1, dtype=torch.float32) / z, persistent=False)  # (Z,)

    def features(self, voxels: torch.Tensor) -> torch.Tensor:
        """(B, C, X, Y): code presence per column, the top filled voxel's height, the coordinates."""
        codes = voxels[:, 0]  # (B, X, Y, Z)
        present = [(codes == c).any(dim=-1) for c in range(1, self.num_codes)]
        top = ((codes > 0).float() * self.levels).amax(dim=-1)
        planes = self.planes.unsqueeze(0).expand(codes.shape[0], -1, -1, -1)
        return torch.cat([torch.stack(present, dim=1).float(), top.unsqueeze(1), planes], dim=1)

    def forward(self, voxels: torch.Tensor) -> torch.Tensor:
        return self.column(self.features(voxels)).flatten(1)


class SelectMapMLP(nn.Module):
    """The planner's MLP on the latent without the head's logits (its last `num_columns` entries), its
    Beta parameters (B, 2, D) flattened after the logits: the SelectMapDistribution's input."""

    def __init__(self, mlp: nn.Module, num_columns: int):
        super().__init__()
        self.mlp, self.num_columns = mlp, int(num_columns)

    def forward(self, latent: torch.Tensor) -> torch.Tensor:
        beta_raw = self.mlp(latent[..., :-self.num_columns])
        return torch.cat([latent[..., -self.num_columns:], beta_raw.flatten(-2)], dim=-1)


def _column_of(points: torch.Tensor, grid_xy: tuple[int, int]) -> torch.Tensor:
    """(..., 2) unit points -> (...,) long: the row-major column they fall in (edges clamped in)."""
    i = (points[..., 0] * grid_xy[0]).floor().long().clamp(0, grid_xy[0] - 1)
    j = (points[..., 1] * grid_xy[1]).floor().long().clamp(0, grid_xy[1] - 1)
    return i * grid_xy[1] + j


class SelectMapDistribution(Distribution):
    """The 6-D option: select x, y a categorical over the OET's columns (the action holds the chosen
    column's unit centre), select z and the target rsl-rl's Beta on [0, 1] (module docstring).
    Input: (B, X * Y + 2 * 4), the logits then the Beta's raw alpha and beta."""

    def __init__(self, beta: BetaDistribution, grid_xy: Sequence[int]):
        super().__init__(beta.output_dim + SELECT_DIMS)
        self.beta, self.grid_xy = beta, (int(grid_xy[0]), int(grid_xy[1]))
        self.num_columns = self.grid_xy[0] * self.grid_xy[1]
        self.register_buffer("units", column_units((*self.grid_xy, 1)).reshape(-1, SELECT_DIMS), persistent=False)
        self._categorical: Categorical | None = None
        # the deterministic output, one module for acting and for export (no parameters, no persistent buffers:
        # the checkpoint keys stay those of the head and the MLP)
        self._deterministic = _SelectMapDeterministicOutput(self.units, beta.as_deterministic_output_module())

    def _split(self, mlp_output: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return mlp_output[..., :self.num_columns], mlp_output[..., self.num_columns:].unflatten(-1, (2, -1))

    def update(self, mlp_output: torch.Tensor) -> None:
        logits, beta_raw = self._split(mlp_output)
        self._categorical = Categorical(logits=logits)
        self.beta.update(beta_raw)

    def sample(self) -> torch.Tensor:
        return torch.cat([self.units[self._categorical.sample()], self.beta.sample()], dim=-1)

    def deterministic_output(self, mlp_output: torch.Tensor) -> torch.Tensor:
        """The most likely column's centre, the Beta's mean for the rest."""
        return self._deterministic(mlp_output)

    def as_deterministic_output_module(self) -> nn.Module:
        return copy.deepcopy(self._deterministic)

    @property
    def input_dim(self) -> int:
        return self.num_columns + 2 * self.beta.output_dim

    @property
    def mean(self) -> torch.Tensor:
        return torch.cat([self._categorical.probs @ self.units, self.beta.mean], dim=-1)

    @property
    def std(self) -> torch.Tensor:
        probs = self._categorical.probs
        mean = probs @ self.units
        var = (probs @ self.units.square() - mean.square()).clamp(min=0)
        return torch.cat([var.sqrt(), self.beta.std], dim=-1)

    @property
    def entropy(self) -> torch.Tensor:
        return self._categorical.entropy() + self.beta.entropy

    @property
    def params(self) -> tuple[torch.Tensor, ...]:
        """(log-probabilities of the columns, Beta alpha, Beta beta)."""
        return (self._categorical.logits, *self.beta.params)

    def log_prob(self, outputs: torch.Tensor) -> torch.Tensor:
        column = _column_of(outputs[..., :SELECT_DIMS], self.grid_xy)
        return self._categorical.log_prob(column) + self.beta.log_prob(outputs[..., SELECT_DIMS:])

    def kl_divergence(self, old_params: tuple[torch.Tensor, ...], new_params: tuple[torch.Tensor, ...]) -> torch.Tensor:
        columns = torch.distributions.kl_divergence(Categorical(logits=old_params[0]), Categorical(logits=new_params[0]))
        return columns + self.beta.kl_divergence(old_params[1:], new_params[1:])


class _SelectMapDeterministicOutput(nn.Module):
    """Export-friendly SelectMapDistribution.deterministic_output."""

    def __init__(self, units: torch.Tensor, beta_mean: nn.Module):
        super().__init__()
        self.register_buffer("units", units.clone(), persistent=False)
        self.num_columns = units.shape[0]
        self.beta_mean = beta_mean

    def forward(self, mlp_output: torch.Tensor) -> torch.Tensor:
        logits = mlp_output[..., :self.num_columns]
        beta_raw = mlp_output[..., self.num_columns:].unflatten(-1, (2, -1))
        return torch.cat([self.units[logits.argmax(dim=-1)], self.beta_mean(beta_raw)], dim=-1)


def check_select_frame(actor, venv) -> None:
    """A planner's select map points at its OET columns' unit centres, which must be the option box's
    (OET grid and option box on the same footprint: workspace_margin 0). Called where a planner meets
    its venv (the runner, OptionPolicy.load); a planner without a head passes."""
    if getattr(actor, "select_head", None) is None:
        return
    units = venv.oet_column_units().reshape(-1, SELECT_DIMS)
    own = actor.distribution.units.cpu()
    if units.shape != own.shape or not torch.allclose(units, own, atol=1e-5):
        raise ValueError("planner select_head: the OET grid's columns are not the option box's unit grid (is "
                         f"o3f.options.workspace_margin={venv.cfg['options']['workspace_margin']!r} not 0, or the "
                         "grid's size not a whole number of voxels?); the head needs both on the table's footprint")
