"""The replication's estimators at few seeds (n = 3-5 per arm), valid where a percentile bootstrap is not.

At 3-5 seeds a percentile bootstrap has few distinct resamples (an IQM over 5 seeds: 35 atoms) and under-covers,
and a bootstrap CI of P(improvement) collapses to [1, 1] on a clean sweep. Here: the Hodges-Lehmann shift with
its exact Mann-Whitney interval, a studentized bootstrap of the mean difference, what an IQM is at that n, and the
study's verdict of a difference against an equivalence margin fixed before the numbers are seen. Their companions
are :mod:`growlib.stats`'s: the rank test (:func:`growlib.stats.rank_test_p` with ``exact=True``), the mean with
Student's t interval (:func:`growlib.stats.mean_t_ci`) and P(improvement) as a point value
(:func:`growlib.stats.share_of_pairs`).
"""

from __future__ import annotations

import functools
import itertools
from typing import NamedTuple

import numpy as np
import numpy.typing as npt
import scipy.stats

from growlib.stats import Estimate, check_confidence, sample_var
from growlib.verdicts import ALPHA, ONE_SEED

MORE_SEEDS = 2
"""How many more seeds per arm a finding must survive (:func:`kept_with_more_seeds`)."""

KEPT_SHARE = 0.95
"""The share of the draws of :data:`MORE_SEEDS` more seeds per arm that must keep a verdict for it to be a finding
(:func:`is_finding`): a verdict that would change with two more seeds is not one."""

DRAWS = 2000
"""How many draws of :data:`MORE_SEEDS` more seeds per arm :func:`kept_with_more_seeds` makes (Monte Carlo: a
share of 0.95 has a binomial sd of 0.005 at this many)."""

KEPT_COLUMN = f"kept_with_{MORE_SEEDS}_more_seeds"
"""The contrast tables' column of :func:`kept_with_more_seeds` (named by :data:`MORE_SEEDS`)."""


def iqm_description(n: int) -> str:
    """What :func:`growlib.stats.iqm` is of `n` values, in words: ``mean of all 3`` (n < 4), ``mean of the middle 3
    of 5``."""
    if n < 1:
        raise ValueError(f"iqm_description needs n >= 1, got {n}")
    kept = n - 2 * (n // 4)
    return f"mean of all {n}" if kept == n else f"mean of the middle {kept} of {n}"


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
    alpha = 1.0 - check_confidence(confidence)
    diffs = np.sort((xa[:, None] - ya[None, :]).ravel())  # (nx * ny,)
    counts = u_null_counts(xa.size, ya.size)
    cdf = np.cumsum(counts) / counts.sum()  # P(U <= u), u = 0 .. N
    k = int(np.sum(cdf <= alpha / 2 + 1e-12))  # cdf[0 .. k-1] <= a/2 (the tolerance absorbs float rounding)
    point = float(np.median(diffs))
    if k == 0:
        return ShiftEstimate(point, -np.inf, np.inf, 1.0)
    return ShiftEstimate(point, float(diffs[k - 1]), float(diffs[diffs.size - k]), float(1.0 - 2.0 * cdf[k - 1]))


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
    alpha = 1.0 - check_confidence(confidence)

    def diff_se(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        d = a.mean(axis=-1) - b.mean(axis=-1)
        return d, np.sqrt(sample_var(a) / a.shape[-1] + sample_var(b) / b.shape[-1])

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


def verdict_kind(rank_p: float, shift: ShiftEstimate, margin: float) -> str:
    """The kind of :func:`difference_verdict` (seeds >= 2): ``x`` (x better), ``y``, ``equivalent`` or
    ``inconclusive``."""
    if rank_p < ALPHA:
        return "x" if shift.point > 0 else "y"
    return "equivalent" if -margin < shift.lo and shift.hi < margin else "inconclusive"


def difference_verdict(rank_p: float, shift: ShiftEstimate, seeds: int, margin: float, better: str,
                       worse: str) -> str:
    """The study's rule for x against y at few seeds, with an equivalence margin fixed before the numbers:

    - `better` / `worse` when the exact rank test gives ``rank_p`` < :data:`growlib.verdicts.ALPHA` (the exact
      Hodges-Lehmann interval at 95% then excludes 0), by the sign of the shift;
    - ``equivalent within +-margin`` when that interval lies inside ``(-margin, +margin)`` (two one-sided tests,
      each at 2.5%);
    - otherwise ``inconclusive``, with why (at 3 vs 3 the test cannot reach p < 0.05 and the interval is
      unbounded, however large the effect).

    `seeds` is the fewer seeds of the two; one seed is not judged (:data:`growlib.verdicts.ONE_SEED`).
    """
    if seeds < 2:
        return ONE_SEED
    kind = verdict_kind(rank_p, shift, margin)
    if kind in ("x", "y"):
        return better if kind == "x" else worse
    if kind == "equivalent":
        return f"equivalent within +-{margin:g}"
    return (f"inconclusive: neither a difference (rank test p = {rank_p:.2f}) nor equivalence within +-{margin:g} "
            f"(exact interval [{shift.lo:.4g}, {shift.hi:.4g}])")


@functools.lru_cache(maxsize=32)
def _splits(n: int, k: int) -> np.ndarray:
    """Every k-subset of ``range(n)``, one per row: (C(n, k), k)."""
    return np.array(list(itertools.combinations(range(n), k)), dtype=np.intp).reshape(-1, k)


def permutation_rank_p(x: npt.ArrayLike, y: npt.ArrayLike) -> float:
    """The two-sided p of the Mann-Whitney test of `x` against `y` over its exact permutation distribution: the
    rank sum of x (mid-ranks for ties) over every one of the ``C(nx + ny, nx)`` equally likely splits of the
    pooled values, ``p = min(1, 2 min(P(S >= s), P(S <= s)))``. Without ties this is the exact Mann-Whitney test;
    with ties the permutation test that accounts for them: the value of ``growlib.stats.rank_test_p(x, y,
    exact=True)`` (scipy's) in a few microseconds a split, which :func:`kept_with_more_seeds` needs hundreds of
    times. 1.0 with fewer than 2 values a side."""
    xa, ya = np.asarray(x, float).ravel(), np.asarray(y, float).ravel()
    if xa.size < 2 or ya.size < 2:
        return 1.0
    ranks = scipy.stats.rankdata(np.concatenate([xa, ya]))
    sums = ranks[_splits(ranks.size, xa.size)].sum(axis=1)
    s, tol = ranks[:xa.size].sum(), 1e-9  # mid-ranks are halves: the sums compare exactly up to rounding
    return float(min(1.0, 2.0 * min(np.mean(sums >= s - tol), np.mean(sums <= s + tol))))


def predictive_draws(x: npt.ArrayLike, shape: tuple[int, ...], rng: np.random.Generator) -> np.ndarray:
    """Values of `shape` drawn from the Student-t predictive distribution of a next value of the sample `x` (n >=
    2): ``mean + sd * sqrt(1 + 1/n) * T``, T ~ t(n - 1), the distribution of the next draw from a normal population
    of unknown mean and variance given `x` (the one behind the t prediction interval); heavy-tailed at n = 3."""
    xa = np.asarray(x, float).ravel()
    if xa.size < 2:
        raise ValueError(f"predictive_draws needs 2 values, got {xa.size}")
    scale, t = float(np.sqrt(sample_var(xa))) * np.sqrt(1.0 + 1.0 / xa.size), rng.standard_t(xa.size - 1, size=shape)
    # a constant sample predicts its own value, tied with it (its float mean may be 1 ulp off); `rng` moves the same
    return np.full(shape, xa[0]) if scale == 0.0 else xa.mean() + scale * t


def kept_with_more_seeds(x: npt.ArrayLike, y: npt.ArrayLike, margin: float, rng: np.random.Generator,
                         more: int = MORE_SEEDS, n_draws: int = DRAWS, now: str | None = None) -> float:
    """The probability that the verdict on `x` against `y` (its kind, :func:`verdict_kind`) stays the same when
    each arm gains `more` seeds, each drawn from that arm's Student-t predictive distribution
    (:func:`predictive_draws`): the share of `n_draws` such draws (from `rng`) whose verdict, computed as the
    verdict itself is (:func:`permutation_rank_p`, :func:`hodges_lehmann`), is of the same kind. `now`: the
    observed verdict's kind where the caller has it (else computed here).

    What "a verdict that would change with two more seeds is not a finding" asks of the observed seeds. Drawing
    the new seeds from the observed values themselves could never break a clean sweep (a 3 vs 5 sweep at p = 0.036
    would be kept always); the worst case (two seeds beyond the other arm's best) undoes every verdict at 5 vs 5.
    NaN with fewer than 2 seeds a side."""
    xa, ya = np.asarray(x, float).ravel(), np.asarray(y, float).ravel()
    if min(xa.size, ya.size) < 2:
        return np.nan

    def kind(a: np.ndarray, b: np.ndarray) -> str:
        return verdict_kind(permutation_rank_p(a, b), hodges_lehmann(a, b), margin)

    now = kind(xa, ya) if now is None else now
    new_x, new_y = predictive_draws(xa, (n_draws, more), rng), predictive_draws(ya, (n_draws, more), rng)
    return float(np.mean([kind(np.concatenate([xa, nx]), np.concatenate([ya, ny])) == now
                          for nx, ny in zip(new_x, new_y, strict=True)]))


def is_finding(verdict_kind_now: str, kept: float) -> bool:
    """Whether a verdict is a finding: a difference or an equivalence (not ``inconclusive``) that
    :func:`kept_with_more_seeds` keeps in at least :data:`KEPT_SHARE` of the draws."""
    return verdict_kind_now != "inconclusive" and bool(kept >= KEPT_SHARE)
