PYTHON ?= python
.PHONY: test test-all lint format type docs bench experiment

test:  ## the default test run (no learning-quality checks)
	$(PYTHON) -m pytest -q

test-all:  ## including the expensive learning checks
	$(PYTHON) -m pytest -q -m "expensive or not expensive"

lint:
	$(PYTHON) -m ruff check cfb_sb3 envs tests bench zoo_configs examples
	$(PYTHON) -m ruff format --check cfb_sb3 envs tests bench zoo_configs examples

format:
	$(PYTHON) -m ruff format cfb_sb3 envs tests bench zoo_configs examples
	$(PYTHON) -m ruff check --fix cfb_sb3 envs tests bench zoo_configs examples

type:
	$(PYTHON) -m mypy cfb_sb3 envs

docs:  ## the Markdown pages and the API reference; warnings are errors
	$(PYTHON) -m sphinx -W --keep-going -b html docs docs/_build/html

bench:
	cfb bench

experiment:
	cfb experiment pick-up-key
