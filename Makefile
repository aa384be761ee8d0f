# Two commands on a fresh machine: `make serve` and `make test`.
PYTHON ?= python3.11
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: install serve test test-slow docs lint bench fuzz clean

$(STAMP): pyproject.toml clients/python/pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	# torch first, pinned: the CPU wheel on disk (a plain `torch` would pull a CUDA build)
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e '.[dev]' -e clients/python
	touch $(STAMP)

install: $(STAMP)

serve: $(STAMP)
	$(VENV)/bin/mtpgo serve

lint: $(STAMP)
	$(VENV)/bin/ruff check mtpgo tests bench clients
	$(VENV)/bin/ruff format --check mtpgo tests bench clients
	$(VENV)/bin/mypy
	$(VENV)/bin/mypy clients/python/src bench

test: lint
	$(VENV)/bin/pytest -q

# the heavy checks kept out of `make test` (ONNX parity over the grid, reproduce end to end, the store)
test-slow: $(STAMP)
	$(VENV)/bin/pytest -q -m slow

# regenerate the generated parts of docs/ (the settings table of docs/service.md)
docs: $(STAMP)
	$(PY) -m mtpgo.service.settings_doc

bench: $(STAMP)
	$(PY) -m bench.models

# schemathesis with every check against a real server (over 5000 cases; minutes): no 5xx, no failure
fuzz: $(STAMP)
	$(PY) -m bench.fuzz_service

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache
