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
# # 07 · Weights of the grown incumbents (Fig 5.6, 5.13, 5.18, 5.23, A.5-A.13)
#
# **Reads:** the final (last-stage) SB3 checkpoint of PPO seed 0 (the thesis's "first worker") of each grown
# incumbent, `data/<scale>/runs/<run key>/stage_<k>.zip`, found through `data/<scale>/results.sqlite`.
# **Writes** to `growlib.paths.figures_dir(scale)`: `fig_<n>_weights_<experiment>_<approach>.{png,pdf}`: |W| of the
# top-left 50x50 block of every extractor layer (smaller layers are shown whole), one shared colour scale.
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
items = report.available(report.artifacts("weights"), study)
report.artifact_frame(items, study)

# %%
for item in items:
    weights = results.incumbent_weights(study, item.experiment, item.approaches[0])
    titles = [f"Layer {i + 1}  {w.shape[0]}x{w.shape[1]}" for i, w in enumerate(weights)]
    fig, _ = plots.weight_heatmaps(weights, titles)
    fig.suptitle(item.title, fontsize=9)
    plots.save(fig, study.figures_dir / item.stem, scale)
plt.show()
