"""The comparison with the thesis's headline results: one row per claim, this study's estimate beside it.

The thesis's headline numbers and claims, and the equivalence margins they are judged by, are
:mod:`growlib.thesis`'s (:data:`growlib.thesis.THESIS_REFERENCE`): REFERENCE values to compare against in
:func:`comparison`, never results of this study.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import NamedTuple

import numpy as np
import pandas as pd

from growlib import results, stats, verdicts
from growlib.experiments import EXPERIMENTS, experiments
from growlib.report import ARTIFACTS, CUR, DEEPER_ANT, DR
from growlib.study import Study
from growlib.thesis import (
    CORRELATION_TABLES,
    CURRICULUM_BEST,
    EQUIVALENCE_MARGINS,
    GROWN_DOES_NOT_WIN,
    GROWTH_CLAIMS,
    MAX_GAIN_SOURCE,
    THESIS_REFERENCE,
    WIDER_DOES_NOT_WIN,
)

_COLUMNS = ("headline", "quantity", "thesis", "this_study", "ci_lo", "ci_hi", "n_seeds", "agrees", "criterion",
            "p_improvement", "rank_test_p", "verdict", "unit", "thesis_ids", "scale")
"""Columns of :func:`comparison`."""

UNITS: dict[str, str] = {
    "cost": "cost (-return)",
    "cost_difference": "cost difference (-return; < 0 favours the first)",
    "fraction": "fraction of |cost_s|",
    "spearman": "Spearman rho",
    "spearman_difference": "Spearman rho difference",
    "return_difference": "return difference (after - before; > 0: better after)",
}
"""The unit of ``this_study``, ``ci_lo`` and ``ci_hi`` of each kind of :func:`comparison` row (its ``unit`` column):
costs are -return (lower is better), the return across growth is in return (higher is better), the largest gain
a fraction (the companion paper's is in percent: :func:`format_value` writes fractions as percent)."""

AGREEMENT: tuple[str, ...] = ("yes", "no", "inconclusive")
"""The three values of :func:`agreement`."""


class _Row(NamedTuple):
    """One row of :func:`comparison` without its ``n_seeds`` and ``scale`` (the same in every row)."""

    headline: str
    """The thesis's claim."""
    quantity: str
    """What is compared."""
    thesis: str
    """The thesis's value, as text."""
    this_study: float
    """This study's point estimate."""
    ci_lo: float
    """Lower end of its 95% CI (NaN where not applicable)."""
    ci_hi: float
    """Upper end of its 95% CI."""
    agrees: str
    """``yes`` / ``no`` / ``sign only`` / ``n/a``, possibly qualified."""
    criterion: str
    """How agreement is judged."""
    p_improvement: float = np.nan
    """Grown against static: P(grown better) across seeds (NaN for other rows)."""
    rank_test_p: float = np.nan
    """Grown against static: the rank test's p across seeds (NaN for other rows)."""
    verdict: str = ""
    """Grown against static: what the study claims by :func:`growlib.verdicts.verdict` (empty for other rows)."""
    unit: str = ""
    """The unit of the estimate and its CI (a value of :data:`UNITS`)."""
    thesis_ids: str = ""
    """The thesis figures and tables that show the claim (``; ``-separated, e.g. ``Fig 5.16; Fig 5.14``)."""


def _shown_in(kind: str, exp: str, approach: str | None = None) -> list[str]:
    """The thesis ids of the :data:`~growlib.report.ARTIFACTS` of `kind` that draw `exp` (with focal `approach`,
    if given), a part letter appended (``Tab A.1a``)."""
    return [i + a.part for a in ARTIFACTS if a.kind == kind and exp in a.experiments
            and (approach is None or a.approaches[0] == approach) for i in a.ids]


def _tagged(rows: Iterable[_Row], unit: str, ids: Iterable[str]) -> list[_Row]:
    """`rows` with their ``unit`` (a key of :data:`UNITS`) and ``thesis_ids`` set."""
    joined = "; ".join(dict.fromkeys(ids))
    return [r._replace(unit=UNITS[unit], thesis_ids=joined) for r in rows]


def _not_judged(headline: str, quantity: str, thesis: str, why: str) -> _Row:
    """A row that cannot be judged (``n/a``), e.g. for want of trials."""
    return _Row(headline, quantity, thesis, np.nan, np.nan, np.nan, "n/a", why)


class _Estimates:
    """The incumbents' costs (:func:`growlib.results.seed_cost_estimate`) by (experiment, approach), each
    bootstrapped once, in the order first asked for (they draw from one rng)."""

    def __init__(self, study: Study, rng: np.random.Generator) -> None:
        """Estimates of `study`, bootstrapped with `rng`."""
        self.study, self.rng = study, rng
        self.done: dict[tuple[str, str], stats.Estimate] = {}

    def __call__(self, exp: str, approach: str) -> stats.Estimate | None:
        """The estimate of `approach` of `exp`; None (asked again next time) while it has no trials."""
        if (exp, approach) not in self.done:
            try:
                self.done[(exp, approach)] = results.seed_cost_estimate(self.study, exp, approach, rng=self.rng)
            except LookupError:
                return None
        return self.done[(exp, approach)]

    def costs(self, exp: str, approach: str) -> np.ndarray:
        """The incumbent's per-seed costs (call after ``self(exp, approach)`` returned an estimate)."""
        return np.asarray(results.incumbent_trial(self.study, exp, approach)["seed_costs"], float)


def _ordered(first: stats.Estimate, second: stats.Estimate, thesis_first: bool, seeds: int) -> str:
    """``yes``/``no``: the point estimates order as in the thesis; qualified when not significant."""
    verdict = "yes" if (first.point < second.point) == thesis_first else "no"
    if seeds == 1:
        return f"{verdict} ({verdicts.ONE_SEED})"
    overlap = first.lo <= second.hi and second.lo <= first.hi
    return verdict + (" (CIs overlap)" if overlap else "")


def _cost_rows(est: _Estimates, exp: str, costs: dict[str, float], headline: str) -> list[_Row]:
    """Each thesis cost of an approach of `exp` beside its incumbent's: agrees when the CI holds it."""
    rows = []
    for approach, value in costs.items():
        quantity, thesis = f"{exp}/{approach} cost", f"{value:+.2f}"
        e = est(exp, approach)
        if e is None:
            rows.append(_not_judged(headline, quantity, thesis, "no trials"))
            continue
        rows.append(_Row(headline, quantity, thesis, e.point, e.lo, e.hi, "yes" if e.lo <= value <= e.hi else "no",
                         "95% CI over seeds contains the thesis value"))
    return _tagged(rows, "cost", _shown_in("optimization", exp))


def _same_size_pairs(families: Iterable[str]) -> list[tuple[str, str, str]]:
    """(experiment, grown approach, static approach of its final size) in the experiments of `families`."""
    return [(e.name, a.name, s.name) for family in families for e in experiments(family) for a in e.of_role("grown")
            if (s := e.same_size_static(a.name)) is not None]


def _same_size_rows(est: _Estimates, seeds: int, rng: np.random.Generator) -> list[_Row]:
    """Whether each grown approach beats the static one of its final size (the families of ``max_gain``, and
    Net2Wider's, which the thesis finds does not): the difference of the incumbents' mean costs with its
    bootstrap CI over seeds, P(improvement) and the rank test, and the study's verdict by the rule of
    :func:`growlib.verdicts.verdict`. `rng` draws these CIs (not the estimates' rng, whose order pins their CIs).
    The curriculum's pairs switch to 15x15 at the same step (Sec 5.2: "all network growth approaches outperform
    their respective max depth baselines")."""
    headline, rows, n = "Grown beats static of the same size", [], est.study.profile.bootstrap
    for exp, grown, static in _same_size_pairs([*THESIS_REFERENCE["max_gain"], "wider-room", "curriculum"]):
        g, s = est(exp, grown), est(exp, static)
        exception = WIDER_DOES_NOT_WIN if EXPERIMENTS[exp].family == "wider-room" else GROWN_DOES_NOT_WIN.get(
            (exp, grown))
        claim = "grown < static" if exception is None else f"grown >= static ({exception})"
        quantity = f"{exp}: cost({grown}) - cost({static})"
        ids = [*_shown_in("training", exp, grown), *_shown_in("optimization", exp)]
        if g is None or s is None:
            rows.extend(_tagged([_not_judged(headline, quantity, claim, "no trials")], "cost_difference", ids))
            continue
        cg, cs = est.costs(exp, grown), est.costs(exp, static)
        diff = stats.difference_ci(cg, cs, n, rng=rng)
        poi = stats.probability_of_improvement(-cg, -cs, n, rng=rng)
        rank_p = stats.rank_test_p(-cg, -cs)
        ordered = "yes" if (diff.point < 0) == (exception is None) else "no"
        qualifier = f" ({verdicts.ONE_SEED})" if seeds == 1 else " (CI contains 0)" if diff.lo <= 0 <= diff.hi else ""
        rows.extend(_tagged([_Row(headline, quantity, claim, diff.point, diff.lo, diff.hi, ordered + qualifier,
                                  "same ordering of the incumbents' mean costs; CI of the difference over seeds",
                                  poi.point, rank_p, verdicts.verdict(poi.lo, poi.hi, rank_p, min(len(cg), len(cs)),
                                                                      f"{grown} better", f"{static} better"))],
                            "cost_difference", ids))
    return rows


def _growth_rows(study: Study) -> list[_Row]:
    """The return across growth of every grown approach's incumbent (:func:`growlib.stats.growth_change`
    per seed), with Student's t 95% CI over seeds, against the thesis's claim for its family with the family's
    equivalence margin (:func:`growth_judgement`)."""
    rows = []
    for family, (headline, keeps) in GROWTH_CLAIMS.items():
        for e in experiments(family):
            for a in e.of_role("grown"):
                quantity = f"{e.name}/{a.name}: return after growth - before"
                claim = "no drop" if keeps else "a drop"
                evals = results.incumbent_evaluations(study, e.name, [a.name], kind="periodic")
                c, seeds = growth_estimate(evals)
                row = _not_judged(headline, quantity, claim, "no evaluations across a growth") if c is None else \
                    _Row(headline, quantity, claim, c.point, c.lo, c.hi,
                         *growth_judgement(c, keeps, seeds, EQUIVALENCE_MARGINS[family]))
                rows.extend(_tagged([row], "return_difference", _shown_in("training", e.name, a.name)))
    return rows


def growth_estimate(evals: pd.DataFrame) -> tuple[stats.Estimate | None, int]:
    """The mean over runs of :func:`growlib.stats.growth_change` of periodic evaluations `evals`, with Student's t
    95% interval over runs (seeds; :func:`growlib.stats.mean_t_ci`, valid at 3-5 seeds where a percentile
    bootstrap under-covers), and the number of those runs; None when no run has evaluations on both sides of a
    growth."""
    change = stats.growth_change(evals).to_numpy(float)
    return (stats.mean_t_ci(change) if len(change) else None), len(change)


def growth_judgement(change: stats.Estimate, keeps: bool, seeds: int, margin: float) -> tuple[str, str]:
    """(agrees, criterion) of the return across growth (mean over `seeds` seeds of
    :func:`growlib.stats.growth_change` with its t 95% CI) against a :data:`growlib.thesis.GROWTH_CLAIMS` claim, with
    the equivalence `margin` of its family (:data:`growlib.thesis.EQUIVALENCE_MARGINS`, fixed before the numbers).
    Three outcomes (:func:`growlib.verdicts.margin_judgement`): no drop beyond the margin (the CI's lower end above
    ``-margin``), a drop beyond it (the CI's upper end below ``-margin``), or inconclusive (the CI straddles
    ``-margin``). "No drop" (`keeps`) agrees (``yes``) on the first, disagrees (``no``) on the second; "a drop" the
    other way round; inconclusive is neither. One seed's CI is the seed itself: it is not judged, as in
    :func:`growlib.verdicts.verdict`."""
    if seeds < 2:
        return verdicts.ONE_SEED, ""
    outcome = verdicts.margin_judgement(change, margin)
    criterion = (f"margin {margin:g} (fixed before the numbers): the t 95% CI over seeds of the first evaluation after "
                 f"growth minus the last before lies above -{margin:g} (no drop), below it (a drop), or straddles it "
                 "(inconclusive)")
    if outcome == "inconclusive":
        return outcome, criterion
    agrees = "yes" if (outcome == "no drop beyond the margin") == keeps else "no"
    return f"{agrees} ({outcome})", criterion


def _best_row(est: _Estimates, exp: str, best: str, approaches: Iterable[str], headline: str, seeds: int) -> _Row:
    """Whether `best`, the approach of `exp` the thesis finds best among `approaches`, has the lowest mean cost."""
    quantity, claim = f"{exp}: cost({best}) - min(cost of the others)", f"{best} best"
    found = {a: est(exp, a) for a in approaches}
    mine, others = found[best], [e for a, e in found.items() if a != best and e is not None]
    if mine is None or not others:
        row = _not_judged(headline, quantity, claim, "no trials")
    else:
        other = min(others, key=lambda e: e.point)
        row = _Row(headline, quantity, claim, mine.point - other.point, np.nan, np.nan,
                   _ordered(mine, other, True, seeds), f"{best} has the lowest mean cost")
    return _tagged([row], "cost_difference", _shown_in("optimization", exp))[0]


def _gain_rows(est: _Estimates) -> list[_Row]:
    """The largest relative gain of grown over static of the same size per family, beside the companion paper's
    (:data:`growlib.thesis.MAX_GAIN_SOURCE`; the thesis prints none). A pair's gain ``(cost_s - cost_g) / |cost_s|``
    is taken only where it means something (:func:`growlib.verdicts.relative_change` with the family's
    :data:`growlib.thesis.EQUIVALENCE_MARGINS` as the floor): a static cost within the margin of 0 (Monster
    static-d4's ~1e-16) or of the other sign from grown's makes any ratio meaningless, so such a pair is left out of
    the maximum and its absolute difference ``cost_s - cost_g`` is given in the criterion, with why."""
    rows = []
    for family, value in THESIS_REFERENCE["max_gain"].items():
        gains, absolute = [], []
        for exp, grown, static in _same_size_pairs([family]):
            g, s = est(exp, grown), est(exp, static)
            if g is None or s is None:
                continue
            change = verdicts.relative_change(g.point, s.point, EQUIVALENCE_MARGINS[family])  # (g - s) / |s| in %
            if np.isnan(change):
                why = verdicts.no_ratio_reason(g.point, s.point, EQUIVALENCE_MARGINS[family])
                absolute.append(f"{exp} {grown} vs {static}: cost_s - cost_g = {s.point - g.point:+.4g} ({why})")
            else:
                gains.append(-change / 100.0)  # a lower cost is a gain
        best = max(gains) if gains else np.nan
        verdict = ("n/a" if not gains else "no" if best <= 0 else
                   "yes" if abs(best - value) <= 0.5 * value else "sign only")
        left_out = f"; left out of the ratio: {'; '.join(absolute)}" if absolute else ""
        rows.extend(_tagged([_Row("Largest gain of grown over static of the same size",
                                  f"{family}: max (cost_s - cost_g) / |cost_s|", f"{value:.0%} ({MAX_GAIN_SOURCE})",
                                  best, np.nan, np.nan, verdict,
                                  "yes: grown wins by a gain within +-50% of the paper's; sign only: grown wins by a "
                                  f"different margin{left_out}")],
                            "fraction", [i for e in experiments(family) for i in _shown_in("optimization", e.name)]))
    return rows


def _fmt_range(lo: float, hi: float) -> str:
    """A correlation range as text."""
    return f"{lo:.2f} to {hi:.2f}"


def _off_diagonal(matrices: Iterable[pd.DataFrame]) -> np.ndarray:
    """The finite off-diagonal entries of square `matrices`, concatenated."""
    vals = [m.to_numpy(float)[~np.eye(len(m), dtype=bool)] for m in matrices]
    flat = np.concatenate(vals) if vals else np.array([])
    return flat[np.isfinite(flat)]


def _correlation_sources(tables: Sequence[str]) -> list[tuple[str, str]]:
    """(experiment, approach) of the correlation artifacts of thesis `tables` (``Tab A.1``: both parts;
    ``Tab A.4a``: one), in matrix order."""
    chosen = {(a.experiment, a.approaches[0]) for a in ARTIFACTS
              if a.kind == "correlation" and any(t in (i, i + a.part) for i in a.ids for t in tables)}
    return [(e.name, a.name) for e in EXPERIMENTS.values() for a in e.approaches if (e.name, a.name) in chosen]


def _range_row(key: str, lo: float, hi: float, vals: np.ndarray) -> _Row:
    """This study's off-diagonal correlations `vals` of ``correlation_range[key]`` beside the thesis's range."""
    headline, thesis = "Budget rank correlations", _fmt_range(lo, hi)
    if len(vals) == 0:
        return _not_judged(headline, f"{key}: off-diagonal Spearman range", thesis,
                           "too few configurations on both budgets (needs >= 3)")
    overlap = vals.min() <= hi and lo <= vals.max()
    return _Row(headline, f"{key}: off-diagonal Spearman (mean; range in CI columns)", thesis, float(vals.mean()),
                float(vals.min()), float(vals.max()), "yes" if overlap else "no",
                "this study's range overlaps the thesis's")


def _correlation_rows(study: Study) -> list[_Row]:
    """Each thesis range of budget rank correlations beside this study's, and whether Net2Wider's are lower."""
    rows, means = [], {}
    for key, (lo, hi) in THESIS_REFERENCE["correlation_range"].items():
        vals = _off_diagonal(results.budget_correlation(study, e, a)
                             for e, a in _correlation_sources(CORRELATION_TABLES[key]))
        means[key] = float(vals.mean()) if len(vals) else np.nan
        rows.extend(_tagged([_range_row(key, lo, hi, vals)], "spearman", CORRELATION_TABLES[key]))
    d, w = means["deeper-room"], means["wider-room-random"]
    rows.extend(_tagged([_Row("Budget rank correlations", "mean(Net2Wider Room Random) - mean(Net2Deeper Room)",
                              "Net2Wider lower", w - d, np.nan, np.nan,
                              "n/a" if np.isnan(d) or np.isnan(w) else ("yes" if w < d else "no"),
                              "same ordering of the mean correlations")],
                        "spearman_difference", [i for ids in CORRELATION_TABLES.values() for i in ids]))
    return rows


def comparison(study: Study, *, rng: np.random.Generator | None = None) -> pd.DataFrame:
    """Each headline result of the thesis beside this study's (`study`, at its scale).

    Columns: ``headline`` (the claim), ``quantity``, ``thesis`` (reference value, as text),
    ``this_study`` (point estimate), ``ci_lo``, ``ci_hi`` (95% bootstrap CI over PPO seeds; NaN where
    not applicable), ``n_seeds``, ``agrees`` (``yes`` / ``no`` / ``sign only`` / ``n/a``, possibly
    qualified), ``criterion`` (how agreement is judged), ``p_improvement``, ``rank_test_p`` and
    ``verdict`` (grown against static of the same size only: P(grown better), the rank test across
    seeds and what the study claims by :func:`growlib.verdicts.verdict`, notebook 09's rule), ``unit``
    (of ``this_study`` and its CI: :data:`UNITS`), ``thesis_ids`` (the thesis figures and tables that show
    the claim) and ``scale``. Costs are the incumbents' (best configuration on the highest budget; -mean final
    return). A cost agrees when its CI contains the thesis value (with one seed the CI has zero
    width); grown against static agrees when the difference of mean costs has the thesis's sign
    (qualified ``CI contains 0``); "static depth 1 is best" when its mean cost is the lowest
    (qualified ``CIs overlap``); the largest relative gain when it is within +-50% of the companion
    paper's (``sign only`` when grown wins by another margin; no ratio where the static cost is within
    the family's margin of 0 or of the other sign); correlations when this study's range of
    off-diagonal entries overlaps the thesis's; the return across growth against the family's
    equivalence margin m (:data:`growlib.thesis.EQUIVALENCE_MARGINS`): the t 95% CI of (first evaluation after growth
    - last before) above -m is no drop, below -m a drop, straddling -m inconclusive.
    """
    seeds, ref = study.profile.seeds, THESIS_REFERENCE
    rng = rng if rng is not None else np.random.default_rng(0)
    pairs_rng, _ = rng.spawn(2)  # children: the estimates' own draws stay as they were (the second drew the growth
    # rows' bootstrap CIs, which are t intervals since issue 29: spawned still, so pairs_rng stays what it was)
    est = _Estimates(study, rng)
    rows = [  # in this order: the estimates share one rng
        *_cost_rows(est, DEEPER_ANT, ref["ant_cost"], "Ant: incumbent cost after the full budget"),
        *_cost_rows(est, DR, ref["room_random_cost"], "Room Random 10x10: incumbent cost"),
        *_same_size_rows(est, seeds, pairs_rng),
        _best_row(est, DR, min(room := ref["room_random_cost"], key=room.__getitem__), room,
                  "Room Random 10x10: static depth 1 is the best approach", seeds),
        _best_row(est, CUR, CURRICULUM_BEST, [a.name for a in EXPERIMENTS[CUR].approaches],
                  "Curriculum 10x10 -> 15x15: static depth 1 switching at 1M is the best approach", seeds),
        *_gain_rows(est),
        *_correlation_rows(study),
        *_growth_rows(study),
    ]
    return pd.DataFrame([dict(zip(_COLUMNS, (*r[:6], seeds, *r[6:], study.scale), strict=True)) for r in rows])


def judged(agrees: str) -> str:
    """An ``agrees`` cell of :func:`comparison` without its qualifier: ``yes (CI contains 0)`` -> ``yes``."""
    return agrees.split(" (", 1)[0]


def agreement(agrees: str) -> str:
    """An ``agrees`` cell of :func:`comparison` as one of :data:`AGREEMENT`: ``yes`` and ``no`` as judged (their
    qualifiers, e.g. "CI contains 0", dropped: :func:`judged`); everything that is neither, ``inconclusive``: a CI
    straddling the margin, a gain of the right sign but another size (``sign only``), a row that cannot be judged
    (``n/a``, one seed)."""
    word = judged(agrees)
    return word if word in ("yes", "no") else "inconclusive"


def format_value(value: float, unit: str) -> str:
    """`value` in `unit` (a value of :data:`UNITS`) as text: a fraction in percent, a Spearman rho to 2 decimals,
    the rest to 4 significant digits with a sign; ``--`` for NaN."""
    if value != value:  # NaN
        return "--"
    if unit == UNITS["fraction"]:
        return f"{value:+.0%}"
    if unit in (UNITS["spearman"], UNITS["spearman_difference"]):
        return f"{value:+.2f}"
    return f"{value:+.4g}"


def summary_line(table: pd.DataFrame) -> str:
    """One sentence counting the verdicts of a :func:`comparison` table."""
    counts = table["agrees"].map(judged).value_counts()
    undecided = counts.get("inconclusive", 0)
    return (f"scale={table['scale'].iloc[0]}: {counts.get('yes', 0)} of {len(table)} comparisons agree with the "
            f"thesis, {counts.get('sign only', 0)} in sign only, {counts.get('no', 0)} disagree, "
            + (f"{undecided} inconclusive (within neither side of a margin), " if undecided else "")
            + f"{counts.get('n/a', 0) + counts.get(verdicts.ONE_SEED, 0)} cannot be judged.")
