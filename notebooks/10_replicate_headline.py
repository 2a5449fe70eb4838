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
# # 10 · The Ant headline, replicated with the thesis's own incumbents (Fig 5.15–5.17, Tab A.9)
#
# **Reads:** the shipped runs of the replication, `results/replicate-ant/<replication_scale>/` (tracked by git;
# `make replicate` trains what is missing and ships each run as it finishes; every file is checked against its
# MANIFEST's sha256, and runs whose key is not what this code would run are reported stale and left out).
# **Writes** to `growlib.paths.figures_dir(scale)`: `replicate_ant_training_<setting>_<pair>.{png,pdf}`,
# `replicate_ant_action_size_<setting>.{png,pdf}` and `tab_replicate_ant.{csv,tex}`.
#
# No HPO: grown-d8 (8 stages of ~250k env steps, Net2Deeper after each) against static-d8 (2M), and grown-d4
# against static-d4, each with its Tab A.9 configuration, evaluated as the protocol says (10 episodes every 25k
# steps, held-out levels at each stage's end). Setting `a` is the authors' code (vf_coef 0.001, no VecNormalize),
# from which the thesis's numbers came; setting `b` the thesis's text (SB3 defaults with VecNormalize).
# Curves: per seed the IQM of the evaluation returns, the mean over seeds with a 95% bootstrap CI; black lines:
# growth. Table: per approach the IQM over seeds of the final held-out return with its CI, the improvement of
# grown over static in % with its CI, P(improvement), the rank test across seeds and the thesis's number; the
# verdict uses notebook 09's rule (`growlib.stats.verdict`).
#
# In JupyterLab (`make lab`) this file opens as a notebook; `make` passes `-p scale $(SCALE)` (where the figures
# go); the replication itself is always read at `replication_scale` (default `full`, the thesis's lengths).
# Figures are stamped with `replication_scale`, the scale of the runs they show.

# %% tags=["parameters"]
scale: str = "ci"  # ci | small | full: where the figures go
replication_scale: str = "full"  # which shipped replication to read (ci: the test-sized one)

# %%
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from growlib import comparison, plots, replicate, replicate_analysis
from growlib.experiments import get_profile
from growlib.paths import figures_dir

rng, n_boot = np.random.default_rng(0), get_profile(replication_scale).bootstrap
shipped = pd.DataFrame(replicate.manifests(replication_scale, check=True))
planned = pd.DataFrame([{"label": r.label, "run_key": r.spec.key} for r in replicate.runs(replication_scale)])
status = planned.merge(shipped[["label", "stale", "commit", "wall_s"]] if len(shipped) else
                       pd.DataFrame(columns=["label", "stale", "commit", "wall_s"]), on="label", how="left")
status["state"] = np.where(status["stale"].isna(), "missing", np.where(status["stale"] == True, "stale", "shipped"))  # noqa: E712
print(f"{(status.state == 'shipped').sum()} of {len(status)} runs shipped, {(status.state == 'stale').sum()} stale")
status[["label", "run_key", "state", "commit", "wall_s"]]

# %%
evals = replicate.shipped_evaluations(replication_scale)
curves = replicate_analysis.curves(evals, n_boot, rng)
for setting in replicate.SETTINGS.values():
    for grown, static in setting.pairs:
        pair = {a: curves[(setting.name, a)] for a in (grown, static) if (setting.name, a) in curves}
        if not pair:
            continue
        ax = plots.training_process(pair, {grown: replicate.growth_steps(grown, replication_scale)})
        ax.legend(frameon=False, loc="upper left", bbox_to_anchor=(1.0, 1.0))
        ax.set_title(f"Ant, setting {setting.name} ({setting.description}): {grown} vs {static}", fontsize=9)
        plots.save(ax, figures_dir(scale) / f"replicate_ant_training_{setting.name}_{grown}", replication_scale)
plt.show()

# %% [markdown]
# ## Action size (Fig 5.17's quantity): mean squared action norm per step, per approach

# %%
sizes = replicate_analysis.action_size_curves(evals, n_boot, rng)
for setting in replicate.SETTINGS.values():
    mine = {a: df for (s, a), df in sizes.items() if s == setting.name}
    if not mine:
        continue
    ax = plots.training_process(mine, {a: replicate.growth_steps(a, replication_scale) for a in mine
                                       if a.startswith("grown")}, ylabel="Mean squared action norm per step")
    ax.legend(frameon=False, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    ax.set_title(f"Ant, setting {setting.name}: action size", fontsize=9)
    plots.save(ax, figures_dir(scale) / f"replicate_ant_action_size_{setting.name}", replication_scale)
plt.show()

# %% [markdown]
# ## The headline table: replicated, not replicated or inconclusive

# %%
table = replicate_analysis.headline_table(evals, n_boot, rng, comparison.THESIS_REFERENCE["ant_cost"])
plots.table_to_files(table, figures_dir(scale) / "tab_replicate_ant",
                     caption=f"Ant headline replicated with Tab A.9's incumbents ({replication_scale} length)")
table
