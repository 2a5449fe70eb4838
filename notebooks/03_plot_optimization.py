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
# # 03 · Optimization process: incumbent cost vs env interactions (Fig 5.1, 5.2, 5.7, 5.8, 5.14, 5.19)
#
# **Reads:** the trials of every approach in `data/<scale>/results.sqlite` (written by notebook 02).
# **Writes** to `growlib.paths.figures_dir(scale)`: one `fig_5_<n>_optimization_<experiment>.{png,pdf}` per
# experiment (the stems are `growlib.report.artifacts("optimization")`), and `tab_incumbents.{csv,tex}`.
#
# The incumbent is the best configuration on the approach's highest budget so far (cost = −mean final
# return over the PPO seeds; lower is better); env interactions are counted per PPO seed, as in the thesis.
#
# In JupyterLab (`make lab`) this file opens as a notebook and the `parameters` cell defaults to `scale="ci"`;
# `make` passes `-p scale $(SCALE)` (default `small`). Figures are shown inline under their cell as well as
# saved (PNG + PDF) to `figures_dir(scale)`; tables are displayed and saved as CSV + LaTeX.

# %% tags=["parameters"]
scale: str = "ci"  # ci | small | full

# %%
import matplotlib.pyplot as plt

from growlib import plots, report, results
from growlib.study import Study

study = Study.of(scale)
items = report.available(report.artifacts("optimization"), study)
report.artifact_frame(items, study)

# %%
for item in items:
    curves = results.optimization_trajectories(study, item.experiment, item.approaches)
    ax = plots.optimization_process(curves)
    ax.set_xlabel("Environment interactions per seed")
    ax.legend(frameon=False, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    ax.set_title(item.title, fontsize=9)
    plots.save(ax, study.figures_dir / item.stem, scale)
plt.show()

# %% [markdown]
# ## The final incumbent of every approach
# The best configuration of each approach on its highest budget (cost = −mean final return; lower is better).

# %%
table = results.incumbents(study)
plots.table_to_files(table, study.figures_dir / "tab_incumbents", caption=f"Incumbents per approach (scale={scale})")
table
