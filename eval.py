"""Evaluate trained policies on a seeded test set: python eval.py env=O3FGrasp-v0 [checkpoint=PATH]
(default checkpoint=newest: the newest checkpoint of any run under runs/<env>/).

Configs: configs/eval.yaml (Hydra); what it does: o3f_maniskill/evaluation.py.
"""

import sys

import hydra
from omegaconf import DictConfig, OmegaConf

from o3f_maniskill.agents.checkpoint import CheckpointError
from o3f_maniskill.batched_env import WorkerDied
from o3f_maniskill.evaluation import evaluate


@hydra.main(version_base=None, config_path="pkg://o3f_maniskill.configs", config_name="eval")
def main(cfg: DictConfig) -> None:
    if OmegaConf.is_missing(cfg, "checkpoint"):
        print("eval.py: checkpoint=PATH is required (a model_<i>.pt, a run folder, or [a,b,...] one per "
              "training seed)", file=sys.stderr)
        sys.exit(2)
    try:
        evaluate(OmegaConf.to_container(cfg, resolve=True))
    except (CheckpointError, ValueError) as e:  # bad input: one line, no traceback
        print(f"eval.py: {e}", file=sys.stderr)
        sys.exit(2)
    except WorkerDied as e:  # the finished episodes are written; the message names the lost ones
        print(f"eval.py: {e}", file=sys.stderr)
        sys.exit(1)


if __name__ == "__main__":
    main()
