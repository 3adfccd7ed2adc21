# The two commands of the README. Each sets up everything on a fresh machine first.
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.mirefine-installed
OUT ?= mirefine-demo

.PHONY: demo test test-fast bench setup clean notebooks docs

$(STAMP): pyproject.toml setup.py mirefine/init/_ckernels.c scripts/bootstrap.sh
	VENV=$(VENV) bash scripts/bootstrap.sh
	touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/mirefine demo -o $(OUT) --overwrite

test: $(STAMP)
	$(PY) -m pytest -q -ra

test-fast: $(STAMP)
	$(PY) -m pytest -q -m "not slow"

bench: $(STAMP)
	$(PY) -m benchmarks.render

notebooks: $(STAMP)
	$(VENV)/bin/jupytext --to ipynb notebooks/[0-9]*.py

docs: $(STAMP)
	$(PY) -m mirefine.cli.reference docs/cli.md

clean:
	rm -rf $(VENV) out .pytest_cache
