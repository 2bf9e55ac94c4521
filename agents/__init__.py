"""The rsl-rl extension of O3F (installed as o3f_maniskill.agents).

In place: `models.VoxelMLPModel` (Conv3d encoder for the uint8 OET on rsl-rl's MLPModel) and
`smdp` (the planner's semi-MDP advantages). The runner, the option policy and train.py's training
are the next milestone.
"""
