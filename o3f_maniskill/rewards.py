"""The paper's rewards for both policies (weights in configs/o3f/default.yaml, sections named there).

Executor (paper IV-D), per executor step:
    r = w_s r_success + w_t r_time + w_h r_handnear + w_o r_objnear
    r_success = +1 option done, -1 option failed, 0 otherwise; r_time = -1;
    r_handnear = d_{t-1} - d_t (gripper to option object); r_objnear = d^o_{t-1} - d^o_t (object to goal).
Planner (paper IV-C), per planner decision:
    r = w_s r_success + w_t r_time + w_k r_task
    r_success = +1 task success, -1 failure or decision limit, at the terminal decision; r_time = -1;
    r_task = the task's progress term (grasping: the target is grasped).
"""

from __future__ import annotations

import torch

from o3f_maniskill.options import gather_slot


def distances(obs: dict, object_index: torch.Tensor, goal: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(gripper-object, object-goal) distances, (B,) each."""
    centre = gather_slot(obs["object_centers"], object_index)
    return (torch.linalg.vector_norm(obs["tcp_pos"] - centre, dim=-1),
            torch.linalg.vector_norm(centre - goal, dim=-1))


def executor_reward(w: dict, prev_dist: tuple, dist: tuple, done: torch.Tensor, failed: torch.Tensor) -> torch.Tensor:
    """Paper IV-D. prev_dist / dist: (hand, obj) distances before and after the step."""
    (hand0, obj0), (hand1, obj1) = prev_dist, dist
    r_success = done.float() - failed.float()
    return (w["success"] * r_success - w["time"] + w["handnear"] * (hand0 - hand1)
            + w["objnear"] * (obj0 - obj1))


def executor_reward_authors(w: dict, prev_dist: tuple, dist: tuple, done: torch.Tensor, failed: torch.Tensor,
                            first_grasp: torch.Tensor) -> torch.Tensor:
    """The authors' released code (docs/sources.md, "Executor"): 100 x (decrease of hand-object
    plus object-goal distance), +10 on the first grasp, +100 success, -20 per violation, clipped."""
    (hand0, obj0), (hand1, obj1) = prev_dist, dist
    r = w["progress"] * ((hand0 - hand1) + (obj0 - obj1)) + w["first_grasp"] * first_grasp.float()
    r = r + w["success"] * done.float() + w["violation"] * failed.float()
    return r.clamp(-w["clip"], w["clip"])


def planner_reward(w: dict, success: torch.Tensor, failed: torch.Tensor, out_of_decisions: torch.Tensor,
                   task_progress: torch.Tensor) -> torch.Tensor:
    """Paper IV-C, one value per planner decision (its option's end)."""
    r_success = success.float() - (failed | (out_of_decisions & ~success)).float()
    return w["success"] * r_success - w["time"] + w["task"] * task_progress


def decision_reward(w: dict, outcome) -> torch.Tensor:
    """The planner's reward for each env's decision whose option just ended (an Outcome)."""
    return planner_reward(w, outcome.success, outcome.failure, outcome.decision_limit, outcome.option_progress)
