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
# # 06 · Incumbent hyperparameters (Tab A.3, A.6, A.9, A.13)
#
# **Reads:** the trials in `data/<scale>/results.sqlite` (notebook 02).
# **Writes** to `growlib.paths.figures_dir(scale)`: `tab_a_<n>_hyperparameters_<experiments>.{csv,tex}`, one per
# thesis table: per approach the incumbent's batch size, entropy coefficient, learning rate and epochs, with
# its cost, the budget it was found on and the number of trials.
#
# In JupyterLab (`make lab`) this file opens as a notebook and the `parameters` cell defaults to `scale="ci"`;
# `make` passes `-p scale $(SCALE)` (default `small`). Tables are shown inline under their cell as well as
# saved (CSV + LaTeX) to `figures_dir(scale)`.

# %% tags=["parameters"]
scale: str = "ci"  # ci | small | full

# %%
from growlib import plots, report, results
from growlib.study import Study

study = Study.of(scale)
tables = {}
for item in report.available(report.artifacts("hyperparameters"), study):
    table = results.incumbent_hyperparameters(study, item.experiments, item.approaches)
    caption = item.title.replace("\n", " ") + f" (scale={scale})"
    plots.table_to_files(table.set_index(["Environment", "Experiment"]), study.figures_dir / item.stem,
                         caption=caption, float_format=".5f")
    tables[item.stem] = table

# %%
for stem, table in tables.items():
    print(stem)
    print(table.to_string(index=False), end="\n\n")
