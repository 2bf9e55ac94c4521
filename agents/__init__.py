"""The rsl-rl extension of O3F (installed as o3f_maniskill.agents): the option planner and
executor models, runner and policy arrive with the training issue."""
