"""ExecutorVecEnv: the option executor's MDP (paper IV-D) as an rsl-rl VecEnv over a BatchedEnv.

Each env runs one option at a time (which object, where to). The env never asks a policy for
options: `step` reports which envs' options ended (`option_over` and `extras["outcome"]`), and the
caller hands those envs their next options with `set_options(mask, options)` before stepping
again. `restart(options)` begins options in every env (the first ones, or after switching the
proposer); `reset()` starts new episodes everywhere. Proposers (agents/proposers.py) read
`scene()` (the task's scene state) and return `Option`s.

Per step: executor rewards (rewards.py), `dones` = option ends, `time_outs` where the option was
cut off by something the executor did not cause (T_max, the episode's step limit, the task
succeeding mid-option) so PPO bootstraps them. Episodes end where the task says so, or after
`options_per_episode` options (the sampler's chain in executor training, the planner's decision
limit); the latter reset here and count as a decision limit.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict

from rsl_rl.env import VecEnv

from o3f_maniskill.batched_env import BatchedEnv, _expand, check_actions
from o3f_maniskill.config import load_o3f_config
from o3f_maniskill.free_goals import FreeGoals
from o3f_maniskill.options import Option, OptionSpace, others_displaced, terminated
from o3f_maniskill.outcome import Outcome
from o3f_maniskill.rewards import distances, executor_reward, executor_reward_authors
from o3f_maniskill.states import StateBuilder


@dataclass
class _OptionState:
    option: Option
    start_centers: torch.Tensor  # (B, N, 3) object centres when the option began
    prev_dist: tuple  # (hand, obj) distances after the last step
    first_grasp_done: torch.Tensor  # (B,) bool, for the authors' reward
    start_progress: torch.Tensor  # (B,) the task's progress when the option began


class ExecutorVecEnv(VecEnv):
    """See the module docstring. `deploy=True`: the deployment tolerances (eval.py). `teacher_state`:
    the executor observations carry the privileged "teacher" group (states.TEACHER) that the scripted
    executor reads; False where nothing reads it (a learned executor alone), which saves its cost."""

    def __init__(self, env: BatchedEnv, o3f_cfg: dict | None = None, seed: int = 0, deploy: bool = False,
                 teacher_state: bool = True):
        self.env = env
        # presets: 2 cm voxels on CPU workers (affordable there), the paper's 1 cm on the GPU
        self.cfg = o3f_cfg or load_o3f_config("cpu" if env.backend == "cpu" else "default")
        task = env.task_cfg
        if task.get("finger_clearance") is not None:  # the robot's own fingers (the Fetch's), for the sampler and the teacher group
            clearance = task["finger_clearance"]
            if not isinstance(clearance, (list, tuple)) or len(clearance) != 2 or min(clearance) <= 0:
                raise ValueError(f"{env.env_id}: finger_clearance={clearance!r}: two positive lengths [x, y] (m)")
            self.cfg = dict(self.cfg, sampler=dict(self.cfg["sampler"], finger_clearance=list(clearance)))
        self.num_envs, self.num_actions, self.device = env.num_envs, env.action_dim, env.device
        self.max_episode_length = int(task["option_steps"])  # T_max (paper VI-A)
        self.max_options = int(task["max_options"])  # planner decisions per episode (paper VI-A)
        self.options_per_episode = self.max_options  # set by restart(): the proposer's own limit
        self.episode_length_buf = torch.zeros(self.num_envs, dtype=torch.long, device=self.device)
        self.options_in_episode = torch.zeros(self.num_envs, dtype=torch.long, device=self.device)
        self.episode_steps = torch.zeros(self.num_envs, dtype=torch.long, device=self.device)
        opt = self.cfg["options"]
        self._option_ends(deploy)
        self.option_space = OptionSpace.above_table(task["table_center"], task["table_size"],
                                                    self.cfg["oet"]["height"], opt["workspace_margin"],
                                                    device=self.device,
                                                    free_goals=FreeGoals.from_config(opt.get("free_goals")),
                                                    rest_goals=opt.get("rest_goals", False))  # older configs: the paper's
        self.states = StateBuilder.from_config(self.cfg, task, env.joint_limits, env.link_names, self.device)
        self.reward_cfg = self.cfg["rewards"]
        # r_task (paper IV-C) is the task's progress at the option's end (grasping: the target is
        # grasped) or, for tasks that say `task_reward: change`, its change over the option (collecting)
        if task.get("task_reward", "level") not in ("level", "change"):
            raise ValueError(f"{env.env_id}: task_reward={task['task_reward']!r}; allowed: level, change")
        self.progress_change = task.get("task_reward", "level") == "change"
        self.seed = seed
        self._forget_options()
        self._scene = self._with_last_option(env.reset(seed=seed))
        self._state: _OptionState | None = None
        self._obs: TensorDict | None = None
        self._pending = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)
        self.set_teacher_state(teacher_state)

    # ------------------------------------------------------------------ what callers read
    def scene(self) -> dict:
        """The task's scene state now (post-reset where an episode just ended), with the episode's last
        ended option (`last_option_object`: its slot, -1 before the first ends; `last_option_reached`):
        what proposers read."""
        return self._scene

    def planner_observations(self) -> TensorDict:
        """The planner's observations of the current scene (OET with the task's marks, joints, task)."""
        return self.states.planner_obs(self._scene)

    def oet_column_units(self) -> torch.Tensor:
        """(X, Y, 2): the centre of each OET voxel column in the option's unit box (OptionSpace.from_unit's
        select x, y): where a planner's select head (agents/select_head.py) points when it picks that column."""
        grid, space = self.states.grid, self.option_space
        x, y, _ = grid.shape
        lower, span = space.lower[:2].cpu(), (space.upper - space.lower)[:2].cpu()
        cx = grid.lower[0] + (torch.arange(x, dtype=torch.float32) + 0.5) * grid.voxel_size
        cy = grid.lower[1] + (torch.arange(y, dtype=torch.float32) + 0.5) * grid.voxel_size
        u, v = torch.meshgrid((cx - lower[0]) / span[0], (cy - lower[1]) / span[1], indexing="ij")
        return torch.stack([u, v], dim=-1)

    def set_teacher_state(self, on: bool) -> None:
        """From now on the executor observations carry the teacher group (True) or not; the current
        ones are rebuilt to match (every env's group set stays the same)."""
        if not isinstance(on, bool):
            raise ValueError(f"ExecutorVecEnv: teacher_state={on!r}; allowed: True, False")
        self.states.teacher_state = on
        if self._state is not None:
            self._obs = self.states.executor_obs(self._scene, self._state.option)

    @property
    def teacher_state(self) -> bool:
        """Whether the executor observations carry the teacher group (set_teacher_state)."""
        return self.states.teacher_state

    def current_options(self) -> Option | None:
        """Every env's current option (None before the first `restart`)."""
        return self._state.option if self._state is not None else None

    def episode_progress(self) -> tuple[str, torch.Tensor, int]:
        """(unit, (B,) count in the running episode, its limit): the option each env is on."""
        return "option", self.options_in_episode, self.options_per_episode

    def get_observations(self) -> TensorDict:
        """The executor's observations for the current options."""
        self._require_options()
        return self._obs

    def _require_options(self) -> None:
        if self._state is None:
            raise RuntimeError("the envs have no options yet: call restart(options) first")

    # ------------------------------------------------------------------ options in
    def reset(self) -> dict:
        """New episodes in every env (seeded as at construction, or as planned on the BatchedEnv);
        returns the scene. Options must then be given with `restart(options)`."""
        self._forget_options()
        self._scene = self._with_last_option(self.env.reset(seed=self.seed))
        self.episode_steps = torch.zeros_like(self.episode_steps)
        self._state = self._obs = None
        return self._scene

    def train_on(self, reset_options: dict, deploy_tolerances: bool) -> bool:
        """From the next reset on, episodes start with these gym reset options (e.g. {"level":
        "easy"}; {}: the task's configured scenes), and from the next step on options end at the
        deployment tolerances (True) or the training ones: a training stage's scenes and option
        ends (agents/o3f_runner.py). Running episodes keep their scenes until they end (reset()
        ends them); returns whether the reset options changed."""
        if not isinstance(deploy_tolerances, bool):
            raise ValueError(f"train_on: deploy_tolerances={deploy_tolerances!r}; allowed: True, False")
        changed = self.env.reset_options != reset_options
        self.env.set_reset_options(reset_options)
        self._option_ends(deploy_tolerances)
        return changed

    def _forget_options(self, mask: torch.Tensor | None = None) -> None:
        """No last option in the envs of `mask` (all: None): their episodes begin."""
        if mask is None:
            self._last_object = torch.full((self.num_envs,), -1, dtype=torch.long, device=self.device)
            self._last_reached = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)
            return
        self._last_object = torch.where(mask, -1, self._last_object)
        self._last_reached = self._last_reached & ~mask

    def _remember_options(self, over: torch.Tensor, option: Option, reached: torch.Tensor) -> None:
        """The options of the envs in `over` ended (reached or not): each env's last option now."""
        self._last_object = torch.where(over, option.object_index, self._last_object)
        self._last_reached = torch.where(over, reached, self._last_reached)

    def _with_last_option(self, scene: dict) -> dict:
        """`scene` with each env's last ended option in its episode (scene())."""
        return dict(scene, last_option_object=self._last_object, last_option_reached=self._last_reached)

    def _option_ends(self, deploy: bool) -> None:
        """The goal tolerance and the others' displacement limit options end at (options.py)."""
        opt = self.cfg["options"]
        self.tolerance = opt["tolerance_deploy" if deploy else "tolerance_train"]
        self.displaced = opt["displaced_deploy" if deploy else "displaced_train"]
        self.rest_speed = opt["rest_speed"]

    def restart(self, options: Option, options_per_episode: int | None = None) -> TensorDict:
        """Every env begins `options` now as its episode's first option (episodes keep running);
        `options_per_episode`: the limit after which episodes end (default: the task's max_options)."""
        self.options_per_episode = int(options_per_episode or self.max_options)
        everyone = torch.ones(self.num_envs, dtype=torch.bool, device=self.device)
        # out of place throughout: the runner steps under torch.inference_mode, users may not
        self.options_in_episode = torch.zeros_like(self.options_in_episode)
        self._forget_options()  # as the count: the proposer was told every episode begins (its own last option next)
        self._scene = self._with_last_option(self._scene)
        self._state = None
        return self.set_options(everyone, options)

    def set_options(self, mask: torch.Tensor, options: Option) -> TensorDict:
        """The envs in `mask` begin `options` (their rows; the others keep theirs); returns the
        executor observations."""
        if mask.shape != (self.num_envs,) or mask.dtype != torch.bool:
            raise ValueError(f"set_options: mask must be a ({self.num_envs},) bool tensor, got "
                             f"{tuple(mask.shape)} {mask.dtype}")
        if options.goal.shape != (self.num_envs, 3):
            raise ValueError(f"set_options: options for all {self.num_envs} envs (goal (B, 3)), got goal "
                             f"{tuple(options.goal.shape)}")
        if self._state is None and not mask.all():
            raise RuntimeError("set_options before restart: the first options go to every env, with restart(options)")
        scene = self._scene
        if self._state is not None and not mask.all():
            options = options.where(mask, self._state.option)
        self._state = self._begin(scene, options, mask, self._state)
        self.options_in_episode = self.options_in_episode + mask.long()
        self._pending = self._pending & ~mask
        self._obs = self._observe_rows(mask)  # only the new options' rows: their OETs mark other objects and goals
        return self._obs

    def _observe_rows(self, rows_mask: torch.Tensor) -> TensorDict:
        """The executor observations with the rows in `rows_mask` rebuilt for the current scene and
        options (all of them where there is nothing to keep)."""
        if self._obs is None or rows_mask.all():
            return self.states.executor_obs(self._scene, self._state.option)
        if not rows_mask.any():
            return self._obs
        rows = rows_mask.nonzero().flatten()
        fresh = self.states.executor_obs({k: v[rows] for k, v in self._scene.items()}, self._state.option.rows(rows))
        return TensorDict({k: v.index_put((rows,), fresh[k]) for k, v in self._obs.items()},
                          batch_size=self._obs.batch_size)

    def _begin(self, obs: dict, option: Option, mask: torch.Tensor, state: _OptionState | None) -> _OptionState:
        dist = distances(obs, option.object_index, option.goal)
        fresh = _OptionState(option, obs["object_centers"].clone(), dist, torch.zeros_like(mask),
                             obs["task_progress"].float())
        self.episode_length_buf = torch.where(mask, 0, self.episode_length_buf)
        if state is None:
            return fresh
        return _OptionState(option, torch.where(_expand(mask, fresh.start_centers), fresh.start_centers,
                                                state.start_centers),
                            tuple(torch.where(mask, f, s) for f, s in zip(dist, state.prev_dist)),
                            torch.where(mask, False, state.first_grasp_done),
                            torch.where(mask, fresh.start_progress, state.start_progress))

    # ------------------------------------------------------------------ the step
    def step(self, actions: torch.Tensor):
        """-> (executor obs, rewards, option_over, extras{"outcome", "time_outs", "log"}). Envs in
        option_over need `set_options` before the next step, which also fills their obs rows (until
        then those rows are the previous step's: nothing is computed for an option that is over)."""
        check_actions(actions, self.num_envs, self.num_actions)
        self._require_options()
        if self._pending.any():
            raise RuntimeError(f"envs {self._pending.nonzero().flatten().tolist()} ended their options: give them "
                               "new ones with set_options(mask, options) before stepping")
        scene, _, term, trunc, info, final = self.env.step(actions.clamp(-1, 1))
        st = self._state
        self.episode_length_buf = self.episode_length_buf + 1
        self.episode_steps = self.episode_steps + 1
        dist = distances(final, st.option.object_index, st.option.goal)
        success, fail = info["success"].bool(), info["fail"].bool()  # uint8 from the CPU workers' pipes
        # beta: the object at its goal; for the task's own move (the planner chose the target), the
        # task's success itself: being near the lift goal without the task counting it is not done
        reached = torch.where(st.option.is_task, success,
                              terminated(final, st.option, self.tolerance, self.rest_speed, goal_distance=dist[1]))
        failed = (fail | others_displaced(final, st.start_centers, st.option, self.displaced)) & ~reached
        open_ = ~(reached | failed)  # neither reached nor failed
        out_of_time = (self.episode_length_buf >= self.max_episode_length) & open_
        task_over = term | trunc
        reward = self._reward(final, st, dist, reached, failed)
        cut = out_of_time | task_over
        option_over = ~open_ | cut
        # Cut-offs the executor did not cause are bootstrapped: T_max, the episode's step limit, and
        # the task ending in success mid-option (the grasp task ends once its target is lifted).
        time_outs = cut & open_
        # Most steps end no option (and so no episode: an episode ends only with its option): one host
        # read decides, and such a step skips the episode bookkeeping, whose flags are all False then.
        any_over = bool(option_over.any())
        no = torch.zeros_like(term)
        if any_over:
            # the option limit (a chain of sampled options, the planner's decisions) ends episodes here
            limit = option_over & (self.options_in_episode >= self.options_per_episode) & ~task_over
            if limit.any():
                scene = self.env.reset(mask=limit)
            episode_over = task_over | limit
            ends = dict(episode_over=episode_over, success=success & task_over, failure=fail & task_over,
                        fail_dropped=info.get("fail_dropped", no).bool() & task_over,
                        fail_table_collision=info.get("fail_table_collision", no).bool() & task_over,
                        decision_limit=limit | (trunc & ~term))
        else:
            ends = dict(episode_over=no, success=no, failure=no, fail_dropped=no, fail_table_collision=no,
                        decision_limit=no)
        progress = final["task_progress"].float()
        outcome = Outcome(
            option_over=option_over, option_reached=reached, option_failed=failed, option_out_of_time=out_of_time,
            option_length=self.episode_length_buf.clone(),
            option_progress=progress - st.start_progress if self.progress_change else progress,
            episode_length=self.episode_steps.clone(), episode_options=self.options_in_episode.clone(), **ends)
        if any_over:
            self.options_in_episode = torch.where(ends["episode_over"], 0, self.options_in_episode)
            self.episode_steps = torch.where(ends["episode_over"], 0, self.episode_steps)
            self._remember_options(option_over, st.option, reached)
            self._forget_options(ends["episode_over"])
        scene = self._with_last_option(scene)
        st.prev_dist = dist
        self._scene, self._pending = scene, option_over
        # the others' rows come with their next options
        self._obs = self._observe_rows(~option_over) if any_over else self.states.executor_obs(scene, st.option)

        extras = {"time_outs": time_outs, "log": outcome.log(), "outcome": outcome}
        return self._obs, reward, option_over, extras

    def _reward(self, final: dict, st: _OptionState, dist: tuple, reached, failed) -> torch.Tensor:
        if self.reward_cfg["executor"]["variant"] != "authors":
            return executor_reward(self.reward_cfg["executor"], st.prev_dist, dist, reached, failed)
        if "object_grasped" not in final:
            raise ValueError("rewards.executor.variant=authors needs per-object grasp flags: "
                             "make the env with report_object_grasps=True")
        rows = torch.arange(self.num_envs, device=self.device)
        grasp_now = final["object_grasped"][rows, st.option.object_index].bool()
        first = grasp_now & ~st.first_grasp_done
        st.first_grasp_done = st.first_grasp_done | grasp_now
        return executor_reward_authors(self.reward_cfg["executor_authors"], st.prev_dist, dist, reached, failed, first)
