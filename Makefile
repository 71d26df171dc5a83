# qpik: `make test` and `make serve` are the two commands a newcomer needs.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
KERNEL_STAMP := $(VENV)/.kernel
KERNEL_SOURCES := $(wildcard solvers/kernel/src/* solvers/kernel/CMakeLists.txt \
	solvers/kernel/pyproject.toml)
TYPECHECK := build/typecheck

.PHONY: setup install kernel test serve lint bench clean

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
	$(BIN)/python -m pip install --quiet -e ".[test,kernel]"; \
	touch $(STAMP)

# The compiled kernel (solvers/kernel): C++ on the Pinocchio this environment holds,
# so it is built without build isolation, after qpik and its build tools are in.
# Without a C++17 compiler it does not build, and qpik runs on its Python kernel.
$(KERNEL_STAMP): $(STAMP) $(KERNEL_SOURCES)
	$(LOCKED) $(VENV).lock $(MAKE) --no-print-directory kernel

kernel:
	@if [ -f $(KERNEL_STAMP) ] && [ -z "$$(find $(KERNEL_SOURCES) $(STAMP) -newer $(KERNEL_STAMP))" ]; \
	then exit 0; fi; \
	if [ ! -f solvers/kernel/pyproject.toml ]; then touch $(KERNEL_STAMP); exit 0; fi; \
	echo "qpik: building the compiled kernel (C++, about 2 minutes)"; \
	if $(BIN)/python -m pip install --quiet --no-build-isolation ./solvers/kernel; then \
		echo "qpik: compiled kernel built"; \
	else \
		echo "qpik: the compiled kernel did not build (a C++17 compiler is needed);" \
			"qpik runs on its Python kernel"; \
	fi; \
	touch $(KERNEL_STAMP)

setup: $(KERNEL_STAMP)

# The step and IK tests run once more on the Python kernel, the compiled one's reference
# (the first run takes the compiled kernel wherever it is built).
KERNEL_TESTS := tests/test_diff_ik.py tests/test_comparison.py tests/test_comparison_reports.py \
	tests/test_general_inequalities.py tests/test_limits.py tests/test_priorities.py \
	tests/test_step_workspace.py tests/test_tasks.py tests/test_position_ik.py \
	tests/test_position_only_ik.py tests/test_collision_limit.py

test: setup
	$(BIN)/python -m pytest
	QPIK_KERNEL=python $(BIN)/python -m pytest -q $(KERNEL_TESTS)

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
	rm -rf $(VENV) $(VENV).lock build solvers/kernel/build *.egg-info .pytest_cache .mypy_cache \
		.ruff_cache
