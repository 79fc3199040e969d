# Two-command quick start:  `make demo`  and  `make test`.
# Each creates .venv on first use and installs what it needs.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
OUT    ?= out/demo

.PHONY: demo test lint install install-test system-deps clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip

# mediapipe 0.10.21 declares jax/jaxlib (~360 MB) that Hands never imports: install it without deps;
# its real runtime dependencies are core dependencies of egoloc (pyproject.toml).
$(VENV)/.core: $(BIN)/python pyproject.toml
	$(BIN)/pip install -q --no-deps mediapipe==0.10.21
	$(BIN)/pip install -q -e .
	touch $@

$(VENV)/.test: $(VENV)/.core
	$(BIN)/pip install -q -e '.[test,hf,ray]'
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

# Lint first (pyproject.toml [tool.ruff]: real bugs only), then the test suite.
test: install-test
	$(BIN)/ruff check egoloc tests
	$(BIN)/python -m pytest -q

lint: install-test
	$(BIN)/ruff check egoloc tests

clean:
	rm -rf $(VENV) out
