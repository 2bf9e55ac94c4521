env:
  env_id: O3FGrasp-v0
  task:
    robot_uids: panda
    control_mode: pd_ee_delta_pos
    robot_init_qpos_noise: 0.02
    level: easy
    layout: null
    max_options: 16
    option_steps: 100
    table_center:
    - -0.1
    - 0.0
    table_size:
    - 0.5
    - 0.7
    cube_half_size: 0.025
    max_objects: 9
    levels:
      easy:
        on_top:
        - 1
        - 1
        sides:
        - 0
        - 0
        under:
        - 0
        - 1
        free:
        - 1
        - 3
      medium:
        on_top:
        - 1
        - 2
        sides:
        - 1
        - 2
        under:
        - 0
        - 0
        free:
        - 1
        - 2
      hard:
        on_top:
        - 2
        - 2
        sides:
        - 3
        - 4
        under:
        - 0
        - 0
        free:
        - 0
        - 2
    side_gap: 0.002
    stack_gap: 0.0005
    target_region:
    - - -0.22
      - -0.22
    - - -0.03
      - 0.22
    free_min_clearance: 0.01
    free_yaw: true
    placement_trials: 64
    lift_height: 0.1
    lift_min_rise: 0.03
    drop_below: 0.01
    table_collision_force: 20.0
    table_collision_exclude:
    - panda_link0
    report_object_grasps: false
    park_xy:
    - -1.05
    - -0.48
    park_pitch: 0.12
    layouts:
    - level: easy
      target:
      - 0.0
      - 0.13
      - 0.125
      obstacles:
      - - 0.0
        - 0.13
        - 0.025
      - - 0.0
        - 0.13
        - 0.075
      - - 0.0
        - 0.13
        - 0.175
      - - 0.05
        - 0.13
        - 0.025
      - - -0.05
        - 0.13
        - 0.025
      - - 0.0
        - 0.18
        - 0.025
      - - 0.0
        - 0.08
        - 0.025
    - level: easy
      target:
      - 0.0
      - -0.12
      - 0.025
      obstacles:
      - - 0.0
        - -0.12
        - 0.075
      - - 0.0
        - 0.08
        - 0.025
      - - 0.0
        - 0.08
        - 0.075
    - level: medium
      target:
      - 0.0
      - 0.05
      - 0.025
      obstacles:
      - - 0.0
        - 0.05
        - 0.075
      - - 0.0
        - 0.05
        - 0.125
      - - -0.17
        - -0.25
        - 0.025
      - - -0.12
        - -0.25
        - 0.025
      - - -0.07
        - -0.25
        - 0.025
      - - -0.12
        - -0.25
        - 0.075
    - level: medium
      target:
      - 0.0
      - -0.1
      - 0.025
      obstacles:
      - - 0.15
        - -0.1
        - 0.025
      - - -0.15
        - -0.1
        - 0.025
      - - 0.0
        - 0.05
        - 0.025
      - - 0.0
        - -0.25
        - 0.025
      - - 0.0
        - -0.1
        - 0.075
    - level: hard
      target:
      - 0.0
      - -0.25
      - 0.025
      obstacles:
      - - 0.05
        - -0.25
        - 0.025
      - - -0.05
        - -0.25
        - 0.025
      - - 0.0
        - -0.25
        - 0.075
      - - 0.0
        - -0.25
        - 0.125
    - level: hard
      target:
      - -0.02
      - 0.07
      - 0.025
      obstacles:
      - - -0.02
        - 0.07
        - 0.075
      - - -0.02
        - 0.07
        - 0.125
      - - 0.13
        - 0.07
        - 0.025
      - - -0.17
        - 0.07
        - 0.025
      - - -0.02
        - 0.22
        - 0.025
      - - -0.02
        - -0.08
        - 0.025
  test_suites:
    easy:
      level: easy
      reset:
        level: easy
    medium:
      level: medium
      reset:
        level: medium
    hard:
      level: hard
      reset:
        level: hard
    layout0:
      level: easy
      reset:
        layout: 0
      fixed: true
    layout1:
      level: easy
      reset:
        layout: 1
      fixed: true
    layout2:
      level: medium
      reset:
        layout: 2
      fixed: true
    layout3:
      level: medium
      reset:
        layout: 3
      fixed: true
    layout4:
      level: hard
      reset:
        layout: 4
      fixed: true
    layout5:
      level: hard
      reset:
        layout: 5
      fixed: true
  table_columns:
  - easy
  - medium
  - hard
  paper_results:
    O3F:
      easy:
      - 87.8
      - 1.57
      medium:
      - 68.9
      - 12.2
      hard:
      - 60.6
      - 4.78
      average:
      - 72.4
      - null
    VPG:
      easy:
      - 45.0
      - 5.93
      medium:
      - 45.6
      - 2.08
      hard:
      - 40.6
      - 11.9
      average:
      - 43.7
      - null
    PPO:
      easy:
      - 42.8
      - 3.93
      medium:
      - 10.6
      - 3.42
      hard:
      - 8.33
      - 7.58
      average:
      - 20.6
      - null
agent:
  name: o3f_cpu
  method: O3F
  mode: planner
  total_steps: 360000
  stages:
  - - distill
    - 0.13
  - - executor
    - 0.17
  - - planner
    - 0.7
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
  distill:
    sampler_modes:
    - stack
    - dismantle
    - random
    - unblock
    teacher_share:
    - 1.0
    - 0.0
    teacher_share_until: 0.4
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
seed: 0
resume: false
run_dir: runs/O3FGrasp-v0/planner-e
train:
  total_steps: 1000000
  num_envs: 2
  backend: cpu
  device: cpu
  mode: planner
  executor_checkpoint: runs/O3FGrasp-v0/dagger-e/model_1072.pt
  executor: learned
  torch_threads: 1
  update_threads: null
  distributed: false
  time_limit_s: 2700
  max_worker_restarts: 3
  progress: false
o3f_preset: cpu
o3f:
  oet:
    voxel_size: 0.02
    height: 0.34
    include_robot: true
    include_table: false
  states:
    joint_velocities: false
    velocity_scale: 0.5
    gripper_state: true
  options:
    tolerance_train: 0.05
    tolerance_deploy: 0.05
    rest_speed: 0.05
    displaced_train: 0.05
    displaced_deploy: 0.1
    workspace_margin: 0.0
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
    finger_clearance:
    - 0.015
    - 0.03
expected_steps_per_s:
  cpu_per_worker: 30
  gpu: null
