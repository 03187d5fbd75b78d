# The two commands of the README: `make demo` and `make test`. Both create .venv on first use
# (Python 3.11, every dependency pinned in requirements.lock) and reuse it afterwards.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.coadapt_installed

# DDS stays on this machine; every test picks its own ROS_DOMAIN_ID on top of this default.
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export ROS_DOMAIN_ID ?= 37
export MPLBACKEND := Agg

.PHONY: all venv demo test lint bench clean

all: test

venv: $(STAMP)

$(STAMP): requirements.lock setup.py setup.cfg package.xml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -r requirements.txt -c requirements.lock
	$(BIN)/python -m pip install --quiet --disable-pip-version-check --no-deps \
		--no-build-isolation --use-pep517 -e .
	touch $@

demo: $(STAMP)
	$(BIN)/coadapt-demo --output out/demo

test: $(STAMP)
	$(BIN)/python -m pytest -q test

lint: $(STAMP)
	$(BIN)/python -m pytest -q test/test_flake8.py test/test_pep257.py

bench: $(STAMP)
	for b in bench/bench_*.py; do $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(VENV) build install log out *.egg-info
