# The O3F state and option layer (o3f_maniskill/{oet,states,options,rewards,sampling}.py).
# Sources per key; "ours" = our choice where the paper and the authors' code are silent.
oet:
  voxel_size: 0.01        # paper V: 1 cm (50 x 70 x 34); the authors' code: 0.02 (configs/o3f/cpu.yaml)
  height: 0.34            # authors' code: the grid covers 34 cm above the table top
  include_robot: true     # paper IV-B lists robot joints as an item type; the authors' code left them out
  include_table: false    # the grid starts at the table top, so the table fills no voxel centre; kept as a switch
  # ours, off (null): the executor's "oet_local" group, the OET's window of this many voxels (x, y, z; odd)
  # around the option object (states.py, docs/design.md); a model reads it only where its obs_groups name it,
  # e.g. configs/agent/o3f_cpu_local.yaml
  local_crop: null

states:
  joint_velocities: false # paper IV-B: "higher-order information ... can also be involved" (optional)
  velocity_scale: 0.5     # qvel (rad/s) * this, clipped to [-1, 1], when joint_velocities is on (ours)
  gripper_state: true     # executor group "gripper": gripper position + object offset from it (authors' executor state)
  gripper_fine_range: null  # ours: also that offset / this (m), clipped to [-1, 1] (states.fine_offset); null: not given
  goal_fine_range: null     # ours: also the goal's offset from the option object / this (m), clipped likewise; null: not given
  gripper_axis: false       # ours: also the world direction the fingers close along (states.closing_axis, 3 columns)

options:
  tolerance_train: 0.02   # authors' code: option success within 0.02 m of the goal in training
  tolerance_deploy: 0.05  # authors' code: 0.05 m at deployment
  rest_speed: 0.05        # m/s: the option object must also be at rest to end the option (ours)
  displaced_train: 0.05   # authors' code: another object displaced > 0.05 m fails the option (training)
  displaced_deploy: 0.10  # authors' code: 0.10 m at deployment
  workspace_margin: 0.0   # shrink the option-target box inside the table footprint (ours)
  free_goals:             # ours, not the paper's option space (o3f_maniskill/free_goals.py): a relocation goal inside
    enabled: false        # another object or the task target's column moves to the nearest free point
    clearance: 0.01       # m between bounding circles of the moved object and any other
    target_clearance: 0.03  # m kept from the target's bounding circle at any height: room for the gripper's fingers
    spacing: 0.01         # m between candidate points
  rest_goals: false       # ours (options.resting_height): a relocation goal's height is where its object rests at that xy

rewards:
  executor:               # paper IV-D: r = r_success + 0.001 r_time + 0.1 r_handnear + 0.1 r_objnear
    variant: paper        # paper | authors (docs/sources.md "Executor")
    success: 1.0
    time: 0.001
    handnear: 0.1
    objnear: 0.1
  executor_authors:       # authors' code: 100 * (d hand + d obj) + 10 first grasp + 100 success - 20 per violation, clip +-10
    progress: 100.0
    first_grasp: 10.0
    success: 100.0
    violation: -20.0
    clip: 10.0
  planner:                # paper IV-C: r = r_success + 0.1 r_time + 0.1 r_task
    success: 1.0
    time: 0.1
    task: 0.1

sampler:                  # executor training without a planner (authors' code, docs/sources.md "Executor")
  modes: [stack, dismantle, random]   # one per episode, uniformly
  options_per_episode: 3  # several options chained in one episode (ours: the authors' 50-step episodes held a few)
  in_air_probability: 0.5 # the last option of an episode may have an in-air goal (ours: probability)
  in_air_max_height: 0.30 # authors' code: in-air goals up to 0.30 m above the table
  placement_trials: 32    # rejection-sampling tries for a free table spot
  nearby_distance: [0.08, 0.15]  # mode "nearby": goal this far (m) from the object (ours: push-sized, for CPU smoke runs)
  nearby_angle: [-3.1416, 3.1416]  # mode "nearby": goal direction (rad from +x, away from the robot) (ours)
  spot_clearance: 0.02    # a free spot keeps this gap to every other object's bounding circle (ours)
  fixture_floor: 0.02     # free spots also keep out of the footprints of fixture boxes whose top is above this (m over the table: a basket's walls, not its 1 cm floor; ours)
  finger_clearance: [0.015, 0.03]  # mode "unblock": the top-down fingers' reach beside the target, [x: half their width + margin, y: past its faces] (m; ours: Panda fingers ~2 cm wide, ~2 cm thick)
