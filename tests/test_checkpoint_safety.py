"""Loading a checkpoint never runs code from it (torch's weights-only unpickler); what is saved is
only what that loader reads; older trusted files convert; a partial eval is written."""

import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from o3f_maniskill.agents.checkpoint import FORMAT, CheckpointError, load_checkpoint, save_checkpoint


class RunsCommand:
    """Unpickling this calls os.system: what a malicious checkpoint would carry."""

    def __init__(self, command):
        self.command = command

    def __reduce__(self):
        return (os.system, (self.command,))


def test_a_checkpoint_that_would_run_code_is_refused_and_runs_nothing(tmp_path):
    marker = tmp_path / "it_ran"
    bad = tmp_path / "model_1.pt"
    torch.save({"format": FORMAT, "executor": RunsCommand(f"touch {marker}")}, bad)
    with pytest.raises(CheckpointError, match=r"refused: it would have to run posix\.system") as err:
        load_checkpoint(bad)
    assert "convert" in str(err.value) and "--trust" in str(err.value)
    assert not marker.exists()


def test_eval_py_refuses_it_too_before_anything_runs(tmp_path):
    import yaml

    from o3f_maniskill.config import load_agent_config, load_o3f_config

    marker = tmp_path / "it_ran"
    torch.save({"format": FORMAT, "executor": RunsCommand(f"touch {marker}")}, tmp_path / "model_1.pt")
    cfg = {"env": {"env_id": "O3FGrasp-v0"}, "agent": load_agent_config("o3f_cpu"), "train": {},
           "o3f": load_o3f_config("cpu")}  # a run folder as train.py writes it, but for the checkpoint
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(cfg))
    repo = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    proc = subprocess.run([sys.executable, "eval.py", f"checkpoint={tmp_path / 'model_1.pt'}", "eval.episodes=1",
                           "eval.fixed_episodes=0", "eval.suites=[easy]", "eval.num_envs=1", "eval.progress=false",
                           f"eval.out_dir={tmp_path / 'eval'}"], cwd=repo, text=True, capture_output=True, timeout=600)
    assert proc.returncode == 2 and "refused" in proc.stderr, proc.stderr[-2000:]
    assert not marker.exists()


def test_saving_refuses_what_the_safe_loader_would_not_read(tmp_path):
    with pytest.raises(TypeError, match=r"checkpoint\['history'\]\[0\]\['loss'\] is a numpy.float32"):
        save_checkpoint(tmp_path / "model_1.pt", {"history": [{"loss": np.float32(0.5)}]})
    path = save_checkpoint(tmp_path / "model_2.pt", {"history": [{"loss": 0.5}], "w": torch.ones(2), "t": (1, None)})
    state = load_checkpoint(path)
    assert state["history"] == [{"loss": 0.5}] and torch.equal(state["w"], torch.ones(2)) and state["t"] == (1, None)


def test_an_older_trusted_file_converts_into_a_safe_one(tmp_path):
    old = tmp_path / "model_1.pt"
    torch.save({"format": FORMAT, "history": [{"loss": np.float32(0.25)}], "w": np.ones(3)}, old)
    with pytest.raises(CheckpointError, match="numpy"):
        load_checkpoint(old)
    out = subprocess.run([sys.executable, "-m", "o3f_maniskill.agents.checkpoint", "convert", str(old)],
                         capture_output=True, text=True)
    assert out.returncode == 2 and "--trust" in out.stderr  # converting unpickles: it asks first
    out = subprocess.run([sys.executable, "-m", "o3f_maniskill.agents.checkpoint", "convert", str(old), "--trust"],
                         capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    state = load_checkpoint(old)
    assert state["history"] == [{"loss": 0.25}] and torch.equal(state["w"], torch.ones(3, dtype=torch.float64))


def test_a_worker_death_in_eval_writes_the_finished_episodes_and_names_the_lost(tmp_path):
    from pathlib import Path

    from o3f_maniskill.batched_env import WorkerDied
    from o3f_maniskill.evaluation import EvalEpisode, Run, _partial

    episodes = [EvalEpisode("easy", "easy", k, 100 + k, {}) for k in range(3)]
    run = Run(Path("runs/x/model_1.pt"), "O3F", {}, "learned", {})
    done = [dict(suite="easy", level="easy", index=1, seed=101, success=True)]
    err = _partial(WorkerDied("sim worker 1 (killed by SIGKILL) died"), tmp_path, {}, run, done, episodes)
    text = (tmp_path / "episodes_partial.csv").read_text().splitlines()
    assert len(text) == 2 and "easy,easy,1,101,True" in text[1]
    assert "killed by SIGKILL" in str(err) and "lost 2" in str(err) and "easy/0, easy/2" in str(err)
