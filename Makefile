# kinbi: `make demo` and `make test` each set everything up on a fresh machine first.
PYTHON ?= python3.11
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.kinbi-installed
TORCH  := torch==2.13.0

.PHONY: setup demo test lint bench clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

# torch first and pinned: an unpinned torch would pull a multi-gigabyte CUDA build
$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet "$(TORCH)"
	$(BIN)/python -m pip install --quiet -e ".[dev]"
	touch $(STAMP)

setup: $(STAMP)

demo: setup
	$(BIN)/python demos/expert_quad_insert.py

test: setup
	$(BIN)/python -m pytest -q

lint: setup
	$(BIN)/ruff check kinbi tests demos

bench: setup
	$(BIN)/kinbi bench control --backend osc --json docs/bench/control_osc.json
	$(BIN)/kinbi bench control --backend ik --solver daqp --json docs/bench/control_ik_daqp.json
	$(BIN)/kinbi bench control --backend ik --solver osqp --json docs/bench/control_ik_osqp.json
	$(BIN)/kinbi bench control --backend osc --arm z1 --json docs/bench/control_osc_z1.json
	$(BIN)/kinbi bench control --backend osc --dynamics-period 1 \
		--json docs/bench/control_osc_textbook.json
	$(BIN)/kinbi bench tasks --json docs/bench/tasks_osc.json
	$(BIN)/kinbi bench tasks --backend ik --json docs/bench/tasks_ik.json

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache *.egg-info
