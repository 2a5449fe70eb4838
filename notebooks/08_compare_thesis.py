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
# # 08 · Index of the regenerated figures and tables (every thesis id), and the comparison with the thesis
#
# **Reads:** the files written by notebooks 03-07 in `growlib.paths.figures_dir(scale)` (it only checks they
# exist) and the incumbents' per-seed costs and budget correlations in `data/<scale>/results.sqlite`.
# **Writes** to `figures_dir(scale)`: `index.csv` (`thesis_id, files, notebook, experiment, scale, with_trials`:
# every figure / table id of the inventory, the files that regenerate it and how many of the approaches it shows
# have trials), `INDEX.md` (the same, readable: a figure drawn from part of the matrix says "partial"), and
# `comparison.{csv,tex}`: each headline result of the thesis beside this study's at `scale`, with 95% CIs
# over seeds and whether they agree. Runs last: it indexes the other notebooks' outputs.
#
# In JupyterLab (`make lab`) this file opens as a notebook and the `parameters` cell defaults to `scale="ci"`;
# `make` passes `-p scale $(SCALE)` (default `small`). Tables are shown inline under their cell as well as
# saved (CSV + LaTeX) to `figures_dir(scale)`.

# %% tags=["parameters"]
scale: str = "ci"  # ci | small | full

# %%
import pandas as pd

from growlib import comparison, plots, report
from growlib.study import Study

study = Study.of(scale)
pd.set_option("display.max_colwidth", 80)
index = report.index_frame(study)
index.drop(columns="exists").to_csv(study.figures_dir / "index.csv", index=False)
(study.figures_dir / "INDEX.md").write_text(report.index_markdown(index))
print(report.index_summary(index))
index

# %% [markdown]
# ## The thesis's headline results beside this study's
# The thesis column holds REFERENCE values (`growlib.thesis.THESIS_REFERENCE`, quoted from PROTOCOL.md):
# costs read off the thesis's figures (derived, approximate; the thesis reports no significance test) and the
# largest gains of 72% (Ant) and 48% (Room), which are the companion paper's (arXiv 2506.11706), not the thesis's;
# no ratio is taken where static's cost is within the family's margin of 0 or of the other sign from grown's (the
# absolute difference is given in the criterion instead).
# Below full scale the runs are far shorter than the thesis's 100M interactions per seed, so most costs
# cannot agree; the orderings are the meaningful check there, and with one seed (ci) CIs have zero width.
# Grown against static of the same size also gets P(improvement), the rank test across seeds and the
# study's verdict by notebook 09's rule (`growlib.verdicts.verdict`); the return across growth is the first
# evaluation after each growth minus the last before it, per seed (the thesis: Net2Deeper "almost no drop",
# Net2Wider "a substantial performance drop"), its Student's t 95% CI over seeds judged against the family's
# equivalence margin (`growlib.thesis.EQUIVALENCE_MARGINS`, fixed before the numbers: Ant 100, MiniHack 0.1):
# no drop beyond it, a drop beyond it, or inconclusive.

# %%
table = comparison.comparison(study)
plots.table_to_files(table.set_index("quantity"), study.figures_dir / "comparison",
                     caption=f"Thesis headline results vs this study (scale={scale})")
print(comparison.summary_line(table))
table
