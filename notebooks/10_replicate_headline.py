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
# **Reads:** the shipped runs of every replication (`growlib.replications.REPLICATIONS`),
# `results/replicate-ant/<replication_scale>/` and `results/replicate-room/<replication_scale>/` (tracked by git;
# `make replicate EXP=ant|room` trains what is missing and ships each run as it finishes; every file is checked
# against its MANIFEST's sha256, and runs whose key is not what this code would run are reported stale and left
# out). **Writes** to `growlib.paths.figures_dir(replication_scale)` (`figures/` for the full-length runs, whatever
# `scale` make runs it at), per replication `<stem>` (`replicate_ant`,
# `replicate_room`): `<stem>_training_<setting>_<grown>.{png,pdf}` (the pair, with its setting's reference arms beside
# it, as the thesis's Fig 5.3 and A.1 draw the depth-1 baseline), `<stem>_success_<setting>_<grown>.{png,pdf}`
# (MiniHack only: the same arms' share of periodic episodes reaching the goal; `<stem>_runs_success_<setting>`: each
# run's, one panel a seed) and
# `<stem>_action_size_<setting>.{png,pdf}`
# where it has shipped runs (Ant only: MiniHack has no action size), and always (rows not run yet say so):
# `tab_<stem>.{csv,tex}` (grown vs static on the return), `tab_<stem>_forward` (Ant: on forward progress),
# `tab_<stem>_2x2` (growth x hyperparameters from the control arms), `tab_<stem>_growth` (the return across growth)
# and `tab_<stem>_falling` (Ant: the episodes of the early dip); where runs are shipped, `tab_<stem>_cost` (each
# arm's core-hours here) and `tab_<stem>_runs` (what each run did); where probes are shipped
# (`results/replicate-<exp>/<scale>/probes/`), `tab_<stem>_policy_modes` and `<stem>_policy_modes.{png,pdf}`; where
# runs shipped their PPO updates' log, `<stem>_updates.{png,pdf}`. A replication with nothing shipped gets one line
# saying what training it takes.
#
# No HPO: each approach with the thesis's incumbent configuration, evaluated as the protocol says (10 episodes
# every 25k steps, held-out levels at each stage's end). **Ant** (Tab A.9): grown-d8 (8 stages of ~250k env steps,
# Net2Deeper after each) against static-d8 (2M), and grown-d4 against static-d4; setting `a` is the authors' code
# (vf_coef 0.001, no VecNormalize), from which the thesis's numbers came; setting `b` the thesis's text (SB3
# defaults with VecNormalize). A pair compares two HPO outputs, so grown against static is confounded with the
# hyperparameters (grown-d4 makes 1,600 minibatch updates per rollout, static-d4 960): setting `a`'s control arms
# `static-d4@grown-d4` (static-d4 trained with grown-d4's Tab A.9 values) and `grown-d4@static-d4` make a 2 x 2 of
# schedule x hyperparameters, from which alone an effect of growth can be read. **Room Random 10x10** (Tab A.3's
# Room rows): grown-d4 (4 x ~500k) against static-d4 (2M), and grown-d2 (2 x ~1M) against static-d2; setting `a`
# the authors' code (no advantage normalisation), `b` the thesis's text (SB3 defaults), the depth-4 pair.
# Curves: per seed the IQM of the evaluation returns, the mean over seeds with a 95% bootstrap CI; black lines:
# growth. Tables (3-5 seeds per arm; the methods are in every caption and column name,
# `growlib.replicate_analysis.METHODS`): per arm the **mean** over seeds of the final held-out score with Student's
# t 95% CI (the IQM beside it, which of 3 values is the plain mean and of 5 the mean of the middle 3); the
# difference of the means with a studentized-bootstrap 95% CI; the Hodges-Lehmann shift with its exact
# Mann-Whitney CI; the exact rank test's p (at 3 vs 3 it cannot go below 0.10, at 5 vs 5 below 0.008);
# P(improvement) as the share of seed pairs, with no interval (a bootstrap's is [1, 1] after a clean sweep); the
# relative change of the means only where the denominator is not within the margin of 0. Verdict: a difference when
# the exact rank test gives p < 0.05; equivalent when the exact CI lies within the margin below; else inconclusive.
# Beside them: the thesis's improvement, **derived** from its final costs as read off Fig 5.14 (approximate; the
# thesis prints no such number and reports no significance test), and the largest gain of the companion paper
# (Fehring, Lindauer, Eimer, arXiv 2506.11706: 72% on Ant, 48% on MiniHack Room; not in the thesis). Each
# replication draws from its own generator (seed 0), each row from its own child of it.
#
# In JupyterLab (`make lab`) this file opens as a notebook; `make` passes `-p scale $(SCALE)` (where its executed
# copy goes: `data/<scale>/executed/`); the replications are always read at `replication_scale` (default `full`, the
# thesis's lengths), and their figures and tables go to that scale's folder, stamped with it: the full-length runs'
# to `figures/`, never to a smaller scale's `data/<scale>/figures/`.

# %% tags=["parameters"]
scale: str = "ci"  # ci | small | full: the scale make runs the notebooks at (the figures go by replication_scale)
replication_scale: str = "full"  # which shipped replications to read, and whose figures_dir to write (ci: test-sized)

# %%
import matplotlib.pyplot as plt
import numpy as np
from IPython.display import display

from growlib import archive, plots, probes, replicate_analysis, replications
from growlib.study import Study

replication = Study.of(replication_scale)  # the replications' scale, not the notebooks' `scale`
out, n_boot, evals, rngs = replication.figures_dir, replication.profile.bootstrap, {}, {}
for key, rep in replications.REPLICATIONS.items():
    status = archive.run_status(replication, exp=key, check=True)
    evals[key], rngs[key] = archive.shipped_evaluations(replication, key), np.random.default_rng(0)
    if (status.state == "missing").all():
        print(archive.nothing_shipped(replication, key))
        continue
    print(f"{rep.name}: {(status.state == 'shipped').sum()} of {len(status)} runs shipped, "
          f"{(status.state == 'stale').sum()} stale")
    display(status)

# %%
for key, rep in replications.REPLICATIONS.items():
    curves = replicate_analysis.curves(evals[key], n_boot, rngs[key])
    solved = replicate_analysis.success_curves(evals[key], n_boot, rngs[key], key)  # MiniHack: "solves" over training
    # each figure says its verdict (by the exact rank test and interval: no random draw, the table's below)
    verdicts = replicate_analysis.headline_table(evals[key], n_boot, np.random.default_rng(0), exp=key)
    verdicts = verdicts.set_index(["setting", "pair"])
    for setting in rep.settings.values():
        for grown, static in setting.pairs:
            arms = (grown, static, *setting.references)  # Room's static-d1 beside each pair: Fig 5.3, A.1's form
            drawn = {a: curves[(setting.name, a)] for a in arms if (setting.name, a) in curves}
            if not any(a in drawn for a in (grown, static)):
                continue
            said = verdicts.loc[(setting.name, f"{grown} vs {static}")]
            p = f"exact rank test p = {said['rank_test_p_exact']:.3f}, " if "rank_test_p_exact" in said and np.isfinite(
                said["rank_test_p_exact"]) else ""
            ax = plots.training_process(drawn, {grown: replications.growth_steps(grown, replication.profile, key)})
            ax.legend(frameon=False, loc="upper left", bbox_to_anchor=(1.0, 1.0))
            refs = "".join(f" ({a}: reference)" for a in setting.references if a in drawn)
            ax.set_title(f"{rep.env}, setting {setting.name} ({setting.description}): {grown} vs {static}{refs}\n"
                         f"final held-out return of the pair: {said['verdict'].split(':')[0]} ({p}{said['seeds']} "
                         "seeds)", fontsize=9)
            plots.save(ax, out / f"{rep.stem}_training_{setting.name}_{grown}", replication_scale)
            if not solved:
                continue
            ax = plots.training_process({a: solved[(setting.name, a)] for a in drawn},
                                        {grown: replications.growth_steps(grown, replication.profile, key)},
                                        ylabel="Success rate (mean over seeds)")
            ax.legend(frameon=False, loc="upper left", bbox_to_anchor=(1.0, 1.0))
            ax.set_title(f"{rep.env}, setting {setting.name}: {grown} vs {static}{refs}:\nsuccess rate, the share of "
                         f"each seed's {replication.profile.eval_episodes} periodic episodes that reach the goal",
                         fontsize=9)
            plots.save(ax, out / f"{rep.stem}_success_{setting.name}_{grown}", replication_scale)
plt.show()

# %% [markdown]
# ## What each arm cost here
# Core-hours per shipped run (wall-clock seconds x torch threads, training and evaluation, pauses not counted), on
# this shared 2-core VM beside other work: a description of the cost here, not a benchmark.

# %%
for key, rep in replications.REPLICATIONS.items():
    cost = replicate_analysis.cost_table(archive.run_manifests(replication, exp=key))
    if cost.empty:
        continue
    plots.table_to_files(cost, out / f"tab_{rep.stem}_cost", caption=f"{rep.description}: core-hours per shipped "
                         f"run here, per arm ({replication_scale} length; wall-clock x torch threads)")
    display(cost)

# %% [markdown]
# ## Each run, one seed
# What each shipped run did (`growlib.replicate_analysis.run_table`): its final held-out return (and, on Room, the
# held-out levels it solves), each stage's held-out return for a grown run, its periodic evaluations' mean return at
# step 0, at best (the first step it is reached) and last, the share of its periodic episodes that reach the goal
# (Room) and what it cost. A description of single runs, no estimate over seeds (the README's table of the Room runs
# is these rows: `python -m growlib.replicate runs --exp room`).

# %%
run_tables = {key: replicate_analysis.run_table(evals[key], archive.run_manifests(replication, exp=key), exp=key)
              for key in replications.REPLICATIONS}
for key, rep in replications.REPLICATIONS.items():
    each = run_tables[key]
    if each.empty:
        continue
    plots.table_to_files(each, out / f"tab_{rep.stem}_runs", caption=f"{rep.description}: each shipped run, one "
                         f"seed ({replication_scale} length): a description, no estimate")
    display(each)

# %% [markdown]
# ## Each run's success over training (MiniHack)
# Per setting, one panel per shipped run (a row per arm, a column per seed): the share of its periodic episodes
# that reach the goal at each evaluation, its held-out levels solved in the title. Where the mean over seeds hides
# which seed learned, when, and which lost it again, these show it; a description of single runs.

# %%
for key, rep in replications.REPLICATIONS.items():
    reached = replicate_analysis.run_successes(evals[key], key)  # empty where the replication records no success
    each = run_tables[key]
    for setting, runs in reached.groupby("setting"):
        notes = {(r.approach, int(r.seed)): f"held-out: {r.final_solved:.0f} of {r.final_episodes:.0f} solved"
                 for r in each[each["setting"] == setting].itertuples()}
        growth = {a: replications.growth_steps(a, replication.profile, key) for a in runs["approach"].unique()}
        fig, _ = plots.run_successes(runs, growth, notes)
        fig.suptitle(f"{rep.env}, setting {setting}: each run's share of its {replication.profile.eval_episodes} "
                     "periodic episodes that reach the goal (one seed a panel; black: growth)", fontsize=9)
        plots.save(fig, out / f"{rep.stem}_runs_success_{setting}", replication_scale)

# %% [markdown]
# ## Action size (Fig 5.17's quantity, Ant): mean squared action norm per step, per approach

# %%
for key, rep in replications.REPLICATIONS.items():
    sizes = replicate_analysis.action_size_curves(evals[key], n_boot, rngs[key])
    for setting in rep.settings.values():
        mine = {a: df for (s, a), df in sizes.items() if s == setting.name}
        if not mine:
            continue
        ax = plots.training_process(mine, {a: replications.growth_steps(a, replication.profile, key) for a in mine
                                           if a.startswith("grown")}, ylabel="Mean squared action norm per step")
        ax.legend(frameon=False, loc="upper left", bbox_to_anchor=(1.0, 1.0))
        ax.set_title(f"{rep.env}, setting {setting.name}: action size", fontsize=9)
        plots.save(ax, out / f"{rep.stem}_action_size_{setting.name}", replication_scale)
plt.show()

# %% [markdown]
# ## Equivalence margins, fixed before the numbers
# Every "no difference", "equivalent" and "no drop" below is judged against its family's margin
# (`growlib.thesis.EQUIVALENCE_MARGINS`, with its reason in the source): Ant 100 (a tenth of the ~1,000 an Ant
# earns standing still through a 1,000-step episode; in forward reward 5 m in 50 s), MiniHack Room 0.1 (a tenth of
# the goal's reward). The same margin is the floor below which no ratio is taken.

# %%
print("equivalence margins:", {key: replicate_analysis.equivalence_margin(key) for key in replications.REPLICATIONS})
print("methods:", replicate_analysis.METHODS)

# %% [markdown]
# ## The headline tables: replicated, not replicated or inconclusive
# Grown against static of the same size, on the final held-out return and (Ant) on forward progress: the forward
# reward of Ant's reward components, recorded for runs trained since issue 29; the runs shipped before say "not
# recorded". A depth-4 "replicated" says that grown-d4's incumbent beats static-d4's incumbent: growth and
# hyperparameters together, which the 2 x 2 below separates. Every contrast table also says whether its verdict is
# a **finding**: a difference or an equivalence that more seeds per arm keep (the `kept_with_..._more_seeds` column:
# the share of `growlib.fewseeds.DRAWS` draws of `fewseeds.MORE_SEEDS` more seeds from each arm's Student-t
# predictive distribution whose verdict is of the same kind; a finding needs at least `fewseeds.KEPT_SHARE`; the
# methods line above prints the three numbers).

# %%
for key, rep in replications.REPLICATIONS.items():
    for metric in replicate_analysis.METRICS[key]:
        table = replicate_analysis.headline_table(evals[key], n_boot, rngs[key], exp=key, metric=metric)
        stem = f"tab_{rep.stem}" + ("" if metric == "return" else f"_{metric}")
        plots.table_to_files(table, out / stem, caption=f"{rep.description}, final held-out "
                             f"{metric} ({replication_scale} length). {replicate_analysis.METHODS}")
        print(f"{rep.description}: {metric}")
        display(table)

# %% [markdown]
# ## Growth or hyperparameters? The 2 x 2 of the control arms
# The effect of growth at fixed hyperparameters (grown-d4 vs static-d4@grown-d4; grown-d4@static-d4 vs static-d4)
# and of the hyperparameters (grown-d4's Tab A.9 values against static-d4's) at a fixed schedule
# (static-d4@grown-d4 vs static-d4; grown-d4 vs grown-d4@static-d4), each on the return and forward progress.

# %%
for key, rep in replications.REPLICATIONS.items():
    factorial = replicate_analysis.factorial_table(evals[key], n_boot, rngs[key], exp=key)
    plots.table_to_files(factorial, out / f"tab_{rep.stem}_2x2", caption=f"{rep.description}: "
                         f"schedule x hyperparameters ({replication_scale} length). {replicate_analysis.METHODS}")
    display(factorial)

# %% [markdown]
# ## Is depth 1 best? The reference arm against every other arm
# The thesis's Room conclusion (Sec 5.1): a static one-layer extractor performs best. Room's reference arm static-d1
# (Tab A.3's Baseline 1) against every other arm of its setting, on the return and the success rate (the share of
# held-out episodes that reach the goal), with the margin above (0.1: a tenth of the goal's reward, ten percentage
# points of success).

# %%
for key, rep in replications.REPLICATIONS.items():
    if not any(s.references for s in rep.settings.values()):
        continue
    reference = replicate_analysis.reference_table(evals[key], n_boot, rngs[key], exp=key)
    plots.table_to_files(reference, out / f"tab_{rep.stem}_reference", caption=f"{rep.description}: the reference "
                         f"arm against every other arm ({replication_scale} length). {replicate_analysis.METHODS}")
    display(reference)

# %% [markdown]
# ## What the deterministic evaluation leaves out: each final policy played three ways (`growlib.probes`)
# Every evaluation above plays the policy's argmax, as SB3's `EvalCallback` and the thesis authors' code do; PPO
# trains and acts by the policy's distribution. Where a run's probe is shipped (it needs the run's final checkpoint,
# which only the machine that trained it has), its final policy played 100 held-out levels, one episode each, by its
# argmax (`deterministic`: the first 10 levels must replay the recorded final rows bit for bit, `matches_record`),
# by drawing from its distribution (`stochastic`) and by the uniform random policy (`uniform`: what a policy that
# learned nothing does on the same levels). Per run and mode: the share of levels solved with its Wilson 95%
# interval, the exact McNemar test (paired by level) against `uniform` and against `deterministic`, and the mean
# entropy of the policy's distribution on the states each mode visited (the uniform policy's: ln 8 = 2.08 nats).
# Each row is one run (one seed): a description of that run's final policy, not an estimate over seeds.

# %%
for key, rep in replications.REPLICATIONS.items():
    modes = probes.table(replication, key)
    if modes.empty:
        continue
    plots.table_to_files(modes, out / f"tab_{rep.stem}_policy_modes", caption=f"{rep.env}: each probed run's "
                         "final policy on 100 held-out levels by its argmax, by sampling and against the uniform "
                         "policy (Wilson 95% intervals; exact McNemar tests paired by level)", float_format=".3g")
    display(modes)
    ax = plots.policy_modes(modes)
    ax.set_title(f"{rep.env}: held-out levels solved by each run's final policy (Wilson 95%)", fontsize=9)
    plots.save(ax, out / f"{rep.stem}_policy_modes", replication_scale)
plt.show()

# %% [markdown]
# ## What PPO's updates did: policy entropy, clip fraction and KL over training
# SB3's log of every PPO update of the runs that shipped it (`updates.csv`, `growlib.checkpoints.update_log`; runs
# shipped before it was recorded have none): the policy's entropy on the rollout (ln 8 = 2.08 nats is uniform over
# MiniHack's 8 moves), the share of samples whose probability ratio PPO clipped, and the approximate KL between the
# policy before and after the update. One line per run; a description of the shipped runs, no estimate.

# %%
for key, rep in replications.REPLICATIONS.items():
    updates = archive.shipped_updates(replication, key)
    if updates.empty:
        continue
    fig, axes = plots.update_diagnostics(updates.assign(entropy=-updates["entropy_loss"]))
    fig.suptitle(f"{rep.env}: what SB3 logged of each PPO update", fontsize=9)
    plots.save(fig, out / f"{rep.stem}_updates", replication_scale)
plt.show()

# %% [markdown]
# ## The return across growth (the thesis: Net2Deeper "almost no drop in performance")
# The first evaluation after each growth minus the last before it, per seed; mean over seeds with Student's t 95%
# CI, judged against the margin above: no drop beyond it, a drop beyond it, or inconclusive.

# %%
for key, rep in replications.REPLICATIONS.items():
    growth = replicate_analysis.growth_table(evals[key], exp=key)
    plots.table_to_files(growth, out / f"tab_{rep.stem}_growth", caption=f"{rep.description}: return "
                         f"across growth, mean over seeds with Student's t 95% CI ({replication_scale} length)")
    display(growth)

# %% [markdown]
# ## The falling Ant: what the early dip is
# The thesis attributes the early drop to the reward's penalty on large actions (Sec 5.1.3, Fig 5.17). The episodes
# say otherwise: in the dip the Ant falls. Per arm, over the periodic evaluations in the window: the mean episode
# length (an episode ends at 1,000 steps or when the Ant falls), its least and largest value at one evaluation
# point, and the share of episodes that end unhealthy (fallen). A description of the shipped rows, no estimate.

# %%
for key, window in replicate_analysis.FALL_WINDOW.items():
    rep = replications.REPLICATIONS[key]
    falling = replicate_analysis.falling_table(evals[key], window)
    plots.table_to_files(falling, out / f"tab_{rep.stem}_falling", caption=f"{rep.env}: evaluation "
                         f"episodes between {window[0]:,} and {window[1]:,} env steps ({replication_scale} length)")
    display(falling)
