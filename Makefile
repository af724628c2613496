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

test: $(STAMP)
	$(PY) -m pytest -q

bench: $(STAMP)
	$(PY) bench/run_all.py

clean:
	rm -rf $(VENV) build *.egg-info demo_out
