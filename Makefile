# The two commands of the README:
#   make demo   set up (.venv, system packages) and run the main job on the built-in synthetic scene
#   make test   set up (.venv with test, torch and ray extras), lint (ruff), type-check (mypy on
#               corruptkit/ without torch; config in pyproject.toml) and run the whole test suite
VENV ?= .venv
OUT ?= demo-out
BIN = $(VENV)/bin

.PHONY: demo test bench setup-demo setup-test clean

setup-demo:
	VENV=$(VENV) scripts/setup.sh

setup-test:
	VENV=$(VENV) scripts/setup.sh test,torch,ray

demo: setup-demo
	VENV=$(VENV) OUT=$(OUT) scripts/demo.sh

test: setup-test
	$(BIN)/ruff check .
	$(BIN)/mypy
	$(BIN)/pytest -q

bench: setup-test
	VENV=$(VENV) scripts/setup.sh test,torch,ray,bench
	$(BIN)/python benchmarks/run_all.py

clean:
	rm -rf $(OUT) .pytest_cache .hypothesis .mypy_cache .ruff_cache
