# The README's commands. Each target bootstraps .venv from the repo's own files.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp
HOST   ?= 127.0.0.1
PORT   ?= 8000
EXTRAS ?= fast,service,export,distributed,test

.PHONY: install test serve lint bench openapi clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[$(EXTRAS)]'
	touch $(STAMP)

install: $(STAMP)

test: $(STAMP)
	$(PY) -m ruff check flatten_core service tests benchmarks
	$(PY) -m pytest -q

# The REST service on $(HOST):$(PORT); FLATTEN_* variables configure it (see README).
serve: $(STAMP)
	$(VENV)/bin/uvicorn --factory service.app:create_app --host $(HOST) --port $(PORT)

# Regenerate openapi/openapi.json from the app (tests/service/test_openapi.py checks it).
openapi: $(STAMP)
	$(PY) -m service.openapi

# Benchmarks: never part of `make test`. The bench extra goes into the same .venv; CHOLMOD
# through scikit-sparse 0.4.16 is measured too when it builds (it needs the system
# SuiteSparse: apt-get install libsuitesparse-dev, and libopenblas0-pthread to be fast).
BENCH_STAMP := $(VENV)/.bench-stamp
$(BENCH_STAMP): pyproject.toml $(STAMP)
	$(PY) -m pip install --quiet -e '.[bench]'
	$(PY) -m pip install --quiet 'scikit-sparse==0.4.16' \
	  || echo "scikit-sparse did not build (needs libsuitesparse-dev); its rows are skipped"
	touch $(BENCH_STAMP)

bench: $(BENCH_STAMP)
	$(PY) benchmarks/bench_speed.py

lint: $(STAMP)
	$(PY) -m ruff check flatten_core service tests benchmarks

clean:
	rm -rf $(VENV) .pytest_cache .hypothesis .ruff_cache *.egg-info
