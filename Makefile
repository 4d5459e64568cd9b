# The two commands of the quick start: `make run` and `make test`.
# Both create .venv when missing and (re)install the project when pyproject.toml changed.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test lint bench images maps clean

# setuptools prints a 10-line "Editable installation" notice at every editable install (be
# careful with a folder named like the package in the working directory); no folder here is
# named `swarmrt`, so the notice, and only it, is filtered out of the first screen.
$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	PYTHONWARNINGS='ignore:Editable installation' $(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

# The main job on its embedded default: Method B on Environment B as a local swarm of
# processes over Zenoh (router, sim, system agent, swarm-agent pool, 20 robots, telemetry).
run: $(STAMP)
	$(BIN)/swarmrt up --method B --env B --out results/latest

test: $(STAMP)
	deploy/host-packages.sh
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check .

bench: $(STAMP)
	for b in bench/bench_*.py; do $(BIN)/python $$b || exit 1; done

maps: $(STAMP)
	$(BIN)/swarmrt maps --out results/maps

clean:
	rm -rf $(VENV) results .pytest_cache

images:
	deploy/build-images.sh
