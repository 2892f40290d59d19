# Everything on a fresh machine with only Python 3.11: `make train`, `make test`, `make test-fast` and `make docs`.
PYTHON ?= python3.11
VENV ?= .venv
BIN := $(VENV)/bin

.PHONY: train test test-fast docs bench clean

$(BIN)/.kgrl-installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	# CPU torch first: an unpinned torch would pull a multi-GB CUDA build.
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e ".[test]"
	# gymnasium-robotics 1.4.2 Fetch envs fail under mujoco>=3.12; 4.x leaves these behind.
	-$(BIN)/pip uninstall --quiet --yes mujoco-core mujoco-studio 2>/dev/null
	touch $@

# The docs extra (MkDocs, Material, mkdocstrings) on top of the same venv.
$(BIN)/.kgrl-docs-installed: $(BIN)/.kgrl-installed
	$(BIN)/pip install --quiet -e ".[docs]"
	touch $@

train: $(BIN)/.kgrl-installed
	$(BIN)/kgrl train

# Everything: ruff, every layer of tests/ (unit, integration, learning), then the docs site. What CI runs (.ci/run).
# The tests run in parallel (pytest-xdist), one worker a core, at most 4: each test is in one process, and
# the slowest ones are trainings that use one core each. --maxschedchunk 1 hands the tests out one at a
# time, slowest first (tests/conftest.py), so that no worker is left holding a queue while another idles.
test: $(BIN)/.kgrl-docs-installed
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/pytest -q -n auto --maxprocesses 4 --maxschedchunk 1
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict --quiet

# The site in site/ (mkdocs.yml); --strict fails on a broken link, reference or snippet.
docs: $(BIN)/.kgrl-docs-installed
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict

# While working: ruff, the unit tests and the quick integration tests (no learning tests, nothing marked expensive).
test-fast: $(BIN)/.kgrl-installed
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/pytest -q -n auto --maxprocesses 4 --maxschedchunk 1 -m "not learning and not expensive"

# The list of benchmarks, then the two that take minutes (training speed, the knowledge's cost per batch), their
# results under bench-results/. The others train for hours: each runs as `python -m benchmarks NAME run`.
bench: $(BIN)/.kgrl-installed
	$(BIN)/python -m benchmarks
	$(BIN)/python -m benchmarks throughput run
	$(BIN)/python -m benchmarks knowledge_cost run

clean:
	rm -rf $(VENV) runs site
