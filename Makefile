# Everything a fresh machine needs: `make demo` and `make test` create the
# virtual environment and install the project before they run.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test lint bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test]'
	@echo "compiling the estimator kernels (once; cached on disk)"
	$(BIN)/python -c 'from gcs.estimator.ftr import compile_kernels; compile_kernels()'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/gcs demo

test: $(STAMP)
	$(BIN)/ruff check gcs tests bench
	$(BIN)/python -m pytest

lint: $(STAMP)
	$(BIN)/ruff check gcs tests bench

bench: $(STAMP)
	$(BIN)/python bench/estimator.py
	$(BIN)/python bench/readers.py
	$(BIN)/python bench/scenarios.py
	$(BIN)/python bench/link.py
	$(BIN)/python bench/dashboard.py
	$(BIN)/python bench/memory.py
	$(BIN)/python bench/fuzz.py
	$(BIN)/python bench/rest_load.py

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .ruff_cache
