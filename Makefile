# make test / make train / make eval / make bench / make smoke: each creates .venv and installs the project on first use.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
# CPU installs pin torch 2.13.0; on a GPU machine install your CUDA torch into .venv first
# (or pass TORCH="torch==X.Y.Z" with an index that serves CUDA builds): an importable torch is kept.
TORCH ?= torch==2.13.0
STAMP := $(VENV)/.o3f-installed

.PHONY: test train eval bench smoke vulkan install clean

$(STAMP): pyproject.toml o3f_maniskill/_oet_kernel.c
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	@$(PY) -c "import torch" 2>/dev/null || $(PY) -m pip install -q "$(TORCH)"
	$(PY) -m pip install -q -e ".[test]"
	@$(PY) -c "import importlib.util as u, sys; sys.exit(u.find_spec('o3f_maniskill._oet_kernel') is None)" || \
		echo "WARNING: the OET's C kernel did not build (no C compiler?): CPU voxelisation will fail; install gcc and rerun make install, or export O3F_OET_CPU=numpy"
	@touch $(STAMP)

install: $(STAMP)

vulkan:
	@bash scripts/ensure_vulkan.sh

test: install vulkan
	$(PY) -m pytest -q

# make train: without CUDA the CPU recipe (agent o3f_cpu: distill 137.5k -> planner 112.5k env steps,
# ~2.2 h expected on 2 cores; the first shares, 100k -> 150k, ran 1 h 56 min end to end), with CUDA the
# paper's (agent o3f); ARGS="resume=true" continues the newest run at any stage; ARGS="env=O3FCollect-v0":
# its CPU recipe, a planner over pretrained/O3FGrasp-v0's executor (~2.5 h expected, 67 min measured on a
# fast day); ARGS="env=O3FMobileGrasp-v0": the Fetch's (agent o3f_cpu_mobile: distill on the arm's twist ->
# planner, 24 min measured on a fast day)
train: install vulkan
	$(PY) train.py env=O3FGrasp-v0 $(ARGS)

# make eval: the newest run of O3FGrasp-v0 on the test set; ARGS="checkpoint=pretrained/O3FGrasp-v0 eval.video=true"
eval: install vulkan
	$(PY) eval.py env=O3FGrasp-v0 $(ARGS)

bench: install vulkan
	$(PY) benchmarks/sim_throughput.py
	$(PY) benchmarks/oet_throughput.py
	$(PY) benchmarks/train_throughput.py
	$(PY) benchmarks/vpg_throughput.py
	$(PY) benchmarks/contact_read.py

# the learning evidence of docs/results.md (~40 minutes on 2 cores)
smoke: install vulkan
	$(PY) benchmarks/learning_smoke.py

clean:
	rm -rf $(VENV) build dist *.egg-info
