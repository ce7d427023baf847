# slicemap: every target bootstraps what it needs (scripts/bootstrap.sh), so
# `make test` or `make demo` works from a fresh checkout.
#
#   make demo            voxelize sample_scenes/ into out/ and describe the results
#   make test            run the test suite (PYTEST_ARGS='-k grid -x' passes options)
#   make bench           benchmarks, in their own venv with open3d (bench/run.py)
#   make clean           remove venvs, out/, build artefacts and caches

PYTHON ?= python3
VENV = .venv
BENCH_VENV = .venv-bench
SLICEMAP = $(VENV)/bin/slicemap
PYTEST_ARGS ?=

# numba caches compiled kernels next to the source by default, which fails in a
# read-only or fresh checkout; keep the cache with the venv so `make clean`
# drops it and CI reuses it within a run.
export NUMBA_CACHE_DIR := $(CURDIR)/$(VENV)/numba-cache

BOOTSTRAP = PYTHON='$(PYTHON)' VENV='$(VENV)' BENCH_VENV='$(BENCH_VENV)' bash scripts/bootstrap.sh

.PHONY: help bootstrap bootstrap-dev bootstrap-bench demo test bench clean

help:
	@sed -n '4,7p' Makefile | sed 's/^#//'

bootstrap:
	@$(BOOTSTRAP)

bootstrap-dev:
	@$(BOOTSTRAP) --dev

bootstrap-bench:
	@$(BOOTSTRAP) --bench

demo: bootstrap
	SLICEMAP='$(SLICEMAP)' OUT=out bash scripts/demo.sh

test: bootstrap-dev
	$(VENV)/bin/python -m pytest -q $(PYTEST_ARGS)

# open3d (with dash, flask, ipywidgets behind it) lives in its own venv so that
# the test environment stays the one users get from `pip install slicemap[dev]`.
bench: bootstrap-bench
	$(BENCH_VENV)/bin/python bench/run.py

clean:
	rm -rf $(VENV) $(BENCH_VENV) out build dist *.egg-info .pytest_cache .hypothesis
	rm -f bench/results.json bench/*.png
	find . -path ./.git -prune -o -type d -name __pycache__ -prune -exec rm -rf {} +
