"""Integration test: every ```python block in README.md and docs/*.md runs as written, pasted into
a script of its own (subprocess, this interpreter, a fresh working directory).

Illustrative pseudo-code in the docs is fenced as ```text and not run. A snippet that loads the
demo run folder (`DEMO_RUN`, the README's "Using a trained policy") gets one made first: a
one-iteration train.py run on 2 CPU workers, as the README says how to make it. Snippets that start
CPU worker processes need an `if __name__ == "__main__":` guard, which running them as scripts checks.
Marked slow: it starts the simulator (physx_cpu) in every snippet.
"""

from __future__ import annotations

import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]
DOCS = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
# an opening fence (possibly indented, in a list item) up to the closing fence at the same indent
FENCE = re.compile(r"^(?P<indent>[ \t]*)```python[ \t]*\n(?P<body>.*?)^(?P=indent)```[ \t]*$", re.S | re.M)
DEMO_RUN = "runs/O3FGrasp-v0/o3f_cpu/demo"  # relative to the snippet's working directory
DEMO_TRAIN = ["agent=o3f_cpu", "train.num_envs=2", "train.backend=cpu", "train.total_steps=128", "train.mode=joint",
              f"run_dir={DEMO_RUN}", "train.progress=false", "agent.save_interval=1"]
SNIPPET_TIMEOUT_S = 300
TRAIN_TIMEOUT_S = 300


def doc_snippets() -> list:
    params = []
    for doc in DOCS:
        text = doc.read_text()
        for m in FENCE.finditer(text):
            line = text.count("\n", 0, m.start()) + 1
            params.append(pytest.param(textwrap.dedent(m.group("body")), id=f"{doc.relative_to(REPO)}:{line}"))
    return params


SNIPPETS = doc_snippets()


def test_the_docs_have_snippets_and_the_demo_run_is_used():
    """The extraction finds the README's snippets (a broken fence pattern would pass everything)."""
    readme = [p for p in SNIPPETS if p.id.startswith("README.md:")]
    assert len(readme) >= 2, [p.id for p in SNIPPETS]
    assert any(DEMO_RUN in p.values[0] for p in readme), "the README's trained-policy snippet should load DEMO_RUN"
    assert f"run_dir={DEMO_RUN}" in (REPO / "README.md").read_text(), "the README should say how to make DEMO_RUN"


@pytest.fixture(scope="session")
def workdir(tmp_path_factory) -> Path:
    """One working directory for all snippets (the demo run is made in it once)."""
    return tmp_path_factory.mktemp("doc_snippets")


def _make_demo_run(cwd: Path) -> None:
    run = cwd / DEMO_RUN
    if list(run.glob("model_*.pt")):
        return
    proc = subprocess.run([sys.executable, str(REPO / "train.py"), *DEMO_TRAIN], cwd=cwd, capture_output=True,
                          text=True, timeout=TRAIN_TIMEOUT_S)
    assert proc.returncode == 0, f"making the demo run failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    assert list(run.glob("model_*.pt")), f"train.py wrote no checkpoint into {run}"


@pytest.mark.parametrize("code", SNIPPETS)
def test_snippet_runs_as_a_script(code: str, workdir: Path, tmp_path: Path):
    if DEMO_RUN in code:
        _make_demo_run(workdir)
    script = tmp_path / "snippet.py"
    script.write_text(code)
    proc = subprocess.run([sys.executable, str(script)], cwd=workdir, capture_output=True, text=True,
                          timeout=SNIPPET_TIMEOUT_S)
    assert proc.returncode == 0, f"snippet failed (exit {proc.returncode}):\n{code}\n--- stderr:\n{proc.stderr[-4000:]}"
