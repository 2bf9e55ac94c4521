env:
  env_id: O3FMobileGrasp-v0
  cpu_agent: o3f_cpu_mobile
  task:
    robot_uids: fetch
    control_mode: pd_ee_twist
    arm_twist:
      arm_joints:
      - shoulder_pan_joint
      - shoulder_lift_joint
      - upperarm_roll_joint
      - elbow_flex_joint
      - forearm_roll_joint
      - wrist_flex_joint
      - wrist_roll_joint
      ik_links:
      - torso_lift_link
      - gripper_link
      rest:
      - 0.0
      - -0.7854
      - 0.0
      - 0.7854
      - 0.0
      - 1.0472
      - 0.0
      damping: 0.05
      null_gain: 0.3
      joint_step: 0.1
      scale:
      - 0.07
      - 0.3
    finger_clearance:
    - 0.02
    - 0.03
    robot_init_qpos_noise: 0.02
    scene: null
    max_options: 8
    option_steps: 150
    table_center:
    - -0.52
    - 0.12
    table_size:
    - 0.4
    - 0.84
    object_region:
    - - -0.62
      - -0.22
    - - -0.42
      - 0.14
    basket_center:
    - -0.54
    - 0.4
    basket_inner:
    - 0.24
    - 0.22
    basket_height: 0.1
    basket_wall: 0.01
    base_start_offset:
    - -0.9
    - 0.0
    base_start_noise:
    - 0.05
    - 0.1
    - 0.15
    base_limits:
    - - -1.0
      - 1.0
    - - -1.0
      - 1.0
    - - -3.1416
      - 3.1416
    target:
      shape: cylinder
      half_size:
      - 0.03
      - 0.03
      - 0.07
    obstacles:
    - shape: box
      half_size:
      - 0.03
      - 0.04
      - 0.06
    - shape: cylinder
      half_size:
      - 0.03
      - 0.03
      - 0.07
    - shape: box
      half_size:
      - 0.025
      - 0.05
      - 0.05
    - shape: cylinder
      half_size:
      - 0.035
      - 0.035
      - 0.05
    - shape: box
      half_size:
      - 0.035
      - 0.035
      - 0.055
    - shape: cylinder
      half_size:
      - 0.025
      - 0.025
      - 0.06
    front:
    - 0
    - 2
    sides:
    - 1
    - 2
    free:
    - 0
    - 2
    block_gap: 0.01
    free_min_clearance: 0.01
    placement_trials: 64
    scene_offset: 0.01
    scenes:
    - - - 0
        - 0.06
        - -0.2
      - - 1
        - -0.03
        - -0.2
      - - 4
        - 0.06
        - -0.105
    - - - 0
        - 0.06
        - -0.12
      - - 2
        - -0.025
        - -0.16
      - - 3
        - -0.035
        - -0.075
      - - 4
        - 0.06
        - -0.225
    - - - 0
        - 0.07
        - -0.25
      - - 2
        - -0.02
        - -0.29
      - - 5
        - -0.015
        - -0.205
      - - 3
        - 0.07
        - -0.16
      - - 4
        - -0.06
        - -0.05
    lift_height: 0.1
    lift_min_rise: 0.03
    drop_below: 0.01
    table_collision_force: 20.0
    table_collision_exclude: []
    report_object_grasps: false
    park_xy:
    - -1.3
    - -1.6
    park_pitch: 0.16
  test_suites:
    random:
      level: random
      reset: {}
    scene1:
      level: Table I
      reset:
        scene: 0
      fixed: true
    scene2:
      level: Table I
      reset:
        scene: 1
      fixed: true
    scene3:
      level: Table I
      reset:
        scene: 2
      fixed: true
  table_columns:
  - random
  paper_results:
    O3F:
      scene1:
      - 88.0
      - null
      scene2:
      - 95.0
      - null
      scene3:
      - 91.0
      - null
      average_fixed:
      - 91.3
      - null
    PPO:
      scene1:
      - 2.0
      - null
      scene2:
      - 4.0
      - null
      scene3:
      - 3.0
      - null
      average_fixed:
      - 3.0
      - null
agent:
  name: o3f_cpu_mobile
  method: O3F
  mode: sequential
  recipe: the CPU recipe for the Fetch, the executor distilled from the Fetch teacher
    on arm twists, then the planner over it
  executor_checkpoint: null
  o3f:
    states:
      gripper_fine_range: 0.03
      goal_fine_range: 0.03
    options:
      rest_goals: true
  task:
    control_mode: pd_ee_twist
  expected_steps_per_s:
    cpu_per_worker:
      distill: 80
      planner: 110
  total_steps: 250000
  stages:
  - - distill
    - 0.55
  - - planner
    - 0.45
  num_steps_per_env: 64
  save_interval: 50
  keep_checkpoints: 5
  logger: tensorboard
  executor:
    obs_groups:
      actor:
      - oet
      - joints
      - option
      - gripper
      critic:
      - oet
      - joints
      - option
      - gripper
    algorithm:
      class_name: PPO
      learning_rate: 0.0003
      schedule: fixed
      max_mini_batch_size: 4096
    actor:
      class_name: o3f_maniskill.agents.models:VoxelMLPModel
      hidden_dims:
      - 256
      - 256
      - 128
      activation: elu
      obs_normalization: true
      vector_latent_dim: 128
      encoder_cfg:
        encoding: scalar
        channels:
        - 8
        - 16
        - 16
        kernels:
        - 3
        - 3
        - 3
        pools:
        - 1
        - 1
        - 2
        strides:
        - 2
        - 2
        - 1
        padding: 1
        batch_norm: false
        latent_dim: 64
      distribution_cfg:
        class_name: GaussianDistribution
        init_std: 0.5
    critic:
      class_name: o3f_maniskill.agents.models:VoxelMLPModel
      hidden_dims:
      - 256
      - 256
      - 128
      activation: elu
      obs_normalization: true
      vector_latent_dim: 128
      encoder_cfg:
        encoding: scalar
        channels:
        - 8
        - 16
        - 16
        kernels:
        - 3
        - 3
        - 3
        pools:
        - 1
        - 1
        - 2
        strides:
        - 2
        - 2
        - 1
        padding: 1
        batch_norm: false
        latent_dim: 64
      distribution_cfg: null
  planner:
    decisions_per_update: 32
    buffer_rows_per_env: 64
    train_scenes:
      O3FGrasp-v0:
        level: easy
    option_ends: deploy
    obs_groups:
      actor:
      - oet
      - joints
      - task
      critic:
      - oet
      - joints
      - task
    algorithm:
      class_name: PPO
      learning_rate: 0.0003
      schedule: adaptive
      gamma: 0.99
      lam: 0.95
      entropy_coef: 0.0
      value_loss_coef: 0.5
      max_grad_norm: 0.5
      num_learning_epochs: 4
      desired_kl: 0.01
    actor:
      class_name: o3f_maniskill.agents.models:VoxelMLPModel
      hidden_dims:
      - 64
      - 64
      activation: tanh
      obs_normalization: true
      vector_latent_dim: 64
      encoder_cfg:
        encoding: scalar
        channels:
        - 8
        - 16
        - 16
        kernels:
        - 3
        - 3
        - 3
        pools:
        - 1
        - 1
        - 2
        strides:
        - 2
        - 2
        - 1
        padding: 1
        batch_norm: false
        latent_dim: 64
      distribution_cfg:
        class_name: BetaDistribution
        action_range:
        - 0.0
        - 1.0
      select_head: null
    critic:
      class_name: o3f_maniskill.agents.models:VoxelMLPModel
      hidden_dims:
      - 64
      - 64
      activation: tanh
      obs_normalization: true
      vector_latent_dim: 64
      encoder_cfg:
        encoding: scalar
        channels:
        - 8
        - 16
        - 16
        kernels:
        - 3
        - 3
        - 3
        pools:
        - 1
        - 1
        - 2
        strides:
        - 2
        - 2
        - 1
        padding: 1
        batch_norm: false
        latent_dim: 64
      distribution_cfg: null
      select_head: null
  distill:
    sampler_modes:
    - stack
    - dismantle
    - random
    - unblock
    - unblock
    - unblock
    options: sampler
    planner_stochastic: true
    teacher_share:
    - 1.0
    - 0.0
    teacher_share_until: 0.12
    student_std: 0.05
    latent_dropout: 0.5
    algorithm:
      dataset_size: 100000
      mini_batch_size: 256
      replay_ratio: 10
      learning_rate: 0.001
      max_grad_norm: 1.0
      loss_type: mse
  finetune:
    critic_warmup_iterations: 20
    entropy_coef: 0.0
    learning_rate: 0.0001
    behavior_weight:
    - 1.0
    - 0.0
    behavior_until: 1.0
  scripted_executor:
    grasp_radius: 0.015
    hold_xy: 0.02
    hold_dz: 0.015
    open_width: 0.08
    closing: 0.005
    width_empty: 0.01
    width_slack: 0.01
    release_xy: 0.006
    release_dz: 0.012
    support_gap: 0.01
    align: 0.012
    funnel_slope: 3.0
    below: 0.01
    side_rise: 0.02
    side: 0.02
    clearance: 0.04
    hover: 0.06
    task_overshoot: 0.03
    gain: 1.0
    max_action: 0.6
    max_action_held: 0.35
    action_scale: 0.1
    push: true
    push_gap: 0.015
    push_height: 0.02
    push_radius: 0.015
    push_ahead: 0.04
    push_close: 0.05
    closing_angles:
    - -1.5708
    - 0.0
    turn_tol: 0.15
    rot_scale: -0.1
  scripted_executor_fetch:
    open_width: 0.1
    hold_dz: 0.03
    grasp_below_top: 0.03
    push_height: 0.09
    base_reach: 0.65
    base_reach_x_min: 0.45
    base_max_x: -1.08
    base_tol: 0.03
    base_blend: 0.05
    arm_ready: 0.65
    base_gain: 3.0
    yaw_gain: 2.0
    joints:
      closing_angles:
      - 1.5708
      - 0.0
      align: 0.006
      funnel_slope: 12.0
      max_action: 0.3
      grasp_below_top: 0.025
      arm_joints:
      - shoulder_pan_joint
      - shoulder_lift_joint
      - upperarm_roll_joint
      - elbow_flex_joint
      - forearm_roll_joint
      - wrist_flex_joint
      - wrist_roll_joint
      ik_links:
      - torso_lift_link
      - gripper_link
      ik_rest:
      - 0.0
      - -0.7854
      - 0.0
      - 0.7854
      - 0.0
      - 1.0472
      - 0.0
      ik_damping: 0.05
      ik_null_gain: 0.3
      ik_lead: 2.0
      joint_scale: 0.1
      rot_gain: 0.5
      max_turn: 0.15
      torso_up: 1.0
      open_margin: 0.012
      finger_range:
      - -0.01
      - 0.05
seed: 0
resume: false
run_dir: runs/O3FMobileGrasp-v0/restgoals
train:
  total_steps: 250000
  num_envs: 2
  backend: cpu
  device: cpu
  mode: sequential
  executor_checkpoint: null
  planner_checkpoint: null
  executor: learned
  torch_threads: null
  update_threads: null
  distributed: false
  time_limit_s: 5400
  max_worker_restarts: 3
  progress: false
o3f_preset: cpu
o3f:
  oet:
    voxel_size: 0.02
    height: 0.34
    include_robot: true
    include_table: false
    local_crop: null
  states:
    joint_velocities: false
    velocity_scale: 0.5
    gripper_state: true
    gripper_fine_range: 0.03
    goal_fine_range: 0.03
  options:
    tolerance_train: 0.02
    tolerance_deploy: 0.05
    rest_speed: 0.05
    displaced_train: 0.05
    displaced_deploy: 0.1
    workspace_margin: 0.0
    free_goals:
      enabled: false
      clearance: 0.01
      target_clearance: 0.03
      spacing: 0.01
    rest_goals: true
  rewards:
    executor:
      variant: paper
      success: 1.0
      time: 0.001
      handnear: 0.1
      objnear: 0.1
    executor_authors:
      progress: 100.0
      first_grasp: 10.0
      success: 100.0
      violation: -20.0
      clip: 10.0
    planner:
      success: 1.0
      time: 0.1
      task: 0.1
  sampler:
    modes:
    - stack
    - dismantle
    - random
    options_per_episode: 3
    in_air_probability: 0.5
    in_air_max_height: 0.3
    placement_trials: 32
    nearby_distance:
    - 0.08
    - 0.15
    nearby_angle:
    - -3.1416
    - 3.1416
    spot_clearance: 0.02
    fixture_floor: 0.02
    finger_clearance:
    - 0.015
    - 0.03
expected_steps_per_s:
  cpu_per_worker:
    executor: 29
    distill: 12.5
    planner: 23
    joint: 31
    flat: 31
    vpg: null
  gpu: null
