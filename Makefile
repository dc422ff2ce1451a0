# The two set-up commands of the README: `make demo` and `make test`.
# Both work on a fresh machine with only python3 and make.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.palpsim-installed

.PHONY: demo test lint bench clean browser-deps web serve

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $@

demo: $(STAMP)
	$(BIN)/palpsim demo --out out/demo

# the layer contracts (pyproject.toml [tool.importlinter]) first: an upward import fails fast
test: $(STAMP) browser-deps web
	$(BIN)/lint-imports --no-cache
	$(BIN)/python -m pytest

# three.js for the browser trainer comes from the npm registry (package-lock.json pins it)
web:
	@if [ -f package-lock.json ]; then $(MAKE) --no-print-directory node_modules/.package-lock.json; fi

node_modules/.package-lock.json: package.json package-lock.json
	sh scripts/ensure-node.sh
	npm ci --no-audit --no-fund --loglevel=error
	touch $@

serve: $(STAMP) web
	$(BIN)/palpsim serve

browser-deps:
	sh scripts/ensure-chromium.sh

lint: $(STAMP)
	$(BIN)/ruff check .

bench: $(STAMP)
	$(BIN)/palpsim bench

clean:
	rm -rf $(VENV) out build *.egg-info src/*.egg-info node_modules
