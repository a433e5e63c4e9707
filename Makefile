# Two commands on a fresh machine: `make demo` runs the main job, `make test` the tests.
# Both create the virtual environment (.venv) on first use through ./pidrone.
VENV ?= .venv
PY := $(VENV)/bin/python

.PHONY: demo test test-heavy lint bench setup lcm clean

setup:
	@./pidrone --bootstrap-only

demo: setup
	./pidrone demo

# Four test files at a time on two cores: much of the suite waits on real processes, sockets
# and timeouts, and each test has its own ports, drone name and temporary folders (four workers
# kept both cores 97 % busy: 4 min 47 s, against 5 min 13 s with three). The heavy tier's tests
# are long installs and whole guides that each keep a core busy: three at a time (with four they
# slowed each other past their timeouts). The 15 slowest tests are printed at the end, and the
# 15 costliest in CPU (the budget is CPU: 6 minutes here).
PYTEST_REPORTS := -q --dist loadfile --durations=15 -p tests.support.cpu_report
PYTEST := $(PY) -m pytest -n 4 $(PYTEST_REPORTS)
PYTEST_HEAVY := $(PY) -m pytest -n 3 $(PYTEST_REPORTS)
# The suite starts hundreds of Python processes: where the machine sets PYTHONDONTWRITEBYTECODE,
# each would compile every pidrone module again. An empty value lets them keep their bytecode.
test test-heavy: export PYTHONDONTWRITEBYTECODE =

test: setup
	$(PY) -m ruff check .
	$(PY) -m ruff format --check .
	$(PYTEST) -m "not heavy"

# What installs the project (the Gradescope bundle's setup.sh, the student template's workflow),
# grades the hostile corpus as a batch, or runs a guide from its reader's folder (the handout,
# the TA, drone, 7-D, Foxglove and LCM guides): minutes each, run by CI after `make test`.
test-heavy: setup
	$(PYTEST_HEAVY) -m heavy

# mypy cannot follow setuptools' editable finder (interfaces/ is pidrone.interfaces, ...), so
# it reads the three folders through links named like the packages ([tool.mypy] in
# pyproject.toml): an error in build/typecheck/pidrone/grader/x.py is one in grader/x.py.
TYPECHECK := build/typecheck/pidrone

lint: setup
	$(PY) -m ruff check .
	$(PY) -m ruff format --check .
	@mkdir -p $(TYPECHECK)
	@for part in interfaces services grader; do ln -sfn ../../../$$part $(TYPECHECK)/$$part; done
	$(PY) -m mypy

bench: setup
	$(PY) bench/run_all.py

lcm: setup
	$(PY) -m pidrone.interfaces.lcmgen

clean:
	rm -rf out .pytest_cache
