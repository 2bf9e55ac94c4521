"""The distributions the GPU check imports, with their versions, as this venv has them (one
`NAME==VERSION` per line on stdout). scripts/prepare_gpu_check.sh carries those a bare GPU machine
lacks. Everything the check runs is imported or exercised here on physx_cpu."""

from __future__ import annotations

import importlib.metadata as md
import sys


def main() -> None:
    import gymnasium as gym
    import psutil  # noqa: F401  (benchmarks/scaling.py)
    import pytest  # noqa: F401
    import torch.utils.tensorboard  # noqa: F401
    from hydra import compose, initialize_config_module  # noqa: F401

    import mani_skill.envs  # noqa: F401  (PickCube-v1)
    import o3f_maniskill  # noqa: F401
    import o3f_maniskill.agents.distributed  # noqa: F401
    import o3f_maniskill.agents.launch  # noqa: F401
    import o3f_maniskill.agents.vpg  # noqa: F401
    import o3f_maniskill.evaluation  # noqa: F401
    import o3f_maniskill.primitives  # noqa: F401

    for env_id, kw in (("O3FGrasp-v0", {}), ("PickCube-v1", dict(control_mode="pd_ee_delta_pos")),
                       ("O3FGrasp-v0", dict(control_mode="pd_ee_delta_pose"))):
        env = gym.make(env_id, num_envs=1, sim_backend="physx_cpu", render_backend="none", **kw)
        env.reset(seed=0)
        env.step(env.action_space.sample())
        env.close()
    dists = md.packages_distributions()
    names = {d for top in {m.split(".")[0] for m in list(sys.modules)} for d in dists.get(top, [])}
    for name in sorted(names, key=str.lower):
        print(f"{name}=={md.version(name)}")


if __name__ == "__main__":
    main()
