# The two commands of the README:  `make run`  and  `make test`.
# Both create the project environment (.venv) on first use.
VENV   ?= .venv
BIN    := $(VENV)/bin
SCENE  ?= demos/scenes/stretch_relaxation.toml
NP     ?= 2
export OMP_NUM_THREADS ?= 1

.PHONY: setup run test test-serial test-mpi clean

$(VENV)/.installed: pyproject.toml scripts/setup-venv
	./scripts/setup-venv

setup: $(VENV)/.installed

run: $(VENV)/.installed
	$(BIN)/epimech run $(SCENE) $(ARGS)

test: test-serial test-mpi

test-serial: $(VENV)/.installed
	$(BIN)/python -m pytest $(PYTEST_ARGS)

test-mpi: $(VENV)/.installed
	$(BIN)/mpiexec -n $(NP) $(BIN)/python -m pytest -m mpi $(PYTEST_ARGS)

clean:
	rm -rf $(VENV) build *.egg-info
