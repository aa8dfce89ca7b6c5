# Quick start on a fresh machine with Python 3.11:
#   make demo   - set up .venv, build the plant FMU, run the paper's comparison (all controllers), tables + plots
#   make test   - set up .venv, build the plant FMU, run the test suite
# Also: make test-fast (no FMU, no slow test), make lint (ruff, mypy), make bench,
# make test-native-sanitize (the native plant's fault tables with its C built with -fsanitize=address,undefined),
# make docs (the documentation site into site/: installs the docs extra, runs every example for its figures,
# mkdocs build --strict; open site/index.html),
# make test-native-cross (the Windows and macOS binaries cross-compiled with ziglang, their export tables read;
# the first build on a machine compiles zig's C runtimes, about 90 s, so it is not part of make test),
# make test-extended (every example of examples/ run as a user would, and every shipped scenario against the
# native controllers: about 3 CPU-minutes of builds and runs, so CI runs it beside make test).
# The tests run on every core (pytest-xdist, -n auto); PYTEST_WORKERS=0 runs them in one process.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
FMU    := build/LayeredInjectionWell.fmu
PYTEST_WORKERS ?= auto
# the tests start many Python processes (CLI runs, pool workers, FMU fault cases): let them cache bytecode
unexport PYTHONDONTWRITEBYTECODE
PYTEST := $(BIN)/python -m pytest -n $(PYTEST_WORKERS)

.PHONY: demo test test-extended test-fast test-native-sanitize test-native-cross bench lint clean setup fmu docs

setup: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

fmu: $(FMU)

$(FMU): $(STAMP) build_fmu.py $(wildcard fmu_plant/*.py fmu_plant/fmi/*.py) $(wildcard fmu_plant/wells/*.toml)
	$(BIN)/python build_fmu.py --out build

demo: $(FMU)
	$(BIN)/waterflood run paper_flow_control --controller all --fmu $(FMU) --out results/paper_flow_control

test: $(FMU)
	$(PYTEST) -m "not cross and not extended"

test-extended: $(FMU)
	$(PYTEST) -m extended

test-fast: $(STAMP)
	$(PYTEST) -m "not fmu and not slow"

test-native-sanitize: $(STAMP)
	WATERFLOOD_NATIVE_SANITIZE=1 $(BIN)/python -m pytest -n 0 -p no:cacheprovider tests/test_native_faults.py \
		tests/test_native_host.py tests/test_native_controllers_host.py tests/test_native_controller_source.py \
		-k "fault or abused or unpack or mutated or run_equals_fmpy"

test-native-cross: $(STAMP)
	$(PYTEST) -m cross

bench: $(FMU)
	$(BIN)/python benchmarks/bench_plant_fmu.py --fmu $(FMU)

DOCS_STAMP := $(VENV)/.docs-installed

$(DOCS_STAMP): $(STAMP) pyproject.toml
	$(BIN)/python -m pip install --quiet -e '.[docs]'
	touch $(DOCS_STAMP)

# the examples run afresh (build/docs-examples is their output), then the strict build: a broken link, a
# missing reference or a failing example fails it; nothing is fetched from the network (mkdocs.yml)
docs: $(DOCS_STAMP)
	rm -rf build/docs-examples site
	NO_MKDOCS_2_WARNING=1 $(BIN)/python -m mkdocs build --strict

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy

clean:
	rm -rf build dist results site .pytest_cache
