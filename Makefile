# Two commands on a fresh machine: `make run` and `make test`.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
# test worker processes (pytest-xdist; each runs whole test files, so a file's fixtures are built once). The run
# and the tests run with bytecode caching on, whatever the environment says: pip installs without compiling the
# 15 000 modules it installs (41 s of the set-up), and the first process that imports one compiles and caches
# it, so that the run's worker processes, the test workers and the tests' subprocesses reuse compiled modules
# (and pytest's rewritten ones) instead of compiling them again in every process
TEST_WORKERS ?= 2

.PHONY: run test bench venv clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --no-compile --upgrade pip
	$(PY) -m pip install --quiet --no-compile torch==2.13.0
	$(PY) -m pip install --quiet --no-compile -e ".[dev,ray]" --config-settings editable_mode=compat
	touch $(STAMP)

venv: $(STAMP)

run: $(STAMP)
	PYTHONDONTWRITEBYTECODE= $(PY) -m cosserat.compiled || echo "compiled rod backend unavailable: using CasADi's VM"
	PYTHONDONTWRITEBYTECODE= $(PY) -m compare.run

test: $(STAMP)
	PYTHONDONTWRITEBYTECODE= $(PY) -m cosserat.compiled || echo "compiled rod backend unavailable: the tests use CasADi's VM"
	PYTHONDONTWRITEBYTECODE= $(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadfile

bench: $(STAMP)
	for b in benchmarks/bench_*.py; do $(PY) $$b || exit 1; done

clean:
	rm -rf $(VENV) build *.egg-info
