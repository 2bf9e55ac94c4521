"""train.mode=distill end to end at tiny sizes (CPU workers): rsl-rl's Distillation trains the executor's
actor from the scripted teacher, logs both policies' option success, checkpoints and resumes; its
checkpoint starts PPO fine-tuning (train.mode=executor) and is evaluated on sampled options
(eval.options), as the scripted teacher is (checkpoint=scripted)."""

import json
import subprocess
import sys

import torch

from test_train_cli import REPO, TINY, train

from o3f_maniskill.agents.checkpoint import load_checkpoint


def _eval(*args):
    return subprocess.run([sys.executable, str(REPO / "eval.py"), "eval.num_envs=1", "eval.backend=cpu",
                           "eval.progress=false", "env.task.option_steps=4", *args],
                          cwd=REPO, text=True, capture_output=True, timeout=600)


def _tags(run):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run))
    acc.Reload()
    return set(acc.Tags()["scalars"])


def _check_options(path, n):
    summary = json.loads(path.read_text())
    overall = summary["overall"]
    assert overall["options"] == n
    total = sum(overall[f"{k}_rate"] for k in ("reached", "displaced", "dropped", "table_collision", "timeout", "cut"))
    assert abs(total - 1) < 1e-9  # every option ended one way
    assert sum(v["options"] for v in summary["by_mode"].values()) == n
    assert sum(v["options"] for v in summary["by_grasp"].values()) == n and set(summary["by_grasp"]) <= {"turn", "push", "direct"}
    return summary


def test_distill_trains_resumes_fine_tunes_and_evaluates(tmp_path):
    run = tmp_path / "distill"
    proc = train("train.mode=distill", "train.total_steps=16", f"run_dir={run}",
                 "agent.distill.teacher_share=[0.5,0.5]", "agent.distill.algorithm.dataset_size=1000")
    out, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err[-3000:]
    assert "mode distill" in out
    summary = json.loads((run / "summary.json").read_text())
    assert summary["mode"] == "distill" and summary["iterations"] == 2
    assert "teacher_option_success_last_200" in summary and "student_option_success_last_200" in summary
    state = load_checkpoint(summary["checkpoint"], "cpu")
    assert "optimizer_state_dict" in state["distill"] and "actor_state_dict" in state["executor"]
    std = state["executor"]["actor_state_dict"]["distribution.std_param"]
    assert torch.allclose(std, torch.full_like(std, 0.05))  # agent.distill.student_std: Distillation never trains it
    tags = _tags(run)
    assert {"Loss/behavior", "Distill/teacher_share"} <= tags, tags
    dataset = load_checkpoint(run / "dagger_dataset.pt", "cpu")["dataset"]  # DAgger's, beside the checkpoints
    assert dataset["size"] == 16 and dataset["observations"]["oet"].dtype == torch.uint8  # 2 iterations x 8 steps

    proc = train("train.mode=distill", "train.total_steps=24", f"run_dir={run}", "resume=true",
                 "agent.distill.teacher_share=[0.5,0.5]", "agent.distill.algorithm.dataset_size=1000")
    out, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err[-3000:]
    assert f"resumed from {run}" in out and json.loads((run / "summary.json").read_text())["iterations"] == 3
    resumed = load_checkpoint(run / "dagger_dataset.pt", "cpu")["dataset"]
    assert resumed["size"] == 24 and torch.equal(resumed["labels"][:16], dataset["labels"])  # kept, then grown

    # PPO fine-tuning starts from the distilled executor
    tuned = tmp_path / "tuned"
    proc = train("train.mode=executor", "train.total_steps=8", f"run_dir={tuned}", f"train.executor_checkpoint={run}")
    out, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err[-3000:]
    assert f"executor from {run} (PPO fine-tunes it, the critic warming up first, with the teacher's behaviour term)" in out
    before = load_checkpoint(json.loads((run / "summary.json").read_text())["checkpoint"], "cpu")["executor"]
    after = load_checkpoint(json.loads((tuned / "summary.json").read_text())["checkpoint"], "cpu")
    # the critic's warm-up (agent.finetune.critic_warmup_iterations): one update, only the critic learned
    assert after["counters"]["critic_warmup_left"] == 19 and after["counters"]["fine_tuning"]
    for key, value in before["actor_state_dict"].items():
        if "normalizer" not in key:  # the observation statistics keep running
            assert torch.equal(value, after["executor"]["actor_state_dict"][key]), key
    assert any(not torch.equal(v, after["executor"]["critic_state_dict"][k])
               for k, v in before["critic_state_dict"].items())
    # the behaviour term's teacher labelled that rollout; a resume that does not repeat
    # train.executor_checkpoint still fine-tunes with it (the checkpoint's counters say so)
    assert load_checkpoint(tuned / "dagger_dataset.pt", "cpu")["dataset"]["size"] == 8
    proc = train("train.mode=executor", "train.total_steps=16", f"run_dir={tuned}", "resume=true")
    out, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err[-3000:]
    assert load_checkpoint(tuned / "dagger_dataset.pt", "cpu")["dataset"]["size"] == 16

    # the student, exported as pretrained/ ships policies, alone on sampled options; the teacher on the same ones
    shipped = tmp_path / "pretrained" / "O3FGrasp-v0"
    res = subprocess.run([sys.executable, str(REPO / "scripts" / "export_pretrained.py"), str(run), "--out", str(shipped)],
                         cwd=REPO, text=True, capture_output=True, timeout=120)
    assert res.returncode == 0, res.stderr[-3000:]
    source = json.loads((shipped / "source.json").read_text())
    assert source["checkpoint"] == "model_3.pt" and source["stage"] == "distill" and len(source["git_commit"]) == 40
    assert sorted(p.name for p in shipped.iterdir()) == ["command.txt", "config.yaml", "model_3.pt", "source.json",
                                                        "summary.json"]
    assert (shipped / "command.txt").read_text().count("python train.py") == 2  # the run and its resume
    exported = load_checkpoint(shipped / "model_3.pt", "cpu")
    assert "distill" not in exported and "optimizer_state_dict" not in exported["executor"]  # no optimiser states
    assert torch.equal(exported["executor"]["actor_state_dict"]["distribution.std_param"], std)
    # a shipped executor also serves train.executor_checkpoint (a fresh optimiser: it has none)
    proc = train("train.mode=planner", "train.total_steps=8", f"run_dir={tmp_path / 'over_shipped'}",
                 f"train.executor_checkpoint={shipped}")
    _, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err[-3000:]
    # and that planner trained on over it (train.planner_checkpoint), its networks the file's
    proc = train("train.mode=planner", "train.total_steps=8", f"run_dir={tmp_path / 'planner_on'}",
                 f"train.executor_checkpoint={shipped}", f"train.planner_checkpoint={tmp_path / 'over_shipped'}")
    out, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err[-3000:]
    assert f"planner starts from {tmp_path / 'over_shipped'}" in out
    # the student distilled on from the shipped executor, on the options that planner proposes (frozen), in
    # the planner's scenes and option ends (agent.planner.train_scenes, option_ends: o3f_cpu's easy, deploy)
    under = tmp_path / "under_planner"
    proc = train("train.mode=distill", "train.total_steps=16", f"run_dir={under}", f"train.executor_checkpoint={shipped}",
                 f"train.planner_checkpoint={tmp_path / 'over_shipped'}", "agent.distill.options=planner",
                 "agent.distill.teacher_share=[0.5,0.5]", "agent.distill.algorithm.dataset_size=1000",
                 "agent.distill.student_std=0.07")
    out, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err[-3000:]
    assert f"executor from {shipped} (the student starts from it)" in out
    assert "(it proposes the distill stage's options, frozen there)" in out
    assert "stage distill: episodes {'level': 'easy'}, options end at the deployment tolerance" in out
    planner = load_checkpoint(json.loads((tmp_path / "over_shipped" / "summary.json").read_text())["checkpoint"], "cpu")
    distilled = load_checkpoint(json.loads((under / "summary.json").read_text())["checkpoint"], "cpu")
    for part in ("actor_state_dict", "critic_state_dict"):
        for key, value in planner["planner"][part].items():
            assert torch.equal(value, distilled["planner"][part][key]), key
    # the student started from the shipped executor (its critic, which distillation never trains, is that
    # file's) with this run's action std, and learned
    for key, value in exported["executor"]["critic_state_dict"].items():
        assert torch.equal(value, distilled["executor"]["critic_state_dict"][key]), key
    student_std = distilled["executor"]["actor_state_dict"]["distribution.std_param"]
    assert torch.allclose(student_std, torch.full_like(student_std, 0.07))
    assert any(not torch.equal(v, distilled["executor"]["actor_state_dict"][k])
               for k, v in exported["executor"]["actor_state_dict"].items() if "normalizer" not in k and "std" not in k)
    assert distilled["counters"]["planner_from"].startswith(str(tmp_path / "over_shipped"))  # a resume proposes with it again
    assert "/option/no_free_spot" not in _tags(under) and "/option/no_free_spot" in _tags(run)  # the sampler's log
    # without a trained planner to propose, it refuses before any env starts
    proc = train("train.mode=distill", "train.total_steps=8", f"run_dir={tmp_path / 'no_planner'}",
                 "agent.distill.options=planner")
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 2 and "agent.distill.options=planner: a trained planner proposes" in err, err[-3000:]
    # nor on resuming a run whose planner never trained
    proc = train("train.mode=distill", "train.total_steps=32", f"run_dir={run}", "resume=true",
                 "agent.distill.options=planner")
    _, err = proc.communicate(timeout=600)
    assert proc.returncode == 2 and "this run's planner never trained and none was loaded" in err, err[-3000:]
    res = _eval(f"checkpoint={shipped}", "eval.options=3", f"eval.out_dir={tmp_path / 'student'}")
    assert res.returncode == 0, res.stderr[-3000:]
    _check_options(tmp_path / "student" / "options.json", 3)
    res = _eval("checkpoint=scripted", "eval.options=3", "eval.option_modes=[unblock]",
                f"eval.out_dir={tmp_path / 'teacher'}")
    assert res.returncode == 0, res.stderr[-3000:]
    summary = _check_options(tmp_path / "teacher" / "options.json", 3)
    assert list(summary["by_mode"]) == ["unblock"] and "Scripted teacher" in res.stdout


def test_distill_refuses_what_it_cannot_use():
    proc = train("train.mode=distill", "train.total_steps=8", "train.executor=scripted")
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 2 and "train.mode=distill trains the executor from the scripted teacher" in err, err
    res = _eval("checkpoint=scripted")
    assert res.returncode == 2 and "checkpoint=scripted" in res.stderr and "eval.options=N" in res.stderr
