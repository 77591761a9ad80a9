# Two commands for a newcomer: `make demo` (the main job) and `make test`.
# Both create .venv on first use and install the project with its extras.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
OUT    ?= results/demo

.PHONY: demo test typecheck bench lint clean

$(STAMP): pyproject.toml
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else "slipctl needs Python >= 3.11, found " + sys.version.split()[0])'
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[experiments,dev,ros]"
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/slipctl demo --out $(OUT)

# The type check runs first, so a type error fails the tests (and CI) before pytest starts.
test: typecheck
	$(BIN)/python -m pytest

typecheck: $(STAMP)
	$(BIN)/mypy

bench: $(STAMP)
	for b in benchmarks/bench_*.py; do $(BIN)/python $$b || exit 1; done

lint: $(STAMP)
	$(BIN)/ruff check slipctl estimation sim experiments slipctl_ros tests benchmarks examples

clean:
	rm -rf $(VENV) results build *.egg-info .pytest_cache .hypothesis .mypy_cache
