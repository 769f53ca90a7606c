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

.PHONY: install demo test test-all lint bench mutation docs clean FORCE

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
