"""Notebook smoke tests: each notebook runs end to end at scale=ci (jupytext -> ipynb -> papermill).

Outputs go to a temporary GROWLIB_ROOT, so the tests never touch data/ or figures/. The analysis
notebooks (03 and later) read HPO results: a module fixture first tunes a small subset of the ci
matrix (:data:`HPO_SUBSET`) into one temporary root that they all share, in notebook order.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import jupytext
import nbformat
import pandas as pd
import papermill
import pytest

from growlib.paths import ROOT

NOTEBOOKS = sorted((ROOT / "notebooks").glob("[0-9][0-9]_*.py"))
SMOKE_NOTEBOOKS: tuple[str, ...] = ("00", "01", "03", "04", "05", "06", "07", "08", "09")
"""Notebook numbers smoke-tested here. 02 (the whole HPO matrix, minutes at ci) is not: the analysis
notebooks run on :data:`HPO_SUBSET`, tuned by the same library functions 02 calls."""
ANALYSIS = "03"
"""Notebooks numbered from this one on read the HPO results."""
HPO_SUBSET: tuple[tuple[str, str], ...] = (
    ("deeper-room-random", "grown-d2"), ("deeper-room-random", "static-d1"), ("deeper-room-random", "static-d2"),
    ("deeper-room-monster", "static-d2"), ("deeper-ant", "grown-d8"),
)
"""(experiment, approach) pairs tuned for the analysis notebooks: every kind of figure and table
(a grown and a static Room approach, Monster's deaths, Ant's action size and a deep grown net)."""
SUBSET_IDS: tuple[str, ...] = ("Fig 5.1", "Fig 5.2", "Fig 5.3", "Fig 5.14", "Fig 5.17", "Fig 5.18", "Fig A.5",
                               "Tab A.3", "Tab A.8", "Tab A.9")
"""Thesis ids whose files the subset must produce (all their artifacts' focal approaches are tuned)."""


def _execute(notebook: Path, root: Path) -> float:
    """Run `notebook` at scale=ci with outputs under `root`; returns its wall time in seconds."""
    source = root / f"{notebook.stem}.src.ipynb"
    nbformat.write(jupytext.read(notebook), source)
    t0 = time.perf_counter()
    papermill.execute_notebook(str(source), str(root / f"{notebook.stem}.ipynb"), parameters={"scale": "ci"},
                               kernel_name="python3", cwd=str(ROOT), progress_bar=False)
    return time.perf_counter() - t0


@pytest.fixture(scope="module")
def hpo_root(tmp_path_factory) -> Path:
    """A GROWLIB_ROOT holding the ci HPO of :data:`HPO_SUBSET` (run in a child process: paths are
    fixed when growlib is imported)."""
    root = tmp_path_factory.mktemp("hpo_ci")
    code = ("import sys; from growlib import experiments as ex, runner; from growlib.study import Study\n"
            "for e, a in [tuple(p.split('/')) for p in sys.argv[1:]]:\n"
            "    runner.run_approach(ex.experiment(e), ex.experiment(e).approach(a), Study.of('ci'), progress=False)\n")
    env = {**os.environ, "GROWLIB_ROOT": str(root), "OMP_NUM_THREADS": "1"}
    subprocess.run([sys.executable, "-c", code, *[f"{e}/{a}" for e, a in HPO_SUBSET]], env=env, check=True,
                   cwd=ROOT, timeout=900)
    return root


@pytest.mark.notebook
@pytest.mark.parametrize("notebook", [nb for nb in NOTEBOOKS if nb.name[:2] in SMOKE_NOTEBOOKS], ids=lambda p: p.stem)
def test_notebook_runs_at_ci_scale(notebook: Path, tmp_path, monkeypatch, request):
    root = request.getfixturevalue("hpo_root") if notebook.name[:2] >= ANALYSIS else tmp_path
    monkeypatch.setenv("GROWLIB_ROOT", str(root))  # the kernel inherits the environment
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    figures = root / "data" / "ci" / "figures"
    before = {p.name: p.stat().st_mtime_ns for p in figures.iterdir()} if figures.is_dir() else {}
    _execute(notebook, root)
    # this notebook's own outputs: files it created or rewrote (the folder is shared with earlier notebooks)
    written = [p.name for p in figures.iterdir() if before.get(p.name) != p.stat().st_mtime_ns]
    assert written, f"{notebook.stem} wrote no figure or table of its own"


@pytest.mark.notebook
def test_index_lists_every_id_and_its_files_exist(hpo_root, monkeypatch):
    """After the analysis notebooks (run here if the test above did not), index.csv maps every
    inventory id to files; those of the tuned subset exist."""
    from growlib import report

    figures = hpo_root / "data" / "ci" / "figures"
    monkeypatch.setenv("GROWLIB_ROOT", str(hpo_root))
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    if not (figures / "index.csv").exists():
        for nb in [nb for nb in NOTEBOOKS if ANALYSIS <= nb.name[:2] <= "08"]:
            _execute(nb, hpo_root)
    index = pd.read_csv(figures / "index.csv")
    assert list(index.columns) == ["thesis_id", "files", "notebook", "experiment", "scale", "with_trials"]
    assert list(index["thesis_id"]) == report.inventory() and set(index["scale"]) == {"ci"}
    rows = index.set_index("thesis_id")
    for thesis_id in SUBSET_IDS:
        for name in rows.loc[thesis_id, "files"].split(";"):
            assert (figures / name).exists(), f"{thesis_id}: {name} missing"
    assert (figures / "INDEX.md").exists() and (figures / "comparison.csv").exists()


def test_smoke_notebooks_exist():
    """Every notebook number listed for smoke tests has a notebook (a renamed one is not skipped silently)."""
    numbers = {nb.name[:2] for nb in NOTEBOOKS}
    assert set(SMOKE_NOTEBOOKS) <= numbers


REAL_CI_INDEX = ROOT / "data" / "ci" / "figures" / "index.csv"


@pytest.mark.skipif(not REAL_CI_INDEX.exists(), reason="run `make reproduce SCALE=ci` first")
def test_ci_run_regenerates_every_inventory_id():
    """After `make reproduce SCALE=ci` (the whole matrix), every inventory id points to files that exist."""
    from growlib import report

    index = pd.read_csv(REAL_CI_INDEX)
    assert list(index["thesis_id"]) == report.inventory()
    missing = [f"{r.thesis_id}: {name}" for r in index.itertuples() for name in r.files.split(";")
               if not (REAL_CI_INDEX.parent / name).exists()]
    assert not missing, missing
    partial = [r.thesis_id for r in index.itertuples() if len(set(r.with_trials.split("/"))) > 1]
    assert not partial, partial  # the whole matrix ran: no figure is drawn from part of its approaches
