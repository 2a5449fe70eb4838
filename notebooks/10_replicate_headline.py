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
# # 10 · The headlines replicated with the thesis's own incumbents (Ant: Fig 5.15–5.17, Tab A.9; Room: Tab A.3)
#
# **Reads:** the shipped runs of every replication (`growlib.replicate.REPLICATIONS`),
# `results/replicate-ant/<replication_scale>/` and `results/replicate-room/<replication_scale>/` (tracked by git;
# `make replicate EXP=ant|room` trains what is missing and ships each run as it finishes; every file is checked
# against its MANIFEST's sha256, and runs whose key is not what this code would run are reported stale and left
# out). **Writes** to `growlib.paths.figures_dir(scale)`, per replication `<stem>` (`replicate_ant`,
# `replicate_room`): `<stem>_training_<setting>_<grown>.{png,pdf}` and `<stem>_action_size_<setting>.{png,pdf}`
# where it has shipped runs (Ant only: MiniHack has no action size), and `tab_<stem>.{csv,tex}` always (pairs not
# run yet say so). A replication with nothing shipped gets one line saying what training it takes.
#
# No HPO: each approach with the thesis's incumbent configuration, evaluated as the protocol says (10 episodes
# every 25k steps, held-out levels at each stage's end). **Ant** (Tab A.9): grown-d8 (8 stages of ~250k env steps,
# Net2Deeper after each) against static-d8 (2M), and grown-d4 against static-d4; setting `a` is the authors' code
# (vf_coef 0.001, no VecNormalize), from which the thesis's numbers came; setting `b` the thesis's text (SB3
# defaults with VecNormalize). **Room Random 10x10** (Tab A.3's Room rows): grown-d4 (4 x ~500k) against static-d4
# (2M), and grown-d2 (2 x ~1M) against static-d2; setting `a` the authors' code (no advantage normalisation),
# `b` the thesis's text (SB3 defaults), the depth-4 pair.
# Curves: per seed the IQM of the evaluation returns, the mean over seeds with a 95% bootstrap CI; black lines:
# growth. Table: per approach the IQM over seeds of the final held-out return with its CI, the improvement of
# grown over static in % with its CI, P(improvement), the rank test across seeds, the thesis's improvement (from
# its final costs, `growlib.comparison.THESIS_REFERENCE`) and the paper's largest gain for the family; the
# verdict uses notebook 09's rule (`growlib.stats.verdict`). Each replication draws from its own generator
# (seed 0), so one replication's numbers do not depend on another's.
#
# In JupyterLab (`make lab`) this file opens as a notebook; `make` passes `-p scale $(SCALE)` (where the figures
# go); the replications themselves are always read at `replication_scale` (default `full`, the thesis's lengths).
# Figures are stamped with `replication_scale`, the scale of the runs they show.

# %% tags=["parameters"]
scale: str = "ci"  # ci | small | full: where the figures go
replication_scale: str = "full"  # which shipped replications to read (ci: the test-sized ones)

# %%
import matplotlib.pyplot as plt
import numpy as np
from IPython.display import display

from growlib import plots, replicate, replicate_analysis
from growlib.experiments import get_profile
from growlib.paths import figures_dir

n_boot, evals, rngs = get_profile(replication_scale).bootstrap, {}, {}
for key, rep in replicate.REPLICATIONS.items():
    status = replicate.status(replication_scale, exp=key, check=True)
    evals[key], rngs[key] = replicate.shipped_evaluations(replication_scale, key), np.random.default_rng(0)
    if (status.state == "missing").all():
        print(replicate.nothing_shipped(replication_scale, key))
        continue
    print(f"{rep.name}: {(status.state == 'shipped').sum()} of {len(status)} runs shipped, "
          f"{(status.state == 'stale').sum()} stale")
    display(status)

# %%
for key, rep in replicate.REPLICATIONS.items():
    curves = replicate_analysis.curves(evals[key], n_boot, rngs[key])
    for setting in rep.settings.values():
        for grown, static in setting.pairs:
            pair = {a: curves[(setting.name, a)] for a in (grown, static) if (setting.name, a) in curves}
            if not pair:
                continue
            ax = plots.training_process(pair, {grown: replicate.growth_steps(grown, replication_scale, key)})
            ax.legend(frameon=False, loc="upper left", bbox_to_anchor=(1.0, 1.0))
            ax.set_title(f"{rep.env}, setting {setting.name} ({setting.description}): {grown} vs {static}",
                         fontsize=9)
            plots.save(ax, figures_dir(scale) / f"{rep.stem}_training_{setting.name}_{grown}", replication_scale)
plt.show()

# %% [markdown]
# ## Action size (Fig 5.17's quantity, Ant): mean squared action norm per step, per approach

# %%
for key, rep in replicate.REPLICATIONS.items():
    sizes = replicate_analysis.action_size_curves(evals[key], n_boot, rngs[key])
    for setting in rep.settings.values():
        mine = {a: df for (s, a), df in sizes.items() if s == setting.name}
        if not mine:
            continue
        ax = plots.training_process(mine, {a: replicate.growth_steps(a, replication_scale, key) for a in mine
                                           if a.startswith("grown")}, ylabel="Mean squared action norm per step")
        ax.legend(frameon=False, loc="upper left", bbox_to_anchor=(1.0, 1.0))
        ax.set_title(f"{rep.env}, setting {setting.name}: action size", fontsize=9)
        plots.save(ax, figures_dir(scale) / f"{rep.stem}_action_size_{setting.name}", replication_scale)
plt.show()

# %% [markdown]
# ## The headline tables: replicated, not replicated or inconclusive

# %%
for key, rep in replicate.REPLICATIONS.items():
    table = replicate_analysis.headline_table(evals[key], n_boot, rngs[key], exp=key)
    plots.table_to_files(table, figures_dir(scale) / f"tab_{rep.stem}",
                         caption=f"{rep.description} ({replication_scale} length)")
    print(rep.description)
    display(table)

# %% [markdown]
# ## The return across growth (the thesis: Net2Deeper "almost no drop in performance")
# The first evaluation after each growth minus the last before it, per seed; mean over seeds with a 95% CI.

# %%
for key, rep in replicate.REPLICATIONS.items():
    growth = replicate_analysis.growth_table(evals[key], n_boot, rngs[key], exp=key)
    plots.table_to_files(growth, figures_dir(scale) / f"tab_{rep.stem}_growth",
                         caption=f"{rep.description}: return across growth ({replication_scale} length)")
    display(growth)
