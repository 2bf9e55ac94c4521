# O3FCollect-v0: collect every object into a goal area with a Panda (paper Sec. VI-A "Object
# collecting", Fig. 4c, Table III). `task` holds the env's constructor defaults (tasks/collect.py);
# any gym.make(..., key=value) overrides a key. Sources are named per key; "ours" = our choice.
env_id: O3FCollect-v0
# agent=auto without CUDA trains this (train.py): a planner over the grasping task's executor, frozen
# (paper V: one universal executor), not a new executor distilled on collecting scenes
cpu_agent: o3f_cpu_collect
task:
  robot_uids: panda
  control_mode: pd_ee_delta_pos     # as O3FGrasp-v0 (authors' code), so its executor is reusable
  robot_init_qpos_noise: 0.02       # ManiSkill tabletop tasks' default
  task_reward: change               # r_task = change of the count inside the area over an option (docs/sources.md "Collect")

  # Limits (paper Sec. VI-A, robot arm): 16 option-planner decisions x 100 executor steps.
  max_options: 16
  option_steps: 100

  # Workspace / table top: as O3FGrasp-v0 (paper Sec. VI-A: a 50 cm x 70 cm area).
  table_center: [-0.10, 0.0]
  table_size: [0.50, 0.70]

  # Objects: 5 cm cubes (authors' code), 1-6 per episode (paper: "ranges from 1 to 6"; the authors'
  # code drew 2-6), the count uniform over [min, max] per episode.
  cube_half_size: 0.025
  object_count: [1, 6]
  max_objects: 6

  # Goal area (authors' code: a 27 x 27 cm square at the table centre), relative to the table centre.
  area_center: [0.0, 0.0]
  area_size: [0.27, 0.27]
  start_outside_area: true          # objects start with their footprint clear of the area (ours: else some are collected for free)
  rest_speed: 0.05                  # m/s: a collected object is at rest (ours; as options.rest_speed)
  success_needs_release: false      # authors' code: every object's xy inside is success, held or not (at rest: ours); true (ours): none may be held either

  # Placement (ours, as O3FGrasp-v0's free cubes): anywhere on the table top, clear of each other.
  free_min_clearance: 0.01
  free_yaw: false                   # axis-aligned, as the authors' scenes: pd_ee_delta_pos keeps the gripper's yaw fixed (ours)
  placement_trials: 64              # tries per object; one left without a spot stays inactive

  # Failure checks (paper Sec. VI-A: a collision; the authors' code: an object falls; docs/sources.md "Collect").
  drop_below: 0.01
  table_collision_force: 20.0
  table_collision_exclude: [panda_link0]
  # The gripper floor (ours, a safety limit; null: off): with pd_ee_delta_pos the arm is never commanded
  # to move the gripper_links' collision boxes under this height (m above the table top); the Panda's
  # finger boxes reach the table at a tcp height of ~0.009. o3f_maniskill/gripper_floor.py; rows with it say so.
  # The held orientation (ours, after the authors' fixed top-down gripper; off: ManiSkill's pd_ee_delta_pos,
  # which keeps whatever tilt a knock gave the hand): the same 4-D action, the hand turned back to its
  # orientation at reset every step. o3f_maniskill/held_orientation.py; rows with it say so.
  hold_orientation: null    # null: off, and in eval.py as the run trained; true / false: on / off
  gripper_floor: null
  gripper_links: [panda_link7, panda_hand, panda_leftfinger, panda_rightfinger]
  report_object_grasps: false
  park_xy: [-1.05, -0.48]
  park_pitch: 0.12

# eval.py's test set (ours): random scenes, eval.episodes of them (see configs/env/O3FGrasp-v0.yaml).
test_suites:
  collect: {level: 1-6 objects, reset: {}}
table_columns: [collect]   # paper Table III's "collecting" column
# Paper Table III (success %; the paper gives no std for it).
paper_results:
  O3F: {collect: [90.0, null]}
  PPO: {collect: [3.33, null]}
