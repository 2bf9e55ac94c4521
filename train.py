"""Train O3F: python train.py env=O3FGrasp-v0 [agent=o3f_cpu] [train.total_steps=...] [train.mode=joint] [seed=...].

Configs: configs/train.yaml (+ env/, agent/, o3f/). What it does: o3f_maniskill/agents/launch.py.
"""

import sys

import hydra
from omegaconf import DictConfig, OmegaConf


@hydra.main(version_base=None, config_path="pkg://o3f_maniskill.configs", config_name="train")
def main(cfg: DictConfig) -> None:
    from o3f_maniskill.agents.checkpoint import CheckpointError
    from o3f_maniskill.agents.launch import train

    try:
        train(OmegaConf.to_container(cfg, resolve=True))
    except (CheckpointError, ValueError) as err:  # bad input: one clear message, no traceback
        print(f"train.py: {err}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    main()
