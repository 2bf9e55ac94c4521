# VPG (Zeng et al. 2018, "Learning Synergies between Pushing and Grasping with Self-supervised Deep
# RL"), the paper's Table II baseline: DQN over push and grasp primitives chosen per heightmap pixel
# and rotation (agents/vpg.py, o3f_maniskill/primitives.py). The authors never released theirs
# (docs/sources.md "Evaluation"); "VPG" = Zeng et al.'s paper, "ours" = our choice.
name: vpg
method: VPG
mode: vpg
total_steps: 30000000            # control steps over all envs: the paper's budget, as agent/o3f.yaml
control_mode: pd_ee_delta_pose   # ours: the grasp primitive turns the gripper, which pd_ee_delta_pos cannot
save_interval: 50                # decisions (batched over envs) between checkpoints
keep_checkpoints: 5              # newest N kept (0: all)
logger: tensorboard

primitives:
  rotations: 16                  # VPG Sec. IV-A: 16 orientations, 22.5 degrees apart
  push_length: 0.10              # VPG Sec. IV-A: 10 cm straight pushes
  push_height: 0.02              # ours: the closed fingers' centre this far above the surface at the pixel
  push_speed: 0.01               # ours: m per control step along the push (20 Hz)
  grasp_depth: 0.025             # ours: the TCP this far under the column's top (half a 5 cm cube)
  grasp_min_height: 0.02         # ours: ... but at least this above the table (no table collision)
  hover_height: 0.15             # ours: travel height above the table top
  lift_height: 0.22              # ours: TCP height after a grasp (the task's success lifts the target's bottom 0.10 m)
  held_rise: 0.04                # ours: an obstacle this much higher after the lift ...
  held_radius: 0.05              # ... and this close to the TCP in xy was grasped
  change_threshold: 0.01         # ours: a push "changed the scene" when an object moved this far (VPG: heightmap change)
  gain: 1.0                      # position error -> action (ours)
  action_scale: 0.1              # ManiSkill's Panda pd_ee_delta_pose: one position action unit = 0.1 m
  controller_rot_scale: -0.1     # ManiSkill's Panda pd_ee_delta_pose: rotation = action x rot_lower (-0.1 rad)
  max_action: 0.4                # at most 4 cm a step commanded (ours)
  phase_steps:                   # ours: control steps per phase, the same for every env (lock-step batching)
    rise: 8
    over: 24
    down: 14
    act: 18                      # push: 10 cm at push_speed, then catch up; grasp: close the fingers
    lift: 16
    settle: 6
  rewards:
    grasp: 1.0                   # VPG: a successful grasp (here: of the target, the task's success)
    push: 0.5                    # VPG: a push that changes the scene
    obstacle_grasp: 0.5          # ours: a grasped obstacle leaves the scene, a change like a push's

dqn:
  discount: 0.5                  # VPG Sec. IV-C: future discount 0.5
  huber: true                    # VPG: Huber loss on the executed pixel's Q value only
  optimizer: adam                # ours: small nets from scratch; VPG fine-tuned pretrained DenseNets with SGD
  learning_rate: 1.0e-4          # VPG's rate, with Adam here
  weight_decay: 2.0e-5           # VPG
  batch_size: 16                 # ours: transitions per update, drawn from the replay
  updates_per_decision: 1        # ours: gradient steps per batched decision
  replay_capacity: 20000         # ours: transitions kept (uint8 heightmaps)
  learning_starts: 32            # ours: transitions before the first update
  epsilon_start: 0.5             # VPG: exploration 0.5 annealed to 0.1
  epsilon_end: 0.1
  epsilon_decay_decisions: 2000  # ours: env decisions over which epsilon anneals linearly
  target_update: 0               # decisions between target-network syncs; 0 = none (VPG bootstraps from the online net)

network:
  channels: [16, 16, 16]         # ours: a small fully convolutional net per primitive, trained from scratch (16: a
                                 # batch-16 target pass over 16 rotations takes 0.3 s on 2 CPU cores, 0.85 s at 32)
  dilations: [1, 2, 4]           # ours: a ~30-pixel receptive field over the 2 cm (or 1 cm) heightmap
  height_scale: 0.05             # heights are fed in units of this (a cube's height)
