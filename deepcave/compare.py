"""Compare DeepCAVE's budget correlations (``deepcave/check.py``'s JSON) with growlib's.

Runs in the MAIN venv. For every (experiment, approach) of the scale's results store, growlib's numbers
are ``growlib.stats.budget_correlation`` on ``growlib.results.trials(study)`` (what the notebooks use,
default ``min_common=3``); DeepCAVE's are its Budget Correlation plugin on the SMAC run folder
``data/<scale>/smac/<experiment>/<approach>/<seed>/``, where <experiment> is the one that ran the HPO: an approach
that shares another experiment's HPO (``Approach.hpo_of``, the wider room experiments' depth-1 baseline) is compared
with that experiment's folder.

Crashed trials are left out on both sides (DeepCAVE keeps only SUCCESS trials; the store keeps a crashed trial
with the crash cost SMAC was told and status ``crashed``). A budget pair passes when
- both are NaN, or
- |growlib - DeepCAVE| <= 0.005 (DeepCAVE rounds to 2 decimals) and growlib's value rounded the same
  way equals DeepCAVE's exactly, and both counted the same configs common to the two budgets, or
- growlib is NaN only because fewer than ``min_common`` configs are common (a documented difference of
  definition: DeepCAVE correlates even 2 configs) and growlib with ``min_common=2`` agrees as above;
  such pairs are labelled ``n<3`` and counted separately.
A fixed-configuration ablation (``grown-dN-fixed``: the store's trials all have origin ``fixed: ...``, from
``growlib.runner.run_fixed``) has trials at several budgets but no HPO and no SMAC run folder; it is listed
as skipped. Everything else fails, and so does an approach with more than one budget in the store that DeepCAVE
did not load (or the other way round), or a run folder DeepCAVE failed to read.

Usage: ``python deepcave/compare.py --scale ci --deepcave data/ci/deepcave/deepcave_budget_correlation.json``
Exit status 0 only if everything passes.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from growlib.experiments import experiment
from growlib.experiments import tuned_in as tuned_in_experiment
from growlib.results import trials as load_trials
from growlib.stats import budget_correlation
from growlib.study import Study

TOL = 0.005 + 1e-9
"""DeepCAVE rounds each correlation to 2 decimals."""

MIN_COMMON = 3
"""growlib.stats.budget_correlation's default."""

FIXED = "SKIP (fixed configuration, no HPO)"
"""Summary result of a fixed-configuration ablation (grown-dN-fixed): trials at several budgets, no SMAC run."""


def _round2(x: float) -> float:
    return float(round(np.float64(x), 2))  # the very call DeepCAVE makes (round() on a numpy float)


def _n_common(df: pd.DataFrame, b1: float, b2: float) -> int:
    ok = df[np.isfinite(df["cost"].astype(float))]
    return len(set(ok.loc[ok["budget"] == b1, "config_id"]) & set(ok.loc[ok["budget"] == b2, "config_id"]))


def successful(trials: pd.DataFrame) -> pd.DataFrame:
    """The trials DeepCAVE's plugin sees: crashed ones dropped. The store keeps a crashed trial with the crash
    cost SMAC was told (finite) and status ``crashed``; DeepCAVE keeps only SUCCESS trials."""
    return trials[trials["status"] != "crashed"] if "status" in trials else trials


def _fixed(df: pd.DataFrame) -> bool:
    """Whether the approach's trials are a fixed-configuration ablation (``growlib.runner.run_fixed``: one
    configuration through every stage, recorded as trials with origin ``fixed: ...``, no SMAC run)."""
    return "origin" in df and len(df) > 0 and df["origin"].astype(str).str.startswith("fixed").all()


def tuned_in(exp: str, approach: str) -> tuple[str, str]:
    """Where the SMAC run of `exp`/`approach` is: its own folder, or, for an approach that shares another
    experiment's HPO (``Approach.hpo_of``: the wider experiments' depth-1 baseline is the deeper one's), that
    experiment's (``growlib.experiments.tuned_in``). ``growlib.results.trials`` lists such trials under both
    experiments' names; SMAC ran them once, under the one that tuned them. Unknown names are their own."""
    try:
        source, shared = tuned_in_experiment(experiment(exp), experiment(exp).approach(approach))
    except (KeyError, ValueError):
        return exp, approach
    return source.name, shared.name


def compare(trials: pd.DataFrame, deepcave: dict) -> tuple[pd.DataFrame, pd.DataFrame, list[str]]:
    """(per-pair rows, per-approach summary, problems that are not about a pair)."""
    problems = [f"DeepCAVE failed to load {f['path']}: {f['error']}" for f in deepcave["failed"]]
    trials = successful(trials)
    dc_runs: dict[tuple[str, str], list[dict]] = {}
    for r in deepcave["runs"]:
        dc_runs.setdefault((r["experiment"], r["approach"]), []).append(r)

    pairs, summary, used = [], [], set()
    for (exp, approach), df in trials.groupby(["experiment", "approach"], sort=True):
        budgets = sorted(df["budget"].unique())
        where = tuned_in(exp, approach)  # a shared baseline: the SMAC folder of the experiment that ran it
        recs = dc_runs.get(where, [])
        used.add(where)
        if len(budgets) < 2 and not any(r["multi_fidelity"] for r in recs):
            if not recs:
                shared = f" (it shares the HPO of {where[0]}/{where[1]})" if where != (exp, approach) else ""
                problems.append(f"{exp}/{approach}: no SMAC run folder loaded by DeepCAVE{shared}")
            continue  # single-fidelity: nothing to correlate
        row = {"experiment": exp, "approach": approach, "budgets": len(budgets), "trials": len(df)}
        if not recs and _fixed(df):
            summary.append({**row, "dc_trials": 0, "pairs": 0, "n<3": 0, "max_abs_diff": math.nan,
                            "result": FIXED})
            continue  # one configuration trained through every stage: no HPO, no SMAC run folder, nothing to compare
        if len(recs) != 1 or not recs[0]["multi_fidelity"]:
            why = "no run folder" if not recs else f"{len(recs)} seed folders" if len(recs) > 1 else "one budget"
            summary.append({**row, "dc_trials": sum(r["n_trials"] for r in recs), "pairs": 0, "n<3": 0,
                            "max_abs_diff": math.nan, "result": f"FAIL ({why} in DeepCAVE)"})
            continue
        rec = recs[0]
        ours = budget_correlation(df, min_common=MIN_COMMON)
        ours2 = budget_correlation(df, min_common=2)
        theirs = {(c["budget1"], c["budget2"]): c for c in rec["correlations"]}
        n_fail = n_small = 0
        diffs = []
        if [float(b) for b in budgets] != rec["budgets"]:
            problems.append(f"{exp}/{approach}: budgets differ: store {budgets}, DeepCAVE {rec['budgets']}")
            n_fail += 1
        for i, b1 in enumerate(budgets):
            for b2 in budgets[i + 1:]:
                g, g2 = float(ours.loc[b1, b2]), float(ours2.loc[b1, b2])
                c = theirs.get((float(b1), float(b2)))
                d = math.nan if c is None or c["rho"] is None else c["rho"]
                n_g, n_d = _n_common(df, b1, b2), (None if c is None else c["n_common"])
                label = "FAIL"
                ref = g
                if math.isnan(g) and n_g < MIN_COMMON and not math.isnan(g2):
                    ref, label = g2, "n<3"
                if c is None:
                    label = "FAIL (pair missing in DeepCAVE)"
                elif math.isnan(ref) and math.isnan(d):
                    label = "PASS" if label == "FAIL" else label
                elif not (math.isnan(ref) or math.isnan(d)) and abs(ref - d) <= TOL and _round2(ref) == d \
                        and n_g == n_d:
                    label = "PASS" if label == "FAIL" else label
                else:
                    label = "FAIL"
                diff = abs(ref - d) if not (math.isnan(ref) or math.isnan(d)) else (0.0 if math.isnan(ref) and
                                                                                   math.isnan(d) else math.inf)
                diffs.append(diff)
                n_fail += label.startswith("FAIL")
                n_small += label == "n<3"
                pairs.append({"experiment": exp, "approach": approach, "budget1": b1, "budget2": b2,
                              "growlib": g, "growlib_min2": g2, "deepcave": d, "abs_diff": diff,
                              "n_common_growlib": n_g, "n_common_deepcave": n_d, "result": label})
        summary.append({**row, "dc_trials": rec["n_trials"], "pairs": len(diffs), "n<3": n_small,
                        "max_abs_diff": max(diffs) if diffs else math.nan,
                        "result": "FAIL" if n_fail else "PASS"})
    for (exp, approach), recs in dc_runs.items():
        if (exp, approach) not in used and any(r["multi_fidelity"] for r in recs):
            problems.append(f"{exp}/{approach}: DeepCAVE has a multi-fidelity run the store has no trials of")
    return pd.DataFrame(pairs), pd.DataFrame(summary), problems


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scale", required=True)
    ap.add_argument("--deepcave", type=Path, required=True, help="check.py's JSON")
    ap.add_argument("--out", type=Path, help="per-pair CSV to write (default: beside the JSON)")
    args = ap.parse_args(argv)

    deepcave = json.loads(args.deepcave.read_text())
    trials = load_trials(Study.of(args.scale))
    pairs, summary, problems = compare(trials, deepcave)
    out = args.out or args.deepcave.with_name("comparison.csv")
    pairs.to_csv(out, index=False)
    summary.to_csv(out.with_name(out.stem + "_summary.csv"), index=False)

    n_sf = sum(not r["multi_fidelity"] for r in deepcave["runs"])
    n_crashed = len(trials) - len(successful(trials))
    print(f"DeepCAVE {deepcave['deepcave']} vs growlib.stats.budget_correlation, scale={args.scale}: "
          f"{len(deepcave['runs'])}/{deepcave['n_folders']} run folders loaded ({n_sf} single-budget), "
          f"tolerance {TOL:.3f} (DeepCAVE rounds to 2 decimals); {n_crashed} crashed trials left out on both sides")
    with pd.option_context("display.width", 200, "display.max_rows", 500):
        if len(summary):
            print(summary.to_string(index=False, float_format=lambda x: f"{x:.4f}"))
        bad = pairs[pairs["result"] != "PASS"] if len(pairs) else pairs
        if len(bad):
            print("\npairs that are not a plain PASS:")
            print(bad.to_string(index=False, float_format=lambda x: f"{x:.4f}"))
    for p in problems:
        print(f"FAIL: {p}")
    compared = summary[summary["result"] != FIXED] if len(summary) else summary
    n_fixed = len(summary) - len(compared)
    ok = not problems and len(compared) > 0 and (compared["result"] == "PASS").all()
    n_small = int(compared["n<3"].sum()) if len(compared) else 0
    max_diff = float(np.nanmax(compared["max_abs_diff"])) if len(compared) and compared["max_abs_diff"].notna().any() \
        else math.nan
    print(f"\n{'PASS' if ok else 'FAIL'}: {len(compared)} multi-fidelity approaches, {len(pairs)} budget pairs, "
          f"max |growlib - DeepCAVE| = {max_diff:.4f}; {n_small} of them with < {MIN_COMMON} common configs "
          f"(growlib NaN by design) agree with growlib at min_common=2; {n_fixed} fixed-configuration ablations "
          f"skipped (no HPO, no SMAC run). Per pair: {out}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
