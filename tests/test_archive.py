"""Shipped HPOs (growlib.ship writes and verifies them, growlib.archive reads them) on a real ci HPO: export, import
into a fresh clone's store, figures' inputs read back identical, staleness by run key, and verification by
retraining."""

from __future__ import annotations

import json
import shutil
import sqlite3

import numpy as np
import pytest

from growlib import archive, paths, results, runner, ship, shipping, specs
from growlib.experiments import experiment, get_profile
from growlib.hpo_store import finished_hpo
from growlib.store import TrialRow, open_store
from growlib.study import Study

EXP, APPROACH = "deeper-ant", "static-d2"


@pytest.fixture(scope="module")
def hpo_root(tmp_path_factory):
    """A GROWLIB_ROOT with the finished ci HPO of deeper-ant/static-d2 (2 trials) and its export."""
    root = tmp_path_factory.mktemp("archive_ci")
    mp = pytest.MonkeyPatch()
    mp.setattr(paths, "ROOT", root)
    try:
        runner.run_approach(experiment(EXP), experiment(EXP).approach(APPROACH), Study.of("ci"), progress=False)
        ship.export_hpo(Study.of("ci"), EXP, APPROACH)
    finally:
        mp.undo()
    return root


def test_export_ships_the_hpo_whole_with_a_manifest(hpo_root, monkeypatch):
    monkeypatch.setattr(paths, "ROOT", hpo_root)
    [m] = archive.shipped(Study.of("ci"))
    assert (m["experiment"], m["approach"], m["trials"]) == (EXP, APPROACH, 2)
    assert {"store.sqlite", "weights.npz", "smac/0/growlib_journal.jsonl"} <= set(m["files"])
    folder = archive.hpo_dir(Study.of("ci"), EXP, APPROACH)
    with np.load(folder / "weights.npz") as z:
        assert sorted(z.files) == ["seed0_layer0", "seed0_layer1"]  # depth 2, the ci profile's 1 seed
    assert archive.stale(Study.of("ci")) == []


def test_finished_hpo_is_the_one_answer_of_the_runner_and_the_archive(hpo_root, tmp_path, monkeypatch):
    """Whether an HPO finished, read from the store (growlib.hpo_store.finished_hpo): what the runner replays instead
    of asking SMAC and what the archive ships, with the incumbent results.incumbent_trial names; without its last
    trial it has not finished. A fixed-configuration ablation finished when every stage is a trial."""
    shutil.copytree(hpo_root / "data", tmp_path / "data")
    monkeypatch.setattr(paths, "ROOT", tmp_path)
    store, profile = open_store("ci"), get_profile("ci")
    done = finished_hpo(store, EXP, experiment(EXP).approach(APPROACH), profile)
    best = results.incumbent_trial(Study.of("ci"), EXP, APPROACH)
    assert done is not None and [r.index for r in done.records] == [0, 1]
    assert (done.incumbent, done.incumbent_cost) == (best["config"], best["cost"])
    con = sqlite3.connect(paths.db_path("ci"))
    con.execute("DELETE FROM trials WHERE trial = 1")
    con.commit()
    con.close()
    assert finished_hpo(store, EXP, experiment(EXP).approach(APPROACH), profile) is None
    fixed = experiment(EXP).approach("grown-d4-fixed")
    for budget in range(1, fixed.n_stages + 1):
        assert finished_hpo(store, EXP, fixed, profile) is None
        store.write_trial(TrialRow(EXP, fixed.name, budget - 1, "c0", json.dumps(best["config"]), budget, 0, 0,
                                   "fixed", None, -float(budget), "[]", 10, 1.0, "ok", "[]"))
    done = finished_hpo(store, EXP, fixed, profile)
    assert done is not None and done.incumbent == best["config"] and done.incumbent_cost == -fixed.n_stages


def test_an_unfinished_hpo_is_never_shipped(hpo_root, tmp_path, monkeypatch):
    shutil.copytree(hpo_root / "data", tmp_path / "data")
    monkeypatch.setattr(paths, "ROOT", tmp_path)
    con = sqlite3.connect(paths.db_path("ci"))
    con.execute("DELETE FROM trials WHERE trial = 1")
    con.commit()
    con.close()
    assert finished_hpo(open_store("ci"), EXP, experiment(EXP).approach(APPROACH), get_profile("ci")) is None
    with pytest.raises(ValueError, match="has not finished: not shipped"):
        ship.export_hpo(Study.of("ci"), EXP, APPROACH)
    assert not (tmp_path / "results").exists()


def test_a_fresh_clone_reads_the_shipped_hpo_as_if_it_had_run(hpo_root, tmp_path, monkeypatch):
    monkeypatch.setattr(paths, "ROOT", hpo_root)
    before = results.incumbents(Study.of("ci"))
    weights = results.incumbent_weights(Study.of("ci"), EXP, APPROACH)
    shutil.copytree(hpo_root / "results", tmp_path / "results")  # what a clone has: results/, no data/
    monkeypatch.setattr(paths, "ROOT", tmp_path)
    assert archive.import_all(Study.of("ci")) == [f"{EXP}/{APPROACH}"]
    assert archive.import_all(Study.of("ci")) == [f"{EXP}/{APPROACH}"] and len(open_store("ci").frame("trials")) == 2
    after = results.incumbents(Study.of("ci"))
    assert after.equals(before)
    assert all(np.array_equal(a, b) for a, b in zip(results.incumbent_weights(Study.of("ci"), EXP, APPROACH), weights,
                                                    strict=True))
    assert (paths.smac_dir("ci") / EXP / APPROACH).is_dir()  # DeepCAVE reads it


def _move_a_shipped_cost() -> int:
    """Move the shipped trial cheapest to retrain's cost by 1e-9, its MANIFEST updated with it (a result the code
    does not reproduce); returns the trial."""
    folder = archive.hpo_dir(Study.of("ci"), EXP, APPROACH)
    con = sqlite3.connect(folder / "store.sqlite")
    trial = int(ship.choose(Study.of("ci"), 1, cheapest=True)["trial"].iloc[0])
    [cost] = con.execute("SELECT cost FROM trials WHERE trial = ?", (trial,)).fetchone()
    con.execute("UPDATE trials SET cost = ? WHERE trial = ?", (cost + 1e-9, trial))
    con.commit()
    con.close()
    manifest = json.loads((folder / shipping.MANIFEST).read_text())
    manifest["files"]["store.sqlite"] = shipping.sha256(folder / "store.sqlite")
    (folder / shipping.MANIFEST).write_text(json.dumps(manifest))
    return trial


def test_verify_retrains_and_names_the_first_difference(hpo_root, tmp_path, monkeypatch):
    shutil.copytree(hpo_root / "results", tmp_path / "results")
    monkeypatch.setattr(paths, "ROOT", tmp_path)
    [line] = ship.verify_hpos(Study.of("ci"), 1, cheapest=True, scratch=tmp_path)
    assert line.startswith(f"OK {EXP}/{APPROACH} trial") and "bit-identical" in line, line
    trial = _move_a_shipped_cost()
    lines = ship.verify_hpos(Study.of("ci"), None, scratch=tmp_path)
    assert any(x.startswith(f"MISMATCH {EXP}/{APPROACH} trial {trial} (budget 1): cost") for x in lines), lines
    # a changed file without its manifest: refused before anything is read
    (archive.hpo_dir(Study.of("ci"), EXP, APPROACH) / "weights.npz").write_bytes(b"not weights")
    with pytest.raises(ValueError, match="does not match its MANIFEST"):
        archive.shipped(Study.of("ci"))


def test_a_difference_from_what_another_cpu_kind_shipped_is_named_not_failed(hpo_root, tmp_path, monkeypatch):
    """Float arithmetic differs between CPU kinds: a retrained trial that differs from one shipped from another
    kind is an OTHER-CPU line, not a failure (`make verify`'s exit status 0); on the same kind it fails (1)."""
    shutil.copytree(hpo_root / "results", tmp_path / "results")
    monkeypatch.setattr(paths, "ROOT", tmp_path)
    trial = _move_a_shipped_cost()
    args = ["verify", "--scale", "ci", "--n", "1", "--cheapest"]
    assert ship.main(args) == 1
    monkeypatch.setattr(shipping, "machine", lambda: {"cores": 2, "cpu": "Another CPU",
                                                      "cpu_kind": "Another CPU (family 1, model 2)", "python": "3"})
    [line] = ship.verify_hpos(Study.of("ci"), 1, cheapest=True, scratch=tmp_path)
    assert line.startswith(f"{shipping.OTHER_CPU} {EXP}/{APPROACH} trial {trial} (budget 1): cost"), line
    assert "this one is 'Another CPU (family 1, model 2)'" in line and ship.main(args) == 0
    assert not shipping.verified(["OK a", "MISMATCH b"]) and shipping.verified([line, "OK a"])


def test_a_cpu_kind_is_its_microarchitecture_not_its_model_name_alone():
    """Virtual machines report one model name (``AMD EPYC``) for CPU generations whose float arithmetic differs, so
    a kind adds the x86 family and model; a record without them (shipped before kinds were recorded) names a kind
    that no machine is, so a difference from it is never called a failure."""
    amd = "processor\t: 0\nvendor_id\t: AuthenticAMD\ncpu family\t: 26\nmodel\t\t: 2\nmodel name\t: AMD EPYC\n"
    assert shipping.cpu_kind_of("AMD EPYC", amd) == "AMD EPYC (family 26, model 2)"
    assert shipping.cpu_kind_of("AMD EPYC", amd.replace("cpu family\t: 26", "cpu family\t: 25")) != \
        shipping.cpu_kind_of("AMD EPYC", amd)
    assert shipping.cpu_kind_of("Neoverse", "processor\t: 0\nBogoMIPS\t: 50.00\n") == "Neoverse"
    here = shipping.machine()
    assert shipping.cpu_kind(here) == here["cpu_kind"] and shipping.same_cpu(shipping.cpu_kind(here))
    legacy = shipping.cpu_kind({"cores": 2, "cpu": here["cpu"], "python": "3.11.7"})
    assert legacy == f"{here['cpu']} (family and model not recorded)" and not shipping.same_cpu(legacy)
    assert [shipping.cpu_rank(r) for r in (here, {"cpu": here["cpu"]}, {"cpu": "Another CPU"},
                                            {"cpu": here["cpu"], "cpu_kind": "x (family 1, model 2)"})] == [0, 1, 2, 2]


def test_a_result_changing_commit_makes_shipped_hpos_stale_not_wrong(hpo_root, tmp_path, monkeypatch):
    shutil.copytree(hpo_root / "results", tmp_path / "results")
    monkeypatch.setattr(paths, "ROOT", tmp_path)
    monkeypatch.setattr(specs, "COMPUTATION_VERSION", specs.COMPUTATION_VERSION + 1)
    [line] = archive.stale(Study.of("ci"))
    assert line.startswith(f"STALE {EXP}/{APPROACH} (scale=ci): shipped by ") and "computation version" in line
    assert ship.verify_hpos(Study.of("ci"), None, scratch=tmp_path) == []  # a stale HPO is reported, never "verified"


def test_reproduce_on_shipped_results_trains_nothing(hpo_root, tmp_path, monkeypatch):
    """With the shipped HPO imported, rerunning it reads it back from the store's rows (a finished HPO asks nothing
    of SMAC): no run folder is created, no trial changes (what `make reproduce` does where results/<scale>/ is
    current)."""
    shutil.copytree(hpo_root / "results", tmp_path / "results")
    monkeypatch.setattr(paths, "ROOT", tmp_path)
    archive.import_all(Study.of("ci"))
    before = open_store("ci").frame("trials")
    result = runner.run_approach(experiment(EXP), experiment(EXP).approach(APPROACH), Study.of("ci"), progress=False)
    assert all(r.replayed for r in result.records) and len(result.records) == 2
    assert not paths.runs_dir("ci").exists() or not any(paths.runs_dir("ci").iterdir())
    assert open_store("ci").frame("trials").equals(before)


def test_the_first_line_leaves_finished_hpos_out_of_the_work_to_do(hpo_root, tmp_path, monkeypatch, capsys):
    """`make hpo` over an imported HPO: the announced env steps and time are only what still trains."""
    shutil.copytree(hpo_root / "results", tmp_path / "results")
    monkeypatch.setattr(paths, "ROOT", tmp_path)
    e = experiment(EXP)
    jobs = [(e, e.approach(APPROACH)), (e, e.approach("static-d4"))]
    assert len(runner._announce([e], jobs, [], Study.of("ci"), 1).totals) == 2  # nothing imported yet
    archive.import_all(Study.of("ci"))
    report = runner._announce([e], jobs, [], Study.of("ci"), 1)
    assert report.totals.keys() == {f"{EXP}/static-d4"}
    assert "1 of them finished already (shipped or cached): replayed, not trained" in capsys.readouterr().out


def test_make_ship_after_an_import_leaves_the_imported_hpo_alone(hpo_root, tmp_path, monkeypatch, capsys):
    """`make hpo` imports the shipped HPOs first; `make ship` then must not try to re-export them (their
    checkpoints are not in a clone) and must leave their files as they are."""
    shutil.copytree(hpo_root / "results", tmp_path / "results")
    monkeypatch.setattr(paths, "ROOT", tmp_path)
    archive.import_all(Study.of("ci"))
    before = {p: p.read_bytes() for p in (tmp_path / "results").rglob("*") if p.is_file()}
    assert archive.as_shipped(Study.of("ci"), EXP, APPROACH)
    assert ship.main(["ship", "--scale", "ci"]) == 0
    assert f"[ship] {EXP}/{APPROACH}: shipped already, its trials unchanged" in capsys.readouterr().out
    assert {p: p.read_bytes() for p in (tmp_path / "results").rglob("*") if p.is_file()} == before
    archive.shipped(Study.of("ci"), check=True)  # every checksum still holds
    con = sqlite3.connect(paths.db_path("ci"))
    con.execute("UPDATE trials SET cost = cost + 1 WHERE trial = 1")
    con.commit()
    con.close()
    assert not archive.as_shipped(Study.of("ci"), EXP, APPROACH)  # retrained differently: ship exports it again
