"""Train O3F: python train.py env=O3FGrasp-v0 [agent=auto|o3f|o3f_cpu|...] [train.total_steps=...] [train.mode=joint] [seed=...].

Configs: configs/train.yaml (+ env/, agent/, o3f/). What it does: o3f_maniskill/agents/launch.py.
"""

import signal
import sys

import hydra
from omegaconf import DictConfig, OmegaConf


def pick_agent(cfg: DictConfig) -> DictConfig:
    """agent=auto (the default): the paper's agent on a CUDA machine, the CPU recipe elsewhere (the
    env config's `cpu_agent`, default o3f_cpu; configs/agent/auto.yaml); the start-up line says which and why.
    Then, for any agent, its own env.task settings (`agent.task`), under the command line's: `with_recipe_task`."""
    from hydra.core.hydra_config import HydraConfig

    if cfg.agent.get("name") != "auto":
        return with_recipe_task(cfg, HydraConfig.get().runtime.choices["agent"])
    from hydra import compose

    from o3f_maniskill.agents.launch import resolve_backend

    backend = resolve_backend({k: cfg.train[k] for k in ("backend", "num_envs", "device")})[0]
    name = "o3f" if backend == "gpu" else cfg.env.get("cpu_agent", "o3f_cpu")  # the env's own CPU recipe, if it has one
    picked = compose(config_name="train", overrides=[*_user_overrides(), f"agent={name}"])
    recipe = picked.agent.get("recipe", name)
    if picked.train.mode != picked.agent.mode:  # train.mode overrides the agent's: not its recipe as a whole
        recipe = f"{name}'s settings in mode {picked.train.mode} (its recipe is mode {picked.agent.mode})"
    why = f"{'CUDA is available' if backend == 'gpu' else 'no CUDA device (or train.backend=cpu)'}: {recipe}"
    print(f"[o3f] agent auto -> {name}: {why}; pick one with agent=<name>")
    return with_recipe_task(picked, name)


def with_recipe_task(cfg: DictConfig, name: str) -> DictConfig:
    """The config composed again with the agent's `task` (env.task settings its recipe trains with: the
    Fetch recipe's joint-delta control mode) as overrides before the command line's, so that an
    env.task.* given there still wins; `cfg` itself where the agent has none."""
    task = cfg.agent.get("task")
    if not task:  # None, or an empty block: the agent trains with the env as configured
        return cfg
    task = OmegaConf.to_container(task, resolve=True)
    from hydra import compose
    from hydra.errors import ConfigCompositionException

    try:
        composed = compose(config_name="train", overrides=[*task_overrides(task), *_user_overrides(), f"agent={name}"])
    except ConfigCompositionException as err:  # a key the env config lacks: name the agent's block, not the override
        first = str(err).splitlines()[0]  # Hydra's own hint below it names an override nobody typed
        raise ValueError(f"the task block of agent {name!r}, {task!r}, does not fit the task config of env "
                         f"{cfg.env.env_id!r} ({first}): every key must be one of env.task's") from None
    settings = ", ".join(f"{k}={v}" + ("" if OmegaConf.select(composed.env.task, k) == v else " (the command line's "
                                       f"{OmegaConf.select(composed.env.task, k)!r} instead)")
                         for k, v in _flatten(task).items())
    print(f"[o3f] agent {name} trains with env.task {settings} (its `task`; env.task.* on the command line overrides)")
    return composed


def task_overrides(task: dict) -> list[str]:
    """Hydra overrides `env.task.<key>=<value>` for an agent's `task` block (nested keys dotted; no `+`: a
    key the env config lacks is an error, not a new setting). Values: strings without quotes or
    backslashes, ints, finite floats, booleans, null, and flat lists of those (what a task setting is);
    anything else is refused, naming it, rather than passed through Hydra's grammar changed."""
    return [f"env.task.{k}={_hydra_value(k, v)}" for k, v in _flatten(task).items()]


def _flatten(block: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in block.items():
        if isinstance(v, dict) and v:
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _hydra_value(key: str, v) -> str:
    import json
    import math

    def scalar(x) -> bool:
        if isinstance(x, str):
            return not any(c in x for c in "'\\")
        return x is None or isinstance(x, (bool, int)) or (isinstance(x, float) and math.isfinite(x))

    if isinstance(v, str) and scalar(v):
        return f"'{v}'"  # quoted: Hydra's grammar reads it as a string whatever else it holds
    if scalar(v) or (isinstance(v, list) and all(scalar(x) and not isinstance(x, str) for x in v)):
        return json.dumps(v)  # numbers, true / false, null, lists of them
    if isinstance(v, list) and all(scalar(x) for x in v):
        return "[" + ",".join(f"'{x}'" if isinstance(x, str) else json.dumps(x) for x in v) + "]"
    raise ValueError(f"agent.task.{key}={v!r}: a task setting an agent may carry is a string without quotes or "
                     "backslashes, an int, a finite float, a boolean, null, or a flat list of those")


def _user_overrides() -> list[str]:
    """The command line's overrides, less its agent choice (the caller names the agent)."""
    from hydra.core.hydra_config import HydraConfig

    return [o for o in HydraConfig.get().overrides.task if not o.startswith("agent=")]


@hydra.main(version_base=None, config_path="pkg://o3f_maniskill.configs", config_name="train")
def main(cfg: DictConfig) -> None:
    from o3f_maniskill.agents.checkpoint import CheckpointError
    from o3f_maniskill.agents.launch import train
    from o3f_maniskill.batched_env import WorkerDied

    try:
        cfg = pick_agent(cfg)
        summary = train(OmegaConf.to_container(cfg, resolve=True))
    except (CheckpointError, ValueError) as err:  # bad input: one clear message, no traceback
        print(f"train.py: {err}", file=sys.stderr)
        sys.exit(2)
    except WorkerDied as err:  # the sim, not the input: one line, the saved checkpoint, how to go on
        saved = getattr(err, "saved_checkpoint", None)
        print(f"train.py: {err}; " + (f"saved {saved}; continue with resume=true" if saved else "nothing saved"),
              file=sys.stderr)
        sys.exit(1)
    stop = summary.get("stopped_by")
    if stop in ("SIGINT", "SIGTERM"):  # a requested stop: saved; the shell's status for that signal
        print(f"train.py: stopped by {stop} at {summary['env_steps']} env steps; saved {summary.get('checkpoint')}; "
              "continue with resume=true", file=sys.stderr)
        sys.exit(128 + signal.Signals[stop].value)


if __name__ == "__main__":
    main()
