# tcjax — every target creates the virtual environment itself when it is missing.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp
TORCH_VENV ?= .venv-torch

.PHONY: install test lint bench

install: $(STAMP)

# Reinstall when the dependency list or the pinned versions change.
$(STAMP): pyproject.toml constraints.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -c constraints.txt -e '.[dev]'
	touch $@

test: $(STAMP)
	$(PY) -m pytest -n 2 --dist loadfile

lint: $(STAMP)
	$(VENV)/bin/ruff check tcjax tests benchmarks experiments data_pipelines

# The PyTorch yardstick lives in its own environment; it is not a dependency of tcjax.
$(TORCH_VENV)/.installed-stamp:
	test -x $(TORCH_VENV)/bin/python || $(PYTHON) -m venv $(TORCH_VENV)
	$(TORCH_VENV)/bin/pip install -q torch==2.13.0 numpy
	touch $@

bench: $(STAMP) $(TORCH_VENV)/.installed-stamp
	$(PY) -m benchmarks.pvh_bench
	$(PY) -m benchmarks.convnet_bench
