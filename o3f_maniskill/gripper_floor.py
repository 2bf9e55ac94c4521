"""The gripper floor (ours, a safety limit; not the paper's): under `pd_ee_delta_pos` the arm is never
commanded to move its gripper down so far that the lowest point of the gripper's links (the task's
`gripper_links`, bounded by their collision boxes) would go under `gripper_floor` metres above the
table top (env.task.gripper_floor; null: off, the default).

Why: a Panda's finger boxes reach the table top, and press it with more than the collision threshold
(20 N), when its tcp is ~1 cm above it (driven straight down: tests/test_gripper_floor.py), and a
tilted hand (pd_ee_delta_pos holds the orientation it has, not a top-down one) brings a finger or the
wrist lower still: in every hard-scene table collision traced the hand was tilted 35-66 deg
(docs/results.md, "The hand tilts", where the held orientation is the fix measured; this floor is
built and tested, with no test-set figure yet). Real arms have workspace limits
for the same reason. The floor reads only the robot's own link poses (proprioception) and the table
top's height (z = 0); no object state.

ManiSkill's normalised arm action a in [-1, 1] becomes the delta (clip_and_scale_action)

    d = low + (a + 1) / 2 * (high - low)              (the Panda: low, high = -0.1, 0.1 m)

and the controller moves the tcp's target by d with the hand's orientation kept (frame
`root_translation`: the robot's root is upright, so its z axis is the world's), so every gripper link
moves by d too. A box (centre c, rotation R, half sizes h) reaches down to

    lowest = c_z - sum_k |R[2, k]| h_k

and keeping the lowest of the gripper's boxes at or above the floor F after the move (with
env.task.hold_orientation the hand also turns, at most 0.1 rad a step, back towards its reset
orientation, which this bound does not count: turning back towards level raises the links, which hang
above the tcp):

    d_z >= F - lowest   <=>   a_z >= 2 (F - lowest - low) / (high - low) - 1

so a_z <- clamp(max(a_z, bound), -1, 1): only z changes, only where the bound binds; a gripper already
under F is commanded back up towards it (at most `high` a step). With the target at the floor the PD
controller settles on it without overshoot (the test drives it down at full speed).
"""

from __future__ import annotations

import torch
from mani_skill.utils.geometry.rotation_conversions import quaternion_to_matrix

MODE = "pd_ee_delta_pos"  # the one control mode whose action is a plain move of the gripper
MAX_FLOOR = 0.2  # m: above this the floor would keep the gripper off every object on the table


def check_gripper_floor(floor, links, control_mode: str, link_names: list[str] | None, env_id: str,
                        robot: str) -> float | None:
    """env.task.gripper_floor / gripper_links checked: null, or a height in [0, MAX_FLOOR] m on the Panda with
    control_mode pd_ee_delta_pos and a non-empty list of its links (`link_names`: its box links; None: not
    known yet). Not the Fetch: its pd_ee_delta_pos action also moves the torso, which carries the arm."""
    if floor is None:
        return None
    if isinstance(floor, bool) or not isinstance(floor, (int, float)) or not 0.0 <= floor <= MAX_FLOOR:
        raise ValueError(f"{env_id}: gripper_floor={floor!r}; allowed: null (off) or a height in metres above the "
                         f"table top, 0 to {MAX_FLOOR}")
    if robot != "panda":
        raise ValueError(f"{env_id}: gripper_floor={floor} is for the Panda (robot_uids=panda), whose arm alone moves "
                         f"the gripper; got robot_uids={robot}")
    if control_mode != MODE:
        raise ValueError(f"{env_id}: gripper_floor={floor} needs control_mode={MODE} (its action is the gripper's "
                         f"move); got control_mode={control_mode}")
    if not isinstance(links, (list, tuple)) or not links:
        raise ValueError(f"{env_id}: gripper_floor={floor} needs gripper_links, the links it keeps off the table "
                         f"(the Panda's: [panda_link7, panda_hand, panda_leftfinger, panda_rightfinger]); got {links!r}")
    unknown = sorted(set(links) - set(link_names)) if link_names is not None else []
    if unknown:
        raise ValueError(f"{env_id}: gripper_links names {unknown}, not links with collision geometry; allowed: {link_names}")
    return float(floor)


def lowest_point(centers: torch.Tensor, quats: torch.Tensor, halves: torch.Tensor) -> torch.Tensor:
    """(B,) the lowest z of the oriented boxes (B, L, 3 / 4 / 3: centres, wxyz quats, half sizes): the
    minimum over L of c_z - sum_k |R[2, k]| h_k."""
    reach = (quaternion_to_matrix(quats)[..., 2, :].abs() * halves).sum(dim=-1)
    return (centers[..., 2] - reach).amin(dim=-1)


def floor_z_action(a_z: torch.Tensor, lowest: torch.Tensor, floor: float, low: float, high: float) -> torch.Tensor:
    """(B,) the normalised z actions with the floor applied (the module docstring): a_z, lowest (B,) [m, world
    z, the table top at 0]; low < high: the controller's z delta at a = -1 and +1 [m]."""
    bound = 2.0 * (floor - lowest - low) / (high - low) - 1.0
    return torch.maximum(a_z, bound).clamp(-1.0, 1.0)


def arm_z_bounds(controller) -> tuple[int, float, float]:
    """(index of the arm's z action in the whole action, low, high) of a ManiSkill CombinedController whose
    "arm" is a normalised pd_ee_delta_pos controller (or pd_ee_delta_pose: its xyz come first, scaled the same
    way) in the root_translation frame; else a ValueError."""
    from mani_skill.agents.controllers.pd_ee_pose import PDEEPosControllerConfig  # pd_ee_delta_pose's too

    arm = controller.controllers.get("arm")
    cfg = getattr(arm, "config", None)
    if not isinstance(cfg, PDEEPosControllerConfig) or not cfg.normalize_action or not cfg.frame.startswith("root_translation"):
        raise ValueError(f"gripper_floor needs the arm's controller to be a normalised pd_ee_delta_pos (or, held, "
                         f"pd_ee_delta_pose) in the root_translation frame; got {type(cfg).__name__}, normalize_action="
                         f"{getattr(cfg, 'normalize_action', None)}, frame={getattr(cfg, 'frame', None)}")
    low, high = (torch.as_tensor(b, dtype=torch.float32).expand(3)[2].item() for b in (cfg.pos_lower, cfg.pos_upper))
    return controller.action_mapping["arm"][0] + 2, low, high
