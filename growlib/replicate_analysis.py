"""A replication's numbers (:mod:`growlib.replicate`): training and action-size curves, the headline table with its
verdict per pair beside the thesis's numbers (:data:`growlib.thesis.THESIS_REFERENCE`), the 2 x 2 of schedule x
hyperparameters of its control arms, the return across growth and the falling Ant, from the shipped evaluation rows
(:func:`growlib.archive.shipped_evaluations`).

Statistics at 3-5 seeds per arm (issue 29): the mean over seeds is the primary estimate, with Student's t 95%
interval; the IQM beside it, named for what it is at that n (of 3 values the plain mean, of 5 the mean of the
middle 3). A difference between two arms: the difference of the means with a studentized-bootstrap 95% interval,
and the Hodges-Lehmann shift with its exact Mann-Whitney interval; the exact rank test's p; P(improvement) as the
share of seed pairs, a point value (its bootstrap interval is degenerate at this n). Verdicts: a difference when
the exact rank test gives p < 0.05, equivalence when the exact interval lies inside the family's margin
(:data:`growlib.thesis.EQUIVALENCE_MARGINS`, fixed before the numbers), inconclusive otherwise. No ratio whose
denominator is within the margin of 0 or of the other sign."""

from __future__ import annotations

import zlib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from growlib import fewseeds, prose, stats, verdicts
from growlib.comparison import growth_estimate, growth_judgement
from growlib.curves import mean_ci_over_seeds, training_curve
from growlib.experiments import experiment
from growlib.replications import Setting, arm_name, replication
from growlib.thesis import EQUIVALENCE_MARGINS, GROWTH_CLAIMS, THESIS_REFERENCE

NOT_RUN = "not run yet"
"""What a row says whose arms have no finished shipped run on one side."""

NOT_RECORDED = "not recorded (the shipped runs predate Ant's reward components, issue 29)"
"""What a forward-progress row says whose arms have runs but no reward components (shipped before issue 29)."""

METRICS: dict[str, tuple[str, ...]] = {"ant": ("return", "forward"), "room": ("return", "success")}
"""Per replication: the per-episode quantities its verdicts are given on. Ant: the return and the forward reward
(x velocity summed over the episode; the return less the healthy reward, ~1,000 for an Ant that stands still, and
the control cost), so a verdict on locomotion is not one on standing; MiniHack: the return and ``success``, 1 for
an episode that reached the goal (its end status, :func:`growlib.envs.end_status`) and 0 otherwise, whose mean over a
run's held-out episodes is its success rate ("solves", "masters"); its margin is the family's 0.1, ten percentage
points."""

FALL_WINDOW: dict[str, tuple[int, int]] = {"ant": (250_000, 500_000)}
"""Per replication with a falling agent: the env steps of the early dip of the curves (issue 29), whose episodes
:func:`falling_table` describes."""

SUCCESS = "success"
"""The end status of a MiniHack episode that reached the goal, and the name of the metric it gives (:data:`METRICS`)."""

UNHEALTHY = "unhealthy"
"""The end status of an Ant evaluation episode that ended because the Ant fell (its torso left the healthy z
range), as growlib.evaluation records it; ``healthy_end``: it lasted the whole episode."""

METHODS = ("mean: over seeds, Student's t 95% CI; IQM: scipy trim_mean(0.25) (named per arm in *_iqm_is); "
           "mean_diff: difference of the means, studentized-bootstrap 95% CI; hl_shift: Hodges-Lehmann shift, "
           "exact Mann-Whitney CI (hl_exact_coverage: its exact coverage, >= 95%; unbounded where none is finite, "
           "e.g. 3 vs 3); rank_test_p_exact: exact two-sided Mann-Whitney; p_improvement_share_of_pairs: the share "
           "of seed pairs won, no interval; verdict: difference if p < 0.05, equivalent if the exact CI lies within "
           "+-margin, else inconclusive; "
           f"{fewseeds.KEPT_COLUMN}: the share of {fewseeds.DRAWS:,} draws of {fewseeds.MORE_SEEDS} more seeds per "
           "arm (each from the arm's Student-t predictive distribution) that keep the verdict; finding: a difference "
           f"or equivalence kept in >= {fewseeds.KEPT_SHARE:.0%} of them")
"""The methods of every contrast table's columns, in a line (their captions)."""


def arm_stream(rng: np.random.Generator, setting: str, approach: str) -> np.random.Generator:
    """The random stream of one arm's curve: derived from `rng`'s seed and the arm's name, not from what `rng` drew
    before, so that a run shipped to one arm leaves every other arm's CI band as it was."""
    seq = rng.bit_generator.seed_seq
    assert isinstance(seq, np.random.SeedSequence), "rng must be seeded (np.random.default_rng(seed))"
    name = zlib.crc32(f"{setting}/{approach}".encode())
    return np.random.default_rng(np.random.SeedSequence(seq.entropy, spawn_key=(*seq.spawn_key, name)))


def curves(evals: pd.DataFrame, n_resamples: int, rng: np.random.Generator) -> dict[tuple[str, str], pd.DataFrame]:
    """Per (setting, approach): the training curve (mean over seeds of the IQM of the periodic evaluation returns,
    95% bootstrap CI over seeds, :func:`growlib.curves.training_curve`), each from its :func:`arm_stream`."""
    periodic = evals[evals["kind"] == "periodic"]
    return {(s, a): training_curve(df, n_resamples, rng=arm_stream(rng, s, a))
            for (s, a), df in periodic.groupby(["setting", "approach"])}


def _seed_mean_curves(periodic: pd.DataFrame, column: str, n_resamples: int, rng: np.random.Generator,
                      stream_suffix: str = "") -> dict[tuple[str, str], pd.DataFrame]:
    """Per (setting, approach) of the `periodic` evaluation episodes: the mean over seeds of each seed's mean of
    `column` per timestep, with a 95% bootstrap CI over seeds drawn from the :func:`arm_stream` of the arm's name
    followed by `stream_suffix` (so that two quantities of one arm draw from separate streams)."""
    out = {}
    for (s, a), df in periodic.groupby(["setting", "approach"]):
        per_seed = df.groupby(["seed", "timestep"])[column].mean().reset_index()
        out[s, a] = mean_ci_over_seeds(per_seed, ["timestep"], column, n_resamples, 0.95,
                                       arm_stream(rng, s, f"{a}{stream_suffix}"))
    return out


def action_size_curves(evals: pd.DataFrame, n_resamples: int, rng: np.random.Generator,
                       ) -> dict[tuple[str, str], pd.DataFrame]:
    """Per (setting, approach): the mean squared action norm per step (Fig 5.17's quantity), the mean over seeds of
    each seed's mean over its periodic evaluation episodes, with a 95% bootstrap CI over seeds (each from its
    :func:`arm_stream`)."""
    periodic = evals[(evals["kind"] == "periodic") & evals["action_size"].notna()]
    return _seed_mean_curves(periodic, "action_size", n_resamples, rng)


def run_successes(evals: pd.DataFrame, exp: str) -> pd.DataFrame:
    """Per run (setting, approach, seed) and periodic evaluation (``timestep``) of a replication that records
    :data:`SUCCESS` (:data:`METRICS`): ``reached``, how many of its ``episodes`` reach the goal (a time-out and a
    death do not); empty (the same columns) elsewhere. One seed's curve, no estimate: what each run did."""
    columns = ["setting", "approach", "seed", "timestep", "reached", "episodes"]
    if SUCCESS not in METRICS[exp]:
        return pd.DataFrame(columns=columns)
    periodic = evals[evals["kind"] == "periodic"]
    solved = periodic.assign(reached=(periodic["status"] == SUCCESS).astype(int))
    runs = solved.groupby(["setting", "approach", "seed", "timestep"]).agg(reached=("reached", "sum"),
                                                                           episodes=("reached", "size"))
    return runs.reset_index()[columns]


def success_curves(evals: pd.DataFrame, n_resamples: int, rng: np.random.Generator, exp: str,
                   ) -> dict[tuple[str, str], pd.DataFrame]:
    """Per (setting, approach) of a replication that records :data:`SUCCESS` (:data:`METRICS`; none elsewhere): the
    share of each seed's periodic evaluation episodes that reach the goal (:func:`run_successes`), the mean over
    seeds with a 95% bootstrap CI over seeds (what "solves" means: the return mixes the goal's +1 with time-outs at
    0 and walls at -2), each from the :func:`arm_stream` of the arm's name and ``success`` (the return curve's band
    stays as it was)."""
    runs = run_successes(evals, exp)
    per_seed = runs.assign(**{SUCCESS: runs["reached"] / runs["episodes"]})
    return _seed_mean_curves(per_seed, SUCCESS, n_resamples, rng, f"/{SUCCESS}")


def final_scores(evals: pd.DataFrame, metric: str = "return") -> pd.DataFrame:
    """One row per (setting, approach, seed) whose run finished: ``score``, the mean of `metric` (``return``, the
    thesis's cost is its negative, or an Ant reward component such as ``forward``) over the held-out episodes of
    its last stage (kind ``final``). A run without `metric` (NaN: shipped before it was recorded; no such column:
    none has it) has no row."""
    final = evals[evals["kind"] == "final"]
    if metric == SUCCESS:
        final = final.assign(**{SUCCESS: (final["status"] == SUCCESS).astype(float) if "status" in final.columns
                                else np.nan})
    elif metric not in final.columns:
        final = final.assign(**{metric: np.nan})
    last = final.groupby(["setting", "approach", "seed"])["stage"].transform("max")
    final = final[final["stage"] == last]
    scores = final.groupby(["setting", "approach", "seed"])[metric].mean().rename("score").reset_index()
    return scores[scores["score"].notna()].reset_index(drop=True)


def _arm(scores: pd.DataFrame, setting: str, arm: str) -> np.ndarray:
    """The per-seed scores of `arm` in `setting`."""
    return scores[(scores["setting"] == setting) & (scores["approach"] == arm)]["score"].to_numpy(float)


def _has_runs(evals: pd.DataFrame, setting: str, arm: str) -> bool:
    """Whether `arm` of `setting` has a finished run (held-out episodes) among `evals`."""
    final = evals[evals["kind"] == "final"]
    return bool(((final["setting"] == setting) & (final["approach"] == arm)).any())


def contrast(x: np.ndarray, y: np.ndarray, margin: float, n_resamples: int, rng: np.random.Generator,
             better: str, worse: str) -> dict[str, Any]:
    """Arm x against arm y from their per-seed scores (higher is better), in the columns of every contrast table
    (:data:`METHODS`): each arm's mean with Student's t 95% CI and its IQM (named), the difference of the means with
    a studentized-bootstrap 95% CI (drawn from `rng`; needs 2 seeds a side), the Hodges-Lehmann shift with its
    exact Mann-Whitney interval, the exact rank test's p, the share of seed pairs x wins, the verdict by
    :func:`growlib.fewseeds.difference_verdict` with `margin`: `better`, `worse`, ``equivalent within +-margin`` or
    ``inconclusive: ...`` (one seed: :data:`growlib.verdicts.ONE_SEED`), the probability that two more seeds per
    arm, drawn from its t predictive distribution after the bootstrap's draws, keep it
    (:func:`growlib.fewseeds.kept_with_more_seeds`) and whether it is a finding
    (:func:`growlib.fewseeds.is_finding`: a difference or equivalence kept in :data:`growlib.fewseeds.KEPT_SHARE` of
    those draws)."""
    row: dict[str, Any] = {}
    for side, v in (("x", x), ("y", y)):
        m = stats.mean_t_ci(v)
        row |= {f"{side}_mean": m.point, f"{side}_mean_t_lo": m.lo, f"{side}_mean_t_hi": m.hi,
                f"{side}_iqm": stats.iqm(v), f"{side}_iqm_is": fewseeds.iqm_description(len(v))}
    d = (fewseeds.studentized_difference_ci(x, y, n_resamples, rng=rng) if min(len(x), len(y)) >= 2 else
         stats.Estimate(float(x.mean() - y.mean()), np.nan, np.nan))
    hl, p, seeds = fewseeds.hodges_lehmann(x, y), stats.rank_test_p(x, y, exact=True), min(len(x), len(y))
    kind = fewseeds.verdict_kind(p, hl, margin)
    kept = fewseeds.kept_with_more_seeds(x, y, margin, rng, now=kind)
    return row | {"mean_diff": d.point, "mean_diff_bootstrap_t_lo": d.lo, "mean_diff_bootstrap_t_hi": d.hi,
                  "hl_shift": hl.point, "hl_exact_lo": hl.lo, "hl_exact_hi": hl.hi, "hl_exact_coverage": hl.coverage,
                  "rank_test_p_exact": p, "p_improvement_share_of_pairs": stats.share_of_pairs(x, y),
                  fewseeds.KEPT_COLUMN: kept, "finding": seeds >= 2 and fewseeds.is_finding(kind, kept),
                  "verdict": fewseeds.difference_verdict(p, hl, seeds, margin, better, worse)}


def _missing(evals: pd.DataFrame, setting: str, arms: tuple[str, ...], metric: str) -> str:
    """Why a contrast of `arms` in `setting` on `metric` has no numbers: "" where every arm has scores."""
    scores = final_scores(evals, metric)
    if all(len(_arm(scores, setting, a)) for a in arms):
        return ""
    return NOT_RECORDED if all(_has_runs(evals, setting, a) for a in arms) else NOT_RUN


def equivalence_margin(exp: str) -> float:
    """The equivalence margin of replication `exp`'s family (:data:`growlib.thesis.EQUIVALENCE_MARGINS`)."""
    return EQUIVALENCE_MARGINS[experiment(replication(exp).experiment).family]


def headline_table(evals: pd.DataFrame, n_resamples: int, rng: np.random.Generator,
                   thesis: dict[str, float] | None = None, exp: str = "ant", metric: str = "return") -> pd.DataFrame:
    """Per setting and pair of replication `exp`: grown against static on `metric` (:data:`METRICS`) in the
    columns of :func:`contrast` (``x``: grown, ``y``: static), the equivalence margin, the relative change of the
    means in % (NaN, with why in ``no_ratio``, where the static mean is within the margin of 0 or of the other
    sign), and on the return the thesis's numbers, DERIVED from its final costs as read off its figures (`thesis`;
    None: the replication's in :data:`~growlib.thesis.THESIS_REFERENCE`; approximate): its difference of returns
    (``thesis_difference``, cost_s - cost_g), its improvement in % (``thesis_improvement_pct``; NaN with why in
    ``thesis_no_ratio`` where static's cost is within the margin of 0 or of the other sign from grown's: Room's
    +0.33 against -0.66) and whether the exact Hodges-Lehmann interval holds that difference
    (``thesis_within_hl_exact_ci``: False rules an effect that large out at these seeds; an unbounded interval, 3
    vs 3, holds every shift), and the companion paper's largest gain of grown over
    static of the same size in the experiment's family (``paper_max_gain_pct``, arXiv 2506.11706; NaN where it
    states none). ``verdict``: ``replicated`` (grown better by the exact rank test), ``not replicated`` (static
    better, or equivalent within the margin) or ``inconclusive`` (with why); pairs without a finished run on both
    sides say ``not run yet``, and without `metric` recorded ``not recorded``. Each pair draws from its own child of
    `rng`, spawned in the table's fixed order, so runs added to one pair leave every other pair's CIs as they
    were."""
    rep = replication(exp)
    thesis = THESIS_REFERENCE[rep.thesis_costs] if thesis is None else thesis
    paper_pct = 100.0 * THESIS_REFERENCE["max_gain"].get(experiment(rep.experiment).family, np.nan)
    scores, margin, rows = final_scores(evals, metric), equivalence_margin(exp), []
    for setting in rep.settings.values():
        for grown, static in setting.pairs:
            child = rng.spawn(1)[0]
            row: dict[str, Any] = {"setting": setting.name, "pair": f"{grown} vs {static}", "metric": metric}
            if metric == "return":  # the thesis's costs are -returns: its return difference is cost_s - cost_g
                known = grown in thesis and static in thesis
                row |= {"thesis_difference": thesis[static] - thesis[grown] if known else np.nan,
                        "thesis_improvement_pct": verdicts.relative_change(-thesis[grown], -thesis[static], margin)
                        if known else np.nan,
                        "thesis_no_ratio": verdicts.no_ratio_reason(-thesis[grown], -thesis[static], margin)
                        if known else "", "paper_max_gain_pct": paper_pct}
            rows.append(_pair_row(row, setting, grown, static, scores, evals, margin, n_resamples, child))
    return pd.DataFrame(rows)


def _pair_row(row: dict[str, Any], setting: Setting, grown: str, static: str, scores: pd.DataFrame,
              evals: pd.DataFrame, margin: float, n_resamples: int, rng: np.random.Generator) -> dict[str, Any]:
    """One row of :func:`headline_table`, its identifying columns `row` filled in."""
    g, s = _arm(scores, setting.name, grown), _arm(scores, setting.name, static)
    row |= {"seeds": f"{len(g)} vs {len(s)}", "of_seeds": setting.seeds, "margin": margin}
    if len(g) == 0 or len(s) == 0:
        return row | {"verdict": _missing(evals, setting.name, (grown, static), row["metric"])}
    c = contrast(g, s, margin, n_resamples, rng, "grown", "static")
    said = c.pop("verdict")
    c = {k.replace("x_", "grown_", 1) if k.startswith("x_") else k.replace("y_", "static_", 1)
         if k.startswith("y_") else k: v for k, v in c.items()}
    verdict = ("replicated" if said == "grown" else "not replicated: static better" if said == "static" else
               f"not replicated: {said}" if said.startswith("equivalent") else
               said if said.startswith("inconclusive") else f"inconclusive: {said}")
    row |= c | {"improvement_pct_of_means": verdicts.relative_change(g.mean(), s.mean(), margin),
                "no_ratio": verdicts.no_ratio_reason(g.mean(), s.mean(), margin)}
    if "thesis_difference" in row:
        shift = row["thesis_difference"]
        row["thesis_within_hl_exact_ci"] = np.nan if np.isnan(shift) else bool(c["hl_exact_lo"] <= shift
                                                                                <= c["hl_exact_hi"])
        # the paper's largest gain as a return difference here (DERIVED: that share of static's mean, where a
        # ratio to it means something), and whether the difference of the means' CI holds it
        gain = row["paper_max_gain_pct"] / 100 * abs(s.mean())
        row["paper_gain_as_difference"] = gain if not row["no_ratio"] else np.nan
        row["paper_gain_within_mean_diff_ci"] = (np.nan if row["no_ratio"] or np.isnan(gain) or
                                                 np.isnan(c["mean_diff_bootstrap_t_lo"]) else
                                                 bool(c["mean_diff_bootstrap_t_lo"] <= gain
                                                      <= c["mean_diff_bootstrap_t_hi"]))
    return row | {"verdict": verdict}


def factorial_contrasts(setting: Setting) -> list[tuple[str, str, str, str]]:
    """(effect, held fixed, x arm, y arm) of the 2 x 2 of schedule x hyperparameters that `setting`'s control arms
    (:attr:`~growlib.replications.Setting.controls`) make with each pair (G, S): growth at fixed hyperparameters (G
    against S trained with G's values, ``S@G``; ``G@S`` against S) and the hyperparameters at a fixed schedule
    (``S@G`` against S; G against ``G@S``), those whose control arm the setting has, in that order."""
    out = []
    for grown, static in setting.pairs:
        s_g = arm_name(static, grown) if (static, grown) in setting.controls else None
        g_s = arm_name(grown, static) if (grown, static) in setting.controls else None
        candidates = [("growth", f"{grown}'s hyperparameters", grown, s_g),
                      ("growth", f"{static}'s hyperparameters", g_s, static),
                      ("hyperparameters", f"{static}'s schedule", s_g, static),
                      ("hyperparameters", f"{grown}'s schedule", grown, g_s)]
        out += [(e, f, x, y) for e, f, x, y in candidates if x is not None and y is not None]
    return out


def factorial_table(evals: pd.DataFrame, n_resamples: int, rng: np.random.Generator, exp: str = "ant",
                    ) -> pd.DataFrame:
    """The 2 x 2 of schedule x hyperparameters per setting of replication `exp` with control arms: one row per
    contrast of :func:`factorial_contrasts` and metric of :data:`METRICS` (x against y in the columns of
    :func:`contrast`; for the hyperparameters' rows x is trained with the grown approach's values), the equivalence
    margin, and the verdict: ``x better``, ``y better``, ``equivalent within +-margin`` or ``inconclusive``; rows
    whose arms are not shipped say ``not run yet``, those without the metric ``not recorded``. Each row draws from
    its own child of `rng`, spawned in the table's fixed order."""
    rep, margin, rows = replication(exp), equivalence_margin(exp), []
    for setting in rep.settings.values():
        for effect, fixed, x, y in factorial_contrasts(setting):
            for metric in METRICS.get(exp, ("return",)):
                ids = {"setting": setting.name, "effect": effect, "held_fixed": fixed}
                rows.append(_arm_contrast_row(ids, evals, setting, x, y, metric, margin, n_resamples,
                                              rng.spawn(1)[0]))
    return pd.DataFrame(rows)


def _arm_contrast_row(ids: dict[str, Any], evals: pd.DataFrame, setting: Setting, x: str, y: str, metric: str,
                      margin: float, n_resamples: int, rng: np.random.Generator) -> dict[str, Any]:
    """One row of a table of arm-against-arm contrasts (:func:`factorial_table`, :func:`reference_table`): its
    identifying columns `ids`, then the contrast, the seeds and the margin, and :func:`contrast`'s columns with the
    verdict ``<x> better`` / ``<y> better`` / ...; ``not run yet`` or ``not recorded`` where an arm has no scores."""
    scores = final_scores(evals, metric)
    xs, ys = _arm(scores, setting.name, x), _arm(scores, setting.name, y)
    row = ids | {"contrast": f"{x} vs {y}", "metric": metric, "seeds": f"{len(xs)} vs {len(ys)}",
                 "of_seeds": setting.seeds, "margin": margin}
    if len(xs) == 0 or len(ys) == 0:
        return row | {"verdict": _missing(evals, setting.name, (x, y), metric)}
    return row | contrast(xs, ys, margin, n_resamples, rng, f"{x} better", f"{y} better")


def reference_table(evals: pd.DataFrame, n_resamples: int, rng: np.random.Generator, exp: str = "room",
                    ) -> pd.DataFrame:
    """Each reference arm of each setting of replication `exp` (:attr:`~growlib.replications.Setting.references`,
    e.g. Room's static-d1: "is depth 1 best?") against every other arm of the setting, per metric of
    :data:`METRICS`, in the columns of :func:`contrast` (x: the reference) with the verdict ``<ref> better``,
    ``<arm> better``, ``equivalent within +-margin`` or ``inconclusive``; rows whose arms are not shipped say ``not
    run yet``. Each row draws from its own child of `rng`, spawned in the table's fixed order."""
    rep, margin, rows = replication(exp), equivalence_margin(exp), []
    for setting in rep.settings.values():
        arms = [arm_name(a, d) for a, d in setting.arms if a not in setting.references or a != d]
        for ref in setting.references:
            for other in dict.fromkeys(arms):
                for metric in METRICS.get(exp, ("return",)):
                    rows.append(_arm_contrast_row({"setting": setting.name, "reference": ref}, evals, setting, ref,
                                                  other, metric, margin, n_resamples, rng.spawn(1)[0]))
    return pd.DataFrame(rows)


def growth_table(evals: pd.DataFrame, exp: str = "ant") -> pd.DataFrame:
    """Per setting and grown approach of replication `exp`: the return across growth (the first periodic
    evaluation after each growth minus the last before it, :func:`growlib.stats.growth_change`, mean over its
    growths per seed), the mean over seeds with Student's t 95% CI (``change_t_lo``, ``change_t_hi``), the family's
    equivalence margin and whether it agrees with the thesis's claim for the family
    (:data:`growlib.thesis.GROWTH_CLAIMS`: Net2Deeper "almost no drop") by
    :func:`growlib.comparison.growth_judgement`: no drop beyond the margin, a drop beyond it, or inconclusive."""
    rep = replication(exp)
    family = experiment(rep.experiment).family
    (headline, keeps), margin = GROWTH_CLAIMS[family], EQUIVALENCE_MARGINS[family]
    periodic = evals[evals["kind"] == "periodic"].assign(run_key=lambda d: d["seed"].astype(str))
    rows = []
    for setting in rep.settings.values():
        for grown, _ in setting.pairs:
            runs = periodic[(periodic["setting"] == setting.name) & (periodic["approach"] == grown)]
            c, seeds = growth_estimate(runs)
            row: dict[str, Any] = {"setting": setting.name, "approach": grown, "claim": headline, "seeds": seeds,
                                   "margin": margin}
            if c is None:
                rows.append({**row, "agrees": NOT_RUN})
                continue
            agrees, criterion = growth_judgement(c, keeps, seeds, margin)
            rows.append({**row, "change": c.point, "change_t_lo": c.lo, "change_t_hi": c.hi, "agrees": agrees,
                         "criterion": criterion})
    return pd.DataFrame(rows)


def falling_table(evals: pd.DataFrame, window: tuple[int, int]) -> pd.DataFrame:
    """What the evaluation episodes of each (setting, approach) are in the env steps `window` (both ends included;
    :data:`FALL_WINDOW`): ``evaluations`` (periodic evaluation points), ``episodes``, ``mean_length`` (over every
    episode of every seed), ``length_lo`` / ``length_hi`` (the least and largest mean length of one evaluation
    point, over the seeds' episodes), ``unhealthy_share`` (of episodes ending :data:`UNHEALTHY`: the Ant fell),
    ``unhealthy_lo`` / ``unhealthy_hi`` (per evaluation point, least and largest) and ``mean_return``. Sorted by
    setting and approach; no resampling (a description, not an estimate)."""
    lo, hi = window
    columns = ["setting", "approach", "from_step", "to_step", "evaluations", "episodes", "mean_length", "length_lo",
               "length_hi", "unhealthy_share", "unhealthy_lo", "unhealthy_hi", "mean_return"]
    periodic = evals[(evals["kind"] == "periodic") & evals["timestep"].between(lo, hi)]
    periodic = periodic.assign(fell=(periodic["status"] == UNHEALTHY).astype(float))
    rows = []
    for (setting, approach), df in periodic.groupby(["setting", "approach"], sort=True):
        per_point = df.groupby("timestep").agg(length=("length", "mean"), fell=("fell", "mean"))
        rows.append({"setting": setting, "approach": approach, "from_step": lo, "to_step": hi,
                     "evaluations": len(per_point), "episodes": len(df), "mean_length": df["length"].mean(),
                     "length_lo": per_point["length"].min(), "length_hi": per_point["length"].max(),
                     "unhealthy_share": df["fell"].mean(), "unhealthy_lo": per_point["fell"].min(),
                     "unhealthy_hi": per_point["fell"].max(), "mean_return": df["return"].mean()})
    return pd.DataFrame(rows, columns=columns)


def core_hours(manifest: dict[str, Any]) -> float:
    """What a shipped run cost where it was trained: ``wall_s x torch_threads / 3600`` of its MANIFEST."""
    return manifest["wall_s"] * manifest["torch_threads"] / 3600.0


def cost_table(manifests: list[dict[str, Any]]) -> pd.DataFrame:
    """What each arm's shipped, current runs cost where they were trained (`manifests`:
    :func:`growlib.archive.run_manifests`, the stale ones left out): per setting and arm ``runs``, ``core_hours``
    (the mean over runs of ``wall_s * torch_threads / 3600``; the time spent training and evaluating, an interrupted
    run's pause not counted) with its ``core_hours_lo`` / ``core_hours_hi`` (least and largest run) and
    ``core_hours_total``, ``env_steps_per_s`` (training env steps per wall-clock second, the mean over runs) and the
    ``cpu`` kinds they ran on. A description of this machine's cost, no estimate: shared and loaded, its speed varies
    from day to day."""
    columns = ["setting", "arm", "runs", "core_hours", "core_hours_lo", "core_hours_hi", "core_hours_total",
               "env_steps_per_s", "cpu"]
    runs = pd.DataFrame([{"setting": m["setting"], "arm": m.get("arm", m["approach"]),
                          "core_hours": core_hours(m),
                          "env_steps_per_s": m["env_steps"] / m["wall_s"], "cpu": m["machine"]["cpu"]}
                         for m in manifests if not m["stale"]])
    if runs.empty:
        return pd.DataFrame(columns=columns)
    table = runs.groupby(["setting", "arm"], sort=True).agg(
        runs=("core_hours", "size"), core_hours=("core_hours", "mean"), core_hours_lo=("core_hours", "min"),
        core_hours_hi=("core_hours", "max"), core_hours_total=("core_hours", "sum"),
        env_steps_per_s=("env_steps_per_s", "mean"), cpu=("cpu", lambda c: ", ".join(sorted(set(c)))))
    return table.reset_index()[columns]


RUN_LINE_HEADER = ("| run | final held-out return | held-out levels solved | best periodic return (step) "
                   "| periodic episodes reaching the goal | lapses after the first periodic 10 of 10 "
                   "| core-hours |\n|---|---|---|---|---|---|---|")
"""The head of the table of :func:`run_line` rows (the README's table of the Room runs)."""


def run_table(evals: pd.DataFrame, manifests: list[dict[str, Any]], exp: str = "ant") -> pd.DataFrame:
    """What each shipped, current run did: one seed each, a description, no estimate. One row per run of `evals`
    (:func:`growlib.archive.shipped_evaluations`) with a finished last stage, in (setting, approach, seed) order:
    ``label``; ``final_return`` (:func:`final_scores`: the mean over its last stage's held-out episodes);
    ``final_episodes``, and where the replication has :data:`SUCCESS` (:data:`METRICS`; NaN elsewhere)
    ``final_solved`` (of them, those that reach the goal) and ``periodic_success`` (the share of its periodic
    evaluation episodes that do), ``periodic_mastered_step`` (the first step at which every periodic episode reaches
    it; NaN if none) and ``periodic_lapses`` (after that step, the spells of consecutive periodic evaluations in
    which none does; NaN if never mastered);
    ``stage_final_returns`` (each stage's held-out mean, for a run of several stages);
    of its periodic evaluations' mean returns ``periodic_first`` (at step 0), ``periodic_best`` with
    ``periodic_best_step`` (the first step it is reached at) and ``periodic_last``; ``core_hours`` (:func:`core_hours`
    of its MANIFEST among `manifests`, :func:`growlib.archive.run_manifests`), ``commit`` (its
    first 7 characters) and ``cpu``."""
    columns = ["setting", "approach", "seed", "label", "final_return", "final_episodes", "final_solved",
               "stage_final_returns", "periodic_first", "periodic_best", "periodic_best_step", "periodic_last",
               "periodic_success", "periodic_mastered_step", "periodic_lapses", "core_hours", "commit", "cpu"]
    by_run = {(m["setting"], m.get("arm", m["approach"]), m["seed"]): m for m in manifests if not m["stale"]}
    has_success = SUCCESS in METRICS[exp]
    rows = []
    for score in final_scores(evals).itertuples(index=False):
        run = evals[(evals["setting"] == score.setting) & (evals["approach"] == score.approach)
                    & (evals["seed"] == score.seed)]
        final, periodic = run[run["kind"] == "final"], run[run["kind"] == "periodic"]
        last = final[final["stage"] == final["stage"].max()]
        curve = periodic.groupby("timestep")["return"].mean()
        stages = final.groupby("stage")["return"].mean()
        m = by_run.get((score.setting, score.approach, score.seed))
        mastered, lapses = _mastery(periodic) if has_success else (np.nan, np.nan)
        rows.append({"setting": score.setting, "approach": score.approach, "seed": score.seed,
                     "label": f"{score.setting}/{score.approach}/seed{score.seed}", "final_return": score.score,
                     "final_episodes": len(last),
                     "final_solved": int((last["status"] == SUCCESS).sum()) if has_success else np.nan,
                     "stage_final_returns": ", ".join(f"{r:.2f}" for r in stages) if len(stages) > 1 else "",
                     "periodic_first": curve.iloc[0] if len(curve) else np.nan,
                     "periodic_best": curve.max() if len(curve) else np.nan,
                     "periodic_best_step": int(curve.idxmax()) if len(curve) else np.nan,
                     "periodic_last": curve.iloc[-1] if len(curve) else np.nan,
                     "periodic_success": (periodic["status"] == SUCCESS).mean() if has_success and len(periodic)
                     else np.nan,
                     "periodic_mastered_step": mastered, "periodic_lapses": lapses,
                     "core_hours": np.nan if m is None else core_hours(m),
                     "commit": "" if m is None else m["commit"][:7], "cpu": "" if m is None else m["machine"]["cpu"]})
    return pd.DataFrame(rows, columns=columns)


def _mastery(periodic: pd.DataFrame) -> tuple[float, float]:
    """Of one run's periodic episodes: the first step at which every episode reaches the goal, and the spells after
    it of consecutive evaluations in which none does (NaN, NaN if no evaluation had every episode reach it)."""
    share = (periodic["status"] == SUCCESS).groupby(periodic["timestep"]).mean().sort_index()
    full = share.index[share.to_numpy() == 1.0]
    if not len(full):
        return np.nan, np.nan
    none = (share[share.index > full[0]] == 0.0).to_numpy()
    return float(full[0]), float(np.sum(none & ~np.concatenate([[False], none[:-1]])))


def run_cells(row: Any) -> dict[str, str]:
    """One row of :func:`run_table` as the pages write its numbers: ``final`` (the final held-out return, 3
    decimals), ``solved`` (``k of n`` held-out levels), ``first``, ``best`` (with its first step: ``1.00 (525k)``)
    and ``last`` of its periodic curve (2 decimals), ``share`` (of periodic episodes reaching the goal, in %),
    ``lapses`` (after the first evaluation in which every periodic episode reaches it, the spells in which none
    does) and
    ``hours`` (core-hours); ``--`` where a run has none of them."""
    signed = prose.number
    step = row.periodic_best_step
    lapses = row.periodic_lapses
    return {"final": signed(row.final_return, 3),
            "solved": "--" if pd.isna(row.final_solved) else f"{int(row.final_solved)} of {row.final_episodes}",
            "first": signed(row.periodic_first, 2), "last": signed(row.periodic_last, 2),
            "best": "--" if pd.isna(row.periodic_best) else f"{signed(row.periodic_best, 2)} ("
            + _step(step) + ")",
            "share": "--" if pd.isna(row.periodic_success) else f"{row.periodic_success:.0%}",
            "lapses": "--" if pd.isna(lapses) else f"{int(lapses)}",
            "hours": "--" if pd.isna(row.core_hours) else f"{row.core_hours:.1f}"}


def _step(step: float) -> str:
    """An env step as the pages write it: ``525k``, ``1.65M``."""
    return f"{step / 1e6:g}M" if step >= 1_000_000 else f"{step / 1e3:g}k"


def run_line(row: Any) -> str:
    """One row of :func:`run_table` as a row of the README's table of runs (:data:`RUN_LINE_HEADER`): the label,
    the final held-out return, the held-out levels solved, the best periodic return with its first step, the share
    of periodic episodes that reach the goal, the lapses after the first evaluation in which all do, and the
    core-hours (:func:`run_cells`)."""
    c = run_cells(row)
    return (f"| `{row.label}` | {c['final']} | {c['solved']} | {c['best']} | {c['share']} | {c['lapses']} "
            f"| {c['hours']} |")


PAGE_DIGITS: dict[tuple[str, str], int] = {("ant", "return"): 1, ("ant", "forward"): 1, ("room", "return"): 3,
                                           ("room", "success"): 2}
"""Per replication and metric, the decimals the pages give a contrast's estimates in (:func:`contrast_text`)."""


def contrast_stems(exp: str) -> list[str]:
    """The files (stems) notebook 10 writes a replication's contrasts to: grown vs static per metric, the 2 x 2 of
    the control arms and, where the replication has a reference arm, the reference arm against every other."""
    rep = replication(exp)
    stems = [f"tab_{rep.stem}" + ("" if metric == "return" else f"_{metric}") for metric in METRICS[exp]]
    stems.append(f"tab_{rep.stem}_2x2")
    if any(s.references for s in rep.settings.values()):
        stems.append(f"tab_{rep.stem}_reference")
    return stems


def _table(folder: Path, stem: str) -> pd.DataFrame:
    path = folder / f"{stem}.csv"
    if not path.is_file():
        raise FileNotFoundError(f"{path} is missing: `make notebook NB=10_replicate_headline SCALE=full` "
                                "writes it (and `make report` copies it into report/tables/)")
    return pd.read_csv(path)


def contrast_rows(exp: str, folder: Path) -> pd.DataFrame:
    """Every contrast row of the replication's tables in `folder` (the committed report's ``tables/``, or a
    figures folder notebook 10 wrote), in :func:`contrast_stems`' order, with ``name`` (its pair or contrast) and
    ``table`` (the stem it came from); a table notebook 10 has not written is one clear error."""
    frames = []
    for stem in contrast_stems(exp):
        df = _table(folder, stem)
        frames.append(df.assign(name=df["pair"] if "pair" in df else df["contrast"], table=stem))
    return pd.concat(frames, ignore_index=True)


def growth_rows(exp: str, folder: Path) -> pd.DataFrame:
    """The replication's table of the return across growth (:func:`growth_table`) as notebook 10 wrote it in
    `folder`; a table it has not written is one clear error."""
    return _table(folder, f"tab_{replication(exp).stem}_growth")


def growth_text(row: Any, exp: str) -> str:
    """One row of :func:`growth_rows` as the pages state it, in a line: the grown arm, setting and seeds; the mean
    change of the return across growth (first evaluation after minus last before) with its t 95% CI; the margin and
    the judgement; or that it has not run."""
    head = f"across growth, {row.approach} ({row.setting}, {row.seeds} seed{'' if row.seeds == 1 else 's'})"
    if pd.isna(row.change):
        return f"{head}: {row.agrees}"

    def n(x: float) -> str:
        return _page_number(x, exp, "return")

    return (f"{head}: change {n(row.change)} [t 95%: {n(row.change_t_lo)}, {n(row.change_t_hi)}] (first evaluation "
            f"after growth less the last before; margin ±{row.margin:g}; the claim: {row.claim}): {row.agrees}")


def _page_number(x: float, exp: str, metric: str) -> str:
    """A contrast's estimate as the pages write it: signed, thousands separated, :data:`PAGE_DIGITS` decimals."""
    return prose.number(x, PAGE_DIGITS[(exp, metric)], sign=True, thousands=True)


def stated(rows: pd.DataFrame) -> pd.DataFrame:
    """The contrast rows (:func:`contrast_rows`) the pages state: those with runs on both sides (not
    :data:`NOT_RUN`, not :data:`NOT_RECORDED`), one-seed rows included."""
    return rows[~rows["verdict"].isin([NOT_RUN, NOT_RECORDED])]


def contrast_lines(exp: str, folder: Path, settings: Sequence[str]) -> list[str]:
    """The pages' lines of replication `exp` in `settings` from the tables in `folder` (:func:`contrast_rows`,
    :func:`growth_rows`): each contrast with runs on both sides (:func:`stated`, :func:`contrast_text`), then the
    return across each growth that has run (:func:`growth_text`)."""
    rows = stated(contrast_rows(exp, folder))
    growth = growth_rows(exp, folder)
    return ([contrast_text(r, exp) for r in rows[rows["setting"].isin(settings)].itertuples()]
            + [growth_text(r, exp) for r in growth[growth["setting"].isin(settings)].itertuples()
               if not pd.isna(r.change)])


def contrast_parts(row: Any, exp: str) -> dict[str, str]:
    """One judged contrast row (:func:`contrast_rows`) as the pages write its numbers: ``diff``, the difference of the
    means with its studentized-bootstrap CI; ``hl``, the Hodges-Lehmann shift with its exact interval and coverage;
    ``p``, the exact rank test's; ``kept``, the verdict's kind and how often two more seeds per arm keep it. An
    interval with no finite end on either side is ``unbounded``."""
    def n(x: float) -> str:
        return _page_number(x, exp, row.metric)

    def interval(method: str, lo: float, hi: float) -> str:
        return f"[{method}: unbounded]" if np.isinf(lo) and np.isinf(hi) else f"[{method}: {n(lo)}, {n(hi)}]"

    kept = getattr(row, fewseeds.KEPT_COLUMN)
    finding = row.finding is True or str(row.finding) == "True"  # (read back from a CSV: a string)
    return {"diff": f"difference of means {n(row.mean_diff)} "
                    + interval("studentized bootstrap", row.mean_diff_bootstrap_t_lo, row.mean_diff_bootstrap_t_hi),
            "hl": f"HL shift {n(row.hl_shift)} " + (interval("exact", row.hl_exact_lo, row.hl_exact_hi)
                                                     if np.isinf(row.hl_exact_lo) and np.isinf(row.hl_exact_hi) else
                                                     interval(f"exact {row.hl_exact_coverage:.1%}", row.hl_exact_lo,
                                                              row.hl_exact_hi)),
            "p": f"exact rank test p = {prose.p_value(row.rank_test_p_exact)}",
            "kept": f"{str(row.verdict).split(':')[0]}, kept by two more seeds per arm in {100 * kept:.3g}% of draws "
                    + ("(a finding)" if finding else "(not a finding)")}


def contrast_text(row: Any, exp: str) -> str:
    """One contrast row (:func:`contrast_rows`) as the pages state it, in a line: the contrast, setting, metric and
    seeds, then :func:`contrast_parts` (the difference is the first arm's less the second's) and, for a grown vs
    static pair, whether the companion paper's gain, as a difference (derived), lies in the bootstrap CI (an unbounded
    CI is said to decide nothing: every number lies in it); a row with
    one seed on a side gives the difference of the means alone, one not run or not recorded says so (``python -m
    growlib.replicate contrasts`` prints them)."""
    head = f"{row.name} ({row.setting}, {row.metric}, {row.seeds})"
    said = str(row.verdict)
    if said in (NOT_RUN, NOT_RECORDED):
        return f"{head}: {said}"
    if said.endswith(verdicts.ONE_SEED):
        return f"{head}: difference of means {_page_number(row.mean_diff, exp, row.metric)} ({verdicts.ONE_SEED})"
    c = contrast_parts(row, exp)
    within = getattr(row, "paper_gain_within_mean_diff_ci", np.nan)  # grown vs static pairs only
    unbounded = np.isinf(row.mean_diff_bootstrap_t_lo) and np.isinf(row.mean_diff_bootstrap_t_hi)
    placed = ("the bootstrap CI, unbounded, can neither hold nor exclude it" if unbounded else
              f"it lies {'inside' if str(within) == 'True' else 'outside'} the bootstrap CI")
    paper = "" if pd.isna(within) else (
        f"; the paper's {row.paper_max_gain_pct:g}% as a difference of "
        f"{_page_number(row.paper_gain_as_difference, exp, row.metric)} (derived): {placed}")
    return f"{head}: {c['diff']}; {c['hl']}; {c['p']}: {c['kept']}{paper}"
