# The paper's flat PPO baseline (Tables I-III "PPO"): rsl-rl's PPO controlling the robot directly,
# every control step, on the option planner's observations (OET with the task's target and goal
# marked, joints, task info) through the same VoxelMLPModel as O3F, so the comparison isolates the
# option structure. Networks and PPO settings as agent/o3f.yaml's executor (defaults below).
defaults:
  - o3f
  - _self_

name: ppo
method: PPO
mode: flat                  # one policy on o3f_maniskill/flat_env.py's FlatVecEnv (agents/flat_runner.py)
# planner: the paper's "reward function equivalent to that used for training the option planner",
# spread over control steps (flat_env.py); dense: the task's ManiSkill normalized dense reward
flat_reward: planner
executor:                   # the one level
  obs_groups:
    actor: [oet, joints, task]
    critic: [oet, joints, task]
