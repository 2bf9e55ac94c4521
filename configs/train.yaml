# python train.py env=<ID> [agent=auto|o3f|o3f_cpu|o3f_cpu_local|o3f_cpu_collect|o3f_cpu_mobile|o3f_authors|ppo|ppo_cpu|vpg] [key=value ...]
# env/<ID>.yaml holds the task's defaults, agent/<name>.yaml the policy and PPO settings.
defaults:
  - env: O3FGrasp-v0
  - agent: auto            # without CUDA the env's cpu_agent (o3f_cpu, the CPU recipe), o3f (the paper's) with it: train.py
  - override hydra/job_logging: disabled
  - override hydra/hydra_logging: disabled
  - _self_

seed: 0
resume: false               # true: continue the newest run of this env and agent; or a run folder / checkpoint path
run_dir: null               # null: runs/<env>/<agent>/<timestamp>/

train:
  total_steps: null         # env steps (all envs, all stages); null: the agent's total_steps (o3f: the paper's 30M)
  num_envs: null            # null: 2048 on physx_cuda, one per CPU core on CPU workers
  backend: auto             # auto (physx_cuda when torch sees CUDA) | gpu | cpu
  device: null              # policy device; null: the backend's (cuda or cpu)
  mode: ${agent.mode}       # executor | distill | planner | joint | sequential (O3F agents), flat (ppo*), vpg: agents/modes.py
  executor_checkpoint: null # a trained executor (a model_<i>.pt or its run folder, e.g. from O3FGrasp-v0): the planner trains over it (mode planner), PPO fine-tunes it (mode executor), or the student starts from it (mode distill); null: the agent's own executor_checkpoint in mode planner (o3f_cpu_collect's), else none
  planner_checkpoint: null  # a trained planner (a model_<i>.pt or its run folder) to start from, mode planner, joint or sequential (with a planner or joint stage), or to propose a distill stage's options (agent.distill.options=planner): e.g. a shipped planner over a new executor (train.executor_checkpoint); its env, observations and model must match
  executor: learned         # learned | scripted (a pick-and-place oracle, planner mode only: agents/scripted.py)
  torch_threads: null       # null: torch's default; CPU runs leave cores to the sim workers with 1
  update_threads: null      # torch threads inside policy updates; null: every core on CPU workers (idle then), unchanged on GPU
  distributed: false        # true under torchrun: one sim per rank, rsl-rl's PPO averages gradients (agents/distributed.py)
  time_limit_s: null        # stop (and save) after this many seconds of training, e.g. a cluster job's limit
  max_worker_restarts: 3    # physx_cpu: survive this many dead sim workers (each ends every running episode as truncated)
  progress: true

# The O3F state layer preset (configs/o3f/): auto = cpu (2 cm voxels) on CPU workers, default (1 cm) on
# the GPU. Override single keys with +o3f.<section>.<key>=value, e.g. +o3f.rewards.executor.variant=authors.
o3f_preset: auto
o3f: {}

# Expected env steps/s per mode or stage, printed at start-up with the time they add up to (measured on
# the machines named; null: not measured yet). O3FGrasp-v0, agent=o3f_cpu, OET, policy and updates
# included, on 2 workers of the 2-core dev machine (docs/benchmarks.md, docs/results.md). An agent's own
# expected_steps_per_s replaces these where it gives one (o3f_cpu_collect's planner).
expected_steps_per_s:
  cpu_per_worker:
    executor: 29            # PPO: 53-62 env steps/s on 2 workers
    distill: 12.5           # DAgger's replay steps after every rollout: 25-28 on 2
    planner: 23             # over the frozen executor: 46 on 2
    joint: 31               # 62 on 2 (benchmarks/train_throughput.py)
    flat: 31                # agent=ppo_cpu: 63 on 2
    vpg: null
  gpu: null

# Hydra writes nothing of its own: run folders come with training.
hydra:
  run:
    dir: .
  output_subdir: null
