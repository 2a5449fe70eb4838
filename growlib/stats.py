"""Statistics of the study: IQM, bootstrap CIs, probability of improvement, and the tidy tables
behind every figure (training curves, incumbent trajectories, budget rank correlations).

Every function takes a tidy :class:`pandas.DataFrame` (one row per observation, the columns named
in its docstring) and returns a tidy one; none reads a database. Every random draw comes from an
explicit :class:`numpy.random.Generator`; with the same generator state the results are
bit-identical.

Conventions:

- IQM is the 25% trimmed mean of ``scipy.stats.trim_mean(x, 0.25)`` (what rliable's
  ``aggregate_iqm`` computes): sort, drop ``floor(0.25 * n)`` values at each end, average the rest.
  There is no fractional weighting of partially kept values, so for ``n`` not divisible by 4 a
  little more than half is kept (n=10 keeps 6, n=5 keeps 3, n<4 keeps all). Ties do not matter:
  the values are sorted, and which of several equal values is dropped does not change the mean.
- Confidence intervals are percentile bootstrap intervals ``[q(a/2), q(1 - a/2)]`` of the
  statistic over resamples, ``a = 1 - confidence`` (rliable's default method).
- ``rliable.library`` (its ``StratifiedBootstrap``) cannot be imported with the pinned pandas 3
  (``arch`` 7.2 fails on ``pandas.util._decorators.deprecate_kwarg``), and it draws from a global
  ``RandomState``; the stratified bootstrap is therefore implemented here, with rliable's
  definition (runs resampled with replacement within each task), and rliable's ``metrics`` are
  used for the statistics themselves.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt
import pandas as pd
import scipy.stats
from rliable import metrics as rly_metrics

_MAX_RESAMPLE_ELEMENTS = 2_000_000  # resampled values held at once (bounds bootstrap memory)


class Estimate(NamedTuple):
    """A point estimate with its confidence interval (unpacks as ``point, lo, hi``)."""

    point: float
    """The statistic on the original sample."""
    lo: float
    """Lower end of the confidence interval."""
    hi: float
    """Upper end of the confidence interval."""


def _require(df: pd.DataFrame, columns: Sequence[str], what: str) -> None:
    """Raise one clear error naming the columns `df` lacks."""
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise ValueError(f"{what} needs columns {list(columns)}; missing {missing} (has {list(df.columns)})")


def _check_confidence(confidence: float) -> float:
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    return confidence


def _percentile_interval(stats: np.ndarray, confidence: float) -> tuple[float, float]:
    """The percentile interval of bootstrap replicates `stats` (shape ``(n_resamples,)``)."""
    alpha = 1.0 - _check_confidence(confidence)
    lo, hi = np.quantile(stats, [alpha / 2.0, 1.0 - alpha / 2.0])
    return float(lo), float(hi)


def iqm(x: npt.ArrayLike, axis: int | None = None) -> np.ndarray | float:
    """Interquartile mean: ``scipy.stats.trim_mean(x, 0.25, axis)``; ``axis=None`` pools all values.

    ``floor(n / 4)`` values are cut at each end of the sorted values and the rest averaged (see the
    module docstring for ties and sizes not divisible by 4). ``axis=None`` matches rliable's
    ``aggregate_iqm`` on a (runs x tasks) matrix. NaN is not allowed (it would sort to the top and
    be silently trimmed or kept); an empty input raises.
    """
    arr = np.asarray(x, dtype=float)
    if arr.size == 0:
        raise ValueError("iqm of an empty array")
    if np.isnan(arr).any():
        raise ValueError("iqm input contains NaN")
    out = scipy.stats.trim_mean(arr, proportiontocut=0.25, axis=axis)
    return float(out) if np.ndim(out) == 0 else out


def _apply_statistic(statistic: Callable[..., Any], resamples: np.ndarray) -> np.ndarray:
    """`statistic` over the last axis of `resamples` (shape ``(r, n)``) -> shape ``(r,)``."""
    try:
        out = np.asarray(statistic(resamples, axis=-1), dtype=float)
        if out.shape == resamples.shape[:-1]:
            return out
    except TypeError:  # a statistic without an `axis` keyword: apply it row by row
        pass
    return np.array([float(statistic(row)) for row in resamples])


def bootstrap_ci(
    samples: npt.ArrayLike,
    statistic: Callable[..., Any] = np.mean,
    n_resamples: int = 2000,
    confidence: float = 0.95,
    *,
    rng: np.random.Generator,
) -> Estimate:
    """Percentile bootstrap CI of ``statistic(samples)`` for a 1-D sample.

    Each of `n_resamples` replicates draws ``len(samples)`` values with replacement. `statistic`
    is called as ``statistic(resamples, axis=-1)`` when it takes an ``axis`` keyword (numpy
    reductions, :func:`iqm`), else once per replicate. A constant sample (or a single value) gives
    a zero-width interval.
    """
    x = np.asarray(samples, dtype=float)
    if x.ndim != 1 or x.size == 0:
        raise ValueError(f"bootstrap_ci needs a non-empty 1-D sample, got shape {x.shape}")
    if n_resamples < 1:
        raise ValueError(f"n_resamples must be >= 1, got {n_resamples}")
    n = x.size
    chunk = max(1, _MAX_RESAMPLE_ELEMENTS // n)
    reps = []
    for start in range(0, n_resamples, chunk):
        idx = rng.integers(0, n, size=(min(chunk, n_resamples - start), n))  # (r, n)
        reps.append(_apply_statistic(statistic, x[idx]))
    lo, hi = _percentile_interval(np.concatenate(reps), confidence)
    return Estimate(float(np.asarray(statistic(x), dtype=float)), lo, hi)


def _as_runs_by_tasks(scores: npt.ArrayLike, name: str) -> np.ndarray:
    arr = np.asarray(scores, dtype=float)
    if arr.ndim == 1:
        arr = arr[:, None]  # one task
    if arr.ndim != 2 or arr.shape[0] == 0 or arr.shape[1] == 0:
        raise ValueError(f"{name} must be a non-empty (runs x tasks) matrix, got shape {arr.shape}")
    return arr


def _stratified_resample(scores: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Runs drawn with replacement independently within each task (rliable's StratifiedBootstrap)."""
    n_runs, n_tasks = scores.shape
    idx = rng.integers(0, n_runs, size=(n_runs, n_tasks))
    return scores[idx, np.arange(n_tasks)]


def stratified_bootstrap_ci(
    scores: npt.ArrayLike,
    statistic: Callable[[np.ndarray], float] = rly_metrics.aggregate_iqm,
    n_resamples: int = 2000,
    confidence: float = 0.95,
    *,
    rng: np.random.Generator,
) -> Estimate:
    """Stratified percentile bootstrap CI of an aggregate over a (runs x tasks) score matrix.

    As in rliable (Agarwal et al., 2021): each replicate resamples the runs (rows) with replacement
    independently within every task (column), and `statistic` maps the whole matrix to a number;
    the default is rliable's IQM over all runs and tasks. "Tasks" may be environments or, for a
    single environment, evaluation-episode indices; a 1-D input is one task.
    """
    arr = _as_runs_by_tasks(scores, "scores")
    if n_resamples < 1:
        raise ValueError(f"n_resamples must be >= 1, got {n_resamples}")
    reps = np.array([float(statistic(_stratified_resample(arr, rng))) for _ in range(n_resamples)])
    lo, hi = _percentile_interval(reps, confidence)
    return Estimate(float(statistic(arr)), lo, hi)


def _poi(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """P(X > Y) + P(X = Y) / 2 per task and resample: x ``(..., nx, t)``, y ``(..., ny, t)`` -> ``(..., t)``.

    Equals the Mann-Whitney U statistic of x divided by ``nx * ny`` (rliable's definition).
    """
    diff = x[..., :, None, :] - y[..., None, :, :]  # (..., nx, ny, t)
    return ((diff > 0) + 0.5 * (diff == 0)).mean(axis=(-3, -2))


def probability_of_improvement(
    x: npt.ArrayLike,
    y: npt.ArrayLike,
    n_resamples: int = 2000,
    confidence: float = 0.95,
    *,
    rng: np.random.Generator,
) -> Estimate:
    """P(X > Y) over runs (seeds), ties counted half, averaged over tasks, with a bootstrap CI.

    `x` and `y` are (runs x tasks) score matrices (1-D: one task) where higher is better (returns;
    pass ``-cost`` for costs); the run counts may differ, the task counts must match. The point
    estimate equals ``rliable.metrics.probability_of_improvement`` (Mann-Whitney U / (nx * ny)).
    The CI resamples the runs of `x` and of `y` independently within each task, as rliable does.
    """
    xa, ya = _as_runs_by_tasks(x, "x"), _as_runs_by_tasks(y, "y")
    if xa.shape[1] != ya.shape[1]:
        raise ValueError(f"x and y need the same number of tasks, got {xa.shape[1]} and {ya.shape[1]}")
    point = float(_poi(xa, ya).mean())
    reps = np.array(
        [float(_poi(_stratified_resample(xa, rng), _stratified_resample(ya, rng)).mean()) for _ in range(n_resamples)]
    )
    lo, hi = _percentile_interval(reps, confidence)
    return Estimate(point, lo, hi)


def rank_test_p(x: npt.ArrayLike, y: npt.ArrayLike) -> float:
    """Two-sided Mann-Whitney U p-value of per-run scores `x` against `y` (1-D; exact without ties).

    The companion of :func:`probability_of_improvement` for few seeds: a bootstrap over 2 runs per
    side gives the CI [1, 1] whenever one side wins every pair, yet 2 against 2 can never reach
    p < 0.05 (the exact p of a complete separation is 1/3; 5 against 5 gives 2/252 = 0.0079).
    One run on either side gives 1.0 (nothing to test).
    """
    xa, ya = np.asarray(x, float).ravel(), np.asarray(y, float).ravel()
    if len(xa) < 2 or len(ya) < 2:
        return 1.0
    return float(scipy.stats.mannwhitneyu(xa, ya, alternative="two-sided", method="auto").pvalue)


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
    _require(evals, ["seed", "timestep", "episode", "return"], "training_curve")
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
    Non-finite costs (crashed trials) consume interactions but never become the incumbent.
    """
    _require(trials, ["config_id", "budget", "cost", "env_steps"], "incumbent_trajectory")
    if trials.empty:
        return pd.DataFrame({"env_interactions": [], "incumbent_cost": [], "incumbent_config_id": []})
    top = trials["budget"].max() if highest_budget is None else highest_budget
    best, best_id = np.nan, None
    costs, ids = [], []
    for config_id, budget, cost in zip(
        trials["config_id"], trials["budget"], trials["cost"].astype(float), strict=True
    ):
        if budget == top and np.isfinite(cost) and not cost >= best:  # `not >=` is True while best is NaN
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


def budget_correlation(trials: pd.DataFrame, min_common: int = 3) -> pd.DataFrame:
    """Spearman rank correlation of cost between every pair of budgets (DeepCAVE's definition).

    `trials` has columns ``config_id, budget, cost``. As DeepCAVE's "Budget Correlation" plugin
    does, for budgets (b1, b2) it takes the configs evaluated on both, each config's mean cost on
    each budget (repeated evaluations averaged), and ``scipy.stats.spearmanr`` of the two cost
    vectors. Rows with a non-finite cost (crashed trials; DeepCAVE keeps only successful ones) are
    dropped. Returns a symmetric square DataFrame indexed and columned by budget (sorted); the
    diagonal is 1; an entry is NaN where fewer than `min_common` configs are common or a cost
    vector is constant. Values are not rounded (DeepCAVE rounds to 2 decimals for display).
    """
    _require(trials, ["config_id", "budget", "cost"], "budget_correlation")
    ok = trials[np.isfinite(trials["cost"].astype(float))]
    costs = ok.groupby(["config_id", "budget"])["cost"].mean().unstack("budget")  # (configs, budgets)
    budgets = sorted(trials["budget"].unique())
    costs = costs.reindex(columns=budgets)
    out = pd.DataFrame(
        np.eye(len(budgets)), index=pd.Index(budgets, name="budget"), columns=pd.Index(budgets, name="budget")
    )
    for i, b1 in enumerate(budgets):
        for b2 in budgets[i + 1 :]:
            both = costs[[b1, b2]].dropna()
            rho = np.nan
            if len(both) >= min_common:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", scipy.stats.ConstantInputWarning)
                    rho = float(scipy.stats.spearmanr(both[b1], both[b2]).statistic)
            out.loc[b1, b2] = out.loc[b2, b1] = rho
    return out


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
    _require(episodes, ["approach", "seed", "timestep", "episode", "status"], "share_by_status")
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
    _require(evals, ["seed", "timestep", "episode", "return", "action_size"], "action_size_vs_return")
    ret = training_curve(evals, n_resamples, confidence, rng=rng)
    per_seed = evals.groupby(["seed", "timestep"], sort=True)["action_size"].mean().reset_index()
    size = mean_ci_over_seeds(per_seed, ["timestep"], "action_size", n_resamples, confidence, rng)
    ret = ret.rename(columns={"mean": "return_mean", "lo": "return_lo", "hi": "return_hi"})
    size = size.rename(columns={"mean": "action_size_mean", "lo": "action_size_lo", "hi": "action_size_hi"})
    merged = ret.drop(columns="n_seeds").merge(size, on="timestep", how="outer", validate="one_to_one")
    return merged.sort_values("timestep", ignore_index=True)


def dormant_fraction(activations: npt.ArrayLike, tau: float) -> float:
    """Share of tau-dormant units of one layer (Sokar et al., 2023).

    `activations` is (N samples, H units) of the layer's outputs. Unit i's score is
    ``mean_x |h_i(x)| / mean_k mean_x |h_k(x)|`` (its mean activation normalised by the layer's
    mean); the unit is dormant when its score is <= `tau`. A layer whose units are all zero is
    entirely dormant.
    """
    a = np.abs(np.asarray(activations, dtype=np.float64))
    if a.ndim != 2 or a.shape[0] == 0 or a.shape[1] == 0:
        raise ValueError(f"activations must be (samples, units) with both > 0, got shape {a.shape}")
    per_unit = a.mean(axis=0)
    layer_mean = per_unit.mean()
    if layer_mean == 0:
        return 1.0
    return float(np.mean(per_unit / layer_mean <= tau))


ONE_SEED = "1 seed: no CI"
"""What every judged row says in place of a judgement when it rests on one seed, whose CI is the seed itself."""


def verdict(p_lo: float, p_hi: float, rank_p: float, seeds: int, better: str, worse: str) -> str:
    """THE rule by which the study claims a difference between two approaches: only when the bootstrap CI
    [`p_lo`, `p_hi`] of P(improvement) excludes 0.5 and the rank test across seeds agrees (`rank_p` < 0.05);
    with 2 seeds the bootstrap CI collapses to [1, 1] on a clean sweep, which the exact test (p = 1/3) does not
    support. Returns `better`, `worse`, or why neither is claimed (`seeds`: the fewer seeds of the two)."""
    if seeds < 2:
        return ONE_SEED
    if p_lo <= 0.5 <= p_hi:
        return "no clear difference (the 95% CI of P(improvement) contains 0.5)"
    side = better if p_lo > 0.5 else worse
    if rank_p < 0.05:
        return side
    return f"{side} on every seed pair, but not significant ({seeds} seeds: rank test p = {rank_p:.2f})"


def _two_sample_ci(x: npt.ArrayLike, y: npt.ArrayLike, f: Callable[[np.ndarray, np.ndarray], np.ndarray],
                   n_resamples: int, confidence: float, rng: np.random.Generator, what: str) -> Estimate:
    """``f(x, y)`` (row-wise over a leading resample axis) with a percentile bootstrap CI resampling `x` and `y`
    independently."""
    xa, ya = np.asarray(x, float).ravel(), np.asarray(y, float).ravel()
    if xa.size == 0 or ya.size == 0:
        raise ValueError(f"{what} needs two non-empty samples")
    xs = xa[rng.integers(0, xa.size, (n_resamples, xa.size))]
    ys = ya[rng.integers(0, ya.size, (n_resamples, ya.size))]
    lo, hi = _percentile_interval(f(xs, ys), confidence)
    return Estimate(float(f(xa[None], ya[None])[0]), lo, hi)


def improvement_ci(x: npt.ArrayLike, y: npt.ArrayLike, statistic: Callable[..., Any] = iqm, n_resamples: int = 2000,
                   confidence: float = 0.95, *, rng: np.random.Generator) -> Estimate:
    """The relative improvement of `x` over `y` in %, ``100 * (s(x) - s(y)) / |s(y)|`` for the statistic `s`
    of each sample (higher is better), with a percentile bootstrap CI resampling `x` and `y` independently."""

    def rel(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        sa, sb = np.asarray(statistic(a, axis=-1), float), np.asarray(statistic(b, axis=-1), float)
        return 100.0 * (sa - sb) / np.abs(sb)

    return _two_sample_ci(x, y, rel, n_resamples, confidence, rng, "improvement_ci")


def difference_ci(x: npt.ArrayLike, y: npt.ArrayLike, n_resamples: int = 2000, confidence: float = 0.95, *,
                  rng: np.random.Generator) -> Estimate:
    """``mean(x) - mean(y)`` with a percentile bootstrap CI resampling `x` and `y` independently (e.g. the
    per-seed costs of two approaches)."""
    return _two_sample_ci(x, y, lambda a, b: a.mean(axis=-1) - b.mean(axis=-1), n_resamples, confidence, rng,
                          "difference_ci")


def growth_change(evals: pd.DataFrame) -> pd.Series:
    """Per run (``run_key``): the mean over its growths of the change in evaluation return across growth, i.e.
    the mean return of the first evaluation of stage k minus that of the last evaluation of stage k - 1, for
    every k >= 1 the run has both of (a periodic evaluation stream: one timestep, many episodes). Runs that
    never grew are left out."""
    _require(evals, ["run_key", "stage", "timestep", "return"], "growth_change")
    by_time = evals.groupby(["run_key", "stage", "timestep"], sort=True)["return"].mean().reset_index()
    out = {}
    for key, run in by_time.groupby("run_key", sort=True):
        first, last = run.groupby("stage")["return"].first(), run.groupby("stage")["return"].last()
        changes = [first[k] - last[k - 1] for k in first.index if k >= 1 and k - 1 in last.index]
        if changes:
            out[key] = float(np.mean(changes))
    return pd.Series(out, name="growth_change", dtype=float)
