# python train.py env=<ID> [key=value ...]; env/<ID>.yaml holds the task's defaults.
defaults:
  - env: O3FGrasp-v0
  - override hydra/job_logging: disabled
  - override hydra/hydra_logging: disabled
  - _self_

seed: 0

# Hydra writes nothing of its own: run folders (runs/<env>/<agent>/<time>/) come with training.
hydra:
  run:
    dir: .
  output_subdir: null
