# O3FGrasp-v0: blocked-object grasping with a Panda (paper Sec. VI-A "Blocked object grasping",
# Fig. 4b). `task` holds the env's constructor defaults: tasks/grasp.py reads this block and
# any gym.make(..., key=value) overrides it. Sources are named per key; "ours" = our choice.
env_id: O3FGrasp-v0
task:
  robot_uids: panda
  control_mode: pd_ee_delta_pos     # authors' code: delta xyz, fixed top-down gripper (docs/sources.md "Executor")
  robot_init_qpos_noise: 0.02       # ManiSkill tabletop tasks' default
  level: mixed                      # easy | medium | hard | mixed (uniform over the three)
  layout: null                      # 0..5: one of the fixed test layouts below instead of a random scene

  # Limits (paper Sec. VI-A, robot arm): 16 option-planner decisions x 100 executor steps.
  max_options: 16
  option_steps: 100

  # Workspace / table top (paper Sec. VI-A: "The workspace is a 50 cm x 70 cm area"; the
  # authors' table top is 0.50 m (x) by 0.70 m (y)). The footprint sits on ManiSkill's table,
  # centred in front of the Panda (base at x = -0.615) so all of it is within reach (ours).
  table_center: [-0.10, 0.0]
  table_size: [0.50, 0.70]

  # Objects: all 5 cm cubes (authors' code, half size 0.025). Mass: ManiSkill's default density
  # (1000 kg/m^3, 0.125 kg a cube), not the authors' 2 kg, which a Panda's parallel gripper with
  # PhysX's default friction would struggle to lift (ours).
  cube_half_size: 0.025
  max_objects: 9                    # target + up to 8 obstacles (hard level maximum; layouts need <= 8)

  # Levels (ours, from the authors' six layouts and the paper's "the harder the level, the more
  # obstacles must move"): obstacles stacked on the target, cubes touching its sides, an optional
  # cube under it (the authors' stacks: "target sits on top of 1-3 obstacles"), free distractors.
  # Each entry is an inclusive [min, max] count, sampled uniformly per episode.
  levels:
    easy:   {on_top: [1, 1], sides: [0, 0], under: [0, 1], free: [1, 3]}
    medium: {on_top: [1, 2], sides: [1, 2], under: [0, 0], free: [1, 2]}
    hard:   {on_top: [2, 2], sides: [3, 4], under: [0, 0], free: [0, 2]}
  side_gap: 0.002                   # gap between a side cube and the target (ours: touching, no interpenetration)
  stack_gap: 0.0005                 # vertical gap in stacks, settles onto contact (ours)
  target_region: [[-0.22, -0.22], [-0.03, 0.22]]   # target xy sampling box, absolute (ours: leaves room for side cubes)
  free_min_clearance: 0.01          # free obstacles: gap to every other object's bounding circle (ours)
  free_yaw: true                    # free obstacles get a random yaw (ours; exercises the OET's rotation handling)
  placement_trials: 64              # rejection-sampling tries per free obstacle before it is left inactive

  # Success (authors' code lifts the target to 0.14 m above the table; we require 0.10 m of its bottom).
  lift_height: 0.10
  lift_min_rise: 0.03               # and at least this above its start (ours: a target on a pedestal must still be picked up)

  # Failure checks (paper Sec. VI-A: an object drops off the desk, a collision occurs).
  drop_below: 0.01                  # an object's centre this far below the table top counts as dropped (authors' code: 1 cm)
  table_collision_force: 20.0       # N; robot link <-> table contact force above this is a collision (ours)
  table_collision_exclude: [panda_link0]   # the Panda's base is mounted on the table by design
  # The gripper floor (ours, a safety limit; null: off): with pd_ee_delta_pos the arm is never commanded
  # to move the gripper_links' collision boxes under this height (m above the table top); the Panda's
  # finger boxes reach the table at a tcp height of ~0.009. o3f_maniskill/gripper_floor.py; rows with it say so.
  # The held orientation (ours, after the authors' fixed top-down gripper; off: ManiSkill's pd_ee_delta_pos,
  # which keeps whatever tilt a knock gave the hand): the same 4-D action, the hand turned back to its
  # orientation at reset every step. o3f_maniskill/held_orientation.py; rows with it say so.
  hold_orientation: null    # null: off, and in eval.py as the run trained; true / false: on / off
  gripper_floor: null
  gripper_links: [panda_link7, panda_hand, panda_leftfinger, panda_rightfinger]

  # O3F observation extras: per-slot is_grasping flags (one contact query per slot and step), needed
  # by the authors'-code executor reward's first-grasp bonus (ours: off unless asked for).
  report_object_grasps: false

  # Parking for inactive slots: at rest on the floor behind the robot, inside each sub-scene (ours).
  park_xy: [-1.05, -0.48]
  park_pitch: 0.12

  # Fixed test layouts (authors' code, docs/sources.md "Fixed test scenes"): cube centres
  # relative to the table centre (x, y) and the table top (z). Layout 2's "cluster of 4" is read as a
  # row of three at x = -0.17, -0.12, -0.07 with one more on the middle cube.
  layouts:
    - level: easy
      target: [0.0, 0.13, 0.125]
      obstacles: [[0.0, 0.13, 0.025], [0.0, 0.13, 0.075], [0.0, 0.13, 0.175],
                  [0.05, 0.13, 0.025], [-0.05, 0.13, 0.025], [0.0, 0.18, 0.025], [0.0, 0.08, 0.025]]
    - level: easy
      target: [0.0, -0.12, 0.025]
      obstacles: [[0.0, -0.12, 0.075], [0.0, 0.08, 0.025], [0.0, 0.08, 0.075]]
    - level: medium
      target: [0.0, 0.05, 0.025]
      obstacles: [[0.0, 0.05, 0.075], [0.0, 0.05, 0.125],
                  [-0.17, -0.25, 0.025], [-0.12, -0.25, 0.025], [-0.07, -0.25, 0.025], [-0.12, -0.25, 0.075]]
    - level: medium
      target: [0.0, -0.10, 0.025]
      obstacles: [[0.15, -0.10, 0.025], [-0.15, -0.10, 0.025], [0.0, 0.05, 0.025], [0.0, -0.25, 0.025],
                  [0.0, -0.10, 0.075]]
    - level: hard
      target: [0.0, -0.25, 0.025]
      obstacles: [[0.05, -0.25, 0.025], [-0.05, -0.25, 0.025], [0.0, -0.25, 0.075], [0.0, -0.25, 0.125]]
    - level: hard
      target: [-0.02, 0.07, 0.025]
      obstacles: [[-0.02, 0.07, 0.075], [-0.02, 0.07, 0.125],
                  [0.13, 0.07, 0.025], [-0.17, 0.07, 0.025], [-0.02, 0.22, 0.025], [-0.02, -0.08, 0.025]]

# eval.py's test set (ours; the authors' code tested on the six training layouts, docs/sources.md
# "Fixed test scenes"): named suites of reset options, in a fixed order (a suite's position enters its
# episode seeds, see o3f_maniskill/evaluation.py). Random suites get eval.episodes episodes each, fixed
# ones (`fixed: true`, only the robot's start noise varies) eval.fixed_episodes.
test_suites:
  easy:    {level: easy, reset: {level: easy}}
  medium:  {level: medium, reset: {level: medium}}
  hard:    {level: hard, reset: {level: hard}}
  layout0: {level: easy, reset: {layout: 0}, fixed: true}
  layout1: {level: easy, reset: {layout: 1}, fixed: true}
  layout2: {level: medium, reset: {layout: 2}, fixed: true}
  layout3: {level: medium, reset: {layout: 3}, fixed: true}
  layout4: {level: hard, reset: {layout: 4}, fixed: true}
  layout5: {level: hard, reset: {layout: 5}, fixed: true}
table_columns: [easy, medium, hard]   # paper Table II's columns; its Average is their mean
# Paper Table II (success %, mean and std over five runs of 30M steps), printed under eval.py's
# table for comparison (eval.paper_rows).
paper_results:
  O3F: {easy: [87.8, 1.57], medium: [68.9, 12.2], hard: [60.6, 4.78], average: [72.4, null]}
  VPG: {easy: [45.0, 5.93], medium: [45.6, 2.08], hard: [40.6, 11.9], average: [43.7, null]}
  PPO: {easy: [42.8, 3.93], medium: [10.6, 3.42], hard: [8.33, 7.58], average: [20.6, null]}
