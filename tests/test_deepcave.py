"""DeepCAVE (its own venv .venv-deepcave, `make deepcave-setup`) reads growlib's SMAC folders and agrees with
growlib.stats.budget_correlation. The tests that run DeepCAVE are skipped where that venv has not been built;
the comparison's lookup of each approach's SMAC run folder is tested without it."""

from __future__ import annotations

import hashlib
import importlib.util
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

REPO = Path(__file__).resolve().parent.parent
DC_PY = REPO / ".venv-deepcave" / "bin" / "python"
CHECK = REPO / "deepcave" / "check.py"

needs_deepcave = pytest.mark.skipif(
    not DC_PY.exists(), reason="DeepCAVE's venv .venv-deepcave is not built (run `make deepcave-setup`, ~3 min)"
)


def _compare_module():
    spec = importlib.util.spec_from_file_location("growlib_deepcave_compare", REPO / "deepcave" / "compare.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _check(smac_dir: Path, out: Path) -> dict:
    proc = subprocess.run([str(DC_PY), str(CHECK), "--smac", str(smac_dir), "--out", str(out)],
                          capture_output=True, text=True, timeout=600, cwd=REPO)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return json.loads(out.read_text())


def _noise(cid: str, budget: int) -> float:
    return int(hashlib.sha256(f"{cid}/{budget}".encode()).hexdigest()[:8], 16) / 2**32 - 0.5


@needs_deepcave
def test_deepcave_reads_growlib_hpo_folders_and_agrees(tmp_path):
    """A real growlib.hpo run (SMAC 2.4.1, journal beside SMAC's files, crashed and diverged trials) on a noisy
    synthetic target: DeepCAVE loads it and its Budget Correlation plugin equals growlib's on every pair."""
    from growlib.hpo import run_hpo
    from growlib.ids import config_id
    from growlib.params import search_space
    from growlib.tuning import HPOSettings, TrialResult

    def target(cfg: dict, budget: int, seed: int) -> TrialResult:
        cid = config_id(cfg)
        if cfg["ent_coef"] > 0.27:
            return TrialResult(float("nan"), (), 100, "crashed")
        cost = (math.log10(cfg["learning_rate"]) + 3.0) ** 2 + cfg["ent_coef"] - 0.1 * budget
        cost += 0.6 * _noise(cid, budget)
        return TrialResult(cost, (cost,), 100, "diverged" if cfg["n_epochs"] > 18 else "ok")

    out_dir = tmp_path / "smac" / "synthetic"
    s = HPOSettings(schedule=(10, 6, 4), min_trials=5, n_seeds=1, env_budget_per_seed=100 * 40)
    res = run_hpo(target, search_space(), s, out_dir, "grown", progress=False)
    static_settings = HPOSettings(facade="blackbox", n_seeds=1, max_trials=8, env_budget_per_seed=100 * 4)
    static = run_hpo(target, search_space(), static_settings, out_dir, "static", progress=False)
    # as the store keeps them: a crashed trial with the crash cost SMAC was told (finite), status "crashed"
    rows = [{"experiment": "synthetic", "approach": a, "config_id": r.config_id, "budget": r.budget,
             "cost": s.crash_cost if r.result.status == "crashed" else r.result.cost, "status": r.result.status,
             "origin": r.origin} for a, h in (("grown", res), ("static", static)) for r in h.records]
    # a fixed-configuration ablation (growlib.runner.run_fixed): trials on every budget, no SMAC run
    rows += [{"experiment": "synthetic", "approach": "grown-fixed", "config_id": "c0", "budget": b, "cost": -b,
              "status": "ok", "origin": "fixed: incumbent of static"} for b in (1, 2, 3)]
    trials = pd.DataFrame(rows)
    assert {"crashed", "diverged", "ok"} <= set(trials["status"])
    assert (res.run_dir / "growlib_journal.jsonl").exists()

    dc = _check(tmp_path / "smac", tmp_path / "dc.json")
    assert dc["failed"] == [] and dc["n_folders"] == 2
    grown = next(r for r in dc["runs"] if r["approach"] == "grown")
    assert grown["multi_fidelity"] and grown["budgets"] == [1.0, 2.0, 3.0]
    assert grown["statuses"]["SUCCESS"] == int((trials.query("approach == 'grown'")["status"] != "crashed").sum())
    assert not next(r for r in dc["runs"] if r["approach"] == "static")["multi_fidelity"]

    compare = _compare_module()
    pairs, summary, problems = compare.compare(trials, dc)
    assert problems == []
    assert len(pairs) == 3 and (pairs["n_common_growlib"] >= 3).all(), pairs  # real correlations, not n<3
    assert (pairs["result"] == "PASS").all(), pairs.to_string()
    assert summary["result"].tolist() == ["PASS", compare.FIXED]
    assert pairs["growlib"].notna().all() and (pairs["abs_diff"] <= 0.005 + 1e-9).all()


def _make_check(data: Path, root: Path) -> str:
    """`make deepcave-setup deepcave-check SCALE=ci` on the store and SMAC folders under `data` (GROWLIB_ROOT
    `root`); returns its output after asserting it passed."""
    env = {**os.environ, "GROWLIB_ROOT": str(root)}
    proc = subprocess.run(["make", "-s", "-o", ".venv/.installed", "deepcave-setup", "deepcave-check", "SCALE=ci",
                           f"DATA={data}"], capture_output=True, text=True, cwd=REPO, env=env, timeout=900)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "\nPASS:" in proc.stdout, proc.stdout
    return proc.stdout


@pytest.mark.slow
@needs_deepcave
def test_deepcave_check_on_ci_hpo():
    """`make deepcave-setup deepcave-check SCALE=ci` on the repository's ci HPO (the matrix or a family of it):
    every SMAC folder loads, correlations agree, fixed-configuration ablations are skipped."""
    if not list((REPO / "data" / "ci" / "executed").glob("02_run_hpo*.ipynb")):
        pytest.skip("no finished ci HPO (data/ci/executed/02_run_hpo*.ipynb): run `make hpo SCALE=ci` first")
    _make_check(REPO / "data" / "ci", REPO)


@pytest.mark.slow
@needs_deepcave
def test_deepcave_check_on_a_tiny_ci_store(tmp_path):
    """The same make targets on a store this test builds: the ci HPO of deeper-ant/grown-d4 (4 budgets,
    ~1-2 min on 2 workers) in a scratch GROWLIB_ROOT."""
    code = ("from growlib import experiments as ex, runner\nfrom growlib.study import Study\n"
            "e = ex.experiment('deeper-ant')\n"
            "runner.run_approach(e, e.approach('grown-d4'), Study.of('ci'), n_workers=2, progress=False)\n")
    env = {**os.environ, "GROWLIB_ROOT": str(tmp_path), "OMP_NUM_THREADS": "1"}
    subprocess.run([sys.executable, "-c", code], env=env, cwd=REPO, check=True, timeout=900)
    out = _make_check(tmp_path / "data" / "ci", tmp_path)
    assert "1/1 run folders loaded" in out and "PASS: 1 multi-fidelity approaches, 6 budget pairs" in out, out


def _shared_baseline_store(tmp_path: Path):
    """A store with the deeper-room-monster depth-1 baseline's trials (which wider-room-monster shares, hpo_of)."""
    from growlib.store import Store, TrialRow

    store = Store(tmp_path / "results.sqlite")
    for i in range(2):
        store.write_trial(TrialRow("deeper-room-monster", "static-d1", i, f"c{i}", "{}", 1, 0, 0, "initial", None,
                                   -0.5 * i, json.dumps([-0.5 * i]), 100, 1.0, "ok", "[]"))
    return store


def _dc_run(exp: str, approach: str) -> dict:
    return {"path": f"smac/{exp}/{approach}/0", "experiment": exp, "approach": approach, "seed": "0", "n_trials": 2,
            "statuses": {"SUCCESS": 2}, "n_configs": 2, "budgets": [1.0], "multi_fidelity": False, "correlations": []}


def test_a_shared_baseline_is_looked_for_where_its_hpo_ran(tmp_path):
    """``growlib.results.trials`` lists the depth-1 baseline under both room experiments (the wider one shares the
    deeper one's HPO); its SMAC folder is the deeper one's alone, and the comparison finds it there (``make
    deepcave-check SCALE=ci`` failed on the whole matrix: 'wider-room-monster/static-d1: no SMAC run folder')."""
    from growlib.results import trials
    from growlib.study import Study

    compare = _compare_module()
    df = trials(Study.of("ci", _shared_baseline_store(tmp_path)))
    assert {"deeper-room-monster", "wider-room-monster"} <= set(df["experiment"])  # the shared copy is there
    dc = {"runs": [_dc_run("deeper-room-monster", "static-d1")], "failed": []}
    assert compare.compare(df, dc)[2] == []
    assert compare.tuned_in("wider-room-monster", "static-d1") == ("deeper-room-monster", "static-d1")
    assert compare.tuned_in("synthetic", "grown") == ("synthetic", "grown")  # not of the study: its own
    # without the deeper experiment's folder both fail, the shared one saying where it was looked for
    problems = compare.compare(df, {"runs": [], "failed": []})[2]
    assert problems == ["deeper-room-monster/static-d1: no SMAC run folder loaded by DeepCAVE",
                        "wider-room-monster/static-d1: no SMAC run folder loaded by DeepCAVE (it shares the HPO of "
                        "deeper-room-monster/static-d1)"]
