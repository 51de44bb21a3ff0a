# The two commands of the README. Both create .venv/ on first use.
VENV := .venv
PY := $(VENV)/bin/python

.PHONY: demo test setup

setup: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install -e '.[dev]'
	touch $@

demo: setup
	$(VENV)/bin/torchrl-atc paper --quick

test: setup
	$(PY) -m pytest -q
