# The two commands of the README. Both create .venv/ on first use.
VENV := .venv
PY := $(VENV)/bin/python

.PHONY: demo test setup test-newest

setup: $(VENV)/.installed

# The lowest versions pyproject.toml admits (.ci/lowest.txt): what CI tests.
$(VENV)/.installed: pyproject.toml .ci/lowest.txt
	python3 -m venv $(VENV)
	$(PY) -m pip install -c .ci/lowest.txt -e '.[dev,ray]'
	touch $@

demo: setup
	$(VENV)/bin/torchrl-atc paper --quick

test: setup
	$(PY) -m pytest -q

# The newest releases pyproject.toml admits, on Python 3.12 (several GB: torch's CUDA build).
NEWEST := .venv-newest
PYTHON312 ?= python3.12  # with pyenv: PYENV_VERSION=3.12.1, or PYTHON312=/path/to/python3.12
test-newest:
	$(PYTHON312) -m venv $(NEWEST)
	$(NEWEST)/bin/python -m pip install -e '.[dev,ray]'
	$(NEWEST)/bin/python -m pip list --format=freeze | grep -iE '^(torch|torchrl|tensordict|numpy|scipy|pynng|scikit-learn|mcap|py7zr|matplotlib)=='
	$(NEWEST)/bin/python -m pytest -q
