# The README's commands. Each target bootstraps .venv from the repo's own files.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp
HOST   ?= 127.0.0.1
PORT   ?= 8000
EXTRAS ?= fast,service,export,distributed,postgres,test

.PHONY: install test serve lint bench openapi clean vendor page-screenshot

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[$(EXTRAS)]'
	$(PY) -m service.work  # compile numba's kernels once into their disk cache
	touch $(STAMP)

install: $(STAMP)

test: $(STAMP)
	$(PY) -m ruff check flatten_core service flatten_client tests benchmarks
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

# The page's 3D library, committed under service/static/vendor/three (the wheel carries
# it; nothing else needs npm): three.js from npm with its licence. `make vendor` fetches it
# again at THREE_VERSION (tests/browser/test_page_route.py checks the two agree).
THREE_VERSION := 0.187.0
THREE_DIR     := service/static/vendor/three
THREE_FILES   := LICENSE build/three.module.js build/three.core.js \
  examples/jsm/controls/OrbitControls.js examples/jsm/loaders/GLTFLoader.js \
  examples/jsm/loaders/OBJLoader.js examples/jsm/loaders/PLYLoader.js \
  examples/jsm/loaders/STLLoader.js examples/jsm/utils/BufferGeometryUtils.js \
  examples/jsm/utils/SkeletonUtils.js

vendor:
	rm -rf $(THREE_DIR) && mkdir -p $(THREE_DIR)
	tmp=$$(mktemp -d) && (cd $$tmp && npm pack --silent three@$(THREE_VERSION) >/dev/null) \
	  && tar xzf $$tmp/three-$(THREE_VERSION).tgz -C $$tmp $(addprefix package/,$(THREE_FILES)) \
	  && cp $$tmp/package/LICENSE $$tmp/package/build/three.module.js \
	     $$tmp/package/build/three.core.js $(THREE_DIR)/ \
	  && cp -r $$tmp/package/examples/jsm $(THREE_DIR)/addons && rm -rf $$tmp
	echo "three@$(THREE_VERSION) from npm, MIT (LICENSE); build/ files at the top, examples/jsm as addons/" \
	  > $(THREE_DIR)/VERSION

# docs/page.png, the README's picture of the page (Chromium at /usr/bin/chromium).
page-screenshot: $(STAMP)
	$(PY) benchmarks/page_screenshot.py docs/page.png

lint: $(STAMP)
	$(PY) -m ruff check flatten_core service flatten_client tests benchmarks

clean:
	rm -rf $(VENV) .pytest_cache .hypothesis .ruff_cache *.egg-info
