# The two set-up commands of the README: `make demo` and `make test`.
# Both work on a fresh machine with only python3 and make.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.palpsim-installed
# test workers of the parallel tier (pytest-xdist): one per core
WORKERS ?= auto

.PHONY: demo test check install lint bench clean browser-deps web serve

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

# uv (from PyPI) installs the packages: it downloads and unpacks them side by side,
# about 10 s where pip took about 60
$(BIN)/uv: | $(BIN)/python
	$(BIN)/python -m pip install --quiet --disable-pip-version-check uv

$(STAMP): pyproject.toml | $(BIN)/uv
	$(BIN)/uv pip install --quiet --python $(BIN)/python -e '.[test]'
	touch $@

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/palpsim demo --out out/demo

# the layer contracts (pyproject.toml [tool.importlinter]) first: an upward import fails
# fast; then every test that does not measure real time, in parallel on every core; then
# the real-time ones (marker realtime: loop timing, commissioning, browser speed, abuse)
# alone, so that no other test shares their CPU (the two commissioning runs, marker
# realtime_paired, beside each other: a loop and a rig each, one core each). --dist
# loadfile keeps a module's tests on one worker (its fixtures are set up once). The two
# real-time runs collect only the files that hold real-time tests (REALTIME_TESTS;
# tests/test_tiers.py fails when a real-time test lives in a file not listed there)
REALTIME_TESTS := tests/commission/test_commission.py tests/device/test_serial_backend.py \
  tests/ui/test_browser.py tests/ui/test_websocket.py
test: $(STAMP) browser-deps web
	$(BIN)/lint-imports --no-cache
	$(BIN)/python -m pytest -n $(WORKERS) --dist loadfile -m "not realtime"
	$(BIN)/python -m pytest -p no:xdist -m "realtime and not realtime_paired" $(REALTIME_TESTS)
	$(BIN)/python -m pytest -n 2 -m realtime_paired $(REALTIME_TESTS)

# the edit loop: lint, the layer contracts, the unit and property tests (not the slow,
# browser or real-time ones), in parallel
check: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/lint-imports --no-cache
	$(BIN)/python -m pytest -n $(WORKERS) --dist loadfile -q \
	  -m "not slow and not realtime and not browser"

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
