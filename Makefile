# Quick start: `make demo` and `make test`. Each creates .venv if missing and installs the project into it.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test lint codegen-check bench clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[dev,commonroad]'
	touch $(STAMP)

demo: $(STAMP)
	MPLBACKEND=Agg $(BIN)/mmppi demo --out results

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mmppi codegen --check
	MPLBACKEND=Agg $(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check .

bench: $(STAMP)
	$(BIN)/mmppi bench

clean:
	rm -rf $(VENV) results build *.egg-info

codegen-check: $(STAMP)
	$(BIN)/mmppi codegen --check
