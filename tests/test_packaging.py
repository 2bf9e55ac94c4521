"""The wheel: installed non-editable into a fresh venv it registers the IDs from any directory and
puts nothing but o3f_maniskill into site-packages; the entry points refuse what is not built."""

import shutil
import subprocess
import sys
import sysconfig
import venv
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    out = tmp_path_factory.mktemp("dist")
    src = tmp_path_factory.mktemp("src") / "o3f-maniskill"
    # a copy, so setuptools' in-tree build/ and egg-info never land in (or come from) the checkout
    shutil.copytree(REPO, src, ignore=shutil.ignore_patterns(".venv", ".git", "build", "*.egg-info", "runs", "__pycache__",
                                                            "*.so"))  # the OET kernel: built from source below
    # --no-isolation: build with this venv's setuptools, no registry access needed
    subprocess.run([sys.executable, "-m", "build", "--wheel", "--no-isolation", "--outdir", str(out), str(src)],
                   check=True, capture_output=True)
    (path,) = out.glob("o3f_maniskill-*.whl")
    return path


def test_wheel_holds_only_the_o3f_maniskill_package(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    tops = {n.split("/")[0] for n in names}
    assert tops == {"o3f_maniskill", next(t for t in tops if t.endswith(".dist-info"))}
    for needed in ("o3f_maniskill/tasks/grasp.py", "o3f_maniskill/tasks/table.py", "o3f_maniskill/agents/__init__.py",
                   "o3f_maniskill/configs/env/O3FGrasp-v0.yaml", "o3f_maniskill/configs/train.yaml"):
        assert needed in names, needed
    assert any(n.startswith("o3f_maniskill/_oet_kernel.") and n.endswith(".so") for n in names)  # compiled


def test_wheel_in_a_fresh_venv_registers_and_runs_from_tmp(wheel, tmp_path):
    target = tmp_path / "venv"
    venv.EnvBuilder(with_pip=True).create(target)
    py = target / "bin" / "python"
    subprocess.run([str(py), "-m", "pip", "install", "-q", "--no-deps", "--no-index", str(wheel)], check=True)
    # The heavy dependencies (torch, ManiSkill, SAPIEN) come from this test venv's site-packages
    # through a .pth line: reinstalling them would test pip, not our wheel. .pth files inside that
    # directory (our editable install's finder among them) are not processed from there.
    site = Path(subprocess.check_output([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                                        text=True).strip())
    (site / "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    code = (
        "import gymnasium as gym, o3f_maniskill, importlib.util\n"
        f"assert o3f_maniskill.__file__.startswith({str(site)!r}), o3f_maniskill.__file__\n"
        "assert importlib.util.find_spec('tasks') is None and importlib.util.find_spec('agents') is None\n"
        "env = gym.make('O3FGrasp-v0', sim_backend='physx_cpu', render_backend='none')\n"
        "obs, _ = env.reset(seed=0)\n"
        "import torch, importlib.util\n"  # the OET's C kernel came with the wheel and runs
        "kernel = importlib.util.find_spec('o3f_maniskill._oet_kernel').origin\n"
        f"assert kernel.startswith({str(site)!r}), kernel\n"
        "from o3f_maniskill.oet import OETGrid, voxelize\n"
        "g = voxelize(torch.zeros(1, 1, 3), torch.tensor([[[1.0, 0, 0, 0]]]), torch.full((1, 1, 3), 0.05),\n"
        "             torch.tensor([[6]]), OETGrid((-0.1, -0.1, -0.1), (0.1, 0.1, 0.1), 0.02), cpu_backend='c')\n"
        "assert int(g.sum()) == 6 * 6 ** 3, int(g.sum())\n"  # centres -0.05..0.05: the faces' count (inclusive)
        "print('OK', tuple(obs.shape))\n"
    )
    res = subprocess.run([str(py), "-c", code], cwd="/tmp", capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert res.stdout.startswith("OK")
    top = {p.name.split("-")[0].split(".")[0] for p in site.iterdir()}
    assert "tasks" not in top and "agents" not in top


def test_eval_without_any_run_says_so_in_one_line(tmp_path):
    # checkpoint=newest (make eval with no ARGS) in a folder with no runs/
    res = subprocess.run([sys.executable, str(REPO / "eval.py"), "env=O3FGrasp-v0"], capture_output=True, text=True,
                         cwd=tmp_path)
    assert res.returncode == 2
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "checkpoint=newest: no run with a checkpoint under 'runs/O3FGrasp-v0'" in lines[0]


def test_newest_checkpoint_of_any_run_of_the_env(tmp_path, monkeypatch):
    import os

    from o3f_maniskill.evaluation import newest_run_checkpoint, resolve_checkpoints

    files = [tmp_path / "O3FGrasp-v0" / run / f"model_{i}.pt" for run, i in
             (("o3f_cpu/a", 9), ("o3f_cpu/b", 2), ("mine", 5))]
    for age, f in zip((30, 10, 20), files):  # seconds old: b's model_2.pt is the newest
        f.parent.mkdir(parents=True)
        f.write_bytes(b"")
        os.utime(f, (1e9 - age, 1e9 - age))
    (tmp_path / "O3FCollect-v0" / "x").mkdir(parents=True)
    (tmp_path / "O3FCollect-v0" / "x" / "model_1.pt").write_bytes(b"")  # another env's run, written last
    assert newest_run_checkpoint("O3FGrasp-v0", tmp_path) == files[1]
    assert resolve_checkpoints(str(files[2])) == [files[2]]
    monkeypatch.chdir(tmp_path.parent)  # checkpoint=newest looks under runs/ of the working folder
    (tmp_path.parent / "runs").mkdir(exist_ok=True)
    (tmp_path.parent / "runs" / "O3FGrasp-v0").symlink_to(tmp_path / "O3FGrasp-v0", target_is_directory=True)
    assert [p.resolve() for p in resolve_checkpoints("newest", "O3FGrasp-v0")] == [files[1].resolve()]


def test_unknown_env_id_lists_the_known_ones():
    res = subprocess.run([sys.executable, str(REPO / "train.py"), "env=Nope-v0"], capture_output=True, text=True, cwd=REPO)
    assert res.returncode != 0
    assert "Nope-v0" in res.stderr and "O3FGrasp-v0" in res.stderr
