# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 02 · HPO runs: grown networks (size-as-fidelity successive halving) vs static baselines
#
# **Reads:** the experiment matrix of `growlib.experiments` at `scale`; earlier results of the
# same scale (finished trials are never recomputed; an interrupted HPO continues).
# **Writes:** `data/<scale>/results.sqlite` (runs, stages, evaluation episodes, trials),
# `data/<scale>/runs/<run key>/` (checkpoints, TensorBoard logs), `data/<scale>/smac/` (SMAC's own
# run folders, which DeepCAVE reads). It writes no figure (notebook 03 writes `tab_incumbents`), so a plotting
# change never reruns it.
#
# In JupyterLab (`make lab`) this file opens as a notebook and the `parameters` cell defaults to `scale="ci"`;
# `make` passes `-p scale $(SCALE)` (default `small`). The incumbents table is shown inline under its cell; at `scale="ci"` one family takes minutes, every family
# 6-14 min here.

# %% tags=["parameters"]
scale: str = "ci"  # ci | small | full
family: str = ""  # deeper-room | wider-room | deeper-ant | curriculum; empty: all families
n_workers: int = 1  # trials in parallel on a local Dask cluster; 1: in this process
scheduler: str = ""  # a Dask scheduler address, e.g. of a dask-jobqueue SLURM cluster; empty: local
approaches: str = ""  # comma-separated approach names (e.g. grown-d4,mf-static-d4); empty: all
device: str = "cpu"  # cpu | cuda | auto: where each trial's networks live (envs step on the CPU)

# %%
from growlib import experiments as ex
from growlib import results, runner
from growlib.study import Study

study = Study.of(scale)
matrix = ex.experiments(family or None)
only = [a.strip() for a in approaches.split(",") if a.strip()] or None
n_runs = (sum(len(e.approaches) for e in matrix) if only is None
          else f"only {', '.join(only)} (and the baselines they need)")
print(f"scale={scale}: {len(matrix)} experiments, HPO runs: {n_runs}; {study.profile}")

# %% [markdown]
# ## Run every approach of every experiment
# One progress bar per approach (env interactions spent of its budget). With `n_workers > 1` every
# approach's HPO runs concurrently and all their trials share one Dask cluster.

# %%
hpo = runner.run_matrix([e.name for e in matrix], study, n_workers=n_workers, scheduler=scheduler or None,
                        approaches=only, device=device)

# %% [markdown]
# ## Incumbents
# The best configuration of each approach on its highest budget (cost = −mean final return; lower is better).

# %%
table = results.incumbents(study)
table[table["experiment"].isin([e.name for e in matrix])]
