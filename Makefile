# Everything a fresh machine needs: `make demo` and `make test` create the
# virtual environment and install the project before they run; `make test` also
# installs the browser the dashboard's tests drive (Debian's chromium, through
# playwright) when it is missing.
PYTHON   ?= python3
VENV     ?= .venv
BIN      := $(VENV)/bin
STAMP    := $(VENV)/.installed
KERNELS  := $(VENV)/.kernels
CHROMIUM ?= /usr/bin/chromium
# the suite's workers (pytest-xdist; 2 on CI's two cores; 1: one process); with more, each test
# file runs whole on one of them, and the files that drive the browser on the same one
# (tests/conftest.py)
TEST_WORKERS ?= 2
SUDO     := $(shell [ "$$(id -u)" = 0 ] || echo sudo)

.PHONY: demo test lint bench browser clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test]'
	touch $(STAMP)

# The estimator's kernels: numba's, cached on disk, and ftr_batch's compiled ahead of
# time (gcs/estimator/ahead.py: a new gcs estimate then needs no numba start-up), again
# whenever the kernels change; and the bytecode, so a new process imports at once.
$(KERNELS): $(STAMP) gcs/estimator/kernels.py gcs/estimator/ahead.py
	@echo "compiling the estimator kernels (once per change; cached on disk)"
	$(BIN)/python -c 'from gcs.estimator.ftr import compile_kernels; compile_kernels()'
	$(BIN)/python -m compileall -q gcs
	touch $(KERNELS)

demo: $(KERNELS)
	$(BIN)/gcs demo

test: $(KERNELS) browser
	$(BIN)/ruff check gcs tests bench
	$(BIN)/python -m pytest $(if $(filter-out 1,$(TEST_WORKERS)),-n $(TEST_WORKERS) --dist loadgroup)

browser:
	@if [ ! -x $(CHROMIUM) ]; then \
		echo "$(CHROMIUM) is missing: installing Debian's chromium for the browser tests"; \
		$(SUDO) apt-get update && $(SUDO) apt-get install -y chromium; \
	fi

lint: $(STAMP)
	$(BIN)/ruff check gcs tests bench

bench: $(KERNELS)
	$(BIN)/python bench/estimator.py
	$(BIN)/python bench/sample_path.py
	$(BIN)/python bench/readers.py
	$(BIN)/python bench/scenarios.py
	$(BIN)/python bench/card_prediction.py
	$(BIN)/python bench/link.py
	$(BIN)/python bench/dashboard.py
	$(BIN)/python bench/memory.py
	$(BIN)/python bench/fuzz.py
	$(BIN)/python bench/rest_load.py
	$(BIN)/python bench/tls.py
	$(BIN)/python bench/team.py
	$(BIN)/python bench/onboard.py
	$(BIN)/python bench/fleet.py

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .ruff_cache
