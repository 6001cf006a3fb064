# Two entry points for a fresh machine: `make demo` and `make test`.
# Both create .venv and install the tested pins from constraints.txt on their own.
PY      ?= python3
VENV    ?= .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
PYTEST_ARGS ?=

.PHONY: demo test test-slow bench install clean

$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -c constraints.txt torch==2.13.0
	$(BIN)/python -m pip install -q -c constraints.txt -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/python recipes/train.py experiment=demo

test: $(STAMP)
	$(BIN)/python -m pytest -m "not slow" -q $(PYTEST_ARGS)

test-slow: $(STAMP)
	$(BIN)/python -m pytest -m slow -q $(PYTEST_ARGS)

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_physics.py --compile
	$(BIN)/python benchmarks/bench_env.py --compile
	$(BIN)/python benchmarks/bench_policy.py
	$(BIN)/python benchmarks/bench_train.py

clean:
	rm -rf $(VENV) outputs multirun demo_out .pytest_cache
