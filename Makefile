# Two commands: `make demo` and `make test`. Both create .venv with a supported Python (3.11,
# 3.12 or 3.13; PYTHON=/path/to/python to choose) and install the exact tested versions of
# constraints.txt. EXTRAS=test,ray leaves out the SB3 extra (torch).
PYTHON ?=
FOUND  := $(shell PYTHON="$(PYTHON)" .ci/find-python 2>/dev/null)
EXTRAS ?= dev
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
PIP    := pip install --quiet --disable-pip-version-check -c constraints.txt
LINTED := src tests benchmarks examples tools docs/make_api.py
# Test processes (pytest-xdist), each test module in one process: most of the suite's time is
# single-threaded XLA compilation, so two processes use both cores of a 2-core machine; the
# longest modules go first (tests/conftest.py LONGEST_MODULES).
TEST_WORKERS ?= 2
PYTEST := -m pytest -n $(TEST_WORKERS) --dist loadfile --no-loadscope-reorder --durations=12

.PHONY: demo test test-fast test-other-python lint format bench mutation lock clean

$(STAMP): pyproject.toml constraints.txt
	@PYTHON="$(PYTHON)" .ci/find-python >/dev/null  # says what is missing, and stops
	@echo "creating $(VENV) with $(FOUND) (Python $$($(FOUND) -c 'import platform; print(platform.python_version())'))"
	$(FOUND) -m venv $(VENV)
	$(BIN)/$(PIP) -e ".[$(EXTRAS)]"
	@touch $@

demo: $(STAMP)
	$(BIN)/retain reproduce all --scale quick --out runs/quick --workers auto

test: $(STAMP)
	$(BIN)/ruff check $(LINTED)
	$(BIN)/ruff format --check $(LINTED)
	$(BIN)/python $(PYTEST)

# The inner loop: lint, then the suite less its long modules and slow tests (tests/conftest.py
# LONGEST_MODULES); make test runs everything.
test-fast: $(STAMP)
	$(BIN)/ruff check $(LINTED)
	$(BIN)/ruff format --check $(LINTED)
	$(BIN)/python $(PYTEST) -m "not slow and not long_module"

# The core suite (no torch, SB3 or Ray) on a second supported Python, if the machine has one.
test-other-python: $(STAMP)
	@main=$$($(BIN)/python -c 'import sys; print("%d.%d" % sys.version_info[:2])'); \
	other=$$(.ci/find-python --other $$main); \
	if [ -z "$$other" ]; then \
		echo "no second supported Python (3.11-3.13 other than $$main) on this machine: the core suite ran on Python $$main only"; \
	else \
		v=$$($$other -c 'import sys; print("%d.%d" % sys.version_info[:2])'); \
		echo "core suite on a second Python: $$other (Python $$v)"; \
		test -x .venv-$$v/bin/python || $$other -m venv .venv-$$v; \
		.venv-$$v/bin/$(PIP) -e ".[test]" && \
		.venv-$$v/bin/python $(PYTEST) -q -p no:cacheprovider; \
	fi

# The mutation pass over the core modules (docs/testing.md): hours on 2 cores, resumable
# (results stay in .cache/mutation), not part of make test. GROUPS=retention runs one module.
mutation: $(STAMP)
	$(BIN)/$(PIP) -e ".[$(EXTRAS),mutation]"
	$(BIN)/python tools/mutation.py $(GROUPS)

lint: $(STAMP)
	$(BIN)/ruff check $(LINTED)

format: $(STAMP)
	$(BIN)/ruff format $(LINTED)
	$(BIN)/ruff check --fix $(LINTED)

bench: $(STAMP)
	$(BIN)/python benchmarks/env.py
	$(BIN)/python benchmarks/memory.py
	$(BIN)/python benchmarks/engine.py
	$(BIN)/python benchmarks/sb3.py
	$(BIN)/python benchmarks/compile_cache.py

# Rewrite constraints.txt from what .venv holds (after changing a dependency).
lock: $(STAMP)
	@{ sed -n '1,/^# Regenerate/p' constraints.txt; \
	   $(BIN)/pip freeze --exclude-editable | grep -v '^-e' | sed 's/+cpu$$//'; } > constraints.txt.new
	mv constraints.txt.new constraints.txt

clean:
	rm -rf $(VENV) .venv-3.* .cache build dist src/*.egg-info .pytest_cache .ruff_cache .hypothesis
