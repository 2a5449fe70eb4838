"""A rerun of a finished HPO trains nothing (issue 33): at ci, serially and on 2 Dask workers, from the store or
from its journal alone; on a shipped small HPO imported into a fresh store; and no finished HPO's run reads
``running`` (successive halving's unpromoted runs are ``stopped``)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from growlib import archive, paths, runner, trials
from growlib.experiments import experiment
from growlib.store import open_store
from growlib.study import Study

EXP, APPROACH = "deeper-ant", "grown-d4"


def _run_files(scale: str) -> dict[str, float]:
    """Every file under the scale's run folders (checkpoints, sidecars), with its modification time."""
    root = paths.runs_dir(scale)
    return {str(p.relative_to(root)): p.stat().st_mtime_ns for p in root.rglob("*") if p.is_file()} \
        if root.exists() else {}


@pytest.fixture(scope="module")
def ci_root(tmp_path_factory):
    """A GROWLIB_ROOT where the ci HPO of deeper-ant/grown-d4 ran once (4 runs: the first rung's 3 configurations,
    1 seed each, one of them promoted to the end)."""
    root = tmp_path_factory.mktemp("rerun_ci")
    mp = pytest.MonkeyPatch()
    mp.setattr(paths, "ROOT", root)
    try:
        runner.run_matrix([EXP], Study.of("ci"), approaches=[APPROACH], progress=False)
    finally:
        mp.undo()
    return root


def _train_nothing(monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("a seed was trained")
    monkeypatch.setattr(trials, "_train_seed", refuse)


@pytest.mark.parametrize("n_workers", [1, 2])
def test_a_rerun_of_a_finished_ci_hpo_trains_nothing(ci_root, tmp_path, monkeypatch, n_workers):
    """Before issue 33 the rerun left a 5th run folder (one trial trained past the stop, never told or stored)."""
    shutil.copytree(ci_root / "data", tmp_path / "data")
    monkeypatch.setattr(paths, "ROOT", tmp_path)
    files, trials = _run_files("ci"), open_store("ci").frame("trials")
    assert len(list(paths.runs_dir("ci").iterdir())) == 4
    _train_nothing(monkeypatch)  # in this process; Dask workers would be other processes: the files tell
    out = runner.run_matrix([EXP], Study.of("ci"), approaches=[APPROACH], n_workers=n_workers, progress=False)
    assert _run_files("ci") == files and len(list(paths.runs_dir("ci").iterdir())) == 4
    assert open_store("ci").frame("trials").equals(trials)
    assert all(r.replayed for r in out[(EXP, APPROACH)].records)
    # the store gone (its journal and run folders left): the journal replays, still nothing trains
    for p in paths.data_dir("ci").glob("results.sqlite*"):
        p.unlink()
    again = runner.run_matrix([EXP], Study.of("ci"), approaches=[APPROACH], n_workers=n_workers, progress=False)
    assert _run_files("ci") == files and len(list(paths.runs_dir("ci").iterdir())) == 4
    assert [r.config_id for r in again[(EXP, APPROACH)].records] == list(trials["config_id"])
    assert set(open_store("ci").frame("runs")["status"]) == {"finished", "stopped"}


def test_no_run_of_a_finished_hpo_reads_running(ci_root, monkeypatch):
    """3 of the 4 ci runs were not promoted to the last budget: ``stopped``, at the stage their stages show."""
    monkeypatch.setattr(paths, "ROOT", ci_root)
    store = open_store("ci")
    runs, stages = store.frame("runs"), store.frame("stages")
    assert sorted(runs["status"]) == ["finished"] + ["stopped"] * 3
    done = stages.groupby("run_key")["stage"].count()
    for key, status, n in zip(runs["run_key"], runs["status"], runs["n_stages"], strict=True):
        assert (done[key] == n) == (status == "finished")


def test_a_shipped_small_hpo_imported_into_a_fresh_store_trains_nothing(tmp_path, monkeypatch):
    """The shipped small deeper-ant/grown-d4 (trained on an Intel VM): imported, rerun: no run folder, no SMAC asked,
    its trials as shipped, none of its runs ``running``. Before issue 33 the rerun trained a budget-2 trial."""
    src = archive.hpo_dir(Study.of("small"), EXP, APPROACH)
    shutil.copytree(src, tmp_path / "results" / "small" / EXP / APPROACH)
    monkeypatch.setattr(paths, "ROOT", tmp_path)
    assert archive.import_all(Study.of("small")) == [f"{EXP}/{APPROACH}"]
    before = open_store("small").frame("trials")
    _train_nothing(monkeypatch)

    def no_smac(*args, **kwargs):
        raise AssertionError("SMAC was asked")
    monkeypatch.setattr(runner, "run_hpo", no_smac)
    result = runner.run_approach(experiment(EXP), experiment(EXP).approach(APPROACH), Study.of("small"), progress=False)
    assert not paths.runs_dir("small").exists() or not any(paths.runs_dir("small").iterdir())
    assert open_store("small").frame("trials").equals(before) and len(result.records) == len(before)
    manifest = json.loads((Path(src) / "MANIFEST.json").read_text())
    assert result.incumbent_cost == pytest.approx(manifest["incumbent_cost"])
    assert "running" not in set(open_store("small").frame("runs")["status"])
