# Both targets bootstrap .venv from PyPI (pinned) when it is missing; the package is
# installed editable, so .venv/bin/rvcal and the node scripts run this checkout.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.rvcal-installed

.PHONY: demo test bench venv clean

venv: $(STAMP)

$(STAMP): requirements.txt constraints.txt setup.py package.xml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade 'pip==26.3'
	$(PY) -m pip install -q -r requirements.txt -c constraints.txt
	PYTHONWARNINGS=ignore $(PY) -m pip install -q --no-deps --no-build-isolation -e .
	touch $(STAMP)

demo: $(STAMP)
	$(PY) -m rvcal_ros.cli demo --out demo_out

# The tests run in TEST_WORKERS pytest-xdist processes, each in its own DDS domain
# (test/conftest.py): the live ROS tests, which mostly wait on discovery and the simulated
# arm, in two groups of whole modules, each on one worker one at a time (--dist
# loadgroup), the ROS-free tests after them.
# TEST_WORKERS=0: one process, as before.
TEST_WORKERS ?= 2

test: $(STAMP)
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadgroup

bench: $(STAMP)
	$(PY) bench/run_all.py

clean:
	rm -rf $(VENV) build *.egg-info demo_out
