"""Load a scale's SMAC run folders with DeepCAVE and compute DeepCAVE's budget correlations.

Runs INSIDE DeepCAVE's venv (``.venv-deepcave``, built by ``make deepcave-setup``); it imports nothing
from growlib (growlib needs the main venv). ``deepcave/compare.py`` (main venv) then compares the output
with ``growlib.stats.budget_correlation`` on the results store's trials.

Every run folder ``<smac>/<experiment>/<approach>/<seed>/`` that DeepCAVE recognises as a SMAC 2 run
(``SMAC3v2Run.is_valid_run``: ``runhistory.json`` and ``configspace.json``; growlib's journal beside them is
ignored by DeepCAVE) is loaded with ``SMAC3v2Run.from_path``. For each run with more than one budget
(the multi-fidelity ones: DeepCAVE's ``BudgetCorrelation.check_run_compatibility`` rule), the budget
correlations are DeepCAVE's own: ``BudgetCorrelation.process(run, {"objective_id": <cost>})``, the
function the dashboard's "Budget Correlation" plugin calls (Spearman of per-config mean cost over
SUCCESS trials on both budgets, rounded to 2 decimals by DeepCAVE). Nothing is reimplemented here; the
number of configs common to both budgets is added for diagnosis (from DeepCAVE's ``run.get_configs``).

Usage: ``python deepcave/check.py --smac data/ci/smac --out data/ci/deepcave/deepcave_budget_correlation.json``
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
import warnings
from pathlib import Path


def _jsonable(x: float) -> float | None:
    return None if x is None or (isinstance(x, float) and math.isnan(x)) else float(x)


def run_folders(smac_dir: Path) -> list[Path]:
    """Every SMAC 2 run folder below `smac_dir` (DeepCAVE's own validity test), sorted."""
    from deepcave.runs.converters.smac3v2 import SMAC3v2Run

    found = {p.parent for p in smac_dir.rglob("runhistory.json")}
    return sorted(p for p in found if SMAC3v2Run.is_valid_run(str(p)))


def check_run(path: Path, smac_dir: Path) -> dict:
    """Load one run folder with DeepCAVE; its budgets, trial counts and (multi-fidelity) budget correlations."""
    from deepcave.plugins.budget.budget_correlation import BudgetCorrelation
    from deepcave.runs import Status
    from deepcave.runs.converters.smac3v2 import SMAC3v2Run

    rel = path.relative_to(smac_dir).parts
    rec: dict = {"path": str(path), "experiment": rel[0] if len(rel) == 3 else None,
                 "approach": rel[1] if len(rel) == 3 else None, "seed": rel[2] if len(rel) == 3 else None}
    t0 = time.perf_counter()
    run = SMAC3v2Run.from_path(path)
    rec["load_s"] = round(time.perf_counter() - t0, 3)
    statuses: dict[str, int] = {}
    for trial in run.history:  # RUNNING trials (SMAC status 0) are dropped by the converter itself
        statuses[trial.status.name] = statuses.get(trial.status.name, 0) + 1
    budget_ids = run.get_budget_ids(include_combined=False)
    budgets = [float(run.get_budget(i)) for i in budget_ids]
    rec.update(
        n_trials=len(run.history), statuses=statuses, n_configs=len(run.configs), budgets=budgets,
        objectives=run.get_objective_names(), multi_fidelity=len(budgets) > 1, correlations=[],
    )
    if not rec["multi_fidelity"]:
        return rec
    objective_id = run.get_objective_names().index("cost") if "cost" in run.get_objective_names() else 0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # scipy's ConstantInputWarning / small-sample warnings
        out = BudgetCorrelation.process(run, {"objective_id": objective_id})
    sym = out["correlations_symmetric"]
    for i, id1 in enumerate(budget_ids):
        b1, h1 = run.get_budget(id1), run.get_budget(id1, human=True)
        c1 = set(run.get_configs(b1, statuses=[Status.SUCCESS]))
        for id2 in budget_ids[i + 1:]:
            b2, h2 = run.get_budget(id2), run.get_budget(id2, human=True)
            c2 = set(run.get_configs(b2, statuses=[Status.SUCCESS]))
            rec["correlations"].append({
                "budget1": float(b1), "budget2": float(b2), "rho": _jsonable(sym[h1][h2]),
                "rho_sym": _jsonable(sym[h2][h1]), "n_common": len(c1 & c2),
            })
    return rec


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--smac", type=Path, required=True, help="a scale's SMAC output, data/<scale>/smac")
    ap.add_argument("--out", type=Path, required=True, help="JSON file to write")
    args = ap.parse_args(argv)

    import deepcave

    smac_dir = args.smac.resolve()
    folders = run_folders(smac_dir)
    if not folders:
        print(f"no SMAC run folders under {smac_dir}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    runs, failed = [], []
    for path in folders:
        try:
            runs.append(check_run(path, smac_dir))
        except Exception as e:  # report every folder DeepCAVE cannot read, then fail
            failed.append({"path": str(path), "error": f"{type(e).__name__}: {e}"})
    result = {
        "deepcave": deepcave.version, "python": sys.version.split()[0], "smac_dir": str(smac_dir),
        "n_folders": len(folders), "seconds": round(time.perf_counter() - t0, 2), "runs": runs, "failed": failed,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1))
    mf = [r for r in runs if r["multi_fidelity"]]
    print(f"DeepCAVE {deepcave.version}: loaded {len(runs)}/{len(folders)} SMAC run folders under {smac_dir} "
          f"({len(mf)} with >1 budget, {sum(len(r['correlations']) for r in mf)} budget pairs) in "
          f"{result['seconds']} s -> {args.out}")
    for f in failed:
        print(f"  FAILED to load {f['path']}: {f['error']}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
