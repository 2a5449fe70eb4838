"""Statistics of the study: IQM, bootstrap CIs, probability of improvement, the rank test, budget rank
correlations, dormancy and the change across growth. The rules that turn them into a finding (the significance
level, the verdict, the judgement against an equivalence margin) are :mod:`growlib.verdicts`'s.

Every function takes arrays or a tidy :class:`pandas.DataFrame` (one row per observation, the columns named
in its docstring); none reads a database. Every random draw comes from an explicit
:class:`numpy.random.Generator`; with the same generator state the results are bit-identical. The tidy tables
behind the figures (training curves, incumbent trajectories) are :mod:`growlib.curves`'s, the estimators of
the replication at 3-5 seeds (Hodges-Lehmann shift, studentized bootstrap, its verdict) :mod:`growlib.fewseeds`'s.

Conventions:

- IQM is the 25% trimmed mean of ``scipy.stats.trim_mean(x, 0.25)`` (what rliable's
  ``aggregate_iqm`` computes): sort, drop ``floor(0.25 * n)`` values at each end, average the rest.
  There is no fractional weighting of partially kept values, so for ``n`` not divisible by 4 a
  little more than half is kept (n=10 keeps 6, n=5 keeps 3, n<4 keeps all). Ties do not matter:
  the values are sorted, and which of several equal values is dropped does not change the mean.
- Confidence intervals are percentile bootstrap intervals ``[q(a/2), q(1 - a/2)]`` of the
  statistic over resamples, ``a = 1 - confidence`` (rliable's default method), except where few
  seeds make them invalid (issue 29: at 3-5 seeds a percentile bootstrap under-covers): there the
  mean with Student's t interval (:func:`mean_t_ci`), the rank test with its exact distribution
  (:func:`rank_test_p` with ``exact=True``), P(improvement) as a point value (:func:`share_of_pairs`), a
  judgement against an equivalence margin (:func:`growlib.verdicts.margin_judgement`) and :mod:`growlib.fewseeds`.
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

from growlib.tuning import counts

_MAX_RESAMPLE_ELEMENTS = 2_000_000  # resampled values held at once (bounds bootstrap memory)


class Estimate(NamedTuple):
    """A point estimate with its confidence interval (unpacks as ``point, lo, hi``)."""

    point: float
    """The statistic on the original sample."""
    lo: float
    """Lower end of the confidence interval."""
    hi: float
    """Upper end of the confidence interval."""


def require_columns(df: pd.DataFrame, columns: Sequence[str], what: str) -> None:
    """Raise one clear error naming the columns `df` lacks."""
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise ValueError(f"{what} needs columns {list(columns)}; missing {missing} (has {list(df.columns)})")


def check_confidence(confidence: float) -> float:
    """`confidence` itself, or one clear error where it is not in (0, 1)."""
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    return confidence


def _percentile_interval(stats: np.ndarray, confidence: float) -> tuple[float, float]:
    """The percentile interval of bootstrap replicates `stats` (shape ``(n_resamples,)``)."""
    alpha = 1.0 - check_confidence(confidence)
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


def rank_test_p(x: npt.ArrayLike, y: npt.ArrayLike, exact: bool = False) -> float:
    """Two-sided Mann-Whitney U p-value of per-run scores `x` against `y` (1-D). One run on either side gives 1.0
    (nothing to test).

    The companion of :func:`probability_of_improvement` for few seeds: a bootstrap over 2 runs per side gives the
    CI [1, 1] whenever one side wins every pair, yet 2 against 2 can never reach p < 0.05. The smallest p it can
    give is ``2 / C(nx + ny, nx)``: 1/3 at 2 vs 2, 0.10 at 3 vs 3, 0.036 at 3 vs 5, 2/252 = 0.0079 at 5 vs 5.

    The two methods differ only where there are ties or 8 runs or more on both sides:

    - ``exact=False`` (the small study's comparison and ablation tables, notebooks 08 and 09, whose 2-seed costs
      tie): scipy's ``method="auto"``, the exact null distribution of U for untied samples with fewer than 8 runs
      on a side, else the normal approximation with tie correction;
    - ``exact=True`` (the replication's verdicts, notebook 10, :data:`growlib.verdicts.ALPHA`): the exact
      distribution of U (``method="exact"``); with ties, the exact permutation distribution over all
      ``C(nx + ny, nx)`` splits (``scipy.stats.PermutationMethod(n_resamples=inf)``, which accounts for them).
    """
    xa, ya = np.asarray(x, float).ravel(), np.asarray(y, float).ravel()
    if len(xa) < 2 or len(ya) < 2:
        return 1.0
    method: Any = "auto"
    if exact:
        tied = np.unique(np.concatenate([xa, ya])).size < xa.size + ya.size
        method = scipy.stats.PermutationMethod(n_resamples=np.inf) if tied else "exact"
    return float(scipy.stats.mannwhitneyu(xa, ya, alternative="two-sided", method=method).pvalue)


# --------------------------------------------------------------------------------- few seeds (n = 3-5 per arm)
# At 3-5 seeds a percentile bootstrap has few distinct resamples (an IQM over 5 seeds: 35 atoms) and
# under-covers: the mean with Student's t interval below, and :mod:`growlib.fewseeds`'s Hodges-Lehmann shift,
# studentized bootstrap and verdict, are valid at that n.


def sample_var(x: npt.ArrayLike, axis: int = -1) -> np.ndarray:
    """The sample variance (``ddof=1``) along `axis`, exactly 0 where the values are all equal: numpy's float sums
    give three copies of -0.191 a variance of 1.2e-33, whose square root, divided into a difference, made a
    bootstrap-t statistic of 1e16 instead of an infinite one, and a constant sample's predictive draws values 1e-17
    apart (no longer tied with it in a rank test). Elsewhere numpy's own variance, bit for bit (its ``std`` is this
    one's square root)."""
    xa = np.asarray(x, float)
    return np.where(np.ptp(xa, axis=axis) == 0, 0.0, xa.var(axis=axis, ddof=1))


def mean_t_ci(x: npt.ArrayLike, confidence: float = 0.95) -> Estimate:
    """The mean of `x` with Student's t interval, ``mean +- t(1 - a/2, n - 1) * sd / sqrt(n)``.

    Exact for normal data at any n >= 2 (the percentile bootstrap is not: at n = 5 it under-covers). One value:
    the mean with a NaN interval (no spread to estimate); a constant sample: a zero-width interval.
    """
    xa = np.asarray(x, float).ravel()
    if xa.size == 0:
        raise ValueError("mean_t_ci of an empty sample")
    mean = float(xa.mean())
    if xa.size < 2:
        return Estimate(mean, np.nan, np.nan)
    half = float(scipy.stats.t.ppf(0.5 + check_confidence(confidence) / 2, xa.size - 1) * np.sqrt(sample_var(xa))
                 / np.sqrt(xa.size))
    return Estimate(mean, mean - half, mean + half)


def share_wilson_ci(successes: npt.ArrayLike, confidence: float = 0.95) -> Estimate:
    """The share of true values of `successes` (one per independent trial) with its Wilson score interval."""
    xa = np.asarray(successes, bool).ravel()
    if xa.size == 0:
        raise ValueError("share_wilson_ci of an empty sample")
    ci = scipy.stats.binomtest(int(xa.sum()), int(xa.size)).proportion_ci(check_confidence(confidence), "wilson")
    return Estimate(float(xa.mean()), float(ci.low), float(ci.high))


def mcnemar_exact_p(x: npt.ArrayLike, y: npt.ArrayLike) -> float:
    """Two-sided exact McNemar test of paired binary outcomes `x`, `y` (one pair per unit, e.g. per level): the
    binomial test of the discordant pairs (x without y against y without x) at 1/2; 1.0 where none is discordant."""
    xa, ya = np.asarray(x, bool).ravel(), np.asarray(y, bool).ravel()
    if xa.shape != ya.shape:
        raise ValueError(f"mcnemar_exact_p needs paired outcomes, got {xa.size} and {ya.size}")
    only_x, only_y = int((xa & ~ya).sum()), int((ya & ~xa).sum())
    return 1.0 if only_x + only_y == 0 else float(scipy.stats.binomtest(only_x, only_x + only_y).pvalue)


def share_of_pairs(x: npt.ArrayLike, y: npt.ArrayLike) -> float:
    """P(improvement) as a point value: the share of the ``nx * ny`` (x_i, y_j) seed pairs with x_i > y_j, ties
    counted half (Mann-Whitney U / (nx * ny); :func:`probability_of_improvement`'s point). No interval: at 3-5
    seeds a bootstrap interval of it is degenerate ([1, 1] after a clean sweep); the exact rank test is its
    companion."""
    return float(_poi(_as_runs_by_tasks(x, "x"), _as_runs_by_tasks(y, "y")).mean())


def counted(trials: pd.DataFrame) -> np.ndarray:
    """(n,) bool: which rows of `trials` count as results (:func:`growlib.tuning.counts`, the incumbent rule's)."""
    statuses = trials["status"] if "status" in trials.columns else [None] * len(trials)
    return np.array([counts(s, c) for s, c in zip(statuses, trials["cost"].astype(float), strict=True)], dtype=bool)


def _costs_by_budget(trials: pd.DataFrame) -> tuple[pd.DataFrame, list[Any]]:
    """(configs x budgets) mean cost of the trials that count (:func:`counted`), and the sorted budgets."""
    require_columns(trials, ["config_id", "budget", "cost"], "budget_correlation")
    ok = trials[counted(trials)]
    budgets = sorted(trials["budget"].unique())
    return ok.groupby(["config_id", "budget"])["cost"].mean().unstack("budget").reindex(columns=budgets), budgets


def budget_common_counts(trials: pd.DataFrame) -> pd.DataFrame:
    """The n behind each cell of :func:`budget_correlation`: the configurations whose trials count on both budgets
    (on the diagonal: on that budget), a symmetric square int DataFrame indexed and columned by budget."""
    costs, budgets = _costs_by_budget(trials)
    seen = costs.notna().astype(int)
    return (seen.T @ seen).reindex(index=budgets, columns=budgets).rename_axis(index="budget", columns="budget")


def budget_correlation(trials: pd.DataFrame, min_common: int = 3) -> pd.DataFrame:
    """Spearman rank correlation of cost between every pair of budgets (DeepCAVE's definition).

    `trials` has columns ``config_id, budget, cost``. As DeepCAVE's "Budget Correlation" plugin
    does, for budgets (b1, b2) it takes the configs evaluated on both, each config's mean cost on
    each budget (repeated evaluations averaged), and ``scipy.stats.spearmanr`` of the two cost
    vectors. Trials that do not count (:func:`growlib.tuning.counts`: crashed by their ``status`` column where
    there is one, or of non-finite cost; DeepCAVE keeps only successful ones) are dropped. Returns a symmetric
    square DataFrame indexed and columned by budget (sorted); the
    diagonal is 1; an entry is NaN where fewer than `min_common` configs are common or a cost
    vector is constant. Values are not rounded (DeepCAVE rounds to 2 decimals for display).
    """
    costs, budgets = _costs_by_budget(trials)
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
    require_columns(evals, ["run_key", "stage", "timestep", "return"], "growth_change")
    by_time = evals.groupby(["run_key", "stage", "timestep"], sort=True)["return"].mean().reset_index()
    out = {}
    for key, run in by_time.groupby("run_key", sort=True):
        first, last = run.groupby("stage")["return"].first(), run.groupby("stage")["return"].last()
        changes = [first[k] - last[k - 1] for k in first.index if k >= 1 and k - 1 in last.index]
        if changes:
            out[key] = float(np.mean(changes))
    return pd.Series(out, name="growth_change", dtype=float)
