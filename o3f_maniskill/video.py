"""Videos of O3F episodes with the options drawn in (the paper's Fig. 6): ManiSkill's RecordEpisode
from the human render camera, each frame marked with the current option's goal (a star), the
selected object's outline and a caption (episode, option, level, outcome).

The recorder sits right on the ManiSkill env (`make_vec_env(..., wrap=partial(option_recorder, ...))`),
so it runs inside each CPU worker or on the one GPU env. eval.py tells it each step what to draw
through `BatchedEnv.set_wrapper_attr("overlay", ...)`: one dict per env with `goal` (xyz),
`object_index`, `caption` and `name` (the video's file stem; None: an episode not to keep).

- One env (CPU workers): one mp4 per episode, `<name>_<outcome>.mp4`, written when it resets.
- Several envs (GPU): one grid video; an env whose episode ended keeps showing its last frame with
  the outcome until `finish_grid` writes `<name>.mp4`.
"""

from __future__ import annotations

from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np
import torch

from mani_skill.utils import common
from mani_skill.utils.geometry.rotation_conversions import quaternion_to_matrix
from mani_skill.utils.visualization.misc import tile_images
from mani_skill.utils.wrappers.record import RecordEpisode

if TYPE_CHECKING:
    from o3f_maniskill.evaluation import Run

MARKER_COLOR = (255, 0, 255)  # RGB magenta: nothing in the scene has it, so the star stays findable
HIGHLIGHT_COLOR = (255, 200, 0)  # RGB amber outline of the option's object
CAMERA = "render_camera"  # the tasks' human render camera (tasks/table.py)
_CORNERS = torch.tensor([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=torch.float32)


def project(points: torch.Tensor, intrinsic: torch.Tensor, extrinsic: torch.Tensor) -> torch.Tensor:
    """(B, P, 3) world points -> (B, P, 3) pixel u, v and depth, with OpenCV camera matrices
    (B, 3, 3) and world-to-camera (B, 3, 4)."""
    cam = points @ extrinsic[:, :, :3].transpose(1, 2) + extrinsic[:, None, :, 3]
    uvw = cam @ intrinsic.transpose(1, 2)
    return torch.cat([uvw[..., :2] / uvw[..., 2:].clamp(min=1e-6), cam[..., 2:]], dim=-1)


def outcome_of(info: dict | None, i: int) -> str:
    """How env i's episode ended, from the last step's info: success, a failure, or else a limit
    (the option planner's decisions, or the episode's steps), reported as "decision limit"."""
    if info is None:
        return "decision limit"
    flag = lambda k: bool(common.to_numpy(info[k]).reshape(-1)[i]) if k in info else False  # noqa: E731
    if flag("success"):
        return "success"
    if flag("fail_dropped"):
        return "failed: dropped"
    if flag("fail_table_collision"):
        return "failed: collision"
    return "decision limit"


class OptionRecorder(RecordEpisode):
    """RecordEpisode (videos only) that draws each env's `overlay` into its frames."""

    def __init__(self, env, output_dir: str, fps: int = 30):
        num_envs = env.unwrapped.num_envs
        # several envs: RecordEpisode tiles them into one grid and needs a chunk length; we flush ourselves
        super().__init__(env, output_dir, save_trajectory=False, save_video=True, save_on_reset=False,
                         max_steps_per_video=None if num_envs == 1 else 10**9, video_fps=fps)
        self.overlay: list[dict | None] = [None] * num_envs
        self.saved: list[str] = []  # file names written, in order
        self._last_raw: np.ndarray | None = None
        self._last_info: dict | None = None
        self._frozen: dict[int, np.ndarray] = {}  # grid mode: env -> its finished episode's last frame

    # ------------------------------------------------------------------ drawing
    def capture_image(self, infos=None):
        raw = common.to_numpy(self.env.render())
        raw = raw[None] if raw.ndim == 3 else raw
        self._last_raw = raw
        frames = self._draw(raw.copy(), range(len(raw)), [ov and ov.get("caption") for ov in self.overlay])
        for i, frozen in self._frozen.items():
            frames[i] = frozen
        return frames[0] if len(frames) == 1 else tile_images(list(frames), nrows=self.video_nrows)

    def _draw(self, frames: np.ndarray, envs, captions: list) -> np.ndarray:
        """Outline of the option's object, star on its goal, caption bar (in place): frames[j] is env
        envs[j]'s, drawn if it has an overlay."""
        u = self.base_env
        cam = u._human_render_cameras[CAMERA].camera
        params = dict(intrinsic=cam.get_intrinsic_matrix().float().cpu(), extrinsic=cam.get_extrinsic_matrix().float().cpu())
        centers, quats = (t.float().cpu() for t in u.object_poses())
        half = u.object_half_sizes.float().cpu()
        h = frames.shape[1]
        thick = max(2, h // 128)
        for j, i in enumerate(envs):
            ov = self.overlay[i]
            if ov is None:
                continue
            img = frames[j]
            if ov.get("goal") is None:  # no option (a flat policy): the caption alone
                if captions[j]:
                    _caption(img, captions[j])
                continue
            k = int(ov["object_index"])
            corners = centers[i, k] + (_CORNERS * half[k]) @ quaternion_to_matrix(quats[i, k]).T
            uv = project(corners[None], params["intrinsic"][i:i + 1], params["extrinsic"][i:i + 1])[0, :, :2]
            hull = cv2.convexHull(uv.round().int().numpy().astype(np.int32))
            cv2.polylines(img, [hull], True, HIGHLIGHT_COLOR, thick, cv2.LINE_AA)
            goal = project(torch.as_tensor(ov["goal"], dtype=torch.float32).view(1, 1, 3),
                           params["intrinsic"][i:i + 1], params["extrinsic"][i:i + 1])[0, 0]
            if goal[2] > 0:
                cv2.drawMarker(img, (int(goal[0]), int(goal[1])), MARKER_COLOR, cv2.MARKER_STAR,
                               markerSize=max(12, h // 12), thickness=thick, line_type=cv2.LINE_AA)
            if captions[j]:
                _caption(img, captions[j])
        return frames

    # ------------------------------------------------------------------ episodes
    def step(self, action):
        out = super().step(action)
        self._last_info = out[4]
        return out

    def reset(self, *args, seed=None, options=None, **kwargs):
        idx = None if options is None or "env_idx" not in options else common.to_numpy(options["env_idx"]).tolist()
        if self._last_raw is not None and len(self.render_images) > 0:
            for i in range(self.num_envs) if idx is None else idx:
                self._episode_over(i)
            if idx is None and self.num_envs > 1:  # a full reset starts a new grid (eval: a new suite)
                self._frozen = {}
                self.flush_video(save=False)
        self._last_info = None
        return super().reset(*args, seed=seed, options=options, **kwargs)

    def _episode_over(self, i: int) -> None:
        ov = self.overlay[i]
        if ov is None or ov.get("name") is None or i in self._frozen:
            if self.num_envs == 1:
                self.flush_video(save=False)  # an episode nobody asked to keep
            return
        outcome = outcome_of(self._last_info, i)
        last = self._draw(self._last_raw[i:i + 1].copy(), [i], [f"{ov.get('caption', '')} | {outcome}"])[0]
        if self.num_envs == 1:
            self.render_images[-1] = last
            name = f"{ov['name']}_{outcome.replace('failed: ', 'fail_').replace(' ', '_')}"
            self.flush_video(name=name)
            self.saved.append(name + ".mp4")
        else:
            self._frozen[i] = last

    def finish_grid(self, name: str) -> str | None:
        """Grid mode: write the frames so far as `<name>.mp4` and start a new grid."""
        self._frozen = {}
        if len(self.render_images) <= 1:
            self.flush_video(save=False)
            return None
        self.flush_video(name=name)
        self.saved.append(name + ".mp4")
        return name + ".mp4"


def _caption(img: np.ndarray, text: str) -> None:
    """A dark bar with white text along the top of the frame (in place)."""
    h, w = img.shape[:2]
    scale = max(0.3, h / 900)
    (_, th), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
    bar = th + max(6, h // 64)
    img[:bar] = (img[:bar] * 0.35).astype(img.dtype)
    cv2.putText(img, text, (4, bar - max(3, h // 128)), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 1, cv2.LINE_AA)


def option_recorder(env, output_dir: str, fps: int = 30) -> OptionRecorder:
    """`make_vec_env(..., wrap=functools.partial(option_recorder, output_dir=...))`."""
    return OptionRecorder(env, output_dir, fps)


def record_videos(cfg: dict, run: Run, video_dir: Path, backend: str, device: str, num_envs: int) -> list[dict]:
    """The first `eval.video_episodes` test episodes of each video suite, rendered with the options
    drawn in: one mp4 per episode on CPU workers, a grid of envs per suite on the GPU."""
    from o3f_maniskill.batched_env import make_vec_env
    from o3f_maniskill.evaluation import build_test_set, env_kwargs, make_agent, make_venv, run_episodes, sampling_seed

    env_cfg, ev = cfg["env"], cfg["eval"]
    suites = ev.get("video_suites") or list(env_cfg.get("table_columns", [])) or list(env_cfg["test_suites"])
    per_suite = int(ev["video_episodes"])
    episodes = build_test_set(env_cfg, cfg["seed"], per_suite, per_suite, suites)
    n = per_suite if backend == "gpu" else min(per_suite, num_envs)
    width, height = ev["video_size"]
    wrap = partial(option_recorder, output_dir=str(video_dir), fps=int(ev["video_fps"]))
    kwargs = env_kwargs(env_cfg, run, run.o3f["rewards"]["executor"]["variant"] == "authors")
    env = make_vec_env(env_cfg["env_id"], n, backend=backend, device=device, wrap=wrap, render_mode="rgb_array",
                       render_backend="gpu",  # Vulkan: the GPU's, or Mesa's lavapipe on CPU machines
                       human_render_camera_configs=dict(width=int(width), height=int(height)), **kwargs)
    videos = []
    try:
        venv = make_venv(run, env, cfg["seed"])
        agent = make_agent(run, venv, ev, env_cfg["env_id"])
        for suite in suites:
            with sampling_seed(cfg["seed"]):  # sampled options or actions: a suite's videos whatever ran before
                records = run_episodes(venv, agent, [e for e in episodes if e.suite == suite], before_step=_overlay)
            env.set_wrapper_attr("overlay", [None] * n)  # what runs until the next suite is not kept
            if backend == "gpu":
                name = env._env.env.finish_grid(f"{suite}_grid")
                videos.append(dict(suite=suite, file=name, episodes=records))
            else:
                for r in records:
                    stem = f"{suite}_ep{r['index']:03d}"
                    files = sorted(p.name for p in video_dir.glob(f"{stem}_*.mp4"))
                    videos.append(dict(suite=suite, file=files[-1] if files else None, episodes=[r]))
    finally:
        env.close()
    return videos


def _overlay(venv, running: list) -> None:
    """Each env's caption (scene, episode, how far it got) and, in O3F, its option's object and goal."""
    option = venv.current_options()  # None: an MDP without options (flat PPO, VPG): caption only
    n = venv.num_envs
    goal = option.goal.cpu().tolist() if option is not None else [None] * n
    obj = option.object_index.cpu().tolist() if option is not None else [None] * n
    unit, count, limit = venv.episode_progress()
    count = count.cpu().tolist()
    overlays = []
    for i, e in enumerate(running):
        if e is None:
            overlays.append(dict(goal=goal[i], object_index=obj[i], caption=None, name=None))
            continue
        scene = e.suite if e.suite == e.level else f"{e.suite} ({e.level})"
        where = f"{unit} {count[i]}/{limit}" if limit else f"{unit} {count[i]}"
        caption = f"{scene} ep {e.index} | {where}"
        overlays.append(dict(goal=goal[i], object_index=obj[i], caption=caption, name=f"{e.suite}_ep{e.index:03d}"))
    venv.env.set_wrapper_attr("overlay", overlays)
