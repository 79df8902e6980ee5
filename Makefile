# quadftc: `make demo` and `make test` work on a fresh clone with only Python >= 3.11 and make.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
# the demo needs the base install only; the tests and lint need the dev extra (pytest, MAVSDK,
# MAVProxy, Dask, ruff) on top
BASE   := $(VENV)/.installed-base
DEV    := $(VENV)/.installed-dev

.PHONY: demo test lint bench clean

$(VENV)/bin/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

# pip byte-compiles what it installs one file at a time; compileall does it on every core (fresh
# clone, empty pip cache, 2 cores, 2026-12-25: `make .venv/.installed-dev` 98 s with pip
# compiling, 87 s so). A file that does not compile is skipped, as pip skips it.
COMPILE_VENV := $(BIN)/python -m compileall -q -j 0 $(VENV)/lib || true

$(BASE): pyproject.toml | $(VENV)/bin/python
	$(BIN)/python -m pip install --quiet --no-compile -e .
	$(COMPILE_VENV)
	touch $(BASE)

$(DEV): pyproject.toml $(BASE)
	$(BIN)/python -m pip install --quiet --no-compile -e '.[dev]'
	$(COMPILE_VENV)
	touch $(DEV)

## demo: install (the base dependencies only), then fly the paper's scenario 3 and print its
## Table 3 row and fault estimates
demo: $(BASE)
	$(BIN)/quadftc demo

## test: install with the test extra, then run the whole suite (slow end-to-end tests included)
## with pytest-xdist: three workers on a 2-core machine, since about a fifth of the suite's time is
## spent waiting on real-time vehicles and subprocesses (2026-12-25, quiet: 398-463 s against
## 479-504 s on two workers), and work stealing, so that no worker idles at the end beside a long
## test. Our sources are byte-compiled first: where Python runs with PYTHONDONTWRITEBYTECODE (as on
## many CI runners) each of the suite's command-line and vehicle processes would compile them again.
## The numba kernels too are compiled first, in two processes (33 s from an empty cache): left to
## the suite, each of its three workers and the vehicles they start compiled the same kernels at
## once (2026-12-25, pytest alone: 616 s from an empty cache, 525 s with the kernels cached)
test: $(DEV)
	$(BIN)/python -m compileall -q firmware_sim ground_station link
	$(BIN)/quadftc compile --jobs 2
	$(BIN)/python -m pytest -n 3 --dist worksteal

lint: $(DEV)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

bench: $(BASE)
	$(BIN)/python benchmarks/step.py

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .ruff_cache
