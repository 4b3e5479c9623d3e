# The README's two commands: `make serve` and `make test`. Both do all set-up on a fresh machine.
#   make serve                 engine + service only, CPU torch (the default)
#   make serve TORCH=cuda      the same with a CUDA build of torch
#   make test                  adds the Depth Anything and test extras, Redis and Chromium, then every check
SHELL := /bin/bash
VENV ?= .venv
PY := $(VENV)/bin/python
HOST ?= 127.0.0.1
PORT ?= 8000
# Which torch build: cpu or cuda (docker/Dockerfile.worker's TORCH_VARIANT makes the same choice for the image).
TORCH ?= cpu
TORCH_VERSION := 2.13.0
TORCH_CPU_INDEX ?= https://download.pytorch.org/whl/cpu
TORCH_STAMP := $(VENV)/.torch-$(TORCH)
SERVE_STAMP := $(VENV)/.installed-serve
TEST_STAMP := $(VENV)/.installed-test

ifeq ($(TORCH),cpu)
# A CPU build that pip already sees (a wheel on disk, as on the development machines) first, else PyTorch's CPU
# index: PyPI's Linux torch is a CUDA build of several GB.
TORCH_INSTALL := $(PY) -m pip install -q "torch==$(TORCH_VERSION)+cpu" 2>/dev/null \
	|| $(PY) -m pip install -q "torch==$(TORCH_VERSION)" --index-url $(TORCH_CPU_INDEX)
TORCH_CHECK := torch.version.cuda is None
else ifeq ($(TORCH),cuda)
TORCH_INSTALL := $(PY) -m pip install -q "torch==$(TORCH_VERSION)"
TORCH_CHECK := torch.version.cuda is not None
else
$(error TORCH must be cpu or cuda, not '$(TORCH)')
endif
TORCH_OK := $(PY) -c "import sys, torch; sys.exit(not (torch.__version__.split('+')[0] == '$(TORCH_VERSION)' and $(TORCH_CHECK)))"

.PHONY: serve test lint typecheck pytest bench openapi system-deps clean

# torch first and pinned, so the package's own dependency on it is already met by the build asked for. A torch
# already of that build is kept (a shared venv is never left without one).
$(TORCH_STAMP):
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(TORCH_OK) 2>/dev/null || { $(PY) -m pip uninstall -q -y torch 2>/dev/null; $(TORCH_INSTALL); }
	$(TORCH_OK) || { echo "torch in $(VENV) is not the $(TORCH) build of $(TORCH_VERSION)" >&2; exit 1; }
	rm -f $(VENV)/.torch-* && touch $@

# Serving: the engine and the service, nothing else.
$(SERVE_STAMP): pyproject.toml $(TORCH_STAMP)
	$(PY) -m pip install -q -e '.[service]'
	touch $@

# Testing: also the optional Depth Anything loader (transformers; its tests build a tiny model) and the tools.
$(TEST_STAMP): pyproject.toml $(TORCH_STAMP)
	$(PY) -m pip install -q -e '.[service,depth-anything,dev]'
	touch $@ $(SERVE_STAMP)

# Debian packages the tests drive for real: a Redis server and Chromium (browser tests).
system-deps:
	@bash scripts/system-deps.sh

serve: $(SERVE_STAMP)
	$(VENV)/bin/mate serve --host $(HOST) --port $(PORT)

lint: $(TEST_STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

typecheck: $(TEST_STAMP)
	$(VENV)/bin/mypy

pytest: $(TEST_STAMP) system-deps
	$(PY) -m pytest $(PYTEST_ARGS)

test: $(TEST_STAMP) system-deps lint typecheck
	$(VENV)/bin/lint-imports
	$(PY) -m pytest $(PYTEST_ARGS)

bench: $(TEST_STAMP)
	@for b in bench/*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

openapi: $(TEST_STAMP)
	$(PY) -m service.api.export_openapi openapi/openapi.json

clean:
	rm -rf $(VENV) .mypy_cache .ruff_cache .pytest_cache
