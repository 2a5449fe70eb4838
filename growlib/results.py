"""Tidy DataFrames of finished HPO runs, read from a study's SQLite store, for the notebooks.

Every function reads the store of a :class:`~growlib.study.Study` (``data/<scale>/results.sqlite``, or the
synthetic one tests build it with). The
incumbent of an approach is its best configuration on its highest budget (see
:func:`incumbent_trial`); its runs are the trial's runs, one per PPO seed, which hold every stage
of training (a multi-fidelity survivor continues its own run, so the run at the highest budget
contains the earlier stages too).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from growlib import archive, stats
from growlib.checkpoints import extractor_weights, final_checkpoint
from growlib.curves import incumbent_trajectory, training_curve
from growlib.experiments import EXPERIMENTS, Approach, experiment
from growlib.hpo_store import incumbent_row
from growlib.plans import run_spec, timeline
from growlib.study import Study

HYPERPARAMETERS: dict[str, str] = {
    "batch_size": "Batch Size", "ent_coef": "Entropy", "learning_rate": "Learning Rate", "n_epochs": "Epochs",
}
"""The tuned PPO hyperparameters and their column names in the thesis's tables (Tab A.3)."""

ENV_SHORT: dict[str, str] = {
    "Room-Random-10x10": "Room", "Room-Monster-10x10": "Monster", "Room-Random-15x15": "Room 15x15", "Ant": "Ant",
}
"""Environment names as the thesis's tables print them."""


def trials(study: Study, experiment_name: str | None = None) -> pd.DataFrame:
    """Every recorded trial (optionally of one experiment), in trial order, configs parsed. An approach
    that shares another experiment's HPO (``Approach.hpo_of``) gets that HPO's trials, under its own
    experiment's name."""
    df = _with_shared(study.store.frame("trials"))
    if experiment_name is not None:
        df = df[df["experiment"] == experiment(experiment_name).name]
    df = df.sort_values(["experiment", "approach", "trial"]).reset_index(drop=True)
    df["config"] = df["config"].map(json.loads)
    df["seed_costs"] = df["seed_costs"].map(json.loads)
    df["run_keys"] = df["run_keys"].map(json.loads)
    return df


def _with_shared(df: pd.DataFrame) -> pd.DataFrame:
    """Trial rows plus, for every approach that shares another experiment's HPO, that HPO's rows under its own
    experiment's name."""
    shared = [df[(df["experiment"] == a.hpo_of) & (df["approach"] == a.name)].assign(experiment=e.name)
              for e in EXPERIMENTS.values() for a in e.approaches if a.hpo_of is not None]
    return pd.concat([df, *shared], ignore_index=True)


def tuned(study: Study) -> set[tuple[str, str]]:
    """The (experiment, approach) pairs that have at least one recorded trial (shared HPOs included)."""
    df = _with_shared(study.store.frame("trials"))
    return set(zip(df["experiment"], df["approach"], strict=True))


def _best(df: pd.DataFrame) -> pd.Series | None:
    """The incumbent's row among one approach's trials `df` (in trial order), by :func:`growlib.tuning.incumbent_index`
    on the approach's highest budget; None when no trial qualifies."""
    exp, name = df["experiment"].iloc[0], df["approach"].iloc[0]
    return incumbent_row(df, experiment(exp).approach(name).top_budget)


def incumbents(study: Study, experiment_name: str | None = None) -> pd.DataFrame:
    """One row per (experiment, approach): the best configuration on the approach's highest budget,
    its cost, the number of trials and the env interactions spent per seed."""
    seeds = study.profile.seeds
    rows = []
    for (exp, approach), df in trials(study, experiment_name).groupby(["experiment", "approach"],
                                                                                  sort=False):
        best = _best(df)
        if best is None:
            continue
        rows.append({
            "experiment": exp, "approach": approach, "cost": best["cost"], "budget": int(best["budget"]),
            "trials": len(df), "env_steps_per_seed": int(df["env_steps"].sum() / seeds),
            **best["config"], "config_id": best["config_id"],
        })
    return pd.DataFrame(rows)


def incumbent_trial(study: Study, experiment_name: str, approach: str) -> pd.Series:
    """The incumbent's trial row of one approach: lowest finite cost on its highest budget, crashed trials excluded
    (the earliest such trial on ties), with its ``seed_costs`` and ``run_keys`` parsed."""
    df = trials(study, experiment_name)
    df = df[df["approach"] == experiment(experiment_name).approach(approach).name]
    if df.empty:
        raise LookupError(f"no trials of {experiment_name}/{approach} at scale={study.scale}")
    best = _best(df)
    if best is None:
        raise LookupError(f"no trial of {experiment_name}/{approach} at scale={study.scale} finished its highest "
                          "budget")
    return best


def optimization_trajectories(
    study: Study, experiment_name: str, approaches: Sequence[str] | None = None,
) -> dict[str, pd.DataFrame]:
    """The optimization process per approach (Fig 5.1): :func:`growlib.curves.incumbent_trajectory`
    over the approach's trials in trial order, with ``env_interactions`` counted per PPO seed (the
    thesis's x-axis; a trial's ``env_steps`` sum over seeds). The incumbent is taken on the
    approach's own highest budget (its number of stages), so before the first trial reaches it the
    cost is NaN. Keys are approach names in the experiment's order."""
    exp, seeds = experiment(experiment_name), study.profile.seeds
    df = trials(study, experiment_name)
    out = {}
    for a in exp.approaches:
        if approaches is not None and a.name not in approaches:
            continue
        mine = df[df["approach"] == a.name]
        if mine.empty:
            continue
        top = a.n_stages if a.multi_fidelity else 1
        traj = incumbent_trajectory(mine, highest_budget=top)
        traj["env_interactions"] = traj["env_interactions"] / seeds
        out[a.name] = traj
    return out


def incumbent_evaluations(
    study: Study, experiment_name: str, approaches: Sequence[str] | None = None, kind: str = "periodic",
) -> pd.DataFrame:
    """Evaluation episodes of every seed's run of each approach's incumbent.

    One row per episode, columns ``approach, run_key, seed, stage, kind, timestep, episode,
    return, length, status, action_size`` (``action_size`` is the mean SQUARED action norm per
    step, Ant only). `kind` is ``periodic`` (the training curve's evaluation stream), ``final``
    (held-out levels after each stage) or None for both. Approaches default to all of the experiment.
    """
    exp, st = experiment(experiment_name), study.store
    names = [a.name for a in exp.approaches] if approaches is None else [exp.approach(a).name for a in approaches]
    frames = []
    evals = st.frame("evaluations")
    for name in names:
        try:
            keys = incumbent_trial(study, experiment_name, name)["run_keys"]
        except LookupError:
            continue
        df = evals[evals["run_key"].isin(keys)]
        if kind is not None:
            df = df[df["kind"] == kind]
        frames.append(df.assign(approach=name))
    columns = ["approach", "run_key", "seed", "stage", "kind", "timestep", "episode", "return", "length", "status",
               "action_size"]
    if not frames:
        return pd.DataFrame(columns=columns)
    return pd.concat(frames)[columns].sort_values(["approach", "seed", "timestep", "episode"], kind="stable",
                                                  ignore_index=True)


def training_curves(
    study: Study, experiment_name: str, approaches: Sequence[str], *,
    rng: np.random.Generator | None = None,
) -> dict[str, pd.DataFrame]:
    """The incumbent training process per approach (Fig 5.3): :func:`growlib.curves.training_curve`
    of the periodic evaluations of each approach's incumbent (per seed the IQM of the episodes,
    then the mean over seeds with a 95% bootstrap CI of the scale's resamples). Keys in the order
    of `approaches`; an approach without trials is left out. `rng` defaults to ``default_rng(0)``."""
    rng = rng if rng is not None else np.random.default_rng(0)
    n = study.profile.bootstrap
    evals = incumbent_evaluations(study, experiment_name, approaches)
    return {a: training_curve(evals[evals["approach"] == a], n, rng=rng)
            for a in approaches if (evals["approach"] == a).any()}


def timelines(experiment_name: str, approaches: Sequence[str], study: Study) -> tuple[dict[str, tuple[int, ...]],
                                                                                    tuple[int, ...]]:
    """Growth timesteps per approach and the distinct difficulty-switch timesteps of `approaches`
    at `study`'s scale (the vertical lines of a training-process figure)."""
    exp, profile = experiment(experiment_name), study.profile
    lines = {a: timeline(exp.approach(a), profile) for a in approaches}
    switch = tuple(sorted({t for line in lines.values() for t in line["switch"]}))
    return {a: line["growth"] for a, line in lines.items()}, switch


def budget_labels(approach: Approach, study: Study) -> list[str]:
    """A label per budget (stage) of `approach` as the thesis's correlation tables name them:
    ``Depth d`` (Net2DeeperNet), ``Width w`` (Net2WiderNet: hidden width at this scale), with the
    environment appended where a curriculum switches it (``Budget b (Room 15x15)``)."""
    spec = run_spec(approach, {}, 0, study.profile)
    if len(set(approach.envs)) > 1:
        return [f"Budget {b} ({ENV_SHORT.get(env, env)})" for b, env in enumerate(approach.envs, 1)]
    if approach.op == "wider":
        return [f"Width {arch.sizes[0]}" for arch in spec.archs]
    return [f"Depth {arch.depth}" for arch in spec.archs]


def budget_correlation(
    study: Study, experiment_name: str, approach: str, min_common: int = 3,
) -> pd.DataFrame:
    """Spearman rank correlation of the costs of configurations seen on both budgets, for every
    pair of budgets of a multi-fidelity approach (Tab A.1; :func:`growlib.stats.budget_correlation`),
    indexed and columned by :func:`budget_labels`. NaN where fewer than `min_common` configurations
    reached both budgets (as at ci scale, where later rungs hold 1-2 configurations), the diagonal too: 1 only for
    a budget that `min_common` configurations reached (:func:`budget_common_counts` gives each cell's n)."""
    a, df = _approach_trials(study, experiment_name, approach)
    matrix = _by_budget(stats.budget_correlation(df, min_common) if len(df) else pd.DataFrame(), a, study)
    n = _common_counts(df, a, study)
    for label in matrix.index:
        matrix.loc[label, label] = 1.0 if n.loc[label, label] >= min_common else np.nan
    return matrix


def budget_common_counts(study: Study, experiment_name: str, approach: str) -> pd.DataFrame:
    """The n of each cell of :func:`budget_correlation`: configurations whose trials count on both budgets (the
    diagonal: on that budget), 0 where none, indexed and columned like it."""
    a, df = _approach_trials(study, experiment_name, approach)
    return _common_counts(df, a, study)


def _common_counts(df: pd.DataFrame, a: Approach, study: Study) -> pd.DataFrame:
    """:func:`growlib.stats.budget_common_counts` of `a`'s trials `df`, over all its budgets (0 where none)."""
    return _by_budget(stats.budget_common_counts(df) if len(df) else pd.DataFrame(), a, study).fillna(0).astype(int)


def _approach_trials(study: Study, experiment_name: str, approach: str) -> tuple[Approach, pd.DataFrame]:
    """The approach and its trials."""
    a = experiment(experiment_name).approach(approach)
    df = trials(study, experiment_name)
    return a, df[df["approach"] == a.name]


def _by_budget(matrix: pd.DataFrame, a: Approach, study: Study) -> pd.DataFrame:
    """A budgets x budgets matrix over all of `a`'s budgets (missing ones NaN), labelled by :func:`budget_labels`."""
    budgets = range(1, a.n_stages + 1)
    matrix = matrix.reindex(index=budgets, columns=budgets).astype(float)
    labels = pd.Index(budget_labels(a, study), name="budget")
    matrix.index, matrix.columns = labels, labels.copy()
    return matrix


def incumbent_hyperparameters(
    study: Study, experiment_names: Sequence[str], approaches: Sequence[str] | None = None,
) -> pd.DataFrame:
    """The incumbents' tuned hyperparameters (Tab A.3): one row per (experiment, approach) with the
    columns ``Environment, Experiment`` and the thesis's names of :data:`HYPERPARAMETERS`, plus the
    incumbent's ``Cost``, ``Budget`` and ``Trials``; indexed from 0 in experiment / approach order.
    `approaches` restricts the rows (default: every approach of each experiment)."""
    rows = []
    for name in experiment_names:
        exp = experiment(name)
        inc = incumbents(study, name)
        if inc.empty:  # nothing of this experiment tuned (a partial HPO)
            continue
        for a in exp.approaches:
            if approaches is not None and a.name not in approaches:
                continue
            row = inc[inc["approach"] == a.name]
            if row.empty:
                continue
            r = row.iloc[0]
            rows.append({"Environment": ENV_SHORT.get(exp.env, exp.env), "Experiment": a.name,
                         **{label: r.get(key) for key, label in HYPERPARAMETERS.items()},
                         "Cost": r["cost"], "Budget": int(r["budget"]), "Trials": int(r["trials"])})
    df = pd.DataFrame(rows)
    if len(df):
        df["Batch Size"] = df["Batch Size"].astype(int)
        df["Epochs"] = df["Epochs"].astype(int)
    return df


def incumbent_checkpoint(study: Study, experiment_name: str, approach: str, seed: int = 0) -> Path:
    """The final (last-stage) SB3 checkpoint of the incumbent's run with PPO seed `seed` (the
    thesis shows its "first worker"), resolved against the store's runs folder."""
    st = study.store
    keys = incumbent_trial(study, experiment_name, approach)["run_keys"]
    runs = st.frame("runs", keys)
    match = runs[runs["seed"] == seed]
    if match.empty:
        raise LookupError(f"the incumbent of {experiment_name}/{approach} has no run with seed {seed}")
    path = final_checkpoint(st.runs_root, st.stages(match["run_key"].iloc[0]).values())
    if path is None:
        raise LookupError(f"run {match['run_key'].iloc[0]} has no checkpoint")
    return path


def incumbent_weights(study: Study, experiment_name: str, approach: str, seed: int = 0) -> list[np.ndarray]:
    """The final extractor weight matrices of the incumbent's run with PPO seed `seed`: from its checkpoint, or,
    where the run was imported from the shipped results (no checkpoint here), from the shipped weights."""
    path = incumbent_checkpoint(study, experiment_name, approach, seed)
    if path.is_file():
        return extractor_weights(path)
    weights = archive.shipped_weights(study, experiment_name, approach, seed)
    if weights is None:
        raise LookupError(f"{path} is missing and {experiment_name}/{approach} is not shipped at scale={study.scale}")
    return weights


def seed_cost_estimate(
    study: Study, experiment_name: str, approach: str, *,
    rng: np.random.Generator | None = None,
) -> stats.Estimate:
    """The incumbent's cost: mean over PPO seeds of the per-seed costs with a 95% percentile
    bootstrap CI over seeds (the scale's resamples; one seed gives a zero-width interval)."""
    rng = rng if rng is not None else np.random.default_rng(0)
    costs = np.asarray(incumbent_trial(study, experiment_name, approach)["seed_costs"], dtype=float)
    return stats.bootstrap_ci(costs, np.mean, study.profile.bootstrap, rng=rng)
