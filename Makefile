# The two commands of the README:  `make run`  and  `make test`.
# Both create the project environment (.venv) on first use.
VENV   ?= .venv
BIN    := $(VENV)/bin
SCENE  ?= demos/scenes/stretch_relaxation.toml
export OMP_NUM_THREADS ?= 1

.PHONY: setup run lint test test-serial test-mpi clean

$(VENV)/.installed: pyproject.toml scripts/setup-venv
	./scripts/setup-venv

setup: $(VENV)/.installed

run: $(VENV)/.installed
	$(BIN)/epimech run $(SCENE) $(ARGS)

# Static checks first: lint, formatting, types (configured in pyproject.toml).
lint: $(VENV)/.installed
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy

test: lint test-serial test-mpi

test-serial: $(VENV)/.installed
	$(BIN)/python -m pytest $(PYTEST_ARGS)

# 2 ranks, MPMD: rank 0 reports; rank 1 runs the same tests with its report in build/pytest-rank1.log
test-mpi: $(VENV)/.installed
	@mkdir -p build
	$(BIN)/mpiexec -n 1 $(BIN)/python -m pytest -m mpi $(PYTEST_ARGS) : \
	               -n 1 sh -c 'exec $(BIN)/python -m pytest -m mpi $(PYTEST_ARGS) > build/pytest-rank1.log 2>&1' \
	  || { echo "--- rank 1 report:"; tail -n 40 build/pytest-rank1.log; exit 1; }

clean:
	rm -rf $(VENV) build *.egg-info
