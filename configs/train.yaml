# python train.py env=<ID> [key=value ...]; env/<ID>.yaml holds the task's defaults.
defaults:
  - env: O3FGrasp-v0
  - _self_

seed: 0
