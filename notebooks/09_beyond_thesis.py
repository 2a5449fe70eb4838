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
# # 09 · Beyond the thesis: growth vs schedule, dormant units, compute
#
# The thesis cannot tell how much of its result comes from growing and how much from the
# multi-fidelity schedule. At equal final size (Room 10x10 depth 4; Ant depth 4 and 8) four
# approaches are compared: **grown-dN** (the method), **mf-static-dN** (the same successive-halving
# schedule, static final-size network: multi-fidelity without growth), **grown-dN-fixed** (the same
# growth with the static baseline's incumbent configuration, no HPO: growth without multi-fidelity)
# and **static-dN** (the baseline).
#
# **Reads:** `data/<scale>/results.sqlite` (trials, stages with counted FLOPs, evaluations, dormancy)
# written by notebook 02. **Writes** to `figures_dir(scale)`: `beyond_optimization_*`,
# `beyond_training_*`, `beyond_dormant_*`, `beyond_flops_*` (PNG + PDF), `tab_beyond_compute.{csv,tex}`,
# `tab_beyond_grown_vs_static.{csv,tex}` (IQM with stratified-bootstrap 95% CIs, probability of
# improvement across seeds) and `tab_beyond_answers.{csv,tex}`.
#
# In JupyterLab (`make lab`) this file opens as a notebook and the `parameters` cell defaults to `scale="ci"`;
# `make` passes `-p scale $(SCALE)` (default `small`). Figures are shown inline under their cell as well as
# saved (PNG + PDF) to `figures_dir(scale)`; tables are displayed and saved as CSV + LaTeX.

# %% tags=["parameters"]
scale: str = "ci"  # ci | small | full

# %%
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from growlib import ablations as ab
from growlib import plots, results
from growlib.study import Study

study = Study.of(scale)
out, rng = study.figures_dir, np.random.default_rng(0)
sets = ab.available_sets(study)  # a partial matrix draws only the sets it has data for
for exp, depth in sorted(set(ab.ABLATION_SETS) - set(sets)):
    print(f"{exp}, final depth {depth}: not tuned at scale={scale}, no figure")

# %% [markdown]
# ## Optimization and training process of the four approaches (black lines: growth)

# %%
for exp, depth in sets:
    names = ab.ablation_set(depth, exp)
    fig, (left, right) = plt.subplots(1, 2, figsize=(12, 3.8), layout="constrained")
    plots.optimization_process(results.optimization_trajectories(study, exp, names), ax=left)
    growth, switch = results.timelines(exp, names, study)
    plots.training_process(results.training_curves(study, exp, names, rng=rng), growth, switch, ax=right)
    fig.suptitle(f"{exp}, final depth {depth}")
    plots.save(fig, out / f"beyond_optimization_training_{exp}_d{depth}", scale)

# %% [markdown]
# ## Dormant units (Sokar et al., 2023; tau = 0.1) across growth events, grown vs static

# %%
for exp, depth in sets:
    names = ab.ablation_set(depth, exp)
    growth, _ = results.timelines(exp, names, study)
    ax = plots.training_process(ab.dormancy_curves(study, exp, names, rng=rng), growth,
                                ylabel="Dormant extractor units (share, τ=0.1)")
    ax.set_title(f"{exp}, final depth {depth}")
    plots.save(ax, out / f"beyond_dormant_{exp}_d{depth}", scale)

# %% [markdown]
# ## Compute: return against counted training FLOPs, and what growing saves

# %%
tables = []
for exp, depth in sets:
    names = ab.ablation_set(depth, exp)
    ax = plots.return_vs_flops(ab.flops_curves(study, exp, names, rng=rng))
    ax.set_title(f"{exp}, final depth {depth}")
    plots.save(ax, out / f"beyond_flops_{exp}_d{depth}", scale)
    table = ab.compute_table(study, exp, names)
    tables.append(table.assign(experiment=exp))
compute = pd.concat(tables, ignore_index=True) if tables else pd.DataFrame(columns=["experiment", "approach"])
plots.table_to_files(compute, out / "tab_beyond_compute", caption=f"Training FLOPs and wall time (scale={scale})",
                     float_format=".3g")
compute

# %% [markdown]
# ## Grown vs static at equal final size, and the two ablations: IQM (95% CI) and P(grown > other)
# A difference is claimed only when the bootstrap CI of P(improvement) excludes 0.5 *and* the
# Mann-Whitney rank test across seeds gives p < 0.05. With 2 seeds (scale=small) a clean sweep
# has a bootstrap CI of [1, 1] but an exact p of 1/3, so small-scale answers say "on every seed
# pair, but not significant": they show a direction, not evidence.

# %%
versus = ab.grown_vs_static(study, ab.equal_size_pairs(), rng=rng)
plots.table_to_files(versus, out / "tab_beyond_grown_vs_static",
                     caption=f"IQM of held-out returns and probability of improvement (scale={scale})")
answers = ab.answers(study, versus, compute, rng=rng)
plots.table_to_files(answers, out / "tab_beyond_answers", caption=f"Answers (scale={scale})", float_format=".3g")
answers
