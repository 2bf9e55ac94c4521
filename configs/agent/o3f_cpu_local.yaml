# o3f_cpu with the executor also reading the OET's window around the option object (the "oet_local"
# group: states.py, docs/design.md; ours). The window is the O3F layer's, so runs with this agent
# need it on too: agent=o3f_cpu_local ++o3f.oet.local_crop=[7,7,7] (14 cm across at 2 cm voxels: the
# option cube, the cubes touching it, the fingers around it). Why: the distilled executor reads the
# teacher's grasps well and not where the neighbours stand (docs/results.md, "The turning teacher").
defaults:
  - o3f_cpu
  - _self_

name: o3f_cpu_local
method: O3F (local window)  # its own row label in eval.py's tables
executor:
  obs_groups:
    actor: [oet, oet_local, joints, option, gripper]
    critic: [oet, oet_local, joints, option, gripper]
  actor:
    group_encoder_cfg: &local_encoder
      oet_local:            # few voxels: no strides, one-hot codes (which code is beside which, read linearly)
        encoding: onehot
        channels: [16, 16]
        kernels: [3, 3]
        strides: [1, 1]
        pools: [1, 2]
        latent_dim: 64
  critic:
    group_encoder_cfg: *local_encoder
