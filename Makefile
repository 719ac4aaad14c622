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

test: install
	$(BIN)/python -m pytest -q --durations=12

# The Ray-free slow tests (simulations, fuzzing) each use one core: two at a time, then the
# ones on Ray, one at a time.
test-slow: install
	$(BIN)/python -m pytest -q -m "slow and ray_free" -n 2 --durations=12
	$(BIN)/python -m pytest -q -m "slow and not ray_free" --durations=12

lint: install
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy aesweep

bench: install
	$(BIN)/pip install -q -e '.[dev,envpool,bench]'
	$(BIN)/python benchmarks/throughput.py

clean:
	rm -rf $(VENV) aesweep_results
