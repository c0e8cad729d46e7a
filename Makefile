# HAMRL Swarm: `make run` (main job) and `make test` work on a fresh clone.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
CLUSTER_STAMP := $(VENV)/.cluster-stamp

.PHONY: run test fuzz lint bench venv cluster clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	# torch first and pinned: an unpinned torch would pull a multi-GB CUDA build
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e '.[dev]'
	touch $(STAMP)

venv: $(STAMP)

# the cluster extra (Ray) for --ray: the tests of the Ray runner need it, make run does not
$(CLUSTER_STAMP): $(STAMP)
	$(PY) -m pip install -q -e '.[dev,cluster]'
	touch $(CLUSTER_STAMP)

cluster: $(CLUSTER_STAMP)

run: $(STAMP)
	$(VENV)/bin/hamrl run

test: $(CLUSTER_STAMP)
	$(PY) -m pytest -q tests

# the property tests of what reads outside bytes, with random seeds and 20x the examples
# (HAMRL_FUZZ_EXAMPLES=2000 per 100 of make test's); keep every failure as an explicit @example
fuzz: $(STAMP)
	$(PY) -m pytest -q --hypothesis-profile=fuzz tests/test_replay_reader.py tests/test_bus_codec.py

lint: $(STAMP)
	$(VENV)/bin/ruff check configs sim bus learner agents replay bench tests
	$(VENV)/bin/ruff format --check configs sim bus learner agents replay bench tests docs
	$(VENV)/bin/mypy

# the shipped actors (models/*/): train, select on validation seeds, evaluate on test seeds
models: $(STAMP)
	$(PY) -m learner.ship

bench: $(STAMP)
	$(PY) bench/sim_throughput.py
	$(PY) bench/bus_throughput.py
	$(PY) bench/recorder_throughput.py

clean:
	rm -rf $(VENV) results runs .pytest_cache
