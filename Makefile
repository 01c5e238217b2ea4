# autobal: the two README commands are `make run` and `make test`.
# PYTHON: the newest Python >= 3.12 (SUNDIALS's wheel needs it) among python3.14 ... python3 on the
# PATH, then among pyenv's installed versions; or give one: make PYTHON=/path/to/python3.12
OK_PY  := -c 'import sys; sys.exit(sys.version_info < (3, 12))'
PYTHON ?= $(shell for p in python3.14 python3.13 python3.12 python3; do \
            $$p $(OK_PY) 2>/dev/null && { command -v $$p; exit 0; }; done; \
            command -v pyenv >/dev/null 2>&1 && for v in $$(pyenv versions --bare 2>/dev/null | sort -t. -k1,1nr -k2,2nr -k3,3nr); do \
            p="$$(pyenv root)/versions/$$v/bin/python"; $$p $(OK_PY) 2>/dev/null && { echo $$p; exit 0; }; done)
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp
# extra pytest arguments (.ci/run: --durations=25); `make test PYTEST_ARGS="-m 'not slow'"` skips the slow ones
PYTEST_ARGS ?=

.PHONY: install test run generate bench clean

install: $(STAMP)

$(STAMP): pyproject.toml
	@test -n "$(PYTHON)" || { echo "autobal needs Python >= 3.12 and found none: install python3.12 or newer, or run make PYTHON=/path/to/python3.12" >&2; exit 2; }
	@$(PY) $(OK_PY) 2>/dev/null || { rm -rf $(VENV) && $(PYTHON) -m venv $(VENV); }
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test,dask]'
	touch $(STAMP)

test: install
	$(PY) -m pytest -q $(PYTEST_ARGS)

run: install
	OPENBLAS_NUM_THREADS=1 $(VENV)/bin/autobal paper --out out/paper

generate: install
	$(VENV)/bin/autobal generate --committed

# one BLAS thread: on a shared 2-core machine OpenBLAS's threads contend (a 132x132 solve took
# 67 ms at load 4 against 0.17 ms single-threaded), which made timings depend on the load
bench: install
	OPENBLAS_NUM_THREADS=1 $(PY) -m autobal.runtime.studies.bench --out BENCHMARKS.md

clean:
	rm -rf $(VENV) out .cache
