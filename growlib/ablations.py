"""Beyond the thesis: how much of the gain is growth and how much the schedule, dormant units,
and the compute growing saves — tidy frames from a study's store for notebook 09.

The approaches compared at equal final size (:func:`ablation_set`, from the matrix's roles: see
:meth:`growlib.experiments.Experiment.ablations` and :meth:`~growlib.experiments.Experiment.same_size_static`):

- ``grown-dN``: grown, tuned by size-as-fidelity successive halving (the thesis's method);
- ``mf-static-dN``: the same schedule with the final-size static network (no growth);
- ``grown-dN-fixed``: the same growth with the static baseline's incumbent configuration (no HPO);
- ``static-dN``: the final-size static network tuned by single-fidelity SMAC (the baseline).
"""

from __future__ import annotations

import json
from collections.abc import Sequence

import numpy as np
import pandas as pd

from growlib import curves, stats, verdicts
from growlib.experiments import Approach, Experiment, experiment, experiments
from growlib.results import incumbent_trial, tuned
from growlib.study import Study


def _incumbent_keys(study: Study, experiment_name: str, approach: str) -> list[str]:
    """Run keys of the incumbent trial's runs (one per PPO seed)."""
    return list(incumbent_trial(study, experiment_name, approach)["run_keys"])


def _present(study: Study, experiment_name: str, approaches: Sequence[str]) -> list[str]:
    """The approaches of `approaches` that have trials in the study's store."""
    names = set(study.store.frame("trials").query("experiment == @experiment_name")["approach"])
    return [experiment(experiment_name).approach(a).name for a in approaches if a in names]


def dormancy_curves(
    study: Study, experiment_name: str, approaches: Sequence[str], tau: float = 0.1, *,
    rng: np.random.Generator | None = None,
) -> dict[str, pd.DataFrame]:
    """Share of tau-dormant extractor units of each approach's incumbent over training: per seed and
    evaluation the mean over layers, then the mean over seeds with a 95% bootstrap CI (columns
    ``timestep, mean, lo, hi, n_seeds``)."""
    st, rng = study.store, rng if rng is not None else np.random.default_rng(0)
    dormant = st.frame("dormant")
    dormant = dormant[np.isclose(dormant["tau"], tau)]
    out = {}
    for a in _present(study, experiment_name, approaches):
        mine = dormant[dormant["run_key"].isin(_incumbent_keys(study, experiment_name, a))]
        per_seed = mine.groupby(["seed", "timestep"], as_index=False)["fraction"].mean()
        out[a] = curves.mean_ci_over_seeds(per_seed, ["timestep"], "fraction", study.profile.bootstrap, 0.95, rng)
    return out


def cumulative_flops(stages: pd.DataFrame, timesteps: pd.Series) -> np.ndarray:
    """Training FLOPs spent by one run up to each of `timesteps` (FLOPs per step are constant
    within a stage: linear inside it). `stages` holds the run's rows of the ``stages`` table."""
    s = stages.sort_values("stage")
    start, end, flops = (s[c].to_numpy(float) for c in ("step_start", "step_end", "train_flops"))
    before = np.concatenate([[0.0], np.cumsum(flops)[:-1]])
    t = np.asarray(timesteps, dtype=float)
    k = np.clip(np.searchsorted(end, t, side="left"), 0, len(s) - 1)
    frac = np.clip((t - start[k]) / np.maximum(end[k] - start[k], 1.0), 0.0, 1.0)
    return before[k] + frac * flops[k]


def flops_curves(
    study: Study, experiment_name: str, approaches: Sequence[str], *,
    rng: np.random.Generator | None = None,
) -> dict[str, pd.DataFrame]:
    """Return against cumulative training FLOPs for each approach's incumbent: per seed and
    evaluation the IQM of the episodes, placed at that run's FLOPs so far; then the mean over seeds
    with a 95% bootstrap CI (columns ``flops, mean, lo, hi, n_seeds``)."""
    st, rng = study.store, rng if rng is not None else np.random.default_rng(0)
    evals = st.frame("evaluations").query("kind == 'periodic'")
    stages = st.frame("stages")
    out = {}
    for a in _present(study, experiment_name, approaches):
        rows = []
        for key in _incumbent_keys(study, experiment_name, a):
            e = evals[evals["run_key"] == key]
            per_eval = e.groupby(["seed", "timestep"], as_index=False)["return"].agg(stats.iqm)
            per_eval["flops"] = cumulative_flops(stages[stages["run_key"] == key], per_eval["timestep"])
            rows.append(per_eval)
        df = pd.concat(rows)
        # seeds share the architecture schedule, so their FLOPs at one timestep agree
        df["flops"] = df.groupby("timestep")["flops"].transform("mean")
        out[a] = curves.mean_ci_over_seeds(df, ["flops"], "return", study.profile.bootstrap, 0.95, rng)
    return out


def compute_table(
    study: Study, experiment_name: str, approaches: Sequence[str],
) -> pd.DataFrame:
    """Compute accounting per approach: counted training FLOPs and wall time of one incumbent run
    (mean over seeds), and of the whole HPO (every stage of every run of its trials, each counted
    once), with the env steps behind them."""
    st = study.store
    trials = st.frame("trials").query("experiment == @experiment_name")
    stages = st.frame("stages")
    rows = []
    for a in _present(study, experiment_name, approaches):
        keys = _incumbent_keys(study, experiment_name, a)
        inc = stages[stages["run_key"].isin(keys)].groupby("run_key")[["train_flops", "wall_s"]].sum()
        all_keys = {k for ks in trials.query("approach == @a")["run_keys"] for k in json.loads(ks)}
        hpo = stages[stages["run_key"].isin(all_keys)]
        rows.append({
            "approach": a,
            "run_flops": inc["train_flops"].mean(), "run_wall_s": inc["wall_s"].mean(),
            "hpo_flops": hpo["train_flops"].sum(), "hpo_wall_s": hpo["wall_s"].sum(),
            "hpo_env_steps": int((hpo["step_end"] - hpo["step_start"]).sum()),
        })
    return pd.DataFrame(rows)


def final_returns(study: Study, experiment_name: str, approach: str) -> np.ndarray:
    """(seeds, episodes) held-out returns after the incumbent's last stage, one row per PPO seed."""
    st = study.store
    keys = _incumbent_keys(study, experiment_name, approach)
    ev = st.frame("evaluations").query("kind == 'final'")
    rows = []
    for key in keys:
        e = ev[ev["run_key"] == key]
        rows.append(e[e["stage"] == e["stage"].max()].sort_values("episode")["return"].to_numpy(float))
    return np.stack(rows)


def grown_vs_static(
    study: Study, pairs: Sequence[tuple[str, str, str]], *,
    rng: np.random.Generator | None = None,
) -> pd.DataFrame:
    """For each (experiment, grown approach, other approach): the IQM of held-out returns of both
    incumbents with stratified-bootstrap 95% CIs (seeds resampled, episodes pooled as in rliable's
    ``aggregate_iqm``), and the probability of improvement P(grown > other) across seeds with its CI."""
    rng = rng if rng is not None else np.random.default_rng(0)
    n = study.profile.bootstrap
    rows = []
    for exp, grown, other in pairs:
        present = _present(study, exp, (grown, other))
        if len(present) < 2:
            continue
        g, o = final_returns(study, exp, grown), final_returns(study, exp, other)
        iqm_g = stats.stratified_bootstrap_ci(g, n_resamples=n, rng=rng)
        iqm_o = stats.stratified_bootstrap_ci(o, n_resamples=n, rng=rng)
        per_seed_g, per_seed_o = g.mean(axis=1), o.mean(axis=1)
        poi = stats.probability_of_improvement(per_seed_g, per_seed_o, n_resamples=n, rng=rng)
        rows.append({
            "experiment": exp, "grown": grown, "other": other,
            "iqm_grown": iqm_g.point, "iqm_grown_lo": iqm_g.lo, "iqm_grown_hi": iqm_g.hi,
            "iqm_other": iqm_o.point, "iqm_other_lo": iqm_o.lo, "iqm_other_hi": iqm_o.hi,
            "p_improvement": poi.point, "p_improvement_lo": poi.lo, "p_improvement_hi": poi.hi,
            "rank_test_p": stats.rank_test_p(per_seed_g, per_seed_o), "seeds": len(g),
        })
    return pd.DataFrame(rows)


def _with_ablations(exp: Experiment) -> list[Approach]:
    """Its grown approaches that have both ablations (:meth:`growlib.experiments.Experiment.ablations`)."""
    return [a for a in exp.of_role("grown") if {b.role for b in exp.ablations(a.name)} == {"mf-static", "grown-fixed"}]


ABLATION_SETS: tuple[tuple[str, int], ...] = tuple(
    (e.name, a.final_arch.depth) for e in experiments() for a in _with_ablations(e))
"""(experiment, final depth) of every ablation set: each grown approach of the matrix with both ablations."""


def available_sets(study: Study) -> list[tuple[str, int]]:
    """The ablation sets of :data:`ABLATION_SETS` with data in `study`: those whose grown approach has a trial. A
    partial matrix (one ``FAMILY``, the shipped part of a campaign) has no data for the others, and no figure is
    drawn from nothing."""
    done = tuned(study)
    return [(e, d) for e, d in ABLATION_SETS if (e, ablation_set(d, e)[0]) in done]


def ablation_set(depth: int, experiment_name: str | None = None) -> list[str]:
    """The four approaches compared at final depth `depth` in `experiment_name` (default: the first ablation set
    of that depth): grown + SH, SH without growth, growth without HPO, the static baseline of the same size."""
    name = experiment_name or next((e for e, d in ABLATION_SETS if d == depth), None)
    if name is None or (name, depth) not in ABLATION_SETS:
        raise ValueError(f"no ablation set ({experiment_name or 'any experiment'}, final depth {depth}); "
                         f"valid: {ABLATION_SETS}")
    exp = experiment(name)
    grown = next(a for a in _with_ablations(exp) if a.final_arch.depth == depth)
    role = {b.role: b.name for b in exp.ablations(grown.name)}
    static = exp.same_size_static(grown.name)
    assert static is not None  # a grown-fixed ablation exists only beside its same-size static (Experiment.ablations)
    return [grown.name, role["mf-static"], role["grown-fixed"], static.name]


def equal_size_pairs() -> list[tuple[str, str, str]]:
    """(experiment, grown approach, static approach of the same final size) across the matrix
    (:meth:`growlib.experiments.Experiment.same_size_static`), and, in the ablation sets, the grown
    approach against both ablations."""
    pairs = [(e.name, a.name, s.name) for e in experiments() for a in e.of_role("grown")
             if (s := e.same_size_static(a.name)) is not None]
    for exp, depth in ABLATION_SETS:
        grown, mf, fixed, _ = ablation_set(depth, exp)
        pairs += [(exp, grown, mf), (exp, grown, fixed)]
    return pairs


def saving(table: pd.DataFrame, grown: str, static: str, column: str = "run_flops") -> float:
    """The share of `column` (FLOPs or wall time) that growing saves against the static network:
    ``1 - grown / static`` (positive: growing is cheaper); NaN if either has no row."""
    if table.empty or not {grown, static} <= set(table["approach"]):
        return float("nan")
    t = table.set_index("approach")
    return float(1.0 - t.loc[grown, column] / t.loc[static, column])


_COLUMNS = ["experiment", "depth", "question", "measure", "value", "lo", "hi", "answer"]
"""Columns of :func:`answers`."""


def _improvement_rows(versus: pd.DataFrame, exp: str, depth: int, names: list[str]) -> list[dict[str, object]]:
    """The rows of one ablation set that `versus` (indexed by experiment, grown, other) answers by P(improvement)."""
    grown, mf, fixed, static = names
    rows = []
    for other, question, better, worse in (
        (static, "gain over the static baseline", "grown beats static", "static beats grown"),
        (mf, "growth (same schedule, grown vs not)", "growth helps", "growth hurts"),
        (fixed, "multi-fidelity schedule (same growth, HPO vs fixed config)", "the schedule helps",
         "the schedule hurts"),
    ):
        if (exp, grown, other) not in versus.index:
            continue
        r = versus.loc[(exp, grown, other)]
        rows.append({"experiment": exp, "depth": depth, "question": question, "measure": f"P({grown} > {other})",
                     "value": r.p_improvement, "lo": r.p_improvement_lo, "hi": r.p_improvement_hi,
                     "answer": verdicts.verdict(r.p_improvement_lo, r.p_improvement_hi, r.rank_test_p,
                                                int(r["seeds"]), better, worse)})
    return rows


def _dormancy_rows(study: Study, exp: str, depth: int, grown: str, static: str,
                   rng: np.random.Generator | None) -> list[dict[str, object]]:
    """The dormant-unit row of one ablation set: the grown and static incumbents' last shares, tau = 0.1."""
    dorm = dormancy_curves(study, exp, [grown, static], rng=rng)
    if len(dorm) != 2:
        return []
    g, s = dorm[grown].iloc[-1], dorm[static].iloc[-1]
    fewer = "grown has fewer" if g.hi < s.lo else "grown has more" if g.lo > s.hi else "no clear difference"
    fewer = fewer if min(g.n_seeds, s.n_seeds) >= 2 else f"{fewer} ({verdicts.ONE_SEED})"
    return [{"experiment": exp, "depth": depth, "question": "dormant units at the end (tau 0.1)",
             "measure": f"{grown} [{static}: {s['mean']:.3f} ({s.lo:.3f}, {s.hi:.3f})]",
             "value": g["mean"], "lo": g.lo, "hi": g.hi, "answer": fewer}]


def _compute_rows(compute: pd.DataFrame, exp: str, depth: int, names: list[str]) -> list[dict[str, object]]:
    """The compute rows of one ablation set: the FLOPs growing saves in one run with the same configuration
    (``grown-dN-fixed`` vs ``static-dN``: growth alone) and in the whole HPO."""
    grown, _, fixed, static = names
    c = compute[compute["experiment"] == exp]
    rows: list[dict[str, object]] = []
    one_run = saving(c, fixed, static)  # same configuration (the static incumbent's): growth alone
    if not np.isnan(one_run):
        rows.append({"experiment": exp, "depth": depth, "question": "compute saved by growing (one run, same config)",
                     "measure": f"1 - FLOPs({fixed}) / FLOPs({static})", "value": one_run, "lo": np.nan,
                     "hi": np.nan, "answer": f"{100 * one_run:.0f}% of the training FLOPs"})
    whole = saving(c, grown, static, "hpo_flops")
    if not np.isnan(whole):
        rows.append({"experiment": exp, "depth": depth, "question": "compute saved by growing (whole HPO)",
                     "measure": f"1 - FLOPs(HPO {grown}) / FLOPs(HPO {static})", "value": whole, "lo": np.nan,
                     "hi": np.nan, "answer": f"{100 * whole:.0f}% of the HPO's training FLOPs"})
    return rows


def answers(study: Study, versus: pd.DataFrame, compute: pd.DataFrame, *,
            rng: np.random.Generator | None = None) -> pd.DataFrame:
    """The three questions, per ablation set, answered from `versus` (:func:`grown_vs_static`) and
    `compute` (:func:`compute_table` rows with an ``experiment`` column):
    how much of the gain is growth / the schedule (probability of improvement across seeds with
    its 95% CI), do grown networks have fewer dormant units at the end (mean share, tau = 0.1, with
    CIs over seeds), and how much compute growing saves: for one run with the same configuration
    (``grown-dN-fixed`` vs ``static-dN``: FLOPs also scale with the tuned n_epochs, so incumbents
    with different configurations are not comparable) and for the whole HPO at equal env steps."""
    rows = []
    v = versus.set_index(["experiment", "grown", "other"])
    for exp, depth in ABLATION_SETS:
        names = ablation_set(depth, exp)
        rows += _improvement_rows(v, exp, depth, names)
        rows += _dormancy_rows(study, exp, depth, names[0], names[3], rng)
        rows += _compute_rows(compute, exp, depth, names)
    return pd.DataFrame(rows, columns=_COLUMNS)
