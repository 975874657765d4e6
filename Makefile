# Two commands do all the set-up: `make demo` and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/hawkeye demo .

test: $(STAMP)
	$(BIN)/ruff check hawkeye tests
	$(BIN)/pytest -q

lint: $(STAMP)
	$(BIN)/ruff check hawkeye tests

clean:
	rm -rf $(VENV) matches/demo reports/demo calibration/demo
