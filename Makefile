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

.PHONY: setup demo test test-core test-ros bench lint analyze sweep clean

setup: $(STAMP)

$(STAMP): requirements.txt ieds_plant/setup.py ieds_controller/setup.py ieds_bench_bridge/setup.py \
		ros_ws/src/ieds_uq/setup.py
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -r requirements.txt
	$(PY) -m pip install -q --no-deps -e ieds_plant -e ieds_controller -e ieds_bench_bridge
	$(PY) -m pip install -q --no-deps -e ros_ws/src/ieds_uq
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

lint: setup
	$(VENV)/bin/ruff check .

clean:
	rm -rf $(VENV) build install log .pytest_cache
