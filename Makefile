# Two-command quick start:  `make demo`  and  `make test`.
# Each creates .venv on first use and installs what it needs.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
OUT    ?= out/demo

.PHONY: demo test test-fast lint install install-test system-deps clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip

# The fast path. A plain `pip install .` works too (docs/install.md), but mediapipe 0.10.21 declares
# jax/jaxlib (~330 MB) that Hands never imports: here it is installed without its dependencies, and
# egoloc's own requirements (mediapipe's real runtime imports among them) are installed from the
# list tools/requirements.py prints, since letting pip resolve egoloc would bring jax back.
REQS = $(BIN)/python tools/requirements.py

$(VENV)/.core: $(BIN)/python pyproject.toml tools/requirements.py
	$(BIN)/pip install -q --no-deps mediapipe==0.10.21
	$(REQS) core synth > $(VENV)/requirements-core.txt
	$(BIN)/pip install -q -r $(VENV)/requirements-core.txt
	$(BIN)/pip install -q --no-deps -e .
	touch $@

# torch 2.13.0 explicitly: the CPU wheel on local disk here (the hf extra itself asks only torch>=2.2).
$(VENV)/.test: $(VENV)/.core
	$(BIN)/pip install -q torch==2.13.0
	$(REQS) core synth test hf ray > $(VENV)/requirements-test.txt   # with the core pins: protobuf stays <5 for MediaPipe
	$(BIN)/pip install -q -r $(VENV)/requirements-test.txt
	touch $@

install: $(VENV)/.core

install-test: $(VENV)/.test system-deps

# Headless Chromium for the report screenshot test (skipped where it cannot be installed).
system-deps:
	@command -v chromium >/dev/null 2>&1 || { [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1 && \
	  (apt-get update -qq >/dev/null 2>&1; DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null 2>&1) \
	  || echo "note: chromium not installed; the screenshot test will be skipped"; }

demo: install
	$(BIN)/egoloc demo --out $(OUT)

# Lint first (pyproject.toml [tool.ruff]: real bugs only), then the test suite, one worker per CPU
# (pytest-xdist; a file's tests stay on one worker, so module fixtures are made once; the heaviest
# files go first, in the order tests/conftest.py gives them from tests/slow.txt).
XDIST  := -n auto --dist loadgroup --no-loadscope-reorder
test: install-test
	$(BIN)/ruff check egoloc tests
	$(BIN)/python -m pytest -q $(XDIST)

# The quick loop while developing: lint and every test not marked slow (tests/slow.txt: renders,
# CLI subprocesses, servers). `make test` is what CI and the README run.
test-fast: install-test
	$(BIN)/ruff check egoloc tests
	$(BIN)/python -m pytest -q $(XDIST) -m "not slow"

lint: install-test
	$(BIN)/ruff check egoloc tests

clean:
	rm -rf $(VENV) out
