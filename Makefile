# Quick start: `make demo` and `make test` both create .venv and install on first use.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install test test-browser lint format demo bench bench-pipeline clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	# torch first and pinned: its CPU build is on this disk; nothing else may pull another torch.
	$(BIN)/python -m pip install -q torch==2.13.0
	$(BIN)/python -m pip install -q -e '.[train,dev,dask]'
	touch $(STAMP)

install: $(STAMP)

test: $(STAMP)
	# one worker per core; a test module stays on one worker, so its fixtures are built once
	$(BIN)/python -m pytest -q -n auto --dist loadfile

# the phone page end to end in headless Chromium (Debian's chromium package: .ci/run installs
# it), on the food plaza (built once, about 15 min; then reused)
test-browser: $(STAMP)
	$(BIN)/sweeploc build-site site_packs/food_plaza
	$(BIN)/python -m pytest -q -m browser tests/test_phone_page.py

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy

format: $(STAMP)
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

demo: $(STAMP)
	$(BIN)/sweeploc demo --out demo-out

bench: $(STAMP)
	$(BIN)/python benchmarks/render_speed.py

bench-pipeline: $(STAMP)
	$(BIN)/python benchmarks/pipeline_accuracy.py

clean:
	rm -rf demo-out .pytest_cache
