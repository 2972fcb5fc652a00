# IEDS HIL suite. `make demo` and `make test` work on a fresh machine: both create the venv.
SHELL := /bin/bash
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
IEDS := $(VENV)/bin/ieds
STAMP := $(VENV)/.installed
# Every process that starts ROS stays on this machine and on a domain of its own.
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST
# ROS_DOMAIN_ID: the launcher and the test suite pick one of their own unless you export it.
export MPLBACKEND ?= Agg

.PHONY: setup demo test test-core test-ros bench lint analyze sweep soak clean

setup: $(STAMP)

PACKAGES := ros_ws/src/ieds_common ieds_plant ieds_controller ieds_bench_bridge ros_ws/src/ieds_tools \
	ros_ws/src/ieds_uq

# the compiled CAN path (C++17, pybind11, zlib) is built by the editable install of
# ieds_bench_bridge: a change of its sources re-runs the install
NATIVE_SRC := $(wildcard ieds_bench_bridge/src/canio/*.cpp ieds_bench_bridge/src/canio/*.hpp)

$(STAMP): requirements.txt $(addsuffix /setup.py,$(PACKAGES)) $(wildcard $(addsuffix /setup.cfg,$(PACKAGES))) $(NATIVE_SRC)
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -r requirements.txt
	$(PY) -m pip install -q --no-deps $(addprefix -e ,$(PACKAGES))
	$(PY) -c "from ieds_bench_bridge.can import native; print('compiled CAN path:', 'built' if native.available() else 'NOT built (' + native.IMPORT_ERROR + '): the bridge runs the Python path')"
	touch $(STAMP)

demo: setup
	$(IEDS) demo

analyze: setup
	$(IEDS) analyze --out bags/report/analysis

test: setup
	$(PY) -m pytest -q

test-core: setup
	$(PY) -m pytest -q -m "not ros"

test-ros: setup
	$(PY) -m pytest -q -m ros

bench: setup
	$(IEDS) bench

# The packaged UQ spec (Saltelli, 112 samples) on a local Dask cluster: bags/sweep/paper_question/
sweep: setup
	$(IEDS) sweep --out bags/sweep/paper_question --resume

# 10 minutes of real-time sim-can with PD-HCI and the recorder (not in CI): the emulated bench as
# its own process (sim-can-2p; the one-process bench cannot hold 1 kHz), the bridge going on after
# a watchdog trip and re-arming, so the whole 10 minutes are measured. The launcher prints lost
# messages, skipped ticks, watchdog trips, deadline misses and the run's verdict (exit 5 if it
# broke its limits; the bag says ieds.run.valid).
soak: setup
	$(IEDS) launch sim-can-2p --mode realtime --scenario steady_3000rpm_40Nm --controller pd-hci \
		--duration 600 --record soak --overwrite \
		--set bridge_node:end_on_trip=false --set bridge_node:auto_arm=always

lint: setup
	$(VENV)/bin/ruff check .
	$(VENV)/bin/mypy    # pyproject [tool.mypy]: every module, strict by default

clean:
	rm -rf $(VENV) build install log .pytest_cache
