"""Evaluate O3F policies: python eval.py env=O3FGrasp-v0 checkpoint=PATH. Configs: configs/train.yaml."""

import sys

import hydra
from omegaconf import DictConfig


@hydra.main(version_base=None, config_path="pkg://o3f_maniskill.configs", config_name="train")
def main(cfg: DictConfig) -> None:
    # Evaluation needs a trained option policy, which does not exist yet; refuse rather than pretend.
    print(f"eval.py: evaluation is not implemented yet ({cfg.env.env_id}); nothing was evaluated.", file=sys.stderr)
    sys.exit(2)


if __name__ == "__main__":
    main()
