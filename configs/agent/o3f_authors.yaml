# O3F with the PPO settings of the authors' released code (docs/sources.md "PPO settings"),
# instead of the paper's "Adam, lr 3e-4, defaults otherwise" (agent/o3f.yaml). Networks as o3f.yaml.
# Not reproducible here: SB3's KL early stop of the epochs (rsl-rl has no such option; its
# "adaptive" schedule changes the learning rate instead, which the authors did not).
defaults:
  - o3f
  - _self_

name: o3f_authors
num_steps_per_env: 2048     # authors' code: executor updates every 2048 steps per env (10 envs there)
executor:
  algorithm: &authors_ppo
    learning_rate: 3.0e-4   # constant
    schedule: fixed
    num_learning_epochs: 10
    mini_batch_size: 128    # executor mini-batches of 128 samples (turned into rsl-rl's num_mini_batches)
    clip_param: 0.2
    gamma: 0.99
    lam: 0.95
    entropy_coef: 0.0
    value_loss_coef: 0.5
    max_grad_norm: 0.5
    normalize_advantage_per_mini_batch: true
planner:
  decisions_per_update: 64  # authors' code: 1 env x 64 planner steps per update
  algorithm:
    <<: *authors_ppo
    mini_batch_size: 16     # authors' code: planner mini-batches of 16
