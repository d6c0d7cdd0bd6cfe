# Two entry points for a fresh machine: `make demo` and `make test` (see README).
PYTHON ?= python3.11
VENV   ?= .venv
BIN    := $(VENV)/bin

.PHONY: demo test test-blender install install-dev lint bench clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

# the preview extra (Mitsuba 3) so that the demo writes preview.png
install: $(BIN)/python
	$(BIN)/pip install --quiet -e ".[preview]"

install-dev: $(BIN)/python
	$(BIN)/pip install --quiet -e ".[train,eval,preview,dev]"

# Main job on the bundled example scan (a synthetic directional-light denim scan made with `usdmat synth`).
demo: install
	$(BIN)/usdmat convert examples/scans/denim_directional.png -o out/demo
	$(BIN)/usdmat check out/demo/denim_directional/denim_directional.usdz

test: install-dev
	$(BIN)/python -m pytest tests

# Blender's bpy needs numpy < 2, so it gets a venv of its own; the test drives it through a subprocess.
test-blender: install-dev
	test -x .venv-blender/bin/python || $(PYTHON) -m venv .venv-blender
	.venv-blender/bin/pip install --quiet bpy==5.0.1
	USDMAT_BLENDER_PYTHON=.venv-blender/bin/python $(BIN)/python -m pytest -m blender tests/export/test_blender.py

lint: install-dev
	$(BIN)/ruff check usdmat tests bench

bench: install-dev
	for b in bench/*.py; do $(BIN)/python $$b || exit 1; done

clean:
	rm -rf out build *.egg-info .pytest_cache
