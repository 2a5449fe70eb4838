# growlib: the study as a pipeline. `make help` lists the targets.
SCALE ?= small
export SCALE
PYTHON_BOOT ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
DATA := data/$(SCALE)
EXEC := $(DATA)/executed
LIB := $(wildcard growlib/*.py)
# Notebooks run with 2 torch threads at most (the machine has 2 cores).
export OMP_NUM_THREADS ?= 2
export PYTHONWARNINGS ?= ignore::DeprecationWarning

.PHONY: help setup test test-all reproduce notebooks benchmark clean distclean
.DEFAULT_GOAL := help

help:  ## list targets
	@grep -E '^[a-zA-Z0-9_.-]+:.*## ' $(MAKEFILE_LIST) | awk 'BEGIN{FS=":.*## "}{printf "  %-18s %s\n", $$1, $$2}'
	@echo "  SCALE=ci|small|full (now: $(SCALE))"

setup: $(STAMP)  ## create .venv from requirements.lock (idempotent)
$(STAMP): requirements.lock pyproject.toml
	@test -x $(PY) || $(PYTHON_BOOT) -m venv $(VENV)
	$(PY) -m pip install -q --disable-pip-version-check -r requirements.lock
	$(PY) -m pip install -q --disable-pip-version-check --no-deps --no-build-isolation -e .
	@touch $@

test: $(STAMP)  ## fast tests (unit + notebook smoke tests at scale=ci)
	$(PY) -m pytest -q -m "not slow"

test-all: $(STAMP)  ## every test, the slow ones included
	$(PY) -m pytest -q

# --- notebooks: jupytext py:percent -> ipynb -> papermill, executed copies under data/<scale>/executed
define run_notebook
	@mkdir -p $(EXEC)
	$(VENV)/bin/jupytext -q --to ipynb --output $(EXEC)/$(1).src.ipynb notebooks/$(1).py
	$(VENV)/bin/papermill -k python3 --log-level WARNING -p scale $(SCALE) $(EXEC)/$(1).src.ipynb $(EXEC)/$(1).ipynb
	@rm -f $(EXEC)/$(1).src.ipynb
endef

NOTEBOOKS := $(basename $(notdir $(wildcard notebooks/[0-9][0-9]_*.py)))
EXECUTED := $(addprefix $(EXEC)/,$(addsuffix .ipynb,$(NOTEBOOKS)))

$(EXEC)/%.ipynb: notebooks/%.py $(LIB) $(STAMP)
	$(call run_notebook,$*)

reproduce: $(STAMP) $(EXECUTED)  ## run every notebook in order at SCALE (default small)
	@echo "figures and tables of scale=$(SCALE): $$($(PY) -c 'from growlib.paths import figures_dir; print(figures_dir("$(SCALE)"))')"

benchmark: $(STAMP)  ## throughput benchmark (prints ratios against this machine's limits)
	$(PY) benchmarks/throughput.py

clean:  ## remove executed notebooks and figures of SCALE (never finished runs)
	rm -rf $(EXEC) $(DATA)/figures

distclean: clean  ## also remove .venv (results under data/ are kept)
	rm -rf $(VENV)
