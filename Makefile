# The README's two commands: `make serve` and `make test`. Both do all set-up on a fresh machine.
SHELL := /bin/bash
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
HOST ?= 127.0.0.1
PORT ?= 8000

.PHONY: serve test lint typecheck pytest bench openapi system-deps clean example

$(STAMP): pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	# torch first, pinned: it takes the CPU wheel on disk (DESIGN section 8).
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e '.[service,train,dev]'
	touch $@

# Debian packages the tests drive for real: a Redis server and Chromium (browser tests).
system-deps:
	@bash scripts/system-deps.sh

serve: $(STAMP)
	$(VENV)/bin/mate serve --host $(HOST) --port $(PORT)

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

typecheck: $(STAMP)
	$(VENV)/bin/mypy

pytest: $(STAMP) system-deps
	$(PY) -m pytest $(PYTEST_ARGS)

test: $(STAMP) system-deps lint typecheck
	$(VENV)/bin/lint-imports
	$(PY) -m pytest $(PYTEST_ARGS)

bench: $(STAMP)
	@for b in bench/*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

openapi: $(STAMP)
	$(PY) -m service.api.export_openapi openapi/openapi.json

clean:
	rm -rf $(VENV) .mypy_cache .ruff_cache .pytest_cache
