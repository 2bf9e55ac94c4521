"""Probe: what touches the table when a Grasp test episode ends in a table collision?

Runs test episodes of one suite (eval.py's test set, its seeds) of a checkpoint in this process, one
physx_cpu env (so the task's contact reads are at hand), and for every episode that ends in a table
collision prints the robot links pressing on the table in its last step (ManiSkill's contact forces,
the task's table_collision_force threshold decides), and the tcp height and the hand's tilt (the angle
between the tcp's approach axis and straight down) before that step. One process and one env step
differently from eval.py's worker processes (contacts resolve in another order), so single episodes
can end otherwise than in eval.py's tables; the counts are what compare.

`python scripts/probe_table_collisions.py --checkpoint pretrained/O3FGrasp-v0 --suite hard --episodes 0-29
[key=value ...]` (eval.py's overrides, e.g. eval.planner_no_repeat=true env.task.hold_orientation=true);
prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import statistics

from hydra import compose, initialize_config_module
from omegaconf import OmegaConf

from o3f_maniskill import evaluation as E
from o3f_maniskill.batched_env import make_vec_env
from o3f_maniskill.held_orientation import tilt_deg


def episode_range(text: str) -> list[int]:
    """"0-29" or "3,7,9" -> episode indices."""
    if "-" in text:
        first, last = (int(x) for x in text.split("-"))
        return list(range(first, last + 1))
    return [int(x) for x in text.split(",")]


def trace(checkpoint: str, suite: str, indices: list[int], overrides: list[str]) -> dict:
    with initialize_config_module(version_base=None, config_module="o3f_maniskill.configs"):
        cfg = OmegaConf.to_container(compose("eval", overrides=[f"checkpoint={checkpoint}", *overrides]), resolve=True)
    env_cfg, ev = cfg["env"], cfg["eval"]
    run = E.load_run(E.resolve_checkpoints(checkpoint, env_cfg["env_id"])[0], env_cfg["env_id"], None, ev["executor"])
    E.check_sampling(ev, run)
    run.free_goals, run.no_repeat = E.apply_free_goals(ev, run), E.apply_rule(ev, run, "no_repeat")
    run.skip_reached = E.apply_rule(ev, run, "skip_reached")
    episodes = [e for e in E.build_test_set(env_cfg, cfg["seed"], max(indices) + 1, 0, [suite]) if e.index in indices]
    env = make_vec_env(env_cfg["env_id"], 1, backend="cpu", device="cpu", in_process=True,
                       **E.env_kwargs(env_cfg, run, run.o3f["rewards"]["executor"]["variant"] == "authors"))
    task = env._env.unwrapped
    names = [link.name for link in task._collision_links]
    threshold = task.cfg["table_collision_force"]
    last: dict[int, dict] = {}
    try:
        venv = E.make_venv(run, env, cfg["seed"])
        agent = E.make_agent(run, venv, ev, env_cfg["env_id"])
        inner, current = agent.step, {}

        def step(venv, obs):  # the scene before the step, the table contacts after it (before any reset's step)
            scene = venv.scene()
            before = dict(tcp_z=round(float(scene["tcp_pos"][0, 2]), 4), tilt_deg=round(float(tilt_deg(scene["tcp_quat"])[0]), 1))
            out = inner(venv, obs)
            forces = task._cpu_contact_forces(task.table_scene.table, task._collision_links)
            if current.get("episode") is not None:
                last[current["episode"]] = dict(before, links={names[k]: round(float(f), 1) for k, f in
                                                               enumerate(forces) if f > threshold})
            return out

        agent.step = step

        def before_step(venv, running):
            current["episode"] = running[0].index if running[0] is not None else None

        with E.sampling_seed(cfg["seed"]):
            records = E.run_episodes(venv, agent, episodes, before_step=before_step)
    finally:
        env.close()
    hits = [dict(episode=r["index"], **last[r["index"]]) for r in records if r["fail_table_collision"]]
    tilts = [h["tilt_deg"] for h in hits]
    return dict(checkpoint=checkpoint, suite=suite, episodes=len(records), overrides=overrides,
                success=sum(r["success"] for r in records), dropped=sum(r["fail_dropped"] for r in records),
                table_collisions=len(hits), tilt_deg_median=statistics.median(tilts) if tilts else None,
                tilt_deg_range=[min(tilts), max(tilts)] if tilts else None, collisions=hits)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--suite", default="hard")
    p.add_argument("--episodes", default="0-29", help='indices in the suite: "0-29" or "3,7,9"')
    p.add_argument("overrides", nargs="*", help="eval.py's key=value overrides")
    args = p.parse_args()
    print(json.dumps(trace(args.checkpoint, args.suite, episode_range(args.episodes), args.overrides), indent=1))


if __name__ == "__main__":
    main()
