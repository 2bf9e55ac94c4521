"""The training modes, the kind of agent each belongs to, and which agents and executors each
allows: checked here and nowhere else (train.py's `train.mode`, defaulting to the agent config's
`mode`; agents/launch.py builds the kind's runner)."""

from __future__ import annotations

# mode -> the kind of agent that trains in it
MODES = {"executor": "o3f", "distill": "o3f", "planner": "o3f", "joint": "o3f", "sequential": "o3f", "flat": "flat", "vpg": "vpg"}
EXECUTORS = ("learned", "scripted")
STAGES = ("distill", "executor", "planner", "joint")  # what a `sequential` run's stages may be


def resolve_stages(agent: dict, mode: str) -> list[tuple[str, float]]:
    """The run's stages in order, each with its share of the step budget: the agent's `stages` in
    mode sequential, else the mode alone. Refuses a malformed list, naming what is allowed."""
    if mode != "sequential":
        return [(mode, 1.0)]
    stages = agent.get("stages")
    form = ("agent.stages: a list of [stage, share] pairs, each stage one of " + ", ".join(STAGES) +
            " at most once, shares > 0 summing to 1, e.g. [[distill, 0.3], [executor, 0.2], [planner, 0.5]]")
    if not isinstance(stages, (list, tuple)) or not stages:
        raise ValueError(f"agent.stages={stages!r}; {form}")
    out = []
    for item in stages:
        ok = isinstance(item, (list, tuple)) and len(item) == 2 and item[0] in STAGES and \
            isinstance(item[1], (int, float)) and not isinstance(item[1], bool) and item[1] > 0
        if not ok:
            raise ValueError(f"agent.stages entry {item!r}; {form}")
        out.append((str(item[0]), float(item[1])))
    names = [n for n, _ in out]
    if len(set(names)) != len(names) or abs(sum(s for _, s in out) - 1) > 1e-6:
        raise ValueError(f"agent.stages={stages!r}; {form}")
    return out


DISTILL_OPTIONS = ("sampler", "planner")  # who proposes a distill stage's options


def distill_options(agent: dict) -> str:
    """Who proposes the distill stage's options (`agent.distill.options`, default sampler): the
    option sampler's modes, or a trained planner, frozen (the student then meets what a planner asks)."""
    who = (agent.get("distill") or {}).get("options", "sampler")
    if who not in DISTILL_OPTIONS:
        raise ValueError(f"agent.distill.options={who!r}; allowed: {', '.join(DISTILL_OPTIONS)}")
    return who


def planner_proposes(agent: dict, mode: str) -> bool:
    """A trained planner proposes the run's distill-stage options (agent.distill.options=planner)."""
    return "distill" in [n for n, _ in resolve_stages(agent, mode)] and distill_options(agent) == "planner"


def resolve_mode(train_cfg: dict, agent: dict) -> str:
    """The mode a run trains in, after refusing combinations that cannot work (each named)."""
    mode, name = train_cfg["mode"], agent["name"]
    if mode not in MODES:
        raise ValueError(f"train.mode={mode!r}; allowed: {', '.join(MODES)}")
    kind = MODES.get(agent["mode"])
    if kind != MODES[mode]:
        allowed = [m for m, k in MODES.items() if k == kind]
        raise ValueError(f"train.mode={mode!r} with agent {name!r} (mode {agent['mode']!r}): this agent trains in "
                         f"{', '.join(allowed)}")
    executor = train_cfg.get("executor", "learned")
    if executor not in EXECUTORS:
        raise ValueError(f"train.executor={executor!r}; allowed: {', '.join(EXECUTORS)}")
    given = train_cfg.get("executor_checkpoint") or executor == "scripted"
    if given and kind != "o3f":
        raise ValueError(f"agent {name!r} has no option executor: train.executor_checkpoint and "
                         "train.executor=scripted belong to O3F's planner and executor")
    if mode == "distill" and executor == "scripted":
        raise ValueError("train.mode=distill trains the executor from the scripted teacher: drop "
                         "train.executor=scripted (train.executor_checkpoint is the student's start)")
    if train_cfg.get("planner_checkpoint"):
        stages = {n for n, _ in resolve_stages(agent, mode)}
        if not ((mode in ("planner", "joint", "sequential") and {"planner", "joint"} & stages) or
                planner_proposes(agent, mode)):
            raise ValueError(f"train.planner_checkpoint starts a planner from a trained one: mode planner, joint or "
                             f"sequential with a planner or joint stage, or a distill stage with "
                             f"agent.distill.options=planner, not {mode!r}"
                             + (f" with stages {agent.get('stages')}" if mode == "sequential" else ""))
    if executor == "scripted" and mode not in ("planner", "sequential"):
        raise ValueError(f"a scripted executor cannot learn: it needs train.mode=planner, not {mode!r}")
    if train_cfg.get("distributed") and kind == "vpg":
        raise ValueError("train.distributed=true is rsl-rl's multi-GPU PPO (agents o3f*, ppo*); agent 'vpg' "
                         "trains in one process")
    if given and mode == "sequential":
        return "planner"  # the executor is given: only the planner's stage is left
    resolve_stages(agent, mode)  # a malformed stage list fails here, before any env starts
    return mode
