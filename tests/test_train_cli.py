"""train.py end to end on CPU workers at tiny sizes: a run stopped by SIGTERM saves a checkpoint and
exits with the signal's status without a traceback, resume=true continues its counters, bad input
gets one clear line, a second train.py on the same run folder is refused."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from o3f_maniskill.config import load_agent_config

REPO = Path(__file__).resolve().parents[1]
TINY = [
    "agent=o3f_cpu", "train.num_envs=1", "train.backend=cpu", "train.progress=false", "agent.num_steps_per_env=8",
    "agent.save_interval=1", "env.task.option_steps=4", "env.task.level=easy", "agent.planner.decisions_per_update=2",
    "agent.planner.buffer_rows_per_env=4",
    *[f"agent.{lv}.{part}.encoder_cfg.channels=[2,2,2]" for lv in ("executor", "planner") for part in ("actor", "critic")],
    *[f"agent.{lv}.{part}.hidden_dims=[16]" for lv in ("executor", "planner") for part in ("actor", "critic")],
    *[f"++agent.{lv}.algorithm.num_learning_epochs=1" for lv in ("executor", "planner")],
]


def train_py(*args, **kw):
    """train.py with exactly these arguments, as a subprocess with its output piped."""
    return subprocess.Popen([sys.executable, str(REPO / "train.py"), *args], cwd=REPO, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, **kw)


def train(*args, **kw):
    return train_py(*TINY, *args, **kw)


def _start_and_stop(run, how):
    """Start a long run, wait for its first checkpoint, stop it the way `how` says."""
    proc = train("train.total_steps=100000", f"run_dir={run}", "train.mode=joint", start_new_session=True)
    deadline = time.time() + 240
    while not list(run.glob("model_*.pt")) and time.time() < deadline and proc.poll() is None:
        time.sleep(0.5)
    assert proc.poll() is None, proc.communicate()[1][-3000:]
    # a cluster's time limit and Ctrl-C both reach the whole process group, sim workers included
    os.killpg(proc.pid, getattr(signal, how))
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + getattr(signal, how), err[-3000:]  # the documented status of a requested stop
    assert "Traceback" not in err and "Error" not in err, err[-3000:]  # one line, no traceback
    assert f"train.py: stopped by {how}" in err and "continue with resume=true" in err
    return out


@pytest.mark.parametrize("how", ["SIGTERM", "SIGINT"])
def test_a_stopped_run_saves_and_resume_continues(tmp_path, how):
    run = tmp_path / "run"
    out = _start_and_stop(run, how)
    summary = json.loads((run / "summary.json").read_text())
    assert summary["stopped_by"] == how and summary["env_steps"] >= 8
    assert Path(summary["checkpoint"]).is_file()
    assert "backend cpu" in out and "expected ~" in out  # the start-up line

    steps = summary["env_steps"]
    proc = train(f"train.total_steps={steps + 16}", f"run_dir={run}", "resume=true", "train.mode=joint")
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err[-3000:]
    assert f"resumed from {run}" in out
    again = json.loads((run / "summary.json").read_text())
    assert again["env_steps"] == steps + 16 and again["iterations"] == summary["iterations"] + 2
    assert again["stopped_by"] is None


@pytest.mark.parametrize("override, needle", [
    ("train.mode=flying", "train.mode='flying'"),
    ("train.backend=tpu", "train.backend='tpu'"),
    ("resume=/nonexistent/run", "resume='/nonexistent/run'"),
    ("agent.save_interval=0", "save_interval=0"),
    ("train.executor=oracle", "train.executor='oracle'"),
    ("train.update_threads=0", "train.update_threads=0"),
])
def test_bad_input_gets_one_clear_line(override, needle):
    proc = train(override, "train.total_steps=8")
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 2
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and needle in lines[0], err[-2000:]


def test_a_fresh_run_refuses_a_folder_that_holds_checkpoints(tmp_path):
    (tmp_path / "model_3.pt").write_bytes(b"")
    proc = train("train.total_steps=8", f"run_dir={tmp_path}")
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 2 and "already holds checkpoints" in err and "resume=true" in err


def test_a_second_train_py_on_the_same_run_folder_is_refused(tmp_path):
    holder = subprocess.Popen([sys.executable, "-c", (
        "import sys, time; from o3f_maniskill.agents.run_lock import RunLock\n"
        f"with RunLock({str(tmp_path)!r}):\n    print('locked', flush=True); time.sleep(120)")],
        cwd=REPO, text=True, stdout=subprocess.PIPE)
    try:
        assert holder.stdout.readline().strip() == "locked"
        proc = train("train.total_steps=8", f"run_dir={tmp_path}")
        _, err = proc.communicate(timeout=300)
        assert proc.returncode == 2 and "is in use by another train.py" in err and f"pid {holder.pid}" in err, err
    finally:
        holder.kill()  # a killed holder leaves no stale lock: the OS drops it
        holder.wait()
    from o3f_maniskill.agents.run_lock import RunLock

    with RunLock(tmp_path):
        pass


def test_agent_auto_picks_the_cpu_recipe_without_cuda_and_takes_agent_overrides(tmp_path):
    run = tmp_path / "auto"
    args = [a for a in TINY if a != "agent=o3f_cpu"]  # agent=auto, the default
    proc = subprocess.Popen([sys.executable, str(REPO / "train.py"), *args, "train.total_steps=8", f"run_dir={run}",
                             "agent.distill.student_std=0.07"], cwd=REPO, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=dict(os.environ, CUDA_VISIBLE_DEVICES=""))
    out, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err[-3000:]
    shares = " -> ".join(f"{name} {round(share * 8)}" for name, share in load_agent_config("o3f_cpu")["stages"])
    assert "agent auto -> o3f_cpu: no CUDA device" in out and f"mode sequential ({shares} env steps)" in out
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    assert cfg["agent"]["name"] == "o3f_cpu" and cfg["agent"]["distill"]["student_std"] == 0.07
    assert (run / "command.txt").read_text().strip().endswith("agent=o3f_cpu")  # the pick, to replay it anywhere


def test_agent_auto_on_collect_trains_a_planner_over_the_shipped_grasping_executor(tmp_path):
    """`python train.py env=O3FCollect-v0` without CUDA: the env's CPU recipe (o3f_cpu_collect), a planner with
    the select map and free goals over pretrained/O3FGrasp-v0's executor, frozen (paper V)."""
    import torch

    from o3f_maniskill.agents.checkpoint import load_checkpoint, newest_checkpoint

    run = tmp_path / "collect"
    tiny_planner = [  # the executor is the shipped one: its sizes stay
        "train.num_envs=1", "train.backend=cpu", "train.progress=false", "agent.save_interval=1",
        "env.task.option_steps=4", "env.task.max_options=2", "agent.planner.decisions_per_update=2",
        "agent.planner.buffer_rows_per_env=4", "++agent.planner.algorithm.num_learning_epochs=1",
        *[f"agent.planner.{part}.encoder_cfg.channels=[2,2,2]" for part in ("actor", "critic")],
        *[f"agent.planner.{part}.hidden_dims=[16]" for part in ("actor", "critic")],
    ]
    proc = train_py("env=O3FCollect-v0", *tiny_planner, "train.total_steps=48", f"run_dir={run}",
                    env=dict(os.environ, CUDA_VISIBLE_DEVICES=""))
    out, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err[-3000:]
    assert "agent auto -> o3f_cpu_collect: no CUDA device" in out and "mode planner (48 env steps)" in out
    assert "the CPU recipe for collecting" in out and "expected ~42 env steps/s (planner)" in out  # the agent's own speed
    assert "executor from pretrained/O3FGrasp-v0 (frozen)" in out
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    assert cfg["agent"]["name"] == "o3f_cpu_collect" and cfg["train"]["executor_checkpoint"] == "pretrained/O3FGrasp-v0"
    assert cfg["o3f"]["options"]["free_goals"]["enabled"] is True  # eval.py reads the layer from here
    assert cfg["agent"]["planner"]["actor"]["select_head"] == {"group": "oet"}
    summary = json.loads((run / "summary.json").read_text())
    assert summary["mode"] == "planner" and summary["planner_updates"] >= 1
    trained = load_checkpoint(newest_checkpoint(run))["executor"]["actor_state_dict"]
    shipped = load_checkpoint(newest_checkpoint(REPO / "pretrained" / "O3FGrasp-v0"))["executor"]["actor_state_dict"]
    assert trained.keys() == shipped.keys() and all(torch.equal(trained[k], shipped[k]) for k in shipped)


def test_agent_auto_on_mobile_grasp_distills_the_fetch_teacher_on_arm_twists(tmp_path):
    """`python train.py env=O3FMobileGrasp-v0` without CUDA: the env's CPU recipe (o3f_cpu_mobile) with its
    own env.task setting, the arm's twist (12-D Fetch actions), which config.yaml records for eval.py."""
    from o3f_maniskill.agents.checkpoint import load_checkpoint, newest_checkpoint

    run = tmp_path / "mobile"
    args = [a for a in TINY if a not in ("agent=o3f_cpu", "env.task.level=easy")]  # agent=auto; the Fetch has no levels
    proc = train_py("env=O3FMobileGrasp-v0", *args, "train.total_steps=16", f"run_dir={run}",
                    env=dict(os.environ, CUDA_VISIBLE_DEVICES=""))
    out, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err[-3000:]
    assert "agent auto -> o3f_cpu_mobile: no CUDA device" in out and "the CPU recipe for the Fetch" in out
    assert "agent o3f_cpu_mobile trains with env.task control_mode=pd_ee_twist (its `task`" in out
    assert "mode sequential (distill 9 -> planner 7 env steps)" in out
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    assert cfg["agent"]["name"] == "o3f_cpu_mobile" and cfg["env"]["task"]["control_mode"] == "pd_ee_twist"
    assert cfg["agent"]["distill"]["sampler_modes"].count("unblock") == 3
    states = cfg["o3f"]["states"]  # the recipe's o3f block, in the run's O3F config
    assert states["gripper_fine_range"] == 0.03 and states["goal_fine_range"] == 0.03
    assert cfg["o3f"]["options"]["rest_goals"] is True
    std = load_checkpoint(newest_checkpoint(run))["executor"]["actor_state_dict"]["distribution.std_param"]
    assert std.numel() == 12  # one an action: the arm's twist (6), gripper, head pan and tilt, torso, base (2)


def test_the_command_lines_env_task_wins_over_a_recipes_task():
    """An agent's `task` goes in before the command line's overrides: env.task.control_mode given there stays,
    and the start-up line says so (an invalid seed then stops train.py before any env starts)."""
    proc = train_py("env=O3FMobileGrasp-v0", "agent=o3f_cpu_mobile", "env.task.control_mode=pd_ee_delta_pos",
                    "train.backend=cpu", "seed=-1")
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 2 and "seed=-1" in err, err[-2000:]
    assert ("agent o3f_cpu_mobile trains with env.task control_mode=pd_ee_twist (the command line's "
            "'pd_ee_delta_pos' instead)") in out
    # a task key the env config lacks: one line naming the agent's block
    proc = train_py("env=O3FMobileGrasp-v0", "agent=o3f_cpu_mobile", "+agent.task.no_such_key=1", "train.backend=cpu")
    _, err = proc.communicate(timeout=300)
    lines = [line for line in err.splitlines() if line.strip()]
    assert proc.returncode == 2 and len(lines) == 1, err[-2000:]
    assert "the task block of agent 'o3f_cpu_mobile'" in lines[0] and "no_such_key" in lines[0]


def test_a_recipes_task_block_becomes_overrides_that_hydra_reads_back_as_they_were():
    from hydra.core.override_parser.overrides_parser import OverridesParser

    sys.path.insert(0, str(REPO))
    from train import task_overrides

    task = {"control_mode": "pd_joint_delta_pos", "max_options": 8, "lift_height": 0.1, "scene": None,
            "report_object_grasps": True, "table_size": [0.4, 0.84], "names": ["a b", "c"], "deep": {"x": -1}}
    overrides = task_overrides(task)
    parsed = {o.key_or_group: o.value() for o in OverridesParser.create().parse_overrides(overrides)}
    assert parsed == {"env.task.control_mode": "pd_joint_delta_pos", "env.task.max_options": 8,
                      "env.task.lift_height": 0.1, "env.task.scene": None, "env.task.report_object_grasps": True,
                      "env.task.table_size": [0.4, 0.84], "env.task.names": ["a b", "c"], "env.task.deep.x": -1}
    for bad in ("it's", "a\\b", float("inf"), [{"a": 1}], {}):
        with pytest.raises(ValueError, match=r"agent.task.k=.*a string without quotes"):
            task_overrides({"k": bad})


def test_a_recipes_own_executor_and_o3f_settings_yield_to_the_command_line(tmp_path, monkeypatch):
    sys.path.insert(0, str(Path(__file__).parent))
    from test_eval import compose_cfg

    from o3f_maniskill.agents.checkpoint import CheckpointError
    from o3f_maniskill.agents.launch import _prepare, recipe_executor

    monkeypatch.chdir(REPO)
    base = ["env=O3FCollect-v0", "agent=o3f_cpu_collect", "train.num_envs=1", "train.backend=cpu", f"run_dir={tmp_path}"]
    cfg = compose_cfg("train", base)
    assert recipe_executor(cfg["train"], cfg["agent"], cfg["resume"]) == "pretrained/O3FGrasp-v0"
    assert _prepare(cfg, "O3FCollect-v0")["o3f_cfg"]["options"]["free_goals"]["enabled"] is True
    cases = [("train.executor_checkpoint=runs/mine", "runs/mine"),  # another executor
             ("train.executor=scripted", None),  # the oracle
             ("train.mode=joint", None), ("train.mode=sequential", None)]  # modes where an executor would learn
    for override, executor in cases:
        cfg = compose_cfg("train", base + [override])
        assert recipe_executor(cfg["train"], cfg["agent"], cfg["resume"]) == executor, override
    cfg = compose_cfg("train", base + ["resume=true"])  # a resume loads the executor its checkpoint holds
    assert recipe_executor(cfg["train"], cfg["agent"], cfg["resume"]) is None
    cfg = compose_cfg("train", base + ["++o3f.options.free_goals.enabled=false"])
    assert _prepare(cfg, "O3FCollect-v0")["o3f_cfg"]["options"]["free_goals"]["enabled"] is False
    assert _prepare(cfg, "O3FCollect-v0")["o3f_cfg"]["options"]["tolerance_train"] == 0.05  # the rest of the block stays
    monkeypatch.chdir(tmp_path)  # the recipe's path is from the repo's root
    with pytest.raises(CheckpointError, match=r"agent.executor_checkpoint='pretrained/O3FGrasp-v0'.*not there from.*"
                                              r"train.executor_checkpoint="):
        recipe_executor(cfg["train"], cfg["agent"], cfg["resume"])


def test_a_resume_keeps_the_planner_rules_its_run_trained_with(tmp_path):
    """agent.planner.no_repeat / skip_reached default to false, so a resume that leaves one off would turn it off:
    refused, naming the value to pass; the same values, or a folder without config.yaml, go on."""
    from o3f_maniskill.agents.launch import resume_rules

    (tmp_path / "config.yaml").write_text(yaml.safe_dump(dict(agent=dict(planner=dict(skip_reached=True)))))
    resume_rules(dict(skip_reached=True, no_repeat=False), tmp_path)
    with pytest.raises(ValueError, match=r"agent.planner.skip_reached=false: run .* trained with true; resume it with "
                                         r"agent.planner.skip_reached=true"):
        resume_rules(dict(no_repeat=False), tmp_path)
    with pytest.raises(ValueError, match="agent.planner.no_repeat=true: run .* trained with false"):
        resume_rules(dict(no_repeat=True, skip_reached=True), tmp_path)
    resume_rules(dict(no_repeat=True), tmp_path / "elsewhere")  # nothing to follow
