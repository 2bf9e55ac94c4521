# O3F on CPU workers: the agent of o3f.yaml with a Conv3d encoder ~20x cheaper per sample than the
# authors' (strided first two blocks, 8/16/16 channels, no BatchNorm). Measured on 2 cores: the
# authors' encoder takes ~2.3 s for forward + backward of 128 samples at 2 cm voxels, this one ~0.07 s.
defaults:
  - o3f
  - _self_

name: o3f_cpu
recipe: "the CPU recipe, the executor distilled from the scripted teacher, then the planner over it"
# The CPU recipe (docs/design.md "The CPU recipe"): PPO alone cannot learn to grasp within a CPU's
# budget, so the executor is first distilled from the scripted teacher (DAgger), then the planner
# learns over it, frozen. Shares of total_steps (ours) from speeds measured on 2 cores
# (docs/results.md "The CPU recipe end to end"): distill 25-30 env steps/s (137,500 steps, 76-92 min: the
# first recipe's 100k left the student at 0.70 of its own options and still rising; dagger-e, the
# shipped executor, distilled for 137k), the planner ~46/s (112,500, ~41 min): 2-2.2 h in all.
# No PPO fine-tuning stage (["executor", share] after distill): 20k steps of it on 2 envs took the
# distilled student from 0.83 to 0.19 of its own options; with the behaviour term below it stayed at
# ~0.8 in training, but its mean action fell from 85 to 65 % of held-out options (n = 80; docs/results.md
# "PPO fine-tuning").
total_steps: 250000
stages:
  - [distill, 0.55]
  - [planner, 0.45]
distill:
  teacher_share_until: 0.12 # the teacher drives a share of the options over the first ~16.5k steps, as for dagger-e
finetune:
  # PPO fine-tuning's behaviour term (o3f.yaml), on: PPO alone took the distilled student from 0.83 to
  # 0.19 of its own options in 20k steps, with it the student stayed at 0.77-0.84 (docs/results.md
  # "PPO fine-tuning")
  behavior_weight: [1.0, 0.0]
executor:
  actor:
    # ours: a wider ELU head than the authors' [64, 64] tanh. Distilling the teacher, the authors'
    # head fitted its arm commands to only ~0.2 RMS in z after 800 gradient steps (docs/results.md,
    # "Distilling the executor"); the head costs little next to the Conv3d encoder.
    hidden_dims: [256, 256, 128]
    activation: elu
    vector_latent_dim: 128
    encoder_cfg: &cpu_encoder
      channels: [8, 16, 16]
      kernels: [3, 3, 3]
      strides: [2, 2, 1]
      pools: [1, 1, 2]
      batch_norm: false     # ours: BatchNorm over 2-env rollout batches is noise
  critic:
    hidden_dims: [256, 256, 128]
    activation: elu
    vector_latent_dim: 128
    encoder_cfg: *cpu_encoder
planner:
  # the planner's PPO as the authors' released code (docs/sources.md "PPO settings"), with fewer
  # epochs for 2 cores and rsl-rl's adaptive schedule standing in for SB3's KL early stop (ours):
  # the settings of pretrained/O3FGrasp-v0's planner (which also trained on easy scenes only, with
  # the 0.05 m deployment tolerance)
  decisions_per_update: 32  # ours: the authors' 64 halved, twice the updates per CPU hour
  # ours: the planner trains on easy grasping scenes (the executor succeeds there often enough for
  # its decisions to earn a signal) and in the MDP it is deployed in (eval.py's option ends); the
  # shipped planners trained nearly so (the deployment tolerance with the training displacement limit)
  train_scenes: {O3FGrasp-v0: {level: easy}}
  option_ends: deploy
  algorithm:
    entropy_coef: 0.0
    value_loss_coef: 0.5
    max_grad_norm: 0.5
    num_learning_epochs: 4
    schedule: adaptive
    desired_kl: 0.01
  actor:
    encoder_cfg: *cpu_encoder
  critic:
    encoder_cfg: *cpu_encoder
