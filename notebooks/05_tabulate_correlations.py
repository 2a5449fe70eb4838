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
# # 05 · Budget rank correlations of the multi-fidelity runs (Tab A.1, A.2, A.4, A.5, A.7, A.8, A.10-A.12)
#
# **Reads:** the trials of every grown (multi-fidelity) approach in `data/<scale>/results.sqlite` (notebook 02).
# **Writes** to `growlib.paths.figures_dir(scale)`: per thesis table (and sub-table a / b)
# `tab_a_<n>[a|b]_correlation_<experiment>_<approach>.{csv,tex}` and the same matrix as a heatmap `.{png,pdf}`.
#
# Spearman rank correlation of the costs of the configurations evaluated on both budgets (DeepCAVE's
# definition). A cell is blank (NaN) where fewer than 3 configurations reached both budgets, as happens
# at ci scale, where the later rungs hold one or two configurations.
#
# In JupyterLab (`make lab`) this file opens as a notebook and the `parameters` cell defaults to `scale="ci"`;
# `make` passes `-p scale $(SCALE)` (default `small`). Each matrix is shown inline as a heatmap and printed,
# as well as saved to `figures_dir(scale)` (CSV + LaTeX, PNG + PDF).

# %% tags=["parameters"]
scale: str = "ci"  # ci | small | full

# %%
import matplotlib.pyplot as plt

from growlib import plots, report, results
from growlib.study import Study

study = Study.of(scale)
matrices = {}
for item in report.available(report.artifacts("correlation"), study):
    matrix = results.budget_correlation(study, item.experiment, item.approaches[0]).round(2)
    counts = results.budget_common_counts(study, item.experiment, item.approaches[0])
    caption = item.title.replace("\n", " ") + f" (scale={scale}; blank: fewer than 3 configurations on both budgets)"
    plots.table_to_files(matrix, study.figures_dir / item.stem, caption=caption)
    plots.table_to_files(counts, study.figures_dir / f"{item.stem}_n", caption="configurations on both budgets: "
                         "the n of each cell of " + caption)
    ax = plots.correlation_matrix(matrix, counts=counts)
    ax.set_title(item.title + "\nn: configurations on both budgets; blank: fewer than 3", fontsize=8)
    plots.save(ax, study.figures_dir / item.stem, scale)
    matrices[item.stem] = matrix
plt.show()

# %%
for stem, matrix in matrices.items():
    print(stem)
    print(matrix.round(2).to_string(), end="\n\n")
