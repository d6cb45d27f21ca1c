# Entry points. Each target creates .venv with python3 -m venv and installs
# what it needs when missing, so they work on a fresh machine with Python 3.11.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
TSTAMP  := $(VENV)/.installed-test
BSTAMP  := $(VENV)/.installed-bench
DSTAMP  := $(VENV)/.installed-docs
LSTAMP  := $(VENV)/.installed-lint

.PHONY: serve test bench reproduce demo clean proof docs lint

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e .
	touch $@

$(TSTAMP): $(STAMP)
	$(BIN)/pip install -q -e '.[test]'
	touch $@

$(BSTAMP): $(TSTAMP)
	$(BIN)/pip install -q -e '.[bench]'
	touch $@

$(DSTAMP): $(STAMP)
	$(BIN)/pip install -q -e '.[docs]'
	touch $@

$(LSTAMP): $(STAMP)
	$(BIN)/pip install -q -e '.[lint]'
	touch $@

serve: $(STAMP)
	@echo "loading the simulation kernels (compiled once after a fresh clone or an upgrade: a few minutes)"
	$(BIN)/python -c "import app.live.preload"
	$(BIN)/rehab serve

demo: $(STAMP)
	$(BIN)/rehab demo

test: $(TSTAMP)
	$(BIN)/python -m tests.support.warm_kernels
	$(BIN)/python -m pytest -q

bench: $(BSTAMP)
	$(BIN)/python -m bench --all

reproduce: $(STAMP)
	$(BIN)/rehab reproduce

# the documentation site (mkdocs.yml, docs/): --strict, so a broken link, anchor or reference fails
docs: $(DSTAMP)
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict --quiet

# ruff (lint and format check) on the tree, mypy on core/ (configuration in pyproject.toml)
lint: $(LSTAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy

clean:
	rm -rf $(VENV) build site *.egg-info

# the schema fuzzing, then every attack and fault of docs/security.md
HOSTILE := tests/app/test_viewer_hostile.py tests/app/test_api_hostile.py tests/app/test_api_throttle.py \
           tests/app/test_api_store_faults.py tests/app/test_cli_startup_errors.py \
           tests/app/test_api_one_live_per_patient.py
proof: $(TSTAMP)
	$(BIN)/python -m pytest -q -m proof tests/proof
	$(BIN)/python -m pytest -q $(HOSTILE)
