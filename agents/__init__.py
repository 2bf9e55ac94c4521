"""The rsl-rl extension of O3F (installed as o3f_maniskill.agents): option proposers, the runners
(runner.py's skeleton; O3F's planner and executor, flat PPO, VPG), the option policy for inference, the
scripted executor, checkpoints and torchrun. docs/design.md maps each file."""
