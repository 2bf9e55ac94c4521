"""VPG (Zeng et al. 2018), the paper's Table II baseline: deep Q-learning over push and grasp primitives.

- `PushGraspQNet`: two small fully convolutional Q-networks, one per primitive, over the heightmap
  (o3f_maniskill/primitives.py) turned to R orientations: Q has shape (B, 2, R, X, Y). Turning the
  input by -theta_r makes every rotation's push go along the net's own +x axis, so one set of weights
  serves all R directions; the Q map is turned back onto the table's pixels. Trained from scratch:
  no pretrained weights can be downloaded here (VPG started from ImageNet DenseNets).
- `ReplayBuffer`: uniform experience replay of uint8 heightmaps.
- `VPGLearner`: epsilon-greedy acting, one Huber TD update on the executed pixel's Q value only
  (VPG), target r + gamma * max Q(s').
- `VPGRunner`: the training loop train.py runs for agent=vpg (checkpoints, TensorBoard, signals), and
  `VPGAgent` the greedy policy eval.py runs.
"""

from __future__ import annotations

import json
import math
import copy
import time
from pathlib import Path

import torch
import torch.nn as nn
import torch.nn.functional as F

from o3f_maniskill.agents.checkpoint import check_signature, load_checkpoint, save_checkpoint
from o3f_maniskill.agents.runner import Runner, _fmt, _mean


# ---------------------------------------------------------------------- rotations
def rotation_grids(shape: tuple[int, int], rotations: int, inverse: bool, device=None) -> torch.Tensor:
    """(R, D, D, 2) grid_sample grids over a D x D canvas (the map padded so no turn crops it).

    Forward (inverse=False): canonical pixel u samples the map at R(theta_r) u, so the canonical +x
    axis is world direction theta_r. Inverse: world pixel p samples the canonical map at R(-theta_r) p.
    Axis 0 of a map is world x, axis 1 world y (the OET's order)."""
    d = canvas_size(shape)
    offsets = torch.arange(d, device=device, dtype=torch.float32) - (d - 1) / 2
    ua, ub = torch.meshgrid(offsets, offsets, indexing="ij")
    theta = 2 * math.pi * torch.arange(rotations, device=device, dtype=torch.float32) / rotations
    if inverse:
        theta = -theta
    c, s = theta.cos()[:, None, None], theta.sin()[:, None, None]
    sa, sb = c * ua - s * ub, s * ua + c * ub
    # grid_sample: last coordinate pair is (along the last dim, along the second last), in [-1, 1]
    return torch.stack([2 * sb / d, 2 * sa / d], dim=-1)


def canvas_size(shape: tuple[int, int]) -> int:
    return int(math.ceil(math.hypot(*shape)))


def _pad_to_canvas(x: torch.Tensor, d: int) -> tuple[torch.Tensor, tuple[int, int]]:
    h, w = x.shape[-2:]
    top, left = (d - h) // 2, (d - w) // 2
    return F.pad(x, (left, d - w - left, top, d - h - top)), (top, left)


class FCN(nn.Module):
    """A small fully convolutional Q-map: dilated 3x3 convolutions, then a 1x1 to one channel."""

    def __init__(self, in_channels: int, channels: list[int], dilations: list[int]):
        super().__init__()
        if len(channels) != len(dilations):
            raise ValueError(f"network.channels {channels} and network.dilations {dilations} must have one entry each "
                             "per layer")
        layers, c_in = [], in_channels
        for c, dil in zip(channels, dilations):
            layers += [nn.Conv2d(c_in, c, 3, padding=dil, dilation=dil), nn.ReLU()]
            c_in = c
        layers.append(nn.Conv2d(c_in, 1, 1))
        self.net = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class PushGraspQNet(nn.Module):
    """Q values (B, 2, R, X, Y) of both primitives at every rotation and pixel (module docstring)."""

    IN_CHANNELS = 3  # height, target, on-the-table (0 in the padding around the footprint)

    def __init__(self, map_shape: tuple[int, int], rotations: int, channels: list[int], dilations: list[int],
                 height_scale: float, voxel_size: float):
        super().__init__()
        self.map_shape, self.rotations = tuple(map_shape), int(rotations)
        self.height_unit = voxel_size / height_scale  # heightmap counts -> heights in units of height_scale
        self.push, self.grasp = (FCN(self.IN_CHANNELS, channels, dilations) for _ in range(2))
        self.canvas = canvas_size(self.map_shape)
        self.register_buffer("forward_grids", rotation_grids(self.map_shape, rotations, False), persistent=False)
        self.register_buffer("inverse_grids", rotation_grids(self.map_shape, rotations, True), persistent=False)

    def _inputs(self, heightmap: torch.Tensor) -> torch.Tensor:
        if heightmap.ndim != 4 or heightmap.shape[1] != 2 or tuple(heightmap.shape[2:]) != self.map_shape:
            raise ValueError(f"heightmap must be (B, 2, {self.map_shape[0]}, {self.map_shape[1]}), "
                             f"got {tuple(heightmap.shape)}")
        x = heightmap.float()
        on_table = torch.ones_like(x[:, :1])
        return torch.cat([x[:, :1] * self.height_unit, x[:, 1:2], on_table], dim=1)

    def forward(self, heightmap: torch.Tensor, rotation: torch.Tensor | None = None) -> torch.Tensor:
        """(B, 2, R, X, Y); with `rotation` (B,) long only those: (B, 2, X, Y)."""
        x, (top, left) = _pad_to_canvas(self._inputs(heightmap), self.canvas)
        b = x.shape[0]
        if rotation is None:
            rot = torch.arange(self.rotations, device=x.device).repeat(b)
            x = x.repeat_interleave(self.rotations, dim=0)
        else:
            rot = rotation.to(x.device)
        turned = F.grid_sample(x, self.forward_grids[rot], mode="bilinear", align_corners=False)
        q = torch.cat([self.push(turned), self.grasp(turned)], dim=1)  # (b', 2, D, D) canonical
        q = F.grid_sample(q, self.inverse_grids[rot], mode="bilinear", align_corners=False)
        q = q[..., top:top + self.map_shape[0], left:left + self.map_shape[1]]
        if rotation is not None:
            return q
        return q.view(b, self.rotations, 2, *self.map_shape).transpose(1, 2)


def decode(index: torch.Tensor, rotations: int, map_shape: tuple[int, int]) -> torch.Tensor:
    """Flat indices into (2, R, X, Y) -> (B, 4) long (primitive, rotation, i, j)."""
    x, y = map_shape
    j = index % y
    i = (index // y) % x
    r = (index // (x * y)) % rotations
    p = index // (rotations * x * y)
    return torch.stack([p, r, i, j], dim=1)


def encode(actions: torch.Tensor, rotations: int, map_shape: tuple[int, int]) -> torch.Tensor:
    """decode's inverse: (B, 4) -> flat indices."""
    x, y = map_shape
    p, r, i, j = actions.unbind(dim=1)
    return ((p * rotations + r) * x + i) * y + j


def greedy(q: torch.Tensor) -> torch.Tensor:
    """(B, 2, R, X, Y) Q values -> (B, 4) the best action over both primitives, rotations and pixels."""
    b, _, r, x, y = q.shape
    return decode(q.reshape(b, -1).argmax(dim=1), r, (x, y))


# ---------------------------------------------------------------------- replay
class ReplayBuffer:
    """A ring of transitions: heightmaps as uint8, actions (4,), rewards, terminal flags."""

    def __init__(self, capacity: int, map_shape: tuple[int, int], device):
        if capacity < 1:
            raise ValueError(f"dqn.replay_capacity={capacity!r}: a positive int")
        self.capacity, self.device = int(capacity), device
        self.obs = torch.zeros((capacity, 2, *map_shape), dtype=torch.uint8, device=device)
        self.next_obs = torch.zeros_like(self.obs)
        self.actions = torch.zeros((capacity, 4), dtype=torch.long, device=device)
        self.rewards = torch.zeros(capacity, device=device)
        self.terminal = torch.zeros(capacity, dtype=torch.bool, device=device)
        self.size = self.cursor = 0

    def add(self, obs, actions, rewards, next_obs, terminal) -> None:
        """Append a decision's rows (oldest overwritten once full)."""
        n = min(obs.shape[0], self.capacity)
        idx = (self.cursor + torch.arange(n, device=self.device)) % self.capacity
        for buf, value in ((self.obs, obs), (self.next_obs, next_obs), (self.actions, actions),
                           (self.rewards, rewards), (self.terminal, terminal)):
            buf[idx] = value[-n:].to(self.device, buf.dtype)
        self.cursor = (self.cursor + n) % self.capacity
        self.size = min(self.size + n, self.capacity)

    def sample(self, n: int, generator: torch.Generator) -> dict:
        idx = torch.randint(self.size, (n,), generator=generator).to(self.device)
        return dict(obs=self.obs[idx], next_obs=self.next_obs[idx], actions=self.actions[idx],
                    rewards=self.rewards[idx], terminal=self.terminal[idx])

    def state_dict(self) -> dict:
        n = self.size
        return dict(obs=self.obs[:n].cpu(), next_obs=self.next_obs[:n].cpu(), actions=self.actions[:n].cpu(),
                    rewards=self.rewards[:n].cpu(), terminal=self.terminal[:n].cpu(), cursor=self.cursor)

    def load_state_dict(self, state: dict) -> None:
        n = min(len(state["rewards"]), self.capacity)
        for k in ("obs", "next_obs", "actions", "rewards", "terminal"):
            getattr(self, k)[:n] = state[k][:n].to(self.device)
        self.size, self.cursor = n, int(state["cursor"]) % self.capacity


# ---------------------------------------------------------------------- learning
class VPGLearner:
    """The Q-net, its optimiser and DQN's update (module docstring)."""

    def __init__(self, venv, cfg: dict, device, seed: int = 0):
        net, dqn = cfg["network"], cfg["dqn"]
        self.cfg, self.dqn, self.device = cfg, dqn, torch.device(device)
        self.rotations, self.map_shape = venv.num_rotations, venv.map_shape
        self.q = PushGraspQNet(venv.map_shape, venv.num_rotations, list(net["channels"]), list(net["dilations"]),
                               float(net["height_scale"]), venv.heightmaps.voxel_size).to(self.device)
        self.target = None
        if int(dqn["target_update"]) > 0:
            self.target = copy.deepcopy(self.q)
        optimizers = dict(adam=torch.optim.Adam, sgd=lambda p, lr, weight_decay: torch.optim.SGD(
            p, lr=lr, momentum=0.9, weight_decay=weight_decay))  # sgd: VPG's, momentum 0.9
        if dqn["optimizer"] not in optimizers:
            raise ValueError(f"dqn.optimizer={dqn['optimizer']!r}; allowed: {sorted(optimizers)}")
        self.optimizer = optimizers[dqn["optimizer"]](self.q.parameters(), lr=float(dqn["learning_rate"]),
                                                      weight_decay=float(dqn["weight_decay"]))
        self.replay = ReplayBuffer(int(dqn["replay_capacity"]), venv.map_shape, self.device)
        self.generator = torch.Generator().manual_seed(seed)

    def epsilon(self, decisions: int) -> float:
        d = self.dqn
        frac = min(1.0, decisions / max(1, int(d["epsilon_decay_decisions"])))
        return float(d["epsilon_start"] + frac * (d["epsilon_end"] - d["epsilon_start"]))

    @torch.no_grad()
    def act(self, heightmap: torch.Tensor, epsilon: float = 0.0) -> torch.Tensor:
        """(B, 4) actions: greedy; with probability epsilon per env a random primitive, then that
        primitive's best rotation and pixel (ours: pixels are only explored through the Q maps)."""
        q = self.q(heightmap.to(self.device))
        best = greedy(q)
        if epsilon <= 0:
            return best
        b = q.shape[0]
        explore = torch.rand(b, generator=self.generator) < epsilon
        prim = torch.randint(2, (b,), generator=self.generator)
        rows = torch.arange(b)
        within = q[rows, prim.to(q.device)].reshape(b, -1).argmax(dim=1)
        forced = decode(within, self.rotations, self.map_shape)
        forced[:, 0] = prim.to(forced.device)
        return torch.where(explore.to(best.device)[:, None], forced, best)

    def td_targets(self, batch: dict) -> torch.Tensor:
        net = self.target or self.q
        with torch.no_grad():
            future = net(batch["next_obs"]).flatten(1).amax(dim=1)
        return batch["rewards"] + float(self.dqn["discount"]) * future * (~batch["terminal"]).float()

    def q_taken(self, batch: dict) -> torch.Tensor:
        a = batch["actions"]
        q = self.q(batch["obs"], rotation=a[:, 1])  # (n, 2, X, Y): only the executed rotation (VPG)
        return q[torch.arange(len(a), device=q.device), a[:, 0], a[:, 2], a[:, 3]]

    def loss(self, batch: dict, targets: torch.Tensor) -> torch.Tensor:
        q = self.q_taken(batch)
        return F.smooth_l1_loss(q, targets) if self.dqn["huber"] else F.mse_loss(q, targets)

    def update(self, batch: dict | None = None) -> dict:
        """One gradient step on `batch` (default: a replay sample); returns loss and mean Q."""
        batch = batch or self.replay.sample(int(self.dqn["batch_size"]), self.generator)
        targets = self.td_targets(batch)
        loss = self.loss(batch, targets)
        self.optimizer.zero_grad()
        loss.backward()
        self.optimizer.step()
        return dict(loss=float(loss.detach()), target=float(targets.mean()))

    def sync_target(self) -> None:
        if self.target is not None:
            self.target.load_state_dict(self.q.state_dict())


def signature(env_id: str, venv, cfg: dict) -> dict:
    return json.loads(json.dumps(dict(env_id=env_id, map_shape=list(venv.map_shape), rotations=venv.num_rotations,
                                      network=cfg["network"], voxel_size=venv.heightmaps.voxel_size)))


class VPGRunner(Runner):
    """Trains VPG on a PrimitiveVecEnv: one iteration is one batched decision, its transitions into
    the replay, then `updates_per_decision` DQN updates. `total_steps` counts control steps over all
    envs, as O3F's. The replay is saved beside the checkpoints (replay.pt), so a resume keeps it."""

    def __init__(self, venv, cfg: dict, log_dir: str | Path | None = None, device="cpu", env_id: str = "",
                 seed: int = 0):
        super().__init__(venv, cfg, log_dir, device)
        self.learner = VPGLearner(venv, cfg, device, seed)
        self.signature = signature(env_id, venv, cfg)
        self.counters.update(decisions=0, updates=0)
        self._obs = venv.get_observations()["heightmap"]

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict:
        ln = self.learner
        return dict(kind="vpg", q=ln.q.state_dict(), target=ln.target.state_dict() if ln.target else None,
                    optimizer=ln.optimizer.state_dict())

    def save(self, path: str | Path | None = None) -> Path:
        saved = super().save(path)
        # the replay beside it (one file, replaced each time): a resume continues with what it had
        save_checkpoint(saved.parent / "replay.pt", dict(kind="vpg-replay", replay=self.learner.replay.state_dict()))
        return saved

    def check_kind(self, state: dict, path: Path) -> None:
        _check_vpg(state, path)

    def load_state_dict(self, state: dict, path: Path) -> None:
        ln = self.learner
        ln.q.load_state_dict(state["q"])
        if ln.target is not None and state.get("target") is not None:
            ln.target.load_state_dict(state["target"])
        ln.optimizer.load_state_dict(state["optimizer"])

    def load(self, path: str | Path, counters: bool = True) -> dict:
        state = super().load(path, counters)
        replay = Path(path).parent / "replay.pt"
        if counters and replay.is_file():
            self.learner.replay.load_state_dict(load_checkpoint(replay, self.device)["replay"])
        return state

    # ------------------------------------------------------------------ one decision
    def iteration(self, total_steps: int) -> dict:
        c, venv, ln = self.counters, self.venv, self.learner
        eps = ln.epsilon(c["decisions"])
        actions = ln.act(self._obs, eps)
        t0 = time.time()
        next_td, reward, done, extras = venv.step(actions)
        collect = time.time() - t0
        # bootstrap from where the decision ended, also for the envs that reset after it
        ln.replay.add(self._obs, actions, reward, extras["final_obs"], extras["terminal"])
        self._obs = next_td["heightmap"]
        c["decisions"] += venv.num_envs
        c["env_steps"] += venv.num_envs * venv.steps_per_decision
        c["iteration"] += 1
        self.count(extras["outcome"])
        t1, losses = time.time(), []
        if ln.replay.size >= int(ln.dqn["learning_starts"]):
            with self.updates():
                for _ in range(int(ln.dqn["updates_per_decision"])):
                    losses.append(ln.update())
                    c["updates"] += 1
                    if ln.target is not None and c["updates"] % int(ln.dqn["target_update"]) == 0:
                        ln.sync_target()
        return self._log(extras, reward, losses, eps, collect, time.time() - t1)

    def postfix(self, row: dict) -> dict:
        return dict(task=_fmt(row["task_success"]), eps=f"{row['epsilon']:.2f}")

    def summary_fields(self, elapsed: float, steps: int) -> dict:
        c = self.counters
        return dict(decisions=c["decisions"], updates=c["updates"],
                    decisions_per_s=steps / self.venv.steps_per_decision / elapsed if elapsed > 0 else None)

    def _log(self, extras: dict, reward: torch.Tensor, losses: list, eps: float, collect: float, learn: float) -> dict:
        c = self.counters
        row = dict(iteration=c["iteration"], env_steps=c["env_steps"], decisions=c["decisions"],
                   task_success=_mean(self.episodes), reward=float(reward.mean()), epsilon=eps,
                   loss=_mean([x["loss"] for x in losses]), collect_s=collect, learn_s=learn)
        if self.writer is not None:
            w, step = self.writer, c["env_steps"]
            if row["task_success"] is not None:
                w.add_scalar("O3F/task_success", row["task_success"], step)  # the tag plot.py reads, as O3F's
            w.add_scalar("VPG/reward", row["reward"], step)
            w.add_scalar("VPG/epsilon", eps, step)
            if row["loss"] is not None:
                w.add_scalar("VPG/loss", row["loss"], step)
            w.add_scalar("Perf/decisions_per_s", self.venv.num_envs / max(collect + learn, 1e-9), step)
            for k, v in extras["log"].items():
                w.add_scalar(f"Episode{k}" if k.startswith("/episode") else f"VPG{k}", float(v), step)
        return row


class VPGAgent:
    """The greedy VPG policy for eval.py's `run_episodes` (on a PrimitiveVecEnv)."""

    def __init__(self, learner: VPGLearner):
        self.learner = learner

    @classmethod
    def load(cls, path: str | Path, venv, cfg: dict, env_id: str) -> "VPGAgent":
        learner = VPGLearner(venv, cfg, venv.device)
        state = load_checkpoint(path, venv.device)
        _check_vpg(state, Path(path))
        check_signature(path, state["signature"], signature(env_id, venv, cfg))
        learner.q.load_state_dict(state["q"])
        learner.q.eval()
        return cls(learner)

    def begin(self, venv):
        """New episodes in every env; their observations."""
        return venv.reset()

    def step(self, venv, obs):
        """One greedy decision in every env: (observations, extras)."""
        obs, _, _, extras = venv.step(self.learner.act(obs["heightmap"]))
        return obs, extras


def _check_vpg(state: dict, path: Path) -> None:
    if state.get("kind") != "vpg":
        raise ValueError(f"checkpoint {str(path)!r} is not a VPG checkpoint (agent=vpg)")
