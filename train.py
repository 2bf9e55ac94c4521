"""Train O3F: python train.py env=O3FGrasp-v0 [overrides]. Configs: configs/train.yaml."""

import sys

import hydra
from omegaconf import DictConfig


@hydra.main(version_base=None, config_path="pkg://o3f_maniskill.configs", config_name="train")
def main(cfg: DictConfig) -> None:
    # The option policy (planner + executor on rsl-rl) is the next milestone; until it lands this
    # entry point refuses rather than pretending to train.
    print(f"train.py: training is not implemented yet ({cfg.env.env_id}); nothing was trained.", file=sys.stderr)
    sys.exit(2)


if __name__ == "__main__":
    main()
