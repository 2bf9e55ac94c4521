# The CPU recipe for O3FCollect-v0: what `python train.py env=O3FCollect-v0` (and `make train
# ARGS="env=O3FCollect-v0"`) runs without CUDA (configs/env/O3FCollect-v0.yaml's cpu_agent). The paper
# reuses one universal executor for every task (paper V), so only a planner learns here, over the
# grasping task's executor, frozen and deterministic: `executor_checkpoint` below, unless
# train.executor_checkpoint names another (e.g. the executor of your own `make train` run).
# pretrained/O3FCollect-v0 is this recipe's run (make train ARGS="env=O3FCollect-v0", 67 min, 750k env
# steps at 7bc9eda: 98.0 % of the test set, 100.0 % with options sampled). Its settings are those of the
# planner shipped before it (181 min in four starts with train.num_envs=2 train.torch_threads=1, free
# goals on only in its last 45 min; the speed below was measured on those), here on from the start.
defaults:
  - o3f_cpu
  - _self_

name: o3f_cpu_collect
recipe: "the CPU recipe for collecting, a planner (select map, free goals) over the grasping executor, frozen (paper V)"
mode: planner
total_steps: 750000         # ~2.5 h at the previous shipped planner's pace (84 env steps/s on 2 CPU workers); its own run: 67 min at 186 on a faster day
# the frozen executor when train.executor_checkpoint is null (a path from the repo's root, where make runs)
executor_checkpoint: pretrained/O3FGrasp-v0
expected_steps_per_s:       # replacing train.yaml's, for this recipe: the previous shipped planner's 84 env steps/s on 2 workers
  cpu_per_worker: {planner: 42}
# The O3F layer this recipe trains with, over configs/o3f/<preset>.yaml and under the command line's o3f.*:
o3f:
  options:
    free_goals: {enabled: true}  # ours: a goal inside another cube moves to the nearest free point (free_goals.py)
    tolerance_train: 0.05        # as the shipped planner's runs (++o3f.options.tolerance_train=0.05): eval.options reads it
planner:
  actor:
    select_head: {group: oet}    # ours: which cube to move, one OET column (agents/select_head.py)
