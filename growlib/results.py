"""Tidy DataFrames of finished HPO runs, read from a scale's SQLite store, for the notebooks."""

from __future__ import annotations

import json

import pandas as pd

from growlib.experiments import experiment, open_store, scale_profile


def trials(scale: str, experiment_name: str | None = None) -> pd.DataFrame:
    """Every recorded trial (optionally of one experiment), in trial order, configs parsed."""
    df = open_store(scale).frame("trials")
    if experiment_name is not None:
        df = df[df["experiment"] == experiment(experiment_name).name]
    df = df.sort_values(["experiment", "approach", "trial"]).reset_index(drop=True)
    df["config"] = df["config"].map(json.loads)
    df["seed_costs"] = df["seed_costs"].map(json.loads)
    df["run_keys"] = df["run_keys"].map(json.loads)
    return df


def incumbents(scale: str, experiment_name: str | None = None) -> pd.DataFrame:
    """One row per (experiment, approach): the best configuration on the approach's highest budget,
    its cost, the number of trials and the env interactions spent per seed."""
    seeds = scale_profile(scale).seeds
    rows = []
    for (exp, approach), df in trials(scale, experiment_name).groupby(["experiment", "approach"], sort=False):
        top = df[df["budget"] == df["budget"].max()]
        best = top.loc[top["cost"].idxmin()]
        rows.append({
            "experiment": exp, "approach": approach, "cost": best["cost"], "budget": int(best["budget"]),
            "trials": len(df), "env_steps_per_seed": int(df["env_steps"].sum() / seeds),
            **best["config"], "config_id": best["config_id"],
        })
    return pd.DataFrame(rows)
