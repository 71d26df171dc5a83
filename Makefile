# qpik: `make test` and `make serve` are the two commands a newcomer needs.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
TYPECHECK := build/typecheck

.PHONY: setup test serve lint bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[test]"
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
	rm -rf $(VENV) build *.egg-info .pytest_cache .mypy_cache .ruff_cache
