# kinbi: `make demo` and `make test` each set everything up on a fresh machine first.
PYTHON ?= python3.11
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.kinbi-installed
TORCH  := torch==2.13.0

.PHONY: setup system demo test typecheck lint bench clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

# torch first and pinned: an unpinned torch would pull a multi-gigabyte CUDA build
$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet "$(TORCH)"
	$(BIN)/python -m pip install --quiet -e ".[dev,ray]"
	touch $(STAMP)

setup: $(STAMP) system

# offscreen rendering on CPU (dataset image extraction, videos): OSMesa from apt;
# headless Chromium for the viewer's browser test and screenshots: Debian's chromium;
# a C compiler for the C samplers (kinbi/learn/native; the torch step without one)
system:
	@if ! command -v cc >/dev/null 2>&1; then \
	  if [ "$$(id -u)" = 0 ]; then SUDO=; elif sudo -n true 2>/dev/null; then SUDO=sudo; \
	  else echo "note: no C compiler and no root: policies sample with torch"; exit 0; fi; \
	  $$SUDO apt-get update -qq && $$SUDO apt-get install -y -qq gcc libc6-dev >/dev/null \
	  || echo "note: could not install gcc: policies sample with torch"; \
	fi
	@if ! ldconfig -p 2>/dev/null | grep -q libOSMesa; then \
	  if [ "$$(id -u)" = 0 ]; then SUDO=; elif sudo -n true 2>/dev/null; then SUDO=sudo; \
	  else echo "note: libosmesa6 missing and no root: image tests will be skipped"; exit 0; fi; \
	  $$SUDO apt-get update -qq && $$SUDO apt-get install -y -qq libosmesa6 >/dev/null \
	  || echo "note: could not install libosmesa6: image tests will be skipped"; \
	fi
	@if ! command -v chromium >/dev/null 2>&1 && ! command -v chromium-browser >/dev/null 2>&1 \
	    && ! command -v google-chrome >/dev/null 2>&1; then \
	  if [ "$$(id -u)" = 0 ]; then SUDO=; elif sudo -n true 2>/dev/null; then SUDO=sudo; \
	  else echo "note: chromium missing and no root: the browser test will be skipped"; exit 0; fi; \
	  $$SUDO apt-get update -qq && $$SUDO apt-get install -y -qq chromium >/dev/null \
	  || echo "note: could not install chromium: the browser test will be skipped"; \
	fi

demo: setup
	$(BIN)/python demos/expert_quad_insert.py

# the type check first (mypy's basic mode over kinbi/, configured in pyproject.toml), then
# the tests
test: setup typecheck
	$(BIN)/python -m pytest -q

typecheck: setup
	$(BIN)/mypy

lint: setup
	$(BIN)/ruff check kinbi tests demos

bench: setup
	$(BIN)/kinbi bench control --backend osc --overwrite --json docs/bench/control_osc.json
	$(BIN)/kinbi bench control --backend ik --solver daqp --overwrite --json docs/bench/control_ik_daqp.json
	$(BIN)/kinbi bench control --backend ik --solver osqp --overwrite --json docs/bench/control_ik_osqp.json
	$(BIN)/kinbi bench control --backend osc --arm z1 --overwrite --json docs/bench/control_osc_z1.json
	$(BIN)/kinbi bench control --backend osc --dynamics-period 1 \
		--overwrite --json docs/bench/control_osc_textbook.json
	$(BIN)/kinbi bench tasks --overwrite --json docs/bench/tasks_osc.json
	$(BIN)/kinbi bench tasks --backend ik --overwrite --json docs/bench/tasks_ik.json

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache *.egg-info
