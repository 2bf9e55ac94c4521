# O3F's two-level option policy on rsl-rl (agents/o3f_runner.py). Paper Sec. IV-E and V: both policies PPO
# with Adam at lr 3e-4; rsl-rl-lib 5.5.1's PPO defaults elsewhere. configs/agent/o3f_authors.yaml holds
# the authors' released values instead. "ours" = our choice where both are silent.
name: o3f
method: O3F                 # the row label in eval.py's tables (baselines: PPO, VPG)
mode: sequential            # executor | distill | planner | joint | sequential (the stages below, in order)
recipe: "the paper's recipe (PPO from scratch, both levels)"  # what train.py's start-up line says agent=auto picked
# What a recipe needs beside its networks (agents/launch.py), each under the command line's train.* / o3f.*:
executor_checkpoint: null   # the frozen executor of a planner-only recipe, where train.executor_checkpoint is null
o3f: {}                     # O3F layer settings it trains with, over configs/o3f/<preset>.yaml (nested keys: ++agent.o3f...)
task: {}                    # env.task settings it trains with, under the command line's env.task.* (train.py composes them in)
expected_steps_per_s: {}    # its own speeds for the start-up ETA, replacing train.yaml's where given
total_steps: 30000000       # paper VI: 30M env steps (all envs, all stages); train.total_steps overrides it
stages:                     # sequential: [stage, share of total_steps] in order (stages: distill, executor, planner, joint)
  - [executor, 0.5]         # authors' code: the executor first, then the planner (the shares are ours; the paper gives none)
  - [planner, 0.5]
num_steps_per_env: 64       # executor steps per env per iteration (ours; rsl-rl's rollout length)
save_interval: 50           # iterations between checkpoints (ours)
keep_checkpoints: 5         # newest checkpoints kept in the run folder (0: all) (ours)
logger: tensorboard

executor:
  obs_groups:
    actor: [oet, joints, option, gripper]   # gripper: drop it with +o3f.states.gripper_state=false
    critic: [oet, joints, option, gripper]
  algorithm:
    class_name: PPO
    learning_rate: 3.0e-4   # paper V: Adam, lr 3e-4
    schedule: fixed         # the paper's constant lr (rsl-rl's default "adaptive" would move it with the KL)
    max_mini_batch_size: 4096  # ours: more than rsl-rl's 4 mini-batches when a rollout is larger (GPU memory)
    # rsl-rl defaults: 5 epochs, 4 mini-batches, clip 0.2, gamma 0.99, lambda 0.95, value coef 1,
    # entropy 0.01, grad norm 1.0
  actor: &executor_model
    class_name: o3f_maniskill.agents.models:VoxelMLPModel
    hidden_dims: [64, 64]   # authors' code: actor and critic MLPs [64, 64]
    activation: tanh        # authors' code
    obs_normalization: true # ours: joints and option info on comparable scales
    vector_latent_dim: 64   # authors' code: vector -> Linear 64 + ReLU
    encoder_cfg:            # authors' code (docs/sources.md "Networks")
      encoding: scalar      # scalar codes / 6 as the authors (or onehot)
      channels: [32, 64, 64]
      kernels: [3, 3, [3, 3, 2]]
      pools: [[1, 2, 2], 2, 2]
      strides: [1, 1, 1]
      padding: 1
      batch_norm: true
      latent_dim: 64
    distribution_cfg:
      class_name: GaussianDistribution   # authors' code: Gaussian head, state-independent std
      init_std: 0.5         # ours: pd_ee_delta_pos actions are in [-1, 1] (0.1 m per unit)
  critic:
    <<: *executor_model
    distribution_cfg: null

planner:
  decisions_per_update: 64  # authors' code: 64 planner steps per PPO update
  buffer_rows_per_env: 64   # decision rows kept per env before an update is forced (ours)
  # The planner stage's episodes (agents/o3f_runner.py; not joint, where the executor learns too): gym
  # reset options per env id, e.g. {O3FGrasp-v0: {level: easy}} (an env not named: its configured
  # scenes; null: none, which `={}` on the command line is not: it merges), and the option ends: train
  # (options.tolerance_train, displaced_train: the authors' training values) or deploy (the deployment
  # ones eval.py uses). The paper's recipe: the env's scenes, the training tolerances.
  train_scenes: null
  option_ends: train
  # ours, a scripted rule, off in the paper's recipe: after an option that missed its goal the planner cannot
  # choose that object again at once (agents/proposers.py, PlannerOptions); eval.py then applies it as trained
  no_repeat: false
  # ours, a scripted rule, off in the paper's recipe: an option whose object already lies at its goal (within the
  # option tolerance: it would end at once, a decision spent on nothing) is not given; the planner's choice goes to
  # the next nearest object (agents/proposers.py, skip_reached); eval.py then applies it as trained
  skip_reached: false
  obs_groups:
    actor: [oet, joints, task]
    critic: [oet, joints, task]
  algorithm:
    class_name: PPO
    learning_rate: 3.0e-4   # paper V
    schedule: fixed
    gamma: 0.99             # per executor step: a decision of k steps discounts by gamma^k (paper IV-E)
    lam: 0.95
  actor: &planner_model
    class_name: o3f_maniskill.agents.models:VoxelMLPModel
    hidden_dims: [64, 64]
    activation: tanh
    obs_normalization: true
    vector_latent_dim: 64
    encoder_cfg:
      encoding: scalar
      channels: [32, 64, 64]
      kernels: [3, 3, [3, 3, 2]]
      pools: [[1, 2, 2], 2, 2]
      strides: [1, 1, 1]
      padding: 1
      batch_norm: true
      latent_dim: 64
    distribution_cfg:
      # ours: the option is a point pair inside the workspace box. A Beta on [0, 1] per coordinate,
      # scaled to the box, has exactly that support: no probability mass outside that clipping would
      # pile onto the walls, and no tanh log-det correction.
      class_name: BetaDistribution
      action_range: [0.0, 1.0]
    # ours, off (null): the select point's x, y a categorical choice of one of the OET's columns
    # (agents/select_head.py), e.g. agent.planner.actor.select_head={group:oet}; keys group, channels
    # (two Conv2d widths, default [16, 16]); the Beta keeps select z and the target. Needs workspace_margin 0.
    select_head: null
  critic:
    <<: *planner_model
    distribution_cfg: null
    select_head: null

# The distill stage (a sequential run's, or train.mode=distill; agents/distill.py, agents/dagger.py): the
# executor's actor imitates the scripted executor below (DAgger on rsl-rl's Distillation: the student
# acts, the teacher labels every state). Ours throughout.
distill:
  sampler_modes: [stack, dismantle, random, unblock]  # the sampler's modes with the planner-like unblock; a run with a distill stage samples them in its fine-tuning too
  # who proposes the options (ours): sampler (the modes above) or planner, a trained planner, frozen
  # (train.planner_checkpoint, or the run's own on resume), in its planner.train_scenes and option_ends:
  # the student then meets the options a planner asks for, not only the sampler's
  options: sampler
  planner_stochastic: true  # options=planner: it samples its options as in its own training (false: its mean, as deployed)
  teacher_share: [1.0, 0.0] # share of options the teacher drives itself: at the stage's start, from teacher_share_until on
  teacher_share_until: 0.4  # that share falls linearly over this share of the distill stage's env steps
  student_std: 0.05         # the student's Gaussian action std while it acts (0.01 = 1 mm a step); PPO fine-tuning starts from it
  latent_dropout: 0.5       # the student's voxel-latent dropout in its updates (none under PPO, whose ratios need the updated policy to be the one that acted): distilled from few scenes, the OET path learns them; 0.5 cut the held-out imitation error by 14-26 % (docs/results.md, "Distilling the executor")
  algorithm:                # agents/dagger.py: rsl-rl's Distillation trained on every labelled state so far
    dataset_size: 100000    # labelled states kept (the oldest go first): ~1.5 GB at 2 cm voxels, ~12 GB at 1 cm
    mini_batch_size: 256
    replay_ratio: 10        # draws per new labelled state: each update takes replay_ratio x new states / mini_batch_size gradient steps (2 CPU envs: 5, ~0.3 s each on 2 cores); 20 cost 65 % of a distill iteration
    learning_rate: 1.0e-3
    max_grad_norm: 1.0
    loss_type: mse

# PPO fine-tuning of a trained executor: the executor stage right after a distill stage, or train.mode=executor
# from train.executor_checkpoint. Ours.
finetune:
  critic_warmup_iterations: 20  # the first updates train only the critic: a fresh critic's advantages would wreck the loaded actor
  entropy_coef: 0.0         # no entropy bonus: it would widen the std (the student's 0.05) far past the student's errors
  learning_rate: 1.0e-4     # a third of the paper's 3e-4: small steps away from a working policy
  # the behaviour term (agents/distill.py): after each PPO update, the teacher's imitation loss on the
  # states PPO visits (the teacher labels them), weight x the distill stage's gradient steps per new
  # state. Needs the scripted teacher (a Panda). [0, 0]: PPO alone, as here (the paper has no teacher);
  # agent=o3f_cpu turns it on
  behavior_weight: [0.0, 0.0] # at the stage's start, and from behavior_until on (linear between)
  behavior_until: 1.0         # share of the fine-tuning stage's env steps

# The scripted pick-and-place executor (agents/scripted.py): the teacher of train.mode=distill and the
# planner's oracle executor with train.executor=scripted (not the paper's method). Distances in m, ours.
scripted_executor:
  grasp_radius: 0.015       # the tcp is "at" the object within this of its centre: close
  hold_xy: 0.02             # closed fingers hold the object when its centre is this close to the tcp in xy ...
  hold_dz: 0.015            # ... and in z (fingertips pressed on its top, 2.5 cm up, hold nothing)
  open_width: 0.08          # the Panda's fingers fully open (ManiSkill's gripper: 0.04 m a finger)
  closing: 0.005            # holding it: fingers this much closer than fully open ...
  width_empty: 0.01         # ... and further apart than this (fully closed = missed it)
  width_slack: 0.01         # open enough to go down around it: wider than the object + this
  release_xy: 0.006         # the carried object this close to a resting goal in xy ...
  release_dz: 0.012         # ... and at most this above it: open and back off
  support_gap: 0.01         # a goal this far above what is under it is in the air: hold it there
  align: 0.012              # funnel: within this xy distance the tcp may be at the grasp point's height (open fingers clear a 5 cm cube by 1.5 cm a side)
  funnel_slope: 3.0         # funnel: height allowed over the grasp point (or goal) per m of xy distance beyond align
  below: 0.01               # funnel: up to this far below it, move sideways freely ...
  side_rise: 0.02           # ... and this much further below it, only rise (in between: a linear blend) ...
  side: 0.02                # ... where more than 2 x this off in xy (ramping from `side`: nearer, rising and centring go together)
  clearance: 0.04           # travel with the fingers (carry with the object's bottom) this far above every other top
  hover: 0.06               # backing off: this far up (after a release, or while opening)
  task_overshoot: 0.03      # the task's own move (lift) aims this far above its goal: tracking sags ~1 cm
  gain: 1.0                 # proportional gain on the position error
  max_action: 0.6           # at most 6 cm a step commanded with empty fingers (the arm covers ~40 % of it in a step)
  max_action_held: 0.35     # and 3.5 cm carrying: faster jerks shake the cube out of the fingers
  action_scale: 0.1         # pd_ee_delta_pos: one action unit = 0.1 m
  # a cube a top-down grasp cannot take (a finger's column beside it taken: states.push_direction) is
  # first pushed along x with closed fingers, until it is clear (scripts/probe_side_push.py: a scripted
  # 10 cm push freed 30 of 30 on hard scenes; the teacher's own push: tests/test_side_push_probe.py)
  push: true
  push_gap: 0.015           # the fingers' centre this far behind the object's back face
  push_height: 0.02         # fingertips this far above the object's bottom
  push_radius: 0.015        # within this of that point (each axis): push
  push_ahead: 0.04          # aim this far past it while pushing
  push_close: 0.05          # close the fingers within this of that point in xy (not before: they may be around the last option's object)
  # with env.task.control_mode=pd_ee_delta_pose (7-D actions; ours) the teacher also turns the fingers
  # to close along x where a grasp along y is blocked and one along x is not (states.grasp_turn)
  closing_angles: [-1.5708, 0.0]  # world angle of the closing axis: along y (ManiSkill's Panda as reset), along x (its wrist then nearer mid-range: q7 -0.6 against 0.8)
  turn_tol: 0.15            # rad: fingers further than this from their closing angle stay at travel height
  rot_scale: -0.1           # ManiSkill's Panda pd_ee_delta_pose: rotation = action x rot_lower (-0.1 rad), as agent/vpg.yaml

# The scripted executor on O3FMobileGrasp-v0's Fetch (agents/scripted_fetch.py): the block above with
# these keys over it. Ours; heights from scripts/probe_fetch_reach.py (with pd_ee_delta_pos, below ~0.11-0.13 m
# over the table the arm cannot keep the gripper pointing down: it turns towards horizontal).
scripted_executor_fetch:
  open_width: 0.10          # Fetch's fingers fully open: 0.05 m a finger
  hold_dz: 0.03             # closed fingers hold the object within this of the grasp point in z
  grasp_below_top: 0.03     # the fingers close this far under the object's top (or at its centre, if higher)
  push_height: 0.09         # fingertips this far above the object's bottom while pushing (on the table: the Fetch reaches no lower, pointing down)
  base_reach: 0.65          # the base stands this far from where the arm works, in the plane (behind it: in x)
  base_reach_x_min: 0.45    # ... in the plane: in x, sqrt(base_reach^2 - y offset^2), at least this
  base_max_x: -1.08         # and never further forward (world x; the table's edge at -0.74, the base ~0.3 m in radius)
  base_tol: 0.03            # further than this from where it should stand: drive (the tcp rises, then waits at arm_ready)
  base_blend: 0.05          # ... past base_tol the arm's aim moves from the plan to arm_ready's point over this much more (ours: a student's base crept along a hard switch: docs/results.md, "O3FMobileGrasp-v0: the arm's twist")
  arm_ready: 0.65           # the tcp this far straight ahead of the base while it drives (m): right over the objects when it stops; 0.55 dipped it to 7 cm while retracting
  base_gain: 3.0            # forward command per m of that gap (1 = full speed)
  yaw_gain: 2.0             # turning command per rad of yaw (back to facing the table, +x)
  # with pd_joint_delta_pos (13-D actions: the arm's joints; the paper's executor commands joint angles):
  # these keys over all of the above (agents/scripted_fetch.py): the gripper straight down, turned to close
  # along y or x, its joint deltas from the teacher's own differential IK (o3f_maniskill/arm_ik.py). Ours.
  joints:
    closing_angles: [1.5708, 0.0]  # world angle of the closing axis: along y (the Fetch as reset: its fingers' axis +y), along x
    align: 0.006            # funnel (the Panda's block): the Fetch's finger pads reach 3.1 cm below its tcp and, opened by
    funnel_slope: 12.0      # open_margin, leave 1.2 cm a side: the tcp comes down only once centred, the pads above the object's top until then
    max_action: 0.3         # at most 3 cm a step with empty fingers: faster, the arm's joints lag and the tcp drifts 2-3 cm sideways coming down
    grasp_below_top: 0.025  # pointing straight down: the tcp this far under the top (its palm sits 3.2 cm above the tcp; the pads reach 3.1 cm below)
    arm_joints: [shoulder_pan_joint, shoulder_lift_joint, upperarm_roll_joint, elbow_flex_joint, forearm_roll_joint, wrist_flex_joint, wrist_roll_joint]  # ManiSkill's Fetch arm_joint_names, in order
    ik_links: [torso_lift_link, gripper_link]  # the IK chain's root and end: the Fetch's pd_ee controllers' root_link_name and ee_link_name (its tcp)
    ik_rest: [0.0, -0.7854, 0.0, 0.7854, 0.0, 1.0472, 0.0]  # null-space posture: ManiSkill's TableSceneBuilder Fetch start (-pi/4, pi/4, pi/3)
    ik_damping: 0.05        # damped least squares: d (m / rad), keeps steps bounded near singular postures
    ik_null_gain: 0.3       # pull towards ik_rest per step, in the null space (1 / step)
    ik_lead: 2.0            # the IK is asked for this many times the plan's move and turn: the arm covers ~40 % of a joint target a step (3: 56.2 against 62.5 % of 80 unblock options)
    joint_scale: 0.1        # arm_pd_joint_delta_pos: one action unit = 0.1 rad (ManiSkill's Fetch), also the largest joint step
    rot_gain: 0.5           # the turn asked of the plan: this share of the orientation error a step (times ik_lead for the IK) ...
    max_turn: 0.15          # ... at most this many rad (times ik_lead)
    torso_up: 1.0           # torso command: up to its top (0.386 m, where it starts)
    open_margin: 0.012      # the fingers open this much wider than the object a side, not all the way
    finger_range: [-0.01, 0.05]  # ManiSkill's Fetch gripper_pd_joint_pos: each finger's joint at action -1 .. 1 (m)
