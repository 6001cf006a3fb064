# Two entry points for a fresh machine: `make demo` and `make test`.
# Both create .venv and install the tested pins from constraints.txt on their own.
# The optional `distributed` extra (Ray collection, Slurm / Ray sweeps; README "Scaling out") is
# installed by `make install-distributed`, or by `make test` when DISTRIBUTED=1 or CI=true
# (.ci/run); without it the `distributed` tests skip. `make demo` never installs it.
PY      ?= python3
VENV    ?= .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
DIST_STAMP := $(VENV)/.installed-distributed
PYTEST_ARGS ?=
DISTRIBUTED ?=
TEST_DEPS := $(STAMP) $(if $(filter 1 true,$(DISTRIBUTED) $(CI)),$(DIST_STAMP))
PRESET  ?= paper
# where torch comes from: empty = pip's configured index; PyPI's torch 2.13 for Linux is the CUDA
# build (GBs of nvidia packages): TORCH_INDEX=https://download.pytorch.org/whl/cpu gets the CPU one
TORCH_INDEX ?=
REPRODUCE_ARGS ?=

.PHONY: demo test test-slow bench bench-ray install install-distributed clean reproduce

# Reinstalling the core pins undoes two pins of the extra (cloudpickle, python-dateutil), so a venv
# that has the extra gets it again.
$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -c constraints.txt $(if $(TORCH_INDEX),--index-url $(TORCH_INDEX)) torch==2.13.0
	$(BIN)/python -m pip install -q -c constraints.txt -e '.[dev]'
	if [ -f $(DIST_STAMP) ]; then $(BIN)/python -m pip install -q -c constraints-distributed.txt -e '.[distributed]' && touch $(DIST_STAMP); fi
	touch $(STAMP)

# Tested pins of the extra: constraints-distributed.txt (it overrides two core pins, see its header).
$(DIST_STAMP): $(STAMP) constraints-distributed.txt
	$(BIN)/python -m pip install -q -c constraints-distributed.txt -e '.[distributed]'
	touch $(DIST_STAMP)

install: $(STAMP)

install-distributed: $(DIST_STAMP)

# the demo's run directory is fixed (demo_out/train): a rerun starts it afresh instead of appending to its logs
demo: $(STAMP)
	rm -rf demo_out/train
	$(BIN)/python recipes/train.py experiment=demo

test: $(TEST_DEPS)
	$(BIN)/python -m pytest -m "not slow" -q $(PYTEST_ARGS)

test-slow: $(STAMP)
	$(BIN)/python -m pytest -m slow -q $(PYTEST_ARGS)

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_physics.py --compile
	$(BIN)/python benchmarks/bench_env.py --compile
	$(BIN)/python benchmarks/bench_policy.py
	$(BIN)/python benchmarks/bench_train.py
	$(BIN)/python benchmarks/bench_update.py
	$(BIN)/python benchmarks/bench_parallel_runs.py

bench-ray: $(DIST_STAMP)
	$(BIN)/python benchmarks/bench_ray.py

# The paper's Figs. 3-7 and Table II (recipes/reproduce.py): PRESET=paper (default, the paper's
# budget), paper_es (the paper's 300 episodes for both agents in ES, two seeds: 1.3-1.9 h per seed on 2 cores
# with REPRODUCE_ARGS=train_jobs=2; docs/RESULTS_paper_es.md), paper_ves (the same in VES;
# docs/RESULTS_paper_ves.md), large (about 2 h on 2 cores with
# REPRODUCE_ARGS=train_jobs=2; RESULTS.md), medium (about
# 60-90 min on one core) or quick (minutes). Finished training runs and
# up-to-date figures are skipped, so an interrupted run continues. Output: results/$(PRESET)/, RESULTS.md.
reproduce: $(STAMP)
	$(BIN)/python recipes/reproduce.py preset=$(PRESET) $(REPRODUCE_ARGS)

clean:
	rm -rf $(VENV) outputs multirun demo_out .pytest_cache
