"""The tidy tables behind the figures: training curves, incumbent trajectories, the share of episodes by end
status and the action size beside the return, each a mean over seeds with a percentile bootstrap CI over seeds.

Every function takes a tidy :class:`pandas.DataFrame` (one row per observation, the columns named in its
docstring) and returns a tidy one; none reads a database. The estimators are :mod:`growlib.stats`'s; every
random draw comes from an explicit :class:`numpy.random.Generator`.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from growlib.stats import bootstrap_ci, counted, iqm, require_columns


def mean_ci_over_seeds(
    per_seed: pd.DataFrame, keys: list[str], value: str, n_resamples: int, confidence: float, rng: np.random.Generator
) -> pd.DataFrame:
    """Per group of `keys`: the mean of `value` over the seeds (rows) with a bootstrap CI over seeds.

    Groups are visited in sorted order, so one generator gives a deterministic result.
    """
    rows = []
    for group, frame in per_seed.groupby(keys, sort=True):
        est = bootstrap_ci(frame[value].to_numpy(float), np.mean, n_resamples, confidence, rng=rng)
        group = group if isinstance(group, tuple) else (group,)
        rows.append((*group, est.point, est.lo, est.hi, len(frame)))
    return pd.DataFrame(rows, columns=[*keys, "mean", "lo", "hi", "n_seeds"])


def training_curve(
    evals: pd.DataFrame,
    n_resamples: int = 2000,
    confidence: float = 0.95,
    *,
    rng: np.random.Generator,
) -> pd.DataFrame:
    """The thesis's training curve: mean over seeds of the per-seed IQM of the evaluation returns.

    `evals` has one row per evaluation episode, columns ``seed, timestep, episode, return``. Per
    (seed, timestep) the IQM over the episodes; per timestep the mean over the seeds with a
    percentile bootstrap CI over the seeds. Returns columns ``timestep, mean, lo, hi, n_seeds``,
    sorted by timestep (``n_seeds`` may vary if some seed has not reached a timestep yet).
    """
    require_columns(evals, ["seed", "timestep", "episode", "return"], "training_curve")
    per_seed = evals.groupby(["seed", "timestep"], sort=True)["return"].agg(iqm).rename("iqm").reset_index()
    return mean_ci_over_seeds(per_seed, ["timestep"], "iqm", n_resamples, confidence, rng)


def incumbent_trajectory(trials: pd.DataFrame, highest_budget: float | None = None) -> pd.DataFrame:
    """The optimization process: incumbent cost against cumulative environment interactions.

    `trials` has one row per finished trial, in the order the trials finished, columns
    ``config_id, budget, cost, env_steps``; ``env_steps`` is the number of environment interactions
    that trial consumed (not cumulative; a survivor continuing from its checkpoint counts only its
    new steps). The incumbent is the lowest cost among the trials on `highest_budget` (default: the
    largest budget in `trials`) finished so far; a strictly lower cost replaces it, so on ties the
    earlier config stays. Returns one row per trial, columns ``env_interactions`` (cumulative
    ``env_steps`` after that trial), ``incumbent_cost`` and ``incumbent_config_id``; rows before the
    first highest-budget result are missing (NaN / NA). Plot it as a step function (``where="post"``).
    Trials that do not count (:func:`growlib.tuning.counts`: crashed, by their ``status`` column where there is
    one, or of non-finite cost) consume interactions but never become the incumbent: the incumbent rule of
    :func:`growlib.tuning.incumbent_index`.
    """
    require_columns(trials, ["config_id", "budget", "cost", "env_steps"], "incumbent_trajectory")
    if trials.empty:
        return pd.DataFrame({"env_interactions": [], "incumbent_cost": [], "incumbent_config_id": []})
    top = trials["budget"].max() if highest_budget is None else highest_budget
    best, best_id = np.nan, None
    costs, ids = [], []
    for config_id, budget, cost, ok in zip(
        trials["config_id"], trials["budget"], trials["cost"].astype(float), counted(trials), strict=True
    ):
        if budget == top and ok and not cost >= best:  # `not >=` is True while best is NaN
            best, best_id = cost, config_id
        costs.append(best)
        ids.append(best_id)
    return pd.DataFrame(
        {
            "env_interactions": trials["env_steps"].cumsum().to_numpy(),
            "incumbent_cost": np.asarray(costs, dtype=float),
            "incumbent_config_id": ids,
        }
    )


def share_by_status(
    episodes: pd.DataFrame,
    status: str = "death",
    n_resamples: int = 2000,
    confidence: float = 0.95,
    *,
    rng: np.random.Generator,
) -> pd.DataFrame:
    """Share of evaluation episodes that ended in `status`, per (approach, timestep), CI over seeds.

    `episodes` has one row per evaluation episode, columns ``approach, seed, timestep, episode,
    status`` (the episode's end status, e.g. ``"death"``, ``"goal"``, ``"timeout"``). Per (approach,
    seed, timestep) the fraction of episodes with that status (0..1); per (approach, timestep) the
    mean over seeds with a percentile bootstrap CI over seeds. Returns columns ``approach,
    timestep, mean, lo, hi, n_seeds``.
    """
    require_columns(episodes, ["approach", "seed", "timestep", "episode", "status"], "share_by_status")
    hit = (episodes["status"] == status).astype(float).rename("share")
    per_seed = hit.groupby([episodes["approach"], episodes["seed"], episodes["timestep"]], sort=True).mean()
    return mean_ci_over_seeds(per_seed.reset_index(), ["approach", "timestep"], "share", n_resamples, confidence, rng)


def action_size_vs_return(
    evals: pd.DataFrame,
    n_resamples: int = 2000,
    confidence: float = 0.95,
    *,
    rng: np.random.Generator,
) -> pd.DataFrame:
    """Training curve and mean action size side by side (thesis Fig 5.17, Ant).

    `evals` has one row per evaluation episode, columns ``seed, timestep, episode, return,
    action_size`` (the episode's mean squared action norm per step, as growlib.train records it).
    The return is aggregated as :func:`training_curve` (IQM over episodes, mean over seeds); the
    action size as the mean over episodes, then the mean over seeds; both with bootstrap CIs over
    seeds. Returns columns ``timestep, return_mean, return_lo, return_hi, action_size_mean,
    action_size_lo, action_size_hi, n_seeds``.
    """
    require_columns(evals, ["seed", "timestep", "episode", "return", "action_size"], "action_size_vs_return")
    ret = training_curve(evals, n_resamples, confidence, rng=rng)
    per_seed = evals.groupby(["seed", "timestep"], sort=True)["action_size"].mean().reset_index()
    size = mean_ci_over_seeds(per_seed, ["timestep"], "action_size", n_resamples, confidence, rng)
    ret = ret.rename(columns={"mean": "return_mean", "lo": "return_lo", "hi": "return_hi"})
    size = size.rename(columns={"mean": "action_size_mean", "lo": "action_size_lo", "hi": "action_size_hi"})
    merged = ret.drop(columns="n_seeds").merge(size, on="timestep", how="outer", validate="one_to_one")
    return merged.sort_values("timestep", ignore_index=True)
