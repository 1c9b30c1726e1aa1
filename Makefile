# The two commands of the README: `make demo` and `make test`. Both set up .venv first.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
DEMO_OUT := occlugrasp-out/demo

.PHONY: demo test lint setup clean

# The stamp is older than pyproject.toml when the dependencies changed: rebuild the venv.
$(STAMP): pyproject.toml
	rm -rf $(VENV)
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	$(BIN)/occlugrasp demo --out $(DEMO_OUT)

lint: $(STAMP)
	$(BIN)/ruff check occlugrasp_cli tests bench
	$(BIN)/ruff format --check occlugrasp_cli tests bench

test: lint
	$(BIN)/python -m pytest

clean:
	rm -rf $(VENV) occlugrasp-out
