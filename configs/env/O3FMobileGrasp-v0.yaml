# O3FMobileGrasp-v0: grasp a juice bottle that other objects block, with a mobile manipulator (the
# paper's Ginger XR1 experiment, Sec. VI-A, Table I, Fig. 4a). The XR1 and its UE4 simulator are not
# available; ManiSkill's Fetch (mobile base, 7-DoF arm, parallel gripper) is the closest analog: the
# agent drives the base and the arm and opens / closes the gripper, as the paper's agent drove the
# XR1's chassis, right arm and hand. "ours" = our choice where the paper is silent.
env_id: O3FMobileGrasp-v0
# agent=auto without CUDA trains this (train.py): the executor distilled from the Fetch teacher on joint
# deltas, then the planner over it
cpu_agent: o3f_cpu_mobile
task:
  robot_uids: fetch
  # arm: end-effector delta xyz (gripper orientation held, pointing forward), gripper: open/close,
  # body: head pan/tilt and torso lift deltas, base: forward and turning velocity (ManiSkill's Fetch)
  control_mode: pd_ee_delta_pos
  # control_mode=pd_ee_twist (ours; the CPU recipe's, configs/agent/o3f_cpu_mobile.yaml): the arm takes an
  # end-effector twist, which o3f_maniskill/arm_twist.py turns into ManiSkill's pd_joint_delta_pos targets
  # with this differential IK (o3f_maniskill/arm_ik.py; the same values as the Fetch teacher's own IK in
  # configs/agent/o3f.yaml, scripted_executor_fetch.joints, so its joint mode and this one send the same deltas)
  arm_twist:
    arm_joints: [shoulder_pan_joint, shoulder_lift_joint, upperarm_roll_joint, elbow_flex_joint, forearm_roll_joint, wrist_flex_joint, wrist_roll_joint]  # ManiSkill's Fetch arm_joint_names, in order
    ik_links: [torso_lift_link, gripper_link]  # the chain's root and end: ManiSkill's Fetch pd_ee controllers' root_link_name and ee_link_name (its tcp)
    rest: [0.0, -0.7854, 0.0, 0.7854, 0.0, 1.0472, 0.0]  # null-space posture: ManiSkill's TableSceneBuilder Fetch start (-pi/4, pi/4, pi/3)
    damping: 0.05           # damped least squares: d (m / rad)
    null_gain: 0.3          # pull towards `rest` per step, in the null space (1 / step)
    joint_step: 0.1         # ManiSkill's Fetch arm_pd_joint_delta_pos: one action unit = 0.1 rad, also the largest joint step
    # one twist action unit, a control step: [m, rad]; the teacher asks at most 2 x 3.5 cm and 2 x 0.15 rad
    # (its ik_lead x max_action_held x 0.1 m, ik_lead x max_turn), so its twist is never clipped
    scale: [0.07, 0.3]
  # the Fetch's fingers for the finger test (sampler's unblock mode, the teacher's grasp axis), in place of the
  # O3F config's sampler.finger_clearance (the Panda's): [x: half their width + margin, y: how far past the
  # object's faces they reach] (m; ours: its finger pads are 2.6 cm wide and 1.4 cm thick (fetch.urdf's
  # finger meshes), opened 1.2 cm wider than the object a side by the scripted teacher's open_margin)
  finger_clearance: [0.02, 0.03]
  robot_init_qpos_noise: 0.02       # arm joints (ours, as the tabletop tasks)
  scene: null                       # 0..2: one of Table I's fixed scenes (with object offsets) instead of a random one

  # Limits (paper Sec. VI-A, Ginger XR1): 8 option-planner decisions x 150 executor steps.
  max_options: 8
  option_steps: 150

  # The O3F workspace (OET, option space, the dropped check): the near part of ManiSkill's table
  # (its top at z = 0, its edge towards the robot at x = -0.74) with the object region and, beside it
  # (+y), the basket. ManiSkill's table is 2.4 m long, so the basket stands on it next to the objects
  # rather than beside the whole table: within the arm's reach (ours).
  table_center: [-0.52, 0.12]
  table_size: [0.40, 0.84]
  object_region: [[-0.62, -0.22], [-0.42, 0.14]]   # where the bottle and its blockers go (ours)

  # Basket: an open box of thin boxes on the table top (ours: 24 x 22 cm inside, 10 cm high).
  basket_center: [-0.54, 0.40]
  basket_inner: [0.24, 0.22]
  basket_height: 0.10
  basket_wall: 0.01                 # (also the floor's thickness: below the O3F sampler's fixture_floor, 0.02, which tells floor from walls)

  # Robot start (ours): the base this far behind TableSceneBuilder's Fetch pose (x = -1.05, facing
  # +x), so it must drive to the table first (its gripper then starts ~45 cm short of the nearest
  # objects); uniform noise on x, y (m) and yaw (rad).
  base_start_offset: [-0.9, 0.0]
  base_start_noise: [0.05, 0.10, 0.15]
  base_limits: [[-1.0, 1.0], [-1.0, 1.0], [-3.1416, 3.1416]]   # qpos normalisation range of the base's x, y, yaw (ours)

  # Objects (ours): slot 0 the orange juice bottle, then obstacles of mixed shapes and sizes.
  # Cylinders: [radius, radius, half height]; boxes: half sizes.
  target: {shape: cylinder, half_size: [0.03, 0.03, 0.07]}
  obstacles:
    - {shape: box, half_size: [0.03, 0.04, 0.06]}
    - {shape: cylinder, half_size: [0.03, 0.03, 0.07]}
    - {shape: box, half_size: [0.025, 0.05, 0.05]}
    - {shape: cylinder, half_size: [0.035, 0.035, 0.05]}
    - {shape: box, half_size: [0.035, 0.035, 0.055]}
    - {shape: cylinder, half_size: [0.025, 0.025, 0.06]}
  # Random scenes (paper: "the number and position of objects are randomly sampled ... the target
  # object is blocked"): 1-2 obstacles touching the bottle at its sides (+-y: the axis the Fetch's
  # fingers close along in its start pose), 0-2 right in front of it (-x: where the gripper, pitched
  # down ~57 degrees, comes from), the rest free; counts inclusive, uniform.
  front: [0, 2]
  sides: [1, 2]
  free: [0, 2]
  block_gap: 0.01                   # gap between the bottle and a blocker (ours)
  free_min_clearance: 0.01
  placement_trials: 64
  # Table I's three scenes (ours, after the paper's Fig. 5 row 1): [slot, x, y] per object, relative
  # to the table-top centre above, plus a uniform offset per object (paper: "each object position may
  # have an offset"). The bottle is slot 0; unlisted slots are parked.
  scene_offset: 0.01
  scenes:
    - [[0, 0.06, -0.20], [1, -0.03, -0.20], [4, 0.06, -0.105]]
    - [[0, 0.06, -0.12], [2, -0.025, -0.16], [3, -0.035, -0.075], [4, 0.06, -0.225]]
    - [[0, 0.07, -0.25], [2, -0.02, -0.29], [5, -0.015, -0.205], [3, 0.07, -0.16], [4, -0.06, -0.05]]

  # Success: the bottle grasped (Fetch's is_grasping) with its bottom this far above the table top.
  lift_height: 0.10
  lift_min_rise: 0.03
  # Failure (paper Sec. VI-A, Ginger XR1): a collision (robot with the table), an object falls (an
  # object in the basket has not fallen).
  drop_below: 0.01
  table_collision_force: 20.0
  table_collision_exclude: []
  # The gripper floor (ours, a safety limit; null: off): with pd_ee_delta_pos the arm is never commanded
  # to move the gripper_links' collision boxes under this height (m above the table top); the Panda's
  # finger boxes reach the table at a tcp height of ~0.009. o3f_maniskill/gripper_floor.py; rows with it say so.
  # The held orientation and the gripper floor (ours; configs/env/O3FGrasp-v0.yaml) are for the Panda: the
  # Fetch's pd_ee_delta_pos action also moves the torso, which carries the arm. Off here.
  hold_orientation: null    # null or false: off (true is refused: Panda only)
  gripper_floor: null
  gripper_links: []
  report_object_grasps: false
  park_xy: [-1.3, -1.6]             # parking for inactive slots: on the floor, left of the robot's way (ours)
  park_pitch: 0.16

# eval.py's test set (ours): random blocked scenes and Table I's three scenes (with offsets).
test_suites:
  random: {level: random, reset: {}}
  scene1: {level: Table I, reset: {scene: 0}, fixed: true}
  scene2: {level: Table I, reset: {scene: 1}, fixed: true}
  scene3: {level: Table I, reset: {scene: 2}, fixed: true}
table_columns: [random]
# Paper Table I (success %, Ginger XR1; no std given).
paper_results:
  O3F: {scene1: [88.0, null], scene2: [95.0, null], scene3: [91.0, null], average_fixed: [91.3, null]}
  PPO: {scene1: [2.0, null], scene2: [4.0, null], scene3: [3.0, null], average_fixed: [3.0, null]}
