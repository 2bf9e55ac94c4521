"""The benchmark scripts run and write their JSON (figures are for the note, not asserted here)."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from o3f_maniskill.oet import CPU_ARRAYS

REPO = Path(__file__).resolve().parents[1]


def _run(script, *args):
    subprocess.run([sys.executable, str(REPO / "benchmarks" / script), *args], check=True, capture_output=True,
                   cwd=REPO, timeout=300)


def test_sim_throughput_writes_the_layers_share_for_every_task(tmp_path):
    out = tmp_path / "sim.json"
    _run("sim_throughput.py", "--steps", "5", "--rounds", "1", "--out", str(out))
    r = json.loads(out.read_text())
    assert set(r["tasks"]) == {"O3FGrasp-v0", "O3FCollect-v0", "O3FMobileGrasp-v0"}
    assert r["pick_cube"]["raw_env_steps_per_s"] > 0
    for row in r["tasks"].values():
        assert row["raw_env_steps_per_s"] > 0 and row["o3f_env_steps_per_s"] > 0
        # the layer's share measured inside the O3F steps (what the target is checked on) and between rounds
        assert 0 < row["layer_share_in_step"] < 1 and row["layer_share_of_step"] < 1
        assert row["layer_target_met"] == (row["layer_share_in_step"] <= 0.10)
        seconds_per_step = r["num_envs"] / row["o3f_env_steps_per_s"]  # one round: the medians are its figures
        assert row["layer_ms_per_step"] == pytest.approx(1e3 * seconds_per_step * row["layer_share_in_step"])
        assert row["layer_share_with_teacher"] < 1 and 0 < row["layer_share_in_step_with_teacher"] < 1  # distillation's
    assert r["targets"]["o3f_layer_at_most_10pct_of_a_step"] == all(row["layer_target_met"] for row in r["tasks"].values())


def test_oet_throughput_writes_rows_for_both_voxel_sizes(tmp_path):
    out = tmp_path / "oet.json"
    _run("oet_throughput.py", "--batches", "1", "2", "--rounds", "1", "--seconds", "0.02", "--out", str(out))
    r = json.loads(out.read_text())
    rows = {(row["voxel_size"], row["batch"]): row for row in r["results"]}
    assert set(rows) == {(0.01, 1), (0.01, 2), (0.02, 1), (0.02, 2)}
    assert rows[(0.02, 1)]["bytes_per_grid"] == 25 * 35 * 17 and rows[(0.01, 2)]["bytes_per_grid"] == 50 * 70 * 34
    assert 0 < rows[(0.02, 1)]["oet_share_of_env_step"] and "speedup" in rows[(0.02, 2)]
    assert r["memcpy_bytes_per_s"] > 0 and "host_syncs_per_call" not in rows[(0.02, 2)]  # a CUDA figure
    for row in rows.values():  # the grids' bytes per second against this run's memcpy
        assert row["bytes_per_s"] == row["grids_per_s"] * row["bytes_per_grid"]
        assert row["share_of_memcpy"] == row["bytes_per_s"] / r["memcpy_bytes_per_s"]
    assert set(r["targets"]) >= {"cpu_b64_2cm_speedup_at_least_10", "cpu_b1024_1cm_at_least_10pct_of_memcpy",
                                 "oet_share_of_step_at_most_5pct"}
    assert r["targets"]["cpu_1cm_speedup_at_least_1"]["B=64"] is None  # not measured at B = 1, 2
    for row in rows.values():  # the default back end (the C kernel) and, beside it, the array algorithm's two
        assert row["backend"] == CPU_ARRAYS and row["grids_per_s_numpy" if CPU_ARRAYS != "numpy" else "grids_per_s_torch"] > 0
        assert row["speedup_torch"] * row["reference_cpu_grids_per_s"] == pytest.approx(row["grids_per_s_torch"])


def test_learning_smoke_runs_both_phases_and_writes_json_and_png(tmp_path):
    out = tmp_path / "results"
    subprocess.run([sys.executable, str(REPO / "benchmarks" / "learning_smoke.py"), "--executor-minutes", "0.01",
                    "--planner-minutes", "0.01", "--scripted-minutes", "0.01", "--eval-steps", "6", "--out", str(out), "--runs", str(tmp_path / "runs")],
                   check=True, capture_output=True, cwd=REPO, timeout=900)
    r = json.loads((out / "learning_smoke.json").read_text())
    for phase, keys in (("executor", ("untrained", "trained", "untrained_sampled", "trained_sampled")),
                        ("planner", ("trained", "random")),
                        ("scripted", ("trained", "random"))):
        for key in keys:
            assert r[phase][key]["env_steps"] == 12 and 0 <= r[phase][key]["option_success_rate"] <= 1
        assert r[phase]["train"]["stopped_by"] == "time_limit" and r[phase]["train"]["iterations"] >= 1
    assert r["planner"]["random"]["options_from"] == "random"
    assert "train.executor=scripted" in r["scripted"]["overrides"]
    assert (out / "learning_smoke.png").stat().st_size > 1000


def test_train_throughput_writes_train_and_sim_rates_per_agent_and_mode_with_a_profile(tmp_path):
    out = tmp_path / "train.json"
    _run("train_throughput.py", "--agents", "ppo_cpu", "o3f_cpu", "o3f_cpu:distill", "--seconds", "4", "--num-envs", "1",
         "--profile", "--out", str(out))
    r = json.loads(out.read_text())
    assert set(r["agents"]) == {"ppo_cpu", "o3f_cpu", "o3f_cpu:distill"} and r["sim_only_env_steps_per_s"] > 0
    assert [r["agents"][a]["mode"] for a in ("ppo_cpu", "o3f_cpu", "o3f_cpu:distill")] == ["flat", "joint", "distill"]
    for row in r["agents"].values():
        assert row["iterations"] >= 1 and row["train_over_sim"] == row["env_steps_per_s"] / r["sim_only_env_steps_per_s"]
        prof = row["profile_s"]
        assert 0 < prof["sim_and_worker_ipc"] < prof["total"] and 0 < prof["act"] < prof["total"]
    assert r["agents"]["o3f_cpu:distill"]["profile_s"]["distill_update"] > 0
    assert r["agents"]["o3f_cpu"]["profile_s"]["oet"] > 0 and "distill_update" not in r["agents"]["o3f_cpu"]["profile_s"]
    assert r["targets"]["gpu_train_at_least_70pct_of_sim"] is None  # a GPU target, not judged on CPU


def test_vpg_throughput_writes_train_and_primitive_rates(tmp_path):
    out = tmp_path / "vpg.json"
    _run("vpg_throughput.py", "--seconds", "4", "--num-envs", "1", "--out", str(out))
    r = json.loads(out.read_text())
    assert r["agent"] == "vpg" and r["decisions"] >= 1 and r["train_decisions_per_s"] > 0
    assert r["steps_per_decision"] == 86 and r["primitives_only_env_steps_per_s"] > 0
    assert r["train_over_primitives"] == r["train_decisions_per_s"] / r["primitives_only_decisions_per_s"]


def test_scaling_writes_rates_memory_storage_and_a_plot(tmp_path):
    out = tmp_path / "scaling.json"
    _run("scaling.py", "--num-envs", "1", "--seconds", "1", "--out", str(out))
    r = json.loads(out.read_text())
    row = r["rows"][0]
    assert row["num_envs"] == 1 and row["env_steps_per_s"] > 0
    assert row["peak_host_rss_bytes"] > 200 * 2**20  # this process and its sim worker
    # the 2 cm OET is 25 x 35 x 17 uint8 voxels, and most of what a stored step costs
    assert row["storage"]["oet_bytes_per_env_step"] == 25 * 35 * 17
    assert 25 * 35 * 17 < row["storage"]["bytes_per_env_step"] < 2 * 25 * 35 * 17
    assert Path(r["plot"]).stat().st_size > 1000


def test_soak_samples_every_process_and_reports_slopes(tmp_path):
    tiny = ["agent=o3f_cpu", "agent.num_steps_per_env=8", "agent.save_interval=1", "agent.keep_checkpoints=2",
            "env.task.option_steps=4", *[f"agent.{p}.{part}.encoder_cfg.channels=[2,2,2]" for p in ("executor", "planner")
                                         for part in ("actor", "critic")]]
    _run("soak.py", "--minutes", "1.0", "--every", "8", "--warmup", "0", "--out", str(tmp_path), "--", *tiny)
    r = json.loads((tmp_path / "soak.json").read_text())
    assert r["exit_status"] == 0 and len(r["samples"]) >= 3 and (tmp_path / "soak.png").is_file()
    names = set(r["rss_slope_pct_per_hour"])
    assert {"main", "worker0", "worker1"} <= names  # the two sim workers, apart from multiprocessing's tracker
    assert r["keep_checkpoints"] == 2 and r["max_checkpoints"] <= 3 and r["folder_within_target"]


def test_update_layout_times_both_layouts_side_by_side(tmp_path):
    out = tmp_path / "layout.json"
    _run("update_layout.py", "--batch", "8", "--rounds", "1", "--out", str(out))
    r = json.loads(out.read_text())
    assert r["grid"] == [25, 35, 17] and r["batch"] == 8
    for layout in ("default", "channels_last"):
        assert r["seconds_median"][layout]["update"] > 0 and r["seconds_median"][layout]["act"] > 0
    med = r["seconds_median"]
    assert r["update_speedup_channels_last"] == med["default"]["update"] / med["channels_last"]["update"]


def test_contact_read_times_both_reads_and_checks_they_agree(tmp_path):
    out = tmp_path / "contact.json"
    _run("contact_read.py", "--calls", "3", "--rounds", "1", "--warmup", "40", "--out", str(out))
    rows = json.loads(out.read_text())["rows"]
    assert [r["env_id"] for r in rows] == ["O3FGrasp-v0", "O3FCollect-v0", "O3FMobileGrasp-v0"]
    for r in rows:
        assert r["pairwise_ms"] > 0 and r["one_walk_ms"] > 0
        assert r["speedup"] == pytest.approx(r["pairwise_ms"] / r["one_walk_ms"], rel=1e-12)  # ms: both x 1e3, rounded
        assert r["links"] >= 10  # the Panda's links, the Fetch's more
        assert r["warmup_steps_with_table_contact"] >= 1  # the reads were compared with the robot on the table
        assert r["is_grasping_ms"] > 0 and r["grasping_ms"] > 0
