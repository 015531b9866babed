# The README's commands. Each target bootstraps .venv from the repo's own files.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp
HOST   ?= 127.0.0.1
PORT   ?= 8000
EXTRAS ?= fast,service,export,test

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

serve: $(STAMP)
	$(PY) -m flatten_core.cli tests/data/nefertiti.off

lint: $(STAMP)
	$(PY) -m ruff check flatten_core service tests benchmarks

clean:
	rm -rf $(VENV) .pytest_cache .hypothesis .ruff_cache *.egg-info
