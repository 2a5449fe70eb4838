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
# # 04 · Incumbent training process (Fig 5.3-5.5, 5.9-5.12, 5.15-5.17, 5.20-5.22, A.1-A.4)
#
# **Reads:** the periodic evaluation episodes of every seed's run of each approach's incumbent, from
# `data/<scale>/results.sqlite` (written by notebook 02).
# **Writes** to `growlib.paths.figures_dir(scale)`: `*_training_*.{png,pdf}` (one per thesis figure: the grown
# incumbent against the static baselines its caption names), `fig_5_17_action_size_*.{png,pdf}` (Ant) and
# `fig_a_2{a,b}_death_share_*.{png,pdf}` (Monster).
#
# Curves: per seed the IQM of the evaluation episodes' returns, then the mean over seeds with a 95% bootstrap
# CI over seeds. Black vertical lines: growth; red dashed: difficulty switch (10x10 to 15x15).
#
# In JupyterLab (`make lab`) this file opens as a notebook and the `parameters` cell defaults to `scale="ci"`;
# `make` passes `-p scale $(SCALE)` (default `small`). Figures are shown inline under their cell as well as
# saved (PNG + PDF) to `figures_dir(scale)`; tables are displayed and saved as CSV + LaTeX.

# %% tags=["parameters"]
scale: str = "ci"  # ci | small | full

# %%
import matplotlib.pyplot as plt
import numpy as np

from growlib import plots, report, results
from growlib.curves import action_size_vs_return, share_by_status
from growlib.study import Study

study = Study.of(scale)
rng, n_boot = np.random.default_rng(0), study.profile.bootstrap
report.artifact_frame(report.available(report.artifacts("training"), study), study)

# %%
for item in report.available(report.artifacts("training"), study):
    curves = results.training_curves(study, item.experiment, item.approaches, rng=rng)
    growth, switch = results.timelines(item.experiment, item.approaches, study)
    ax = plots.training_process(curves, growth, switch)
    ax.legend(frameon=False, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    ax.set_title(item.title, fontsize=9)
    plots.save(ax, study.figures_dir / item.stem, scale)
plt.show()

# %% [markdown]
# ## Ant: return vs action size of the grown depth-8 incumbent (Fig 5.17)
# The store records each episode's mean **squared** action norm per step (the quantity Ant's control cost
# penalises), not the norm itself; the axis says so.

# %%
for item in report.available(report.artifacts("action_size"), study):
    evals = results.incumbent_evaluations(study, item.experiment, item.approaches)
    ax = plots.action_size_vs_return(action_size_vs_return(evals, n_boot, rng=rng))
    ax.set_title(item.title, fontsize=9)
    plots.save(ax, study.figures_dir / item.stem, scale)
plt.show()

# %% [markdown]
# ## Monster: share of evaluation episodes ending in death (Fig A.2a: static depth 2, A.2b: static depth 4)

# %%
for item in report.available(report.artifacts("death_share"), study):
    evals = results.incumbent_evaluations(study, item.experiment, item.approaches)
    ax = plots.death_share(share_by_status(evals, "death", n_boot, rng=rng))
    ax.set_title(item.title, fontsize=9)
    plots.save(ax, study.figures_dir / item.stem, scale)
plt.show()
