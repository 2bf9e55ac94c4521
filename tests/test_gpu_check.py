"""The prepared GPU check: scripts/prepare_gpu_check.sh builds the carried files (for this Python, so
that they can be tried here) within the device tool's 64 MiB, and scripts/gpu_check.sh installs from
them alone into its own target folder, from which everything then imports, and runs the gpu tests
(which skip without CUDA)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def test_prepared_files_fit_and_install_offline(tmp_path):
    carried, site, out = tmp_path / "carried", tmp_path / "site", tmp_path / "out"
    pyver = f"{sys.version_info[0]}.{sys.version_info[1]}"
    env = dict(os.environ, GPU_CHECK_DIR=str(carried))
    res = subprocess.run(["bash", "scripts/prepare_gpu_check.sh", pyver], cwd=REPO, env=env, capture_output=True,
                         text=True, timeout=900)
    assert res.returncode == 0, res.stderr[-3000:]
    manifest = json.loads((carried / "manifest.json").read_text())
    assert manifest["python"] == pyver and manifest["total_mib"] <= 64
    names = {w.split("-")[0].lower() for w in manifest["wheels"]}
    assert {"rsl_rl_lib", "gymnasium", "tensordict", "hydra_core"} <= names and "torch" not in names
    assert (carried / "sapien.tar.xz").is_file() and (carried / "mani_skill.tar.xz").is_file()

    env = dict(os.environ, GPU_CHECK_DIR=str(carried), GPU_CHECK_SITE=str(site), OUT=str(out), PYTHON=sys.executable,
               GPU_CHECK_STEPS="install tests", PIP_NO_INDEX="1")
    res = subprocess.run(["bash", "scripts/gpu_check.sh"], cwd=REPO, env=env, capture_output=True, text=True,
                         timeout=900)
    status = json.loads((out / "status.json").read_text())
    assert res.returncode == 0 and status["install"]["rc"] == 0, (out / "install.log").read_text()[-3000:]
    assert status["tests"]["rc"] == 0
    where = subprocess.run([sys.executable, "-c", "import o3f_maniskill, sapien, mani_skill, rsl_rl; "
                            "print(o3f_maniskill.__file__, sapien.__file__, mani_skill.__file__, rsl_rl.__file__)"],
                           cwd=REPO, env=dict(os.environ, PYTHONPATH=str(site), PYTHONSAFEPATH="1"),
                           capture_output=True, text=True, timeout=120)
    assert where.returncode == 0, where.stderr[-2000:]
    assert all(p.startswith(str(site)) for p in where.stdout.split())  # the carried copies, not this venv's
    # only the robots the tasks use came along
    assert not (site / "mani_skill" / "assets" / "robots" / "xarm7").exists()
    assert (site / "mani_skill" / "assets" / "robots" / "panda" / "panda_v2.urdf").is_file()


# docs/results.md's rule: a measurement's file over this size is committed gzip-compressed (.gz), since the
# tracked tree travels with the GPU check, inside the device tool's 64 MiB (it went over twice as CSVs piled up)
RESULTS_FILE_LIMIT = 100_000


def test_large_result_files_are_committed_compressed():
    try:
        listed = subprocess.run(["git", "ls-files", "-z", "docs/results"], cwd=REPO, capture_output=True, timeout=60)
    except FileNotFoundError:
        pytest.skip("no git on PATH: nothing tracked to check")
    if listed.returncode != 0:  # not a git checkout (an unpacked archive): nothing tracked to check
        pytest.skip(f"git ls-files failed here: {listed.stderr.decode().strip()[:200]}")
    paths = [REPO / p for p in listed.stdout.decode().split("\0") if p]
    assert paths, "git lists no files under docs/results"
    text = (".csv", ".json", ".txt", ".md", ".jsonl", ".log")
    big = [f"{p.relative_to(REPO)} ({p.stat().st_size:,} bytes)" for p in paths
           if p.is_file() and p.suffix in text and p.stat().st_size > RESULTS_FILE_LIMIT]
    assert not big, f"over {RESULTS_FILE_LIMIT:,} bytes: gzip -9n them and name the .gz in the docs: {big}"
