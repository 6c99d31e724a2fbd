# Two commands do everything on a fresh machine (see README):
#   make run    set up, then run the main job on the embedded default data
#   make test   set up, then run the whole test suite
SHELL := /bin/bash
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
# A GPU user installs a CUDA build of torch into $(VENV) first; set-up keeps it.
TORCH_SPEC ?= torch==2.13.0
STAMP := $(VENV)/.ffinet-installed

.PHONY: setup run test test-fast bench clean-cache

setup: $(STAMP)

$(STAMP): pyproject.toml Makefile
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip setuptools wheel
	$(PY) -c "import torch" 2>/dev/null || $(PY) -m pip install -q "$(TORCH_SPEC)"
	$(PY) -m pip install -q numpy scipy
	@# torch-scatter / torch-cluster are source-only on PyPI: build them against the installed
	@# torch. Both turn ninja off in their setup.py, so setuptools compiles their C++ extensions one
	@# file at a time unless build_ext runs in parallel: DIST_EXTRA_CONFIG hands it `parallel = nproc`,
	@# and the two packages build side by side, so every core stays busy until both are done.
	@# pip's wheel cache makes a rebuild instant.
	@set -e; \
	if ! $(PY) -c "import torch_scatter, torch_cluster" 2>/dev/null; then \
	  jobs=$$(nproc); \
	  printf '[build_ext]\nparallel = %s\n' $$jobs > $(VENV)/build-parallel.cfg; \
	  echo "building torch-scatter and torch-cluster against $$($(PY) -c 'import torch; print(torch.__version__)'), $$jobs compile jobs each (about 15 min on 2 cores the first time)"; \
	  export DIST_EXTRA_CONFIG="$(abspath $(VENV))/build-parallel.cfg"; \
	  $(PY) -m pip install -q --no-build-isolation torch-scatter > $(VENV)/build-scatter.log 2>&1 & p1=$$!; \
	  $(PY) -m pip install -q --no-build-isolation torch-cluster > $(VENV)/build-cluster.log 2>&1 & p2=$$!; \
	  wait $$p1 || { cat $(VENV)/build-scatter.log; exit 1; }; \
	  wait $$p2 || { cat $(VENV)/build-cluster.log; exit 1; }; \
	fi
	$(PY) -m pip install -q --no-build-isolation -e ".[test,sim]"
	$(PY) -c "import torch, torch_geometric, torch_scatter, torch_cluster, av2, ffinet_pyg; print('ffinet-pyg ready: torch', torch.__version__, '| PyG', torch_geometric.__version__)"
	touch $@

# the real Argoverse 2 scenes beside the project, where they are: the main job adds a table for each
ALSO_EVAL ?= $(wildcard ../shared/data/av2 ../shared/data/av2-more)

run: $(STAMP)
	$(PY) -m ffinet_pyg.main $(if $(strip $(ALSO_EVAL)),--also-eval $(ALSO_EVAL))

test: $(STAMP)
	$(PY) -m pytest -q

test-fast: $(STAMP)
	$(PY) -m pytest -q -m "not slow"

bench: $(STAMP)
	mkdir -p benchmarks/results
	$(PY) benchmarks/graph_build.py --out benchmarks/results/graph_build.json
	$(PY) benchmarks/model_cost.py --out benchmarks/results/model_cost.json
