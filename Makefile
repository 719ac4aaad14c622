# Everything installs into .venv/ at the repo root. `make install` is idempotent:
# it reruns pip only when pyproject.toml changed since the last install.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install run run-race test test-slow lint bench clean

install: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	# The CPU build of torch first, from local disk: a looser requirement is then already met
	# and pip never pulls the multi-GB CUDA build.
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e '.[dev,envpool]'
	touch $(STAMP)

# The main job: the smoke sweep (with its paired baseline), then the best config exported.
# Each run gets its own experiment name, so an earlier run is never overwritten.
ifndef RUN_NAME
RUN_NAME := smoke-$(shell date +%Y%m%d-%H%M%S)
endif
run: install
	$(BIN)/aesweep run search_spaces/smoke.yaml --name $(RUN_NAME)
	$(BIN)/aesweep export aesweep_results/$(RUN_NAME) --out aesweep_results/$(RUN_NAME)/exported.yaml

# The smoke racing search: configs raced against the baseline as the sampler proposes them.
run-race: install
	$(BIN)/aesweep run search_spaces/smoke_race.yaml --name race-$(RUN_NAME)
	$(BIN)/aesweep export aesweep_results/race-$(RUN_NAME) --out aesweep_results/race-$(RUN_NAME)/exported.yaml

# The tests marked ray_free (no Ray, one core each) two at a time first, with NumPy's BLAS
# on one thread (two threads each spin against each other: the slow ones took twice as
# long), then the ones on Ray, one at a time: a test's Ray cluster has both cores. Both
# parts run, whatever the first one's outcome.
PYTEST := $(BIN)/python -m pytest -q --durations=12
RAY_FREE := OPENBLAS_NUM_THREADS=1 $(PYTEST) -n 2 --dist worksteal

test: install
	status=0; \
	$(RAY_FREE) -m "not slow and ray_free" || status=$$?; \
	$(PYTEST) -m "not slow and not ray_free" || status=$$?; \
	exit $$status

test-slow: install
	status=0; \
	$(RAY_FREE) -m "slow and ray_free" || status=$$?; \
	$(PYTEST) -m "slow and not ray_free" || status=$$?; \
	exit $$status

lint: install
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy aesweep

bench: install
	$(BIN)/pip install -q -e '.[dev,envpool,bench]'
	$(BIN)/python benchmarks/throughput.py

clean:
	rm -rf $(VENV) aesweep_results
