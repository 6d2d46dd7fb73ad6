# Two commands for a fresh machine (README): `make demo` and `make test`. Each creates .venv and installs the
# pinned versions of requirements/lock.txt (torch as the CPU build; see README for GPU machines).
# They install the `all` extra (every part: control, learning, sim, lerobot; pyproject.toml) and the dev tools.
# pyrealsense2 (the realsense extra) is installed too; it is imported only by the RealSense driver, and its
# tests run only where the system's libusb is present (.ci/run installs it; elsewhere they skip).
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.dpaftg-installed
LOCK := requirements/lock.txt
DEMO_OUT ?= runs/demo

.PHONY: setup demo test lint bench clean lock

$(STAMP): pyproject.toml $(LOCK)
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -c $(LOCK) "torch==2.13.0"
	$(BIN)/python -m pip install -q -c $(LOCK) -e ".[all,dev,realsense]"
	touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	$(BIN)/dpaftg demo --out $(DEMO_OUT)

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/pytest -q

lint: $(STAMP)
	$(BIN)/ruff check .

bench: $(STAMP)
	$(BIN)/dpaftg bench --help

# refresh the pinned versions from the current environment (after a deliberate upgrade)
lock: $(STAMP)
	$(BIN)/python -m pip freeze --exclude-editable | sed 's/^torch==\(.*\)+cpu$$/torch==\1/' > $(LOCK)

clean:
	rm -rf $(VENV) build dist *.egg-info .pytest_cache .ruff_cache
