# Flat PPO on CPU workers: agent/ppo.yaml's baseline with agent/o3f_cpu.yaml's cheap encoder and wider
# ELU head, so it compares with agent=o3f_cpu as agent=ppo does with agent=o3f; its default budget is
# o3f_cpu's total_steps too (the stages do not apply to mode flat).
defaults:
  - o3f_cpu
  - _self_

name: ppo_cpu
method: PPO
mode: flat
flat_reward: planner        # planner | dense, as agent/ppo.yaml
executor:
  obs_groups:
    actor: [oet, joints, task]
    critic: [oet, joints, task]
