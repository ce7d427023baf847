# slicemap: every target bootstraps what it needs (scripts/bootstrap.sh), so
# `make test` or `make demo` works from a fresh checkout.
#
#   make demo            voxelize sample_scenes/ into out/ and describe the results
#   make test            run the test suite (PYTEST_ARGS='-k grid -x' passes options)
#   make test-fast       the tests not marked slow: under 2 minutes on 2 cores
#   make bench           slicemap beside Open3D, VTK, cuda_voxelizer, trimesh (bench/run.py; ~10 min; BENCH_QUICK=1: ~3)
#   make docs            regenerate the README pictures in docs/ with the tool
#   make clean           remove venvs, out/, build artefacts and caches

PYTHON ?= python3
VENV = .venv
BENCH_VENV = .venv-bench
CUDAVOX_VENV = .venv-cudavox
SLICEMAP = $(VENV)/bin/slicemap
PYTEST_ARGS ?=

# numba caches compiled kernels next to the source by default, which fails in a
# read-only or fresh checkout; keep the cache with the venv so `make clean`
# drops it and CI reuses it within a run.
export NUMBA_CACHE_DIR := $(CURDIR)/$(VENV)/numba-cache

BOOTSTRAP = PYTHON='$(PYTHON)' VENV='$(VENV)' BENCH_VENV='$(BENCH_VENV)' CUDAVOX_VENV='$(CUDAVOX_VENV)' bash scripts/bootstrap.sh

.PHONY: help bootstrap bootstrap-dev bootstrap-bench demo docs test test-fast bench clean

help:
	@sed -n '4,9p' Makefile | sed 's/^#//'

bootstrap:
	@$(BOOTSTRAP)

bootstrap-dev:
	@$(BOOTSTRAP) --dev

bootstrap-bench:
	@$(BOOTSTRAP) --bench

demo: bootstrap
	SLICEMAP='$(SLICEMAP)' OUT=out bash scripts/demo.sh

# The README pictures in docs/, made again by the tool itself (-B: even where they look up to
# date); the rules are in sample_scenes/Makefile (`make -C sample_scenes docs` is incremental).
docs: bootstrap
	$(MAKE) -B -C sample_scenes docs SLICEMAP='$(CURDIR)/$(SLICEMAP)'

# -n: pytest-xdist, one worker per core (most tests are one busy thread: 2 cores halve the time);
# PYTEST_WORKERS=0 runs them in this process.
PYTEST_WORKERS ?= auto

test: bootstrap-dev
	$(VENV)/bin/python -m pytest -q -n $(PYTEST_WORKERS) $(PYTEST_ARGS)

# The same suite without the tests marked slow (tests/conftest.py says which and why).
test-fast: bootstrap-dev
	$(VENV)/bin/python -m pytest -q -n $(PYTEST_WORKERS) -m "not slow" $(PYTEST_ARGS)

# The peers (open3d, vtk, matplotlib) live in their own venv so that the test
# environment stays the one users get from `pip install slicemap[dev]`; CudaVox
# needs numpy 1.x and gets a third one. ~10 min on 2 cores; BENCH_QUICK=1 for
# the dragon only, no trimesh, fewer scaling points (see bench/README.md).
bench: bootstrap-bench
	CUDAVOX_VENV='$(CUDAVOX_VENV)' $(BENCH_VENV)/bin/python bench/run.py

clean:
	rm -rf $(VENV) $(BENCH_VENV) $(CUDAVOX_VENV) out build dist *.egg-info .pytest_cache .hypothesis
	rm -f bench/results.json bench/*.png
	find . -path ./.git -prune -o -type d -name __pycache__ -prune -exec rm -rf {} +
