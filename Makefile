# dynamic_predictor — one entry point for a fresh machine.
#   make demo    set up everything, then run the main job on the bundled default
#   make test    set up everything, then run the whole test suite
# Set-up is incremental: stamps in .venv/.dp-stamps record what is done; a second run takes seconds.

SHELL := /bin/bash
VENV ?= .venv
PY := $(VENV)/bin/python
STAMPS := $(VENV)/.dp-stamps
INTERFACE_SOURCES := $(wildcard dynamic_predictor_interfaces/msg/*.msg dynamic_predictor_interfaces/srv/*.srv) \
                     dynamic_predictor_interfaces/CMakeLists.txt dynamic_predictor_interfaces/package.xml
# ROS traffic of tests and demos stays on this machine (Fast DDS discovery on localhost only).
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST
PYTEST_ARGS ?=

.PHONY: setup demo test lint docs bench lock kernel clean distclean

setup: $(STAMPS)/project kernel

$(STAMPS)/deps: requirements.txt scripts/setup_venv.sh
	scripts/setup_venv.sh $(VENV)
	@mkdir -p $(STAMPS) && touch $@

$(STAMPS)/interfaces: $(STAMPS)/deps $(INTERFACE_SOURCES) scripts/build_interfaces.sh
	scripts/build_interfaces.sh $(VENV)
	@touch $@

$(STAMPS)/project: $(STAMPS)/interfaces setup.py setup.cfg package.xml
	$(PY) -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e .
	@touch $@

# The compiled Taylor-mode dynamics kernel: CMake decides what is out of date (seconds when nothing is).
kernel: $(STAMPS)/deps
	@if [ -x scripts/build_kernel.sh ]; then scripts/build_kernel.sh $(PY); fi

demo: setup
	$(VENV)/bin/dynamic-predictor demo

test: setup
	$(PY) -m pytest $(PYTEST_ARGS)

lint: setup
	$(PY) -m ruff check .

# Check the documentation from the repository alone: links, paths, the index (no set-up needed).
docs:
	python3 scripts/check_docs.py

# Every benchmark (long: the full runs) into benchmarks/results/, then BENCHMARKS.md from them.
bench: setup
	$(PY) benchmarks/run_all.py

# Re-resolve requirements.in into the fully pinned requirements.txt.
lock: $(STAMPS)/deps
	$(PY) scripts/lock_requirements.py requirements.in requirements.txt

clean:
	rm -rf build log install colcon_ws .pytest_cache .ruff_cache

distclean: clean
	rm -rf $(VENV) dynamic_predictor/model/*.so *.egg-info
