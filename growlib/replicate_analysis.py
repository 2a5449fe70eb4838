"""A replication's numbers (:mod:`growlib.replicate`): training and action-size curves, and the headline table
with its verdict per pair beside the thesis's numbers (:data:`growlib.comparison.THESIS_REFERENCE`), from the
shipped evaluation rows (:func:`growlib.replicate.shipped_evaluations`)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from growlib import stats
from growlib.comparison import GROWTH_CLAIMS, THESIS_REFERENCE, growth_estimate, growth_judgement
from growlib.experiments import experiment
from growlib.replicate import Setting, replication


def curves(evals: pd.DataFrame, n_resamples: int, rng: np.random.Generator) -> dict[tuple[str, str], pd.DataFrame]:
    """Per (setting, approach): the training curve (mean over seeds of the IQM of the periodic evaluation returns,
    95% bootstrap CI over seeds, :func:`growlib.stats.training_curve`)."""
    periodic = evals[evals["kind"] == "periodic"]
    return {k: stats.training_curve(df, n_resamples, rng=rng) for k, df in periodic.groupby(["setting", "approach"])}


def action_size_curves(evals: pd.DataFrame, n_resamples: int, rng: np.random.Generator,
                       ) -> dict[tuple[str, str], pd.DataFrame]:
    """Per (setting, approach): the mean squared action norm per step (Fig 5.17's quantity), the mean over seeds of
    each seed's mean over its periodic evaluation episodes, with a 95% bootstrap CI over seeds."""
    periodic = evals[(evals["kind"] == "periodic") & evals["action_size"].notna()]
    out = {}
    for k, df in periodic.groupby(["setting", "approach"]):
        per_seed = df.groupby(["seed", "timestep"])["action_size"].mean().reset_index()
        out[k] = stats.mean_ci_over_seeds(per_seed, ["timestep"], "action_size", n_resamples, 0.95, rng)
    return out


def final_scores(evals: pd.DataFrame) -> pd.DataFrame:
    """One row per (setting, approach, seed) whose run finished: ``score``, the mean held-out return of its last
    stage (the thesis's cost is its negative)."""
    final = evals[evals["kind"] == "final"]
    last = final.groupby(["setting", "approach", "seed"])["stage"].transform("max")
    final = final[final["stage"] == last]
    return final.groupby(["setting", "approach", "seed"])["return"].mean().rename("score").reset_index()


def headline_table(evals: pd.DataFrame, n_resamples: int, rng: np.random.Generator,
                   thesis: dict[str, float] | None = None, exp: str = "ant") -> pd.DataFrame:
    """Per setting and pair of replication `exp`: the IQM over seeds of each approach's final score with its CI,
    the improvement of grown over static in % with its CI, P(improvement), the rank test, the thesis's improvement
    (from `thesis`: its final cost per approach; None: the replication's in
    :data:`~growlib.comparison.THESIS_REFERENCE`), the paper's largest gain of grown over static of the same size
    in the experiment's family (``paper_max_gain_pct``, NaN where it states none), whether the thesis's
    improvement lies inside the improvement's 95% CI (``thesis_within_ci``: False rules an effect that large out
    at these seeds, whatever the verdict; NaN without a thesis number) and the verdict
    (:func:`growlib.stats.verdict`): ``replicated``, ``not replicated`` or ``inconclusive`` (with why). Pairs
    without a finished run on both sides are listed as such. Each pair draws from its own child of `rng`, spawned
    in the table's fixed order, so runs added to one pair leave every other pair's CIs as they were."""
    rep = replication(exp)
    thesis = THESIS_REFERENCE[rep.thesis_costs] if thesis is None else thesis
    paper_pct = 100.0 * THESIS_REFERENCE["max_gain"].get(experiment(rep.experiment).family, np.nan)
    scores = final_scores(evals)
    rows = []
    for setting in rep.settings.values():
        for grown, static in setting.pairs:
            g = scores[(scores.setting == setting.name) & (scores.approach == grown)]["score"].to_numpy()
            s = scores[(scores.setting == setting.name) & (scores.approach == static)]["score"].to_numpy()
            rows.append(_pair_row(setting, grown, static, g, s, n_resamples, rng.spawn(1)[0], thesis, paper_pct))
    return pd.DataFrame(rows)


def _pair_row(setting: Setting, grown: str, static: str, g: np.ndarray, s: np.ndarray, n_resamples: int,
              rng: np.random.Generator, thesis: dict[str, float], paper_pct: float) -> dict[str, Any]:
    """One row of :func:`headline_table`."""
    thesis_pct = 100.0 * (thesis[static] - thesis[grown]) / abs(thesis[static]) if grown in thesis else np.nan
    row: dict[str, Any] = {"setting": setting.name, "pair": f"{grown} vs {static}", "seeds": f"{len(g)} vs {len(s)}",
                           "of_seeds": setting.seeds, "thesis_improvement_pct": thesis_pct,
                           "paper_max_gain_pct": paper_pct}
    if len(g) == 0 or len(s) == 0:
        return {**row, "verdict": "not run yet"}
    gi, si = stats.bootstrap_ci(g, stats.iqm, n_resamples, rng=rng), stats.bootstrap_ci(s, stats.iqm, n_resamples,
                                                                                        rng=rng)
    imp = stats.improvement_ci(g, s, stats.iqm, n_resamples, rng=rng)
    poi = stats.probability_of_improvement(g, s, n_resamples, rng=rng)
    p = stats.rank_test_p(g, s)
    said = stats.verdict(poi.lo, poi.hi, p, min(len(g), len(s)), "grown", "static")
    verdict = {"grown": "replicated", "static": "not replicated"}.get(said, f"inconclusive: {said}")
    return {**row, "grown_iqm": gi.point, "grown_lo": gi.lo, "grown_hi": gi.hi, "static_iqm": si.point,
            "static_lo": si.lo, "static_hi": si.hi, "improvement_pct": imp.point, "improvement_lo": imp.lo,
            "improvement_hi": imp.hi, "p_improvement": poi.point, "p_improvement_lo": poi.lo,
            "p_improvement_hi": poi.hi, "rank_test_p": p,
            "thesis_within_ci": np.nan if np.isnan(thesis_pct) else bool(imp.lo <= thesis_pct <= imp.hi),
            "verdict": verdict}


def growth_table(evals: pd.DataFrame, n_resamples: int, rng: np.random.Generator, exp: str = "ant") -> pd.DataFrame:
    """Per setting and grown approach of replication `exp`: the return across growth (the first periodic
    evaluation after each growth minus the last before it, :func:`growlib.stats.growth_change`, mean over its
    growths per seed), the mean over seeds with a 95% bootstrap CI, and whether it agrees with the thesis's claim
    for the family (:data:`growlib.comparison.GROWTH_CLAIMS`: Net2Deeper "almost no drop"). Each approach draws
    from its own child of `rng`, as in :func:`headline_table`."""
    rep = replication(exp)
    headline, keeps = GROWTH_CLAIMS[experiment(rep.experiment).family]
    periodic = evals[evals["kind"] == "periodic"].assign(run_key=lambda d: d["seed"].astype(str))
    rows = []
    for setting in rep.settings.values():
        for grown, _ in setting.pairs:
            runs = periodic[(periodic["setting"] == setting.name) & (periodic["approach"] == grown)]
            c, seeds = growth_estimate(runs, n_resamples, rng.spawn(1)[0])
            row: dict[str, Any] = {"setting": setting.name, "approach": grown, "claim": headline, "seeds": seeds}
            if c is None:
                rows.append({**row, "agrees": "not run yet"})
                continue
            agrees, criterion = growth_judgement(c, keeps, seeds)
            rows.append({**row, "change": c.point, "change_lo": c.lo, "change_hi": c.hi, "agrees": agrees,
                         "criterion": criterion})
    return pd.DataFrame(rows)
