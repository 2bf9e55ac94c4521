"""The project's YAML configs, read from the installed package (configs/ ships as
o3f_maniskill.configs), so tasks get their defaults the same way from a clone or a wheel."""

from __future__ import annotations

import copy
import json
from functools import lru_cache
from importlib import resources

import yaml

ENV_IDS = ("O3FGrasp-v0", "O3FCollect-v0", "O3FMobileGrasp-v0")


@lru_cache(maxsize=None)
def _read_env_yaml(env_id: str) -> dict:
    if env_id not in ENV_IDS:
        raise ValueError(f"unknown O3F env id {env_id!r}; known: {', '.join(ENV_IDS)}")
    text = resources.files("o3f_maniskill.configs").joinpath("env", f"{env_id}.yaml").read_text()
    return yaml.safe_load(text)


def load_env_config(env_id: str) -> dict:
    """The env's config file as a dict (a fresh copy, safe to modify)."""
    return copy.deepcopy(_read_env_yaml(env_id))


def load_config(group: str, name: str) -> dict:
    """configs/<group>/<name>.yaml as a dict (a fresh copy), for use without Hydra. A file's Hydra
    `defaults` list (other files of the same group, then `_self_`) is honoured as Hydra would."""
    folder = resources.files("o3f_maniskill.configs").joinpath(group)
    path = folder.joinpath(f"{name}.yaml")
    if not path.is_file():
        known = sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".yaml"))
        raise ValueError(f"unknown {group} config {name!r}; known: {known}")
    own = json.loads(json.dumps(yaml.safe_load(path.read_text())))  # YAML aliases become independent copies
    merged: dict = {}
    entries = own.pop("defaults", [])
    if "_self_" not in entries:
        entries = [*entries, "_self_"]  # as Hydra: the file's own keys win
    for entry in entries:
        deep_update(merged, own if entry == "_self_" else load_config(group, entry))
    return merged


def load_o3f_config(name: str = "default") -> dict:
    """The O3F state layer's config, configs/o3f/<name>.yaml."""
    return load_config("o3f", name)


def load_agent_config(name: str = "o3f") -> dict:
    """The option policy's config, configs/agent/<name>.yaml."""
    return load_config("agent", name)


def deep_update(into: dict, new: dict) -> dict:
    for k, v in new.items():
        if isinstance(v, dict) and isinstance(into.get(k), dict):
            deep_update(into[k], v)
        else:
            into[k] = copy.deepcopy(v)
    return into


def task_defaults(env_id: str, overrides: dict) -> dict:
    """The env's `task` block with `overrides` applied; unknown override keys are an error."""
    cfg = load_env_config(env_id)["task"]
    unknown = sorted(set(overrides) - set(cfg))
    if unknown:
        raise TypeError(f"{env_id}: unknown option(s) {unknown}; allowed: {sorted(cfg)}")
    cfg.update(overrides)
    return cfg
