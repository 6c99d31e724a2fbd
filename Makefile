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
	@# one package after the other, so that nproc compilers run at every moment (both packages side by
	@# side, each serial, left one core idle for the last 6 of 13 minutes on 2 cores; side by side and
	@# each parallel, twice as many compilers as cores, took 1.5x the CPU time). pip's wheel cache
	@# makes a rebuild instant.
	@set -e; \
	if ! $(PY) -c "import torch_scatter, torch_cluster" 2>/dev/null; then \
	  jobs=$$(nproc); \
	  printf '[build_ext]\nparallel = %s\n' $$jobs > $(VENV)/build-parallel.cfg; \
	  echo "building torch-scatter, then torch-cluster, against $$($(PY) -c 'import torch; print(torch.__version__)'), $$jobs compile jobs at a time (about 12 min on 2 cores the first time)"; \
	  export DIST_EXTRA_CONFIG="$(abspath $(VENV))/build-parallel.cfg"; \
	  for pkg in torch-scatter torch-cluster; do \
	    $(PY) -m pip install -q --no-build-isolation $$pkg > $(VENV)/build-$$pkg.log 2>&1 || { cat $(VENV)/build-$$pkg.log; exit 1; }; \
	  done; \
	fi
	$(PY) -m pip install -q --no-build-isolation -e ".[test,sim]"
	$(PY) -c "import torch, torch_geometric, torch_scatter, torch_cluster, av2, ffinet_pyg; print('ffinet-pyg ready: torch', torch.__version__, '| PyG', torch_geometric.__version__)"
	touch $@

# the real Argoverse 2 scenes beside the project, where they are: the main job adds a table for each
ALSO_EVAL ?= $(wildcard ../shared/data/av2 ../shared/data/av2-more)

run: $(STAMP)
	$(PY) -m ffinet_pyg.main $(if $(strip $(ALSO_EVAL)),--also-eval $(ALSO_EVAL) --also-eval-windows $(ALSO_EVAL))

test: $(STAMP)
	$(PY) -m pytest -q

test-fast: $(STAMP)
	$(PY) -m pytest -q -m "not slow"

bench: $(STAMP)
	mkdir -p benchmarks/results
	$(PY) benchmarks/graph_build.py --out benchmarks/results/graph_build.json
	$(PY) benchmarks/model_cost.py --out benchmarks/results/model_cost.json
