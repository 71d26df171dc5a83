# qpik: `make test` and `make serve` are the two commands a newcomer needs.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
TYPECHECK := build/typecheck

.PHONY: setup install test serve lint bench clean

# `make serve` and `make test` may start at once on a fresh clone: the set-up runs under an
# exclusive lock, and whoever waited finds the stamp fresh and installs nothing. The lock is
# Python's fcntl, since Python is the one thing a fresh clone is sure to have.
LOCKED := $(PYTHON) -c 'import fcntl, subprocess, sys; lock = open(sys.argv[1], "w"); \
	fcntl.flock(lock, fcntl.LOCK_EX); sys.exit(subprocess.call(sys.argv[2:]))'

$(STAMP): pyproject.toml
	$(LOCKED) $(VENV).lock $(MAKE) --no-print-directory install

# The set-up itself; `make setup` (or any target) reaches it through the lock above.
install:
	@if [ -f $(STAMP) ] && [ $(STAMP) -nt pyproject.toml ]; then exit 0; fi; \
	set -e; \
	$(BIN)/python -m pip --version >/dev/null 2>&1 || $(PYTHON) -m venv --clear $(VENV); \
	$(BIN)/python -m pip install --quiet -e ".[test]"; \
	touch $(STAMP)

setup: $(STAMP)

test: setup
	$(BIN)/python -m pytest

serve: setup
	$(BIN)/qpik serve

bench: setup
	$(BIN)/python -m bench all

lint: setup
	$(BIN)/ruff check robots solvers service bench tests
	@# mypy needs the installed layout (qpik.robots, ...), which the repo folders only map to.
	mkdir -p $(TYPECHECK)/qpik
	ln -sfn $(CURDIR)/robots $(TYPECHECK)/qpik/robots
	ln -sfn $(CURDIR)/solvers $(TYPECHECK)/qpik/solvers
	ln -sfn $(CURDIR)/service $(TYPECHECK)/qpik/service
	cd $(TYPECHECK) && $(CURDIR)/$(BIN)/mypy --config-file $(CURDIR)/pyproject.toml \
		-p qpik.robots -p qpik.solvers -p qpik.service

clean:
	rm -rf $(VENV) $(VENV).lock build *.egg-info .pytest_cache .mypy_cache .ruff_cache
