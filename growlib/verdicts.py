"""The study's rules for stating a finding: its significance level, the verdict on a difference between two
approaches, the judgement of a change against an equivalence margin fixed before the numbers, and when a relative
change is a number at all.

The estimates these rules read (the bootstrap CI of P(improvement), the rank test's p, a CI of a change) are
:mod:`growlib.stats`'s; the replication's rule at 3-5 seeds (the exact rank test with the Hodges-Lehmann interval)
is :func:`growlib.fewseeds.difference_verdict`.
"""

from __future__ import annotations

import numpy as np

from growlib.stats import Estimate

ALPHA = 0.05
"""The study's significance level: a difference is claimed when the two-sided rank test gives p < ALPHA."""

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
    if rank_p < ALPHA:
        return side
    return f"{side} on every seed pair, but not significant ({seeds} seeds: rank test p = {rank_p:.2f})"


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
