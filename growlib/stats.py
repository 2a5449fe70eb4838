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
  statistic over resamples, ``a = 1 - confidence`` (rliable's default method), except where few
  seeds make them invalid (issue 29: at 3-5 seeds a percentile bootstrap under-covers): there the
  mean with Student's t interval (:func:`mean_t_ci`), the Hodges-Lehmann shift with its exact
  Mann-Whitney interval (:func:`hodges_lehmann`), the exact rank test (:func:`exact_rank_test_p`), a
  studentized bootstrap of a difference of means (:func:`studentized_difference_ci`), P(improvement)
  as a point value (:func:`share_of_pairs`) and verdicts against an equivalence margin
  (:func:`difference_verdict`, :func:`margin_judgement`).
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


# --------------------------------------------------------------------------------- few seeds (n = 3-5 per arm)
# At 3-5 seeds a percentile bootstrap has few distinct resamples (an IQM over 5 seeds: 35 atoms) and
# under-covers, and a bootstrap CI of P(improvement) collapses to [1, 1] on a clean sweep. What follows is
# valid at that n: the mean with Student's t interval, the Hodges-Lehmann shift with its exact Mann-Whitney
# interval, the exact rank test, a studentized bootstrap of the mean difference, and verdicts against an
# equivalence margin fixed before the numbers are seen.

ALPHA = 0.05
"""The study's significance level: a difference is claimed when the exact two-sided rank test gives p < ALPHA."""


def iqm_description(n: int) -> str:
    """What :func:`iqm` is of `n` values, in words: ``mean of all 3`` (n < 4), ``mean of the middle 3 of 5``."""
    if n < 1:
        raise ValueError(f"iqm_description needs n >= 1, got {n}")
    kept = n - 2 * (n // 4)
    return f"mean of all {n}" if kept == n else f"mean of the middle {kept} of {n}"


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
    half = float(scipy.stats.t.ppf(0.5 + _check_confidence(confidence) / 2, xa.size - 1) * xa.std(ddof=1)
                 / np.sqrt(xa.size))
    return Estimate(mean, mean - half, mean + half)


def u_null_counts(nx: int, ny: int) -> np.ndarray:
    """How many of the ``C(nx + ny, nx)`` equally likely rank orders give the Mann-Whitney statistic U = u (the
    pairs (x_i, y_j) with x_i > y_j), for u = 0 .. nx * ny: its exact null distribution without ties.

    Recurrence on the largest value: it is an x (which then beats all ``ny`` ys) or a y, so
    ``f(m, n, u) = f(m - 1, n, u - n) + f(m, n - 1, u)``, with ``f(0, n, u) = f(m, 0, u) = [u == 0]``.
    """
    if nx < 0 or ny < 0:
        raise ValueError(f"u_null_counts needs sizes >= 0, got {nx}, {ny}")
    table: dict[tuple[int, int], np.ndarray] = {}
    for m in range(nx + 1):
        for n in range(ny + 1):
            if m == 0 or n == 0:
                table[m, n] = np.ones(1, dtype=np.int64)
                continue
            f = np.zeros(m * n + 1, dtype=np.int64)
            f[n:n + (m - 1) * n + 1] += table[m - 1, n]
            f[:(n - 1) * m + 1] += table[m, n - 1]
            table[m, n] = f
    return table[nx, ny]


class ShiftEstimate(NamedTuple):
    """The Hodges-Lehmann shift of x over y with its exact Mann-Whitney interval (unpacks as ``point, lo, hi,
    coverage``)."""

    point: float
    """The median of the ``nx * ny`` pairwise differences x_i - y_j."""
    lo: float
    """Lower end: the k-th smallest difference (-inf where no finite interval reaches the confidence asked)."""
    hi: float
    """Upper end: the k-th largest difference (+inf likewise)."""
    coverage: float
    """The interval's exact coverage, ``1 - 2 P(U <= k - 1)`` (>= the confidence asked; U takes few values, so
    it is rarely equal: 5 vs 5 at 95% gives 96.8%)."""


def hodges_lehmann(x: npt.ArrayLike, y: npt.ArrayLike, confidence: float = 0.95) -> ShiftEstimate:
    """The Hodges-Lehmann estimate of the shift of `x` over `y` with its exact distribution-free interval.

    The point is the median of all pairwise differences ``x_i - y_j``; the interval ``[D_(k), D_(N + 1 - k)]``
    of the sorted differences (N = nx * ny), with k the largest integer such that ``P(U <= k - 1) <= a / 2`` under
    the exact null distribution of the Mann-Whitney U (:func:`u_null_counts`; Lehmann, *Nonparametrics*, 1975,
    Sec 2.6): the set of shifts that the exact two-sided rank test at level a does not reject. It assumes that
    the two samples differ by a shift (not that they are normal) and no ties. Where even ``[min, max]`` of the
    differences has coverage below `confidence` (3 vs 3 reaches 90% at most: ``1 - 2 / 20``), no finite interval
    exists at that confidence and ``(-inf, inf)`` is returned with coverage 1.
    """
    xa, ya = np.asarray(x, float).ravel(), np.asarray(y, float).ravel()
    if xa.size == 0 or ya.size == 0:
        raise ValueError("hodges_lehmann needs two non-empty samples")
    alpha = 1.0 - _check_confidence(confidence)
    diffs = np.sort((xa[:, None] - ya[None, :]).ravel())  # (nx * ny,)
    counts = u_null_counts(xa.size, ya.size)
    cdf = np.cumsum(counts) / counts.sum()  # P(U <= u), u = 0 .. N
    k = int(np.sum(cdf <= alpha / 2 + 1e-12))  # cdf[0 .. k-1] <= a/2 (the tolerance absorbs float rounding)
    point = float(np.median(diffs))
    if k == 0:
        return ShiftEstimate(point, -np.inf, np.inf, 1.0)
    return ShiftEstimate(point, float(diffs[k - 1]), float(diffs[diffs.size - k]), float(1.0 - 2.0 * cdf[k - 1]))


def exact_rank_test_p(x: npt.ArrayLike, y: npt.ArrayLike) -> float:
    """Two-sided Mann-Whitney p-value from the exact distribution of U (``scipy.stats.mannwhitneyu``,
    ``method="exact"``); with ties, the exact permutation distribution over all ``C(nx + ny, nx)`` splits
    (``scipy.stats.PermutationMethod(n_resamples=inf)``, which accounts for them). One run on either side: 1.0.

    The smallest p it can give is ``2 / C(nx + ny, nx)``: 0.10 at 3 vs 3, 0.036 at 3 vs 5, 0.0079 at 5 vs 5.
    """
    xa, ya = np.asarray(x, float).ravel(), np.asarray(y, float).ravel()
    if len(xa) < 2 or len(ya) < 2:
        return 1.0
    tied = np.unique(np.concatenate([xa, ya])).size < xa.size + ya.size
    method: Any = scipy.stats.PermutationMethod(n_resamples=np.inf) if tied else "exact"
    return float(scipy.stats.mannwhitneyu(xa, ya, alternative="two-sided", method=method).pvalue)


def share_of_pairs(x: npt.ArrayLike, y: npt.ArrayLike) -> float:
    """P(improvement) as a point value: the share of the ``nx * ny`` (x_i, y_j) seed pairs with x_i > y_j, ties
    counted half (Mann-Whitney U / (nx * ny); :func:`probability_of_improvement`'s point). No interval: at 3-5
    seeds a bootstrap interval of it is degenerate ([1, 1] after a clean sweep); the exact rank test is its
    companion."""
    return float(_poi(_as_runs_by_tasks(x, "x"), _as_runs_by_tasks(y, "y")).mean())


def studentized_difference_ci(x: npt.ArrayLike, y: npt.ArrayLike, n_resamples: int = 2000,
                              confidence: float = 0.95, *, rng: np.random.Generator) -> Estimate:
    """``mean(x) - mean(y)`` with a studentized (bootstrap-t) interval, resampling `x` and `y` independently.

    Each replicate gives ``t* = (d* - d) / se*`` with the Welch standard error ``se = sqrt(s_x^2 / n_x + s_y^2 /
    n_y)``; the interval is ``[d - q(1 - a/2) se, d - q(a/2) se]`` for the quantiles q of t* (Efron & Tibshirani,
    1993, Ch. 12), second-order accurate where the percentile interval is first-order. A replicate whose se* is 0
    (every resampled value equal within both samples) has t* = 0 if d* = d, else +-inf: the interval is unbounded
    on a side where more than a/2 of the replicates are. Needs 2 values per side; a sample with se = 0 gives a
    zero-width interval.
    """
    xa, ya = np.asarray(x, float).ravel(), np.asarray(y, float).ravel()
    if xa.size < 2 or ya.size < 2:
        raise ValueError(f"studentized_difference_ci needs 2 values per side, got {xa.size} and {ya.size}")
    alpha = 1.0 - _check_confidence(confidence)

    def diff_se(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        d = a.mean(axis=-1) - b.mean(axis=-1)
        return d, np.sqrt(a.var(axis=-1, ddof=1) / a.shape[-1] + b.var(axis=-1, ddof=1) / b.shape[-1])

    d, se = (float(v[0]) for v in diff_se(xa[None], ya[None]))
    if se == 0.0:
        return Estimate(d, d, d)
    ds, ses = diff_se(xa[rng.integers(0, xa.size, (n_resamples, xa.size))],
                      ya[rng.integers(0, ya.size, (n_resamples, ya.size))])
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(ses > 0, (ds - d) / ses, np.where(ds == d, 0.0, np.sign(ds - d) * np.inf))
    # order statistics, not interpolated: t* may be +-inf, and inf - inf would make a NaN bound
    q_lo, q_hi = np.quantile(t, [alpha / 2.0, 1.0 - alpha / 2.0], method="inverted_cdf")
    return Estimate(d, float(d - q_hi * se), float(d - q_lo * se))


def relative_change(x_mean: float, y_mean: float, floor: float) -> float:
    """``100 * (x_mean - y_mean) / |y_mean|`` in %, or NaN where that ratio means nothing: the denominator is
    within `floor` of 0 (a cost of ~1e-16 turns any difference into millions of %) or the two have other signs (a
    cost going from +0.3 to -0.8 is no percentage of either). Report the absolute difference there."""
    if not abs(y_mean) > floor or np.sign(x_mean) * np.sign(y_mean) < 0:
        return np.nan
    return 100.0 * (x_mean - y_mean) / abs(y_mean)


def no_ratio_reason(x_mean: float, y_mean: float, floor: float) -> str:
    """Why :func:`relative_change` gives no ratio for these means ("" where it gives one)."""
    if not abs(y_mean) > floor:
        return f"no ratio: the denominator {y_mean:.3g} is within the margin {floor:g} of 0"
    if np.sign(x_mean) * np.sign(y_mean) < 0:
        return f"no ratio: {x_mean:.3g} and {y_mean:.3g} have other signs"
    return ""


def difference_verdict(rank_p: float, shift: ShiftEstimate, seeds: int, margin: float, better: str,
                       worse: str) -> str:
    """The study's rule for x against y at few seeds, with an equivalence margin fixed before the numbers:

    - `better` / `worse` when the exact rank test gives ``rank_p`` < :data:`ALPHA` (the exact Hodges-Lehmann
      interval at 95% then excludes 0), by the sign of the shift;
    - ``equivalent within +-margin`` when that interval lies inside ``(-margin, +margin)`` (two one-sided tests,
      each at 2.5%);
    - otherwise ``inconclusive``, with why (at 3 vs 3 the test cannot reach p < 0.05 and the interval is
      unbounded, however large the effect).

    `seeds` is the fewer seeds of the two; one seed is not judged (:data:`ONE_SEED`).
    """
    if seeds < 2:
        return ONE_SEED
    if rank_p < ALPHA:
        return better if shift.point > 0 else worse
    if -margin < shift.lo and shift.hi < margin:
        return f"equivalent within +-{margin:g}"
    return (f"inconclusive: neither a difference (rank test p = {rank_p:.2f}) nor equivalence within +-{margin:g} "
            f"(exact interval [{shift.lo:.4g}, {shift.hi:.4g}])")


def margin_judgement(change: Estimate, margin: float) -> str:
    """Where a CI of a change lies against an equivalence margin fixed before the numbers: ``no drop beyond
    the margin`` (its lower end above ``-margin``: a drop larger than the margin is ruled out), ``a drop beyond
    the margin`` (its upper end below ``-margin``) or ``inconclusive`` (the CI straddles ``-margin``). A NaN
    interval (one seed) is ``inconclusive``."""
    if change.lo > -margin:
        return "no drop beyond the margin"
    if change.hi < -margin:
        return "a drop beyond the margin"
    return "inconclusive"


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
    Trials that do not count (:func:`growlib.tuning.counts`: crashed, by their ``status`` column where there is
    one, or of non-finite cost) consume interactions but never become the incumbent: the incumbent rule of
    :func:`growlib.tuning.incumbent_index`.
    """
    _require(trials, ["config_id", "budget", "cost", "env_steps"], "incumbent_trajectory")
    if trials.empty:
        return pd.DataFrame({"env_interactions": [], "incumbent_cost": [], "incumbent_config_id": []})
    top = trials["budget"].max() if highest_budget is None else highest_budget
    best, best_id = np.nan, None
    costs, ids = [], []
    for config_id, budget, cost, ok in zip(
        trials["config_id"], trials["budget"], trials["cost"].astype(float), _counting(trials), strict=True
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


def _counting(trials: pd.DataFrame) -> np.ndarray:
    """(n,) bool: which rows of `trials` count as results (:func:`growlib.tuning.counts`, the incumbent rule's)."""
    statuses = trials["status"] if "status" in trials.columns else [None] * len(trials)
    return np.array([counts(s, c) for s, c in zip(statuses, trials["cost"].astype(float), strict=True)], dtype=bool)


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
    _require(trials, ["config_id", "budget", "cost"], "budget_correlation")
    ok = trials[_counting(trials)]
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
