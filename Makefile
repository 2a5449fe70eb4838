# growlib: the study as a pipeline. `make help` lists the targets.
SCALE ?= small
FAMILY ?=
WORKERS ?= 2
DEVICE ?= cpu
export SCALE
PYTHON_BOOT ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
DATA ?= data/$(SCALE)
EXEC := $(DATA)/executed
# Where the notebooks write figures and tables (growlib.paths.figures_dir): figures/ at full scale.
FIGURES ?= $(if $(filter full,$(SCALE)),figures,$(DATA)/figures)
LIB := $(sort $(wildcard growlib/*.py growlib/*/*.py))
# Notebooks run with 2 torch threads at most (the machine has 2 cores).
export OMP_NUM_THREADS ?= 2
export PYTHONWARNINGS ?= ignore::DeprecationWarning

.PHONY: help setup test test-all reproduce hpo notebook benchmark clean clean-runs distclean replicate verify-replicate probe pages ship figures verify report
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
# $(1): notebook, $(2): papermill parameters, $(3): name of the executed copy (default $(1)).
# The kernel's stderr passes through a filter that drops ipykernel's "running over TCP without encryption"
# warning (a loopback kernel of papermill's own); pipefail keeps papermill's exit status.
# $(HPO_LOG) streams the HPO notebook's stdout (the progress lines) to make's stdout ("-": not /dev/stdout,
# whose opening would truncate a log file that make's output is redirected to).
SHELL := /bin/bash
.SHELLFLAGS := -o pipefail -c
HPO_LOG := --stdout-file -
define run_notebook
	@mkdir -p $(EXEC)
	$(VENV)/bin/jupytext -q --to ipynb --output $(EXEC)/$(or $(3),$(1)).src.ipynb notebooks/$(1).py
	@echo "papermill $(1) -> $(EXEC)/$(or $(3),$(1)).ipynb (scale=$(SCALE)) $(2)"
	@{ $(VENV)/bin/papermill -k python3 --log-level WARNING -p scale $(SCALE) $(2) \
	  $(EXEC)/$(or $(3),$(1)).src.ipynb $(EXEC)/$(or $(3),$(1)).tmp.ipynb 2>&1 1>&3 3>&- \
	  | sed -u '/Kernel is running over TCP without encryption/d' >&2; } 3>&1
	@mv $(EXEC)/$(or $(3),$(1)).tmp.ipynb $(EXEC)/$(or $(3),$(1)).ipynb
	@rm -f $(EXEC)/$(or $(3),$(1)).src.ipynb
endef

NOTEBOOKS := $(sort $(basename $(notdir $(wildcard notebooks/[0-9][0-9]_*.py))))
EXECUTED := $(addprefix $(EXEC)/,$(addsuffix .ipynb,$(NOTEBOOKS)))
HPO := $(EXEC)/02_run_hpo.ipynb
ANALYSIS := $(filter-out $(EXEC)/00_% $(EXEC)/01_% $(HPO),$(EXECUTED))
# The result files of a whole run: notebook $(INDEX_NB) indexes every thesis figure / table the analysis
# notebooks wrote (index.csv, INDEX.md) and compares the headline results with the thesis (comparison.csv).
# (Result files are targets with GNU make >= 4.3, which has grouped targets; older makes stop at the notebooks.)
INDEX_NB := 08_compare_thesis
RESULTS := $(if $(filter grouped-target,$(.FEATURES)),$(if $(filter $(INDEX_NB),$(NOTEBOOKS)),$(addprefix \
	$(FIGURES)/,index.csv INDEX.md comparison.csv)))

# --- what each notebook depends on: its own source, .venv, and the growlib modules it imports, transitively
# (tools/notebook_deps.py parses the sources, imports nothing). The make fragment $(NB_DEPS_MK) defines
# NB_DEPS_<notebook> and is regenerated (make restarts on it) when a notebook or module is newer than it or
# one was added, removed or renamed. A change to growlib/x.py reruns exactly the notebooks that import x.
# The HPO notebook (02) imports no plotting module: a plotting change never reruns the HPO.
NB_DEPS_MK := $(DATA)/.notebook-deps.mk
NB_DEPS_FILES := $(sort $(wildcard notebooks/[0-9][0-9]_*.py)) $(LIB)
NB_DEPS_SKIPS :=
# Targets that run no notebook read no fragment (`make help` writes nothing).
NO_NB_GOALS := help setup test test-all notebook benchmark clean clean-runs distclean replicate verify-replicate ship \
	figures verify report deepcave-setup \
	deepcave-check deepcave lab slurm-check
ifneq ($(filter-out $(NO_NB_GOALS),$(or $(MAKECMDGOALS),$(.DEFAULT_GOAL))),)
include $(NB_DEPS_MK)
# A module or notebook added, removed or renamed (mtimes need not change): regenerate (once, MAKE_RESTARTS).
ifeq ($(MAKE_RESTARTS),)
ifneq ($(strip $(NB_DEPS_INPUTS) | $(NB_DEPS_SKIP)),$(strip $(NB_DEPS_FILES) | $(NB_DEPS_SKIPS)))
$(NB_DEPS_MK): nb-deps-force
endif
endif
endif
.PHONY: nb-deps-force
$(NB_DEPS_MK): tools/notebook_deps.py $(NB_DEPS_FILES)
	$(or $(wildcard $(PY)),$(PYTHON_BOOT)) tools/notebook_deps.py --package growlib --output $@ \
		$(addprefix --skip ,$(NB_DEPS_SKIPS)) $(NB_DEPS_FILES)

# The HPO notebook over every family; WORKERS trials run in parallel (Dask). Finished trials and
# runs are cached in data/<scale>/, so rerunning it only adds what is missing. It depends on its own
# imports only: a plotting change never reruns it.
HPO_DEPS := notebooks/02_run_hpo.py $(NB_DEPS_02_run_hpo) $(STAMP)
$(HPO): $(HPO_DEPS)
	$(SHIPPED_IMPORT)
	$(call run_notebook,02_run_hpo,$(HPO_LOG) -p n_workers $(WORKERS) -p device $(DEVICE))

# One family alone (`make hpo FAMILY=...`): its own executed copy, so it never marks the whole
# matrix as done.
$(EXEC)/02_run_hpo-%.ipynb: $(HPO_DEPS)
	$(SHIPPED_IMPORT)
	$(call run_notebook,02_run_hpo,$(HPO_LOG) -p family "$*" -p n_workers $(WORKERS) -p device $(DEVICE),02_run_hpo-$*)

# Analysis notebooks read the HPO's results: they run after it, and again whenever it reran. Their marker is
# the executed HPO notebook (written once the whole matrix finished), not results.sqlite, which every write
# (a one-family or some-approaches `make hpo`, an interrupted matrix) makes newer.
$(ANALYSIS): $(HPO)

# The replication notebook also reads the shipped replication runs (every replication's): a newly shipped run
# reruns it.
$(EXEC)/10_replicate_headline.ipynb: $(wildcard results/replicate-*/*/*/*/*/MANIFEST.json) $(wildcard results/replicate-*/*/probes/*/*/*/MANIFEST.json)

# Every other notebook: its source, its own imports, .venv.
$(foreach nb,$(filter-out 02_run_hpo,$(NOTEBOOKS)),$(eval $(EXEC)/$(nb).ipynb: $(NB_DEPS_$(nb))))
$(EXEC)/%.ipynb: notebooks/%.py $(STAMP)
	$(call run_notebook,$*)

# The index notebook runs after every other analysis notebook, whose files it indexes (order only: a rerun of
# one of them, which rewrites the same files, does not rerun it). It and its result files: one recipe.
ifneq ($(filter $(INDEX_NB),$(NOTEBOOKS)),)
$(EXEC)/$(INDEX_NB).ipynb: | $(filter-out $(EXEC)/$(INDEX_NB).ipynb,$(ANALYSIS))
endif
ifneq ($(RESULTS),)
$(RESULTS) $(EXEC)/$(INDEX_NB).ipynb &: notebooks/$(INDEX_NB).py $(NB_DEPS_$(INDEX_NB)) $(HPO) $(STAMP) \
		| $(filter-out $(EXEC)/$(INDEX_NB).ipynb,$(ANALYSIS))
	$(call run_notebook,$(INDEX_NB))
endif

# Some approaches only (`make hpo APPROACHES=grown-d4,mf-static-d4 [FAMILY=...]`): always runs (finished
# trials are cached), into a copy that marks neither the family nor the matrix as done.
hpo: $(if $(APPROACHES),$(STAMP),$(if $(FAMILY),$(EXEC)/02_run_hpo-$(FAMILY).ipynb,$(HPO)))  ## run the HPO only (FAMILY=deeper-room|wider-room|deeper-ant|curriculum, APPROACHES=a,b, WORKERS=2, DEVICE=cpu|cuda|auto)
	$(if $(APPROACHES),$(call run_notebook,02_run_hpo,$(HPO_LOG) -p family "$(FAMILY)" -p approaches "$(APPROACHES)" -p n_workers $(WORKERS) -p device $(DEVICE),02_run_hpo-some))

notebook: $(STAMP)  ## rerun one notebook on the runs already under data/<scale> (NB=09_beyond_thesis)
	@test -n "$(NB)" && test -f notebooks/$(NB).py || { echo "NB must be one of: $(NOTEBOOKS)" >&2; exit 2; }
	$(call run_notebook,$(NB),$(if $(filter 02_run_hpo,$(NB)),-p family "$(FAMILY)" -p n_workers $(WORKERS) -p device $(DEVICE)),$(NB)$(if $(filter 02_run_hpo,$(NB)),$(if $(FAMILY),-$(FAMILY))))

reproduce: $(STAMP) $(EXECUTED) $(RESULTS)  ## run every notebook in order at SCALE (default small), ending in FIGURES/index.csv
	@echo "figures and tables of scale=$(SCALE): $$($(PY) -c 'from growlib.paths import figures_dir; print(figures_dir("$(SCALE)"))')"

# --- shipped results (issue 14): results/<scale>/<experiment>/<approach>/, one finished HPO each (growlib/ship.py writes and
# verifies, growlib/archive.py reads).
# The HPO first merges what is shipped into data/<scale>/ (its SMAC journals replay; nothing shipped is retrained).
SHIPPED_IMPORT = $(if $(wildcard results/$(SCALE)/*/*/MANIFEST.json),$(PY) -m growlib.ship import --scale $(SCALE))
ANALYSIS_NBS := $(filter-out 00_% 01_% 02_%,$(NOTEBOOKS))

ship: $(STAMP)  ## ship every finished HPO of SCALE's working store to results/<scale>/ (then commit it)
	$(PY) -m growlib.ship ship --scale $(SCALE)

# No progress bar (TQDM_DISABLE=1 turns off papermill's "Executing" bar, which off a terminal writes \r-joined copies
# into a log); it ends with one line: the thesis ids found of the inventory and where INDEX.md is (growlib.report).
figures: $(STAMP)  ## every figure and table of SCALE from results/<scale>/ alone, no training (notebooks 03-10)
	$(PY) -m growlib.ship stale --scale $(SCALE)
	$(PY) -m growlib.ship import --scale $(SCALE)
	@for nb in $(ANALYSIS_NBS); do TQDM_DISABLE=1 $(MAKE) --no-print-directory notebook NB=$$nb SCALE=$(SCALE) \
		ARGS_CHECKED=1 || exit 1; done
	@$(PY) -m growlib.report --scale $(SCALE)

# --- the committed report (growlib/site.py): report/ from results/ alone: the small study's figures and tables
# (make figures SCALE=small), the Ant replication's at full length (notebook 10, into figures/), then the site:
# PNGs at REPORT_DPI, the tables, the comparison with thesis ids, the executed notebooks as HTML, index.html,
# README.md and SOURCES.json (the sha256 of every results/**/MANIFEST.json; tests/test_report_current.py fails
# when a shipped result changed and the report was not rebuilt). REPORT_ONLY=1: the site from what is built.
REPORT_DPI ?= 100
report: $(STAMP)  ## report/ (committed): every figure and table of the shipped results, from results/ alone (REPORT_ONLY=1: site only)
ifeq ($(REPORT_ONLY),)
	$(MAKE) --no-print-directory figures SCALE=small
	TQDM_DISABLE=1 $(MAKE) --no-print-directory notebook NB=10_replicate_headline SCALE=full ARGS_CHECKED=1
endif
	$(PY) -m growlib.site build --dpi $(REPORT_DPI)

verify: $(STAMP)  ## retrain N shipped trials of SCALE (N=3, drawn with a fixed seed; N=all; CHEAPEST=1) and compare
	$(PY) -m growlib.ship verify --scale $(SCALE) --n $(or $(N),3) $(if $(CHEAPEST),--cheapest)

# --- the thesis's headlines replicated with its own incumbents, no HPO (growlib/replicate.py): EXP=ant (Tab A.9,
# the default) or EXP=room (Room Random 10x10, Tab A.3). Runs are the unit of work and of shipping: each finished
# run is exported to results/replicate-<EXP>/<scale>/ at once (commit it); rerunning trains only what is missing.
# Full length: Ant ~1-2 h per run per core here.
REPLICATE_SCALE ?= full
SETTINGS ?= a,b
EXP ?= ant

# --- arguments (growlib/args.py), checked before anything starts: a bad SCALE, FAMILY, APPROACHES, EXP, RUNS or NB
# is refused in one line naming the valid values (with a "did you mean"), exit 2, nothing started or left behind.
# SCALE is checked here; the others by `python -m growlib.args` where they are given (once .venv exists; recursive
# calls pass ARGS_CHECKED=1).
ifeq ($(filter $(SCALE),ci small full),)
$(error SCALE='$(SCALE)' is not valid; valid: ci, small, full)
endif
ARGS_GIVEN := $(strip $(if $(FAMILY),--family "$(FAMILY)") $(if $(APPROACHES),--approaches "$(APPROACHES)") \
	$(if $(RUNS),--runs "$(RUNS)") $(if $(NB),--nb "$(NB)") $(if $(filter-out file,$(origin EXP)),--exp "$(EXP)"))
ifneq ($(and $(ARGS_GIVEN),$(wildcard $(PY)),$(if $(ARGS_CHECKED),,yes)),)
ARGS_REFUSED := $(shell $(PY) -m growlib.args $(ARGS_GIVEN) --replicate-scale "$(REPLICATE_SCALE)" \
	--settings "$(SETTINGS)" 2>&1 >/dev/null)
ifneq ($(ARGS_REFUSED),)
$(error $(ARGS_REFUSED))
endif
endif
replicate: $(STAMP)  ## train + ship the missing runs of replication EXP=ant|room (SETTINGS=a,b LIMIT=n RUNS=a/grown-d8/seed1,... WORKERS=2 THREADS=1 per run)
	$(PY) -m growlib.replicate run --exp $(EXP) --scale $(REPLICATE_SCALE) --settings $(SETTINGS) --workers $(WORKERS) \
	  $(if $(THREADS),--threads $(THREADS)) $(if $(LIMIT),--limit $(LIMIT)) $(if $(RUNS),--labels $(RUNS))
	$(PY) -m growlib.replicate list --exp $(EXP) --scale $(REPLICATE_SCALE) --settings $(SETTINGS)

verify-replicate: $(STAMP)  ## retrain the shipped run of EXP=ant|room cheapest to retrain (this CPU kind's first), its first STAGES stage(s) or only its first STEPS env steps, and compare bit for bit
	$(PY) -m growlib.ship verify --exp $(EXP) --scale $(REPLICATE_SCALE) --stages $(or $(STAGES),1) \
	  $(if $(STEPS),--steps $(STEPS))

pages: $(STAMP)  ## rewrite the pages' generated blocks (README, docs/results: Room runs, contrasts, probes) from results/ and report/tables/
	$(PY) -m growlib.page_blocks write

probe: $(STAMP)  ## play the final policy of each shipped Room run whose checkpoint is here by its argmax, by sampling and against the uniform policy; ship it (RUNS=a/static-d4/seed0,...)
	$(PY) -m growlib.probes run --exp $(if $(filter file,$(origin EXP)),room,$(EXP)) --scale $(REPLICATE_SCALE) \
	  $(if $(RUNS),--labels $(RUNS))
	$(PY) -m growlib.probes table --exp $(if $(filter file,$(origin EXP)),room,$(EXP)) --scale $(REPLICATE_SCALE)

benchmark: $(STAMP)  ## throughput benchmarks: one PPO config vs machine limits, then the real HPO trial loop (BASELINE=rev, QUICK=1)
	$(PY) benchmarks/throughput.py $(if $(QUICK),--quick)
	$(PY) benchmarks/hpo_profile.py $(if $(QUICK),--quick) $(if $(BASELINE),--baseline $(BASELINE))

clean:  ## remove executed notebooks and figures of SCALE (never finished runs)
	rm -rf $(EXEC) $(DATA)/figures $(NB_DEPS_MK)

clean-runs:  ## DELETE the finished runs, trials and SMAC folders of SCALE (asks nothing: be sure)
	rm -rf $(DATA)/runs $(DATA)/smac $(DATA)/results.sqlite* $(EXEC)/02_run_hpo*.ipynb

distclean: clean  ## also remove .venv (results under data/ are kept)
	rm -rf $(VENV)

# --- DeepCAVE (issue 6): DeepCAVE 1.4.1 in its own venv, on the study's SMAC run folders.
# DeepCAVE declares Python < 3.11 and pins old packages, so it gets .venv-deepcave, constrained by
# requirements.lock minus its own pins. Not part of `reproduce` or `test`. See deepcave/README.md.
DC_VENV := .venv-deepcave
DC_PY := $(DC_VENV)/bin/python
DC_STAMP := $(DC_VENV)/.installed
DC_PINNED := setuptools|wheel|matplotlib|configspace|dash|dash-extensions|dash-bootstrap-components|rq|plotly|werkzeug|pyarrow|fastparquet
DC_PIP := $(DC_PY) -m pip install -q --disable-pip-version-check
DC_OUT := $(DATA)/deepcave
DC_PORT ?= 8050
DC_OPEN ?= --open

.PHONY: deepcave-setup deepcave-check deepcave

deepcave-setup: $(DC_STAMP)  ## build DeepCAVE 1.4.1 in .venv-deepcave (idempotent; pyrfr against swig 3.0.12)
$(DC_STAMP): deepcave/requirements.txt requirements.lock
	@test -x $(DC_PY) || $(PYTHON_BOOT) -m venv $(DC_VENV)
	grep -viE '^($(DC_PINNED))==' requirements.lock > $(DC_VENV)/constraints.txt
	$(DC_PIP) setuptools==68.2.2 "wheel>=0.41.2" swig==3.0.12
	PATH="$(abspath $(DC_VENV))/bin:$$PATH" $(DC_PIP) --no-build-isolation pyrfr==0.9.0
	$(DC_PIP) --ignore-requires-python -c $(DC_VENV)/constraints.txt -r deepcave/requirements.txt
	$(DC_PY) -c "import pyrfr.regression, deepcave.runs.converters.smac3v2, deepcave.plugins.budget.budget_correlation"
	@touch $@

deepcave-check: $(DC_STAMP) $(STAMP)  ## DeepCAVE's converter + budget-correlation plugin on data/SCALE/smac vs growlib.stats
	@mkdir -p $(DC_OUT)
	$(DC_PY) deepcave/check.py --smac $(DATA)/smac --out $(DC_OUT)/deepcave_budget_correlation.json
	$(PY) deepcave/compare.py --scale $(SCALE) --deepcave $(DC_OUT)/deepcave_budget_correlation.json --out $(DC_OUT)/comparison.csv

deepcave: $(DC_STAMP)  ## DeepCAVE's dashboard on data/SCALE/smac at http://127.0.0.1:DC_PORT (8050; redis on 6379)
	@command -v redis-server >/dev/null || (apt-get update -qq && apt-get install -y -qq redis-server)
	@echo "DeepCAVE on $(abspath $(DATA)/smac): http://127.0.0.1:$(DC_PORT) (Ctrl-C stops it and its redis)"
	@mkdir -p $(DC_OUT)/cache && rm -f $(DC_OUT)/cache/meta.json
	PATH="$(abspath $(DC_VENV))/bin:$$PATH" PYTHONPATH="$(abspath deepcave)" DEEPCAVE_PORT=$(DC_PORT) \
		DEEPCAVE_WORKDIR="$(abspath $(DATA)/smac)" DEEPCAVE_CACHE="$(abspath $(DC_OUT)/cache)" \
		deepcave $(DC_OPEN) --n_workers 1 --config "$(abspath deepcave/dashboard/growlib_config.py)"

# --- JupyterLab: the py:percent notebooks opened as notebooks (jupytext), kernels from .venv.
# jupyter/ (on JUPYTER_CONFIG_PATH) makes "Jupytext Notebook" the default viewer of .py files;
# jupytext.toml: no .ipynb pairing, saving writes the .py back with its header unchanged.
LAB_PORT ?= 8888
LAB_IP ?= 127.0.0.1
LAB_ARGS ?=

.PHONY: lab
lab: $(STAMP)  ## JupyterLab on the repository at http://LAB_IP:LAB_PORT (127.0.0.1:8888; LAB_ARGS=--no-browser)
	JUPYTER_CONFIG_PATH="$(abspath jupyter)$${JUPYTER_CONFIG_PATH:+:$$JUPYTER_CONFIG_PATH}" JUPYTER_PREFER_ENV_PATH=1 \
		$(VENV)/bin/jupyter lab --ServerApp.root_dir="$(CURDIR)" --ServerApp.ip=$(LAB_IP) \
		--ServerApp.port=$(LAB_PORT) $(if $(filter 0,$(shell id -u)),--allow-root) $(LAB_ARGS)

# --- SLURM, one node: munge + slurmctld + slurmd on this machine from slurm/slurm.conf (cgroup-free), the
# study's Dask workers as SLURM jobs (dask-jobqueue); the ci HPO of one approach must equal a local Dask run.
# Every daemon it starts is stopped at the end. SLURM_ARGS=--scancel also kills one worker job mid-trial.
SLURM_ARGS ?=

.PHONY: slurm-check
slurm-check: $(STAMP)  ## one-node SLURM runs a ci HPO through dask-jobqueue == local Dask (SLURM_ARGS=--scancel)
	@command -v slurmctld >/dev/null && command -v munged >/dev/null || \
		(apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq slurm-wlm munge)
	$(PY) slurm/check.py $(SLURM_ARGS)
