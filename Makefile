# discrl: `make demo` trains DISC on Hopper-v5 briefly; `make test` runs the test suite (`make test-all` with the slow tests).
# Both create .venv and install everything on first use.

PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
# torch's pin: the CPU build on this project's machines (on PyPI for Linux, the CUDA build); another build:
# make TORCH_SPEC=... install (reinstalls torch), or install torch first.
TORCH_SPEC ?= torch==2.13.0
DEMO_STEPS ?= 100000
DEMO_DIR ?= runs/demo

.PHONY: install demo test test-all test-oldest lint bench mutation docs clean FORCE

# the torch spec the venv was installed with: rewritten (and so reinstalled) only when TORCH_SPEC changes;
# a venv from before this file takes the current spec as its own (dated 1970, so nothing is reinstalled)
$(VENV)/.torch-spec: FORCE
	@mkdir -p $(VENV)
	@if [ ! -f $@ ]; then echo '$(TORCH_SPEC)' > $@ && touch -t 197001020000 $@; \
	elif ! echo '$(TORCH_SPEC)' | cmp -s - $@; then echo '$(TORCH_SPEC)' > $@; fi

$(BIN)/.installed: pyproject.toml constraints.txt $(VENV)/.torch-spec
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet "$(TORCH_SPEC)"
	$(BIN)/python -m pip install --quiet -c constraints.txt -e ".[dev]"
	touch $@

install: $(BIN)/.installed

demo: install
	rm -rf $(DEMO_DIR)
	$(BIN)/discrl train --algo disc --env Hopper-v5 --seed 0 --timesteps $(DEMO_STEPS) --threads 1 --out $(DEMO_DIR)
	$(BIN)/discrl plot $(DEMO_DIR) --output $(DEMO_DIR)/curve.png
	$(BIN)/discrl table $(DEMO_DIR)
	@echo "demo run folder: $(DEMO_DIR) (metrics.csv, eval.csv, tb/, checkpoints/); curve: $(DEMO_DIR)/curve.png"

# two pytest-xdist workers; the Ray cluster's tests share one (loadgroup). `make test` leaves out the tests
# marked slow (minutes each: learning, a Ray node lost, every peer); `make test-all` runs them too.
TEST_WORKERS ?= 2
PYTEST := OMP_NUM_THREADS=1 $(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadgroup

test: install
	$(PYTEST) -m "not slow"

test-all: install
	$(PYTEST)

# the oldest torch and NumPy the package accepts (pyproject.toml's floors), in a venv of their own: the core
# tests under them, without the extras (Stable-Baselines3 and Ray ask for a newer torch). Not part of
# `make test`: PyPI's torch for Linux is the CUDA build, about 3 GB with its libraries. The other packages at
# constraints.txt's versions; PIP_CONSTRAINT: a machine-wide pip constraint that pins torch would refuse the older one.
OLDEST_TORCH ?= 2.5.1
OLDEST_NUMPY ?= 1.26.4
OLDEST_VENV ?= .venv-oldest
# (one test left out: it compares a resume with rows recorded under the pinned torch, which another torch does
# not repeat bit for bit; test_reference.py compares such recordings within its tolerance instead)
OLDEST_TESTS ?= tests/test_estimators.py tests/test_objectives.py tests/test_trainer.py tests/test_reference.py \
	tests/test_opening_files.py tests/test_reliability.py tests/test_acktr.py --deselect \
	tests/test_opening_files.py::test_an_older_format_needs_trust_then_resumes_bit_identical_and_packs_into_the_current_one
test-oldest:
	$(PYTHON) -m venv $(OLDEST_VENV)
	grep -vE '^(torch|numpy)==' constraints.txt > $(OLDEST_VENV)/constraints.txt
	PIP_CONSTRAINT=/dev/null $(OLDEST_VENV)/bin/python -m pip install --quiet -c $(OLDEST_VENV)/constraints.txt "torch==$(OLDEST_TORCH)" "numpy==$(OLDEST_NUMPY)" -e . pytest pytest-xdist hypothesis
	OMP_NUM_THREADS=1 $(OLDEST_VENV)/bin/python -m pytest -q -n $(TEST_WORKERS) -m "not slow" $(OLDEST_TESTS)

lint: install
	$(BIN)/ruff check src tests bench experiments

bench: install
	$(BIN)/python -m pip install --quiet -c constraints.txt -e ".[bench]"
	OMP_NUM_THREADS=1 $(BIN)/python -m bench.speed

# mutation testing (mutmut, [tool.mutmut] in pyproject.toml) of the math, the files that keep data safe and the
# run-folder reader, each module against its own tests (bench/mutation.py): not part of `make test`.
# MUTATION_MODULES=estimators for one; mutants/ keeps the results, so a second run tries only what changed.
MUTATION_MODULES ?=
mutation: install
	OMP_NUM_THREADS=1 $(BIN)/python -m bench.mutation $(MUTATION_MODULES)

# the documentation site (mkdocs.yml, docs/) into site/; --strict: a broken link, a page left out of the nav or a
# docstring reference that does not resolve fails the build (tests/test_docs.py builds it the same way)
docs: install
	$(BIN)/python -m pip install --quiet -c constraints.txt -e ".[docs]"
	$(BIN)/mkdocs build --strict --site-dir site

clean:
	rm -rf $(VENV) build dist site src/*.egg-info .pytest_cache .ruff_cache mutants
