# Fresh-machine entry points. Each target installs into .venv first (torch's CPU build before
# the package, so pip does not pull a CUDA build), then runs.
VENV    ?= .venv
PY      := $(VENV)/bin/python
STAMP   := $(VENV)/.installed
DEVICE  ?=
JOBS    ?= 2
export WARPLOCO_WARP_CACHE ?= $(HOME)/.cache/warploco/warp

.PHONY: install test demo check format clean

install: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e '.[dev]'
	touch $(STAMP)

# One torch/OpenMP thread per test process: JOBS workers already fill the cores (2 workers x 2 threads on 2 cores
# oversubscribe; one run each on the 2-core dev machine: 6 min 28 s against 6 min 55 s).
test: $(STAMP)
	OMP_NUM_THREADS=$${OMP_NUM_THREADS:-1} $(PY) -m pytest -q -n $(JOBS) --dist loadfile tests

demo: $(STAMP)
	$(VENV)/bin/warploco demo $(if $(DEVICE),--device $(DEVICE),)

check: $(STAMP)
	$(VENV)/bin/ruff format --check warploco tests experiments
	$(VENV)/bin/ruff check warploco tests experiments

format: $(STAMP)
	$(VENV)/bin/ruff format warploco tests experiments
	$(VENV)/bin/ruff check --fix warploco tests experiments

clean:
	rm -rf $(VENV) runs .pytest_cache
