# O3F on CPU workers: the agent of o3f.yaml with a Conv3d encoder ~20x cheaper per sample than the
# authors' (strided first two blocks, 8/16/16 channels, no BatchNorm). Measured on 2 cores: the
# authors' encoder takes ~2.3 s for forward + backward of 128 samples at 2 cm voxels, this one ~0.07 s.
defaults:
  - o3f
  - _self_

name: o3f_cpu
# The CPU recipe (docs/design.md "The CPU recipe"): PPO alone cannot learn to grasp within a CPU's
# budget, so the executor is first distilled from the scripted teacher (DAgger), then PPO
# fine-tunes it with the paper's executor reward, then the planner learns over it, frozen. Shares
# of total_steps (ours), sized so that each stage gets about its measured need on 2 cores.
total_steps: 360000
stages:
  - [distill, 0.13]
  - [executor, 0.17]
  - [planner, 0.70]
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
  actor:
    encoder_cfg: *cpu_encoder
  critic:
    encoder_cfg: *cpu_encoder
