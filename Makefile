# Two commands: `make demo` and `make test`. Both create .venv and install what they need.
PYTHON ?= $(shell command -v python3.11 2>/dev/null || command -v python3)
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test lint format bench clean

$(STAMP): pyproject.toml
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info[:2] == (3, 11) else "retain needs Python 3.11, found " + sys.version.split()[0] + " (set PYTHON=...)")'
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --disable-pip-version-check -e ".[dev]"
	@touch $@

demo: $(STAMP)
	$(BIN)/retain reproduce all --scale quick --out runs/quick

test: $(STAMP)
	$(BIN)/ruff check src tests benchmarks examples docs/make_api.py
	$(BIN)/ruff format --check src tests benchmarks examples docs/make_api.py
	$(BIN)/python -m pytest

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks examples docs/make_api.py

format: $(STAMP)
	$(BIN)/ruff format src tests benchmarks examples docs/make_api.py
	$(BIN)/ruff check --fix src tests benchmarks examples docs/make_api.py

bench: $(STAMP)
	$(BIN)/python benchmarks/env.py
	$(BIN)/python benchmarks/memory.py
	$(BIN)/python benchmarks/engine.py
	$(BIN)/python benchmarks/sb3.py

clean:
	rm -rf $(VENV) build dist src/*.egg-info .pytest_cache .ruff_cache .hypothesis
