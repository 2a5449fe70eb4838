"""The headline replications (growlib.replicate: Ant and Room) at ci size: the same code path as the full-length
campaigns, run, recorded, shipped, checked and verified bit for bit; and their analysis on known numbers."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

from growlib import (
    archive,
    checkpoints,
    fewseeds,
    paths,
    perf,
    probes,
    prose,
    replicate,
    replicate_analysis,
    replications,
    ship,
    shipping,
    snapshots,
    verdicts,
)
from growlib.evaluation import Evaluator
from growlib.experiments import experiment, get_profile
from growlib.store import open_store
from growlib.study import Study
from growlib.train import train

FULL = get_profile("full")

REPO = Path(__file__).resolve().parent.parent
THESIS = {"grown-d8": -1875.0, "static-d8": -1090.0}
"""Final costs as the thesis reports them (growlib.thesis.THESIS_REFERENCE's Ant numbers)."""


def test_the_configurations_are_tab_a9_and_the_settings_the_issue_s():
    exp, incumbents = experiment("deeper-ant"), replications.REPLICATIONS["ant"].incumbents
    assert set(incumbents) == {a.name for a in exp.approaches if a.role in ("grown", "static")}
    assert incumbents["grown-d8"] == {"batch_size": 256, "ent_coef": 0.0028, "learning_rate": 0.0001, "n_epochs": 12}
    assert incumbents["static-d8"] == {"batch_size": 32, "ent_coef": 0.0017, "learning_rate": 0.0006, "n_epochs": 5}
    full = replications.runs(get_profile("full"))
    # setting a: two pairs and the depth-4 pair's two controls x 5 seeds; b: the depth-8 pair x 5 seeds
    assert len(full) == 4 * 5 + 2 * 5 + 2 * 5
    first = full[0]
    assert (first.label, first.spec.params.vf_coef, first.spec.params.normalize_env) == ("a/grown-d8/seed0", 0.001,
                                                                                          False)
    assert [s.steps for s in first.spec.stages] == list(get_profile("full").stage_steps((250_000,) * 8))
    assert first.spec.evaluation.every == 25_000 and first.spec.evaluation.episodes == 10
    b = [r for r in full if r.setting == "b"]
    assert all(r.spec.params.normalize_env and r.spec.params.vf_coef == 0.5 for r in b)
    assert len({r.spec.key for r in full}) == len(full)  # the setting is part of every run's identity


def test_unknown_setting_is_one_clear_error():
    with pytest.raises(ValueError, match="unknown setting 'c'"):
        replications.runs(get_profile("ci"), ["c"])


def test_room_configurations_are_tab_a3_and_its_settings_the_protocol_s():
    room = replications.REPLICATIONS["room"]
    exp = experiment(room.experiment)
    assert (room.name, room.experiment, exp.env) == ("replicate-room", "deeper-room-random", "Room-Random-10x10")
    tab_a3 = {  # thesis Tab A.3, the "Room" rows: batch size, entropy, learning rate, epochs
        "static-d1": (32, 0.0011, 0.00014, 5), "static-d2": (128, 0.0010, 0.00031, 8),
        "static-d4": (256, 0.0013, 0.00017, 16), "grown-d2": (32, 0.0005, 0.00020, 10),
        "grown-d4": (32, 0.0019, 0.00010, 8),
    }
    keys = ("batch_size", "ent_coef", "learning_rate", "n_epochs")
    assert room.incumbents == {a: dict(zip(keys, v, strict=True)) for a, v in tab_a3.items()}
    assert set(room.incumbents) == {a.name for a in exp.approaches if a.role in ("grown", "static")}
    full = replications.runs(get_profile("full"), exp="room")
    # setting a: two pairs, static-d1 and static-d4 with grown-d4's values x 5 seeds; b: the depth-4 pair x 3
    assert len(full) == 4 * 5 + 5 + 5 + 2 * 3
    assert {r.arm for r in full} == {"grown-d2", "static-d2", "grown-d4", "static-d4", "static-d1",
                                     "static-d4@grown-d4"}
    first = full[0]
    assert first.label == "a/grown-d4/seed0" and first.spec.params == first.spec.params.for_env(
        "Room-Random-10x10", **{**room.incumbents["grown-d4"], "normalize_advantage": False})
    assert [s.steps for s in first.spec.stages] == list(get_profile("full").stage_steps((500_000,) * 4))
    assert all(r.spec.params.normalize_advantage == (r.setting == "b") for r in full)
    assert not any(r.spec.params.normalize_env for r in full)  # MiniHack: no VecNormalize in either setting
    assert [r.label for r in full if r.setting == "b"][:2] == ["b/grown-d4/seed0", "b/static-d4/seed0"]
    ant = {r.spec.key for r in replications.runs(get_profile("full"))}
    assert len({r.spec.key for r in full}) == len(full) and not ant & {r.spec.key for r in full}
    assert archive.shipped_dir(Study.of("full"), "room") == paths.ROOT / "results" / "replicate-room" / "full"


def test_a_control_arm_is_its_approach_trained_with_the_donor_s_values():
    """static-d4@grown-d4: static-d4's architecture and schedule, grown-d4's four tuned values, setting a's fixed
    ones; its key is neither arm's."""
    full = {r.label: r for r in replications.runs(get_profile("full"))}
    ctrl, static, grown = full["a/static-d4@grown-d4/seed0"], full["a/static-d4/seed0"], full["a/grown-d4/seed0"]
    assert (ctrl.approach, ctrl.donor, replications.arm_parts(ctrl.arm)) == ("static-d4", "grown-d4",
                                                                         ("static-d4", "grown-d4"))
    assert ctrl.spec.stages == static.spec.stages and ctrl.spec.params == grown.spec.params
    other = full["a/grown-d4@static-d4/seed0"]
    assert other.spec.stages == grown.spec.stages and other.spec.params == static.spec.params
    assert len({ctrl.spec.key, static.spec.key, grown.spec.key, other.spec.key}) == 4
    assert replications.growth_steps("grown-d4@static-d4", FULL) == replications.growth_steps("grown-d4", FULL)


def test_ant_full_scale_keys_are_unchanged():
    """The shipped Ant runs are found by these keys: the generalisation to several replications keeps them."""
    keys = {r.label: r.spec.key for r in replications.runs(get_profile("full"))}
    assert keys["a/grown-d8/seed0"] == "fa763940570c2eee"
    assert keys["a/static-d8/seed0"] == "bfe1852cf5ee8bb0"
    assert keys["b/static-d8/seed2"] == "48942f5c07eed59a"
    assert replications.runs(get_profile("full")) == replications.runs(get_profile("full"), exp="ant")
    assert archive.shipped_dir(Study.of("full")) == paths.ROOT / "results" / "replicate-ant" / "full"


def test_unknown_replication_is_one_clear_error(capsys):
    with pytest.raises(ValueError, match="unknown replication 'monster'; valid: ant, room"):
        replications.runs(get_profile("ci"), exp="monster")
    assert replicate.main(["list", "--exp", "monster", "--scale", "ci"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown replication 'monster'; valid: ant, room" in err, err


def test_more_threads_than_cores_is_one_clear_error(capsys, monkeypatch):
    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    for argv, says in ((["--workers", "2", "--threads", "2"], "--workers 2 x --threads 2 needs 4 cores; this "
                                                               "machine has 2"),
                       (["--threads", "0"], "--workers and --threads must be >= 1, got 2 and 0")):
        assert replicate.main(["run", "--exp", "room", "--scale", "ci", *argv]) == 2  # before anything trains
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and says in err, err


def test_snapshot_now_waits_for_the_runs_that_answer_after_its_request(tmp_path, monkeypatch, capsys):
    """`snapshot_now` touches the request and returns, per run, the newest snapshot or banked stage record newer
    than it (an older one is not counted; a stage that banks instead of snapshotting answers; a run's two files count
    once), at once when `expect` runs answered, else when `wait_s` is over; the CLI says how many of --workers came,
    in one line, and fails when fewer did."""
    import threading

    for old in (checkpoints.snapshot_path(tmp_path, "old", 1), checkpoints.sidecar_path(tmp_path, "old", 0)):
        old.parent.mkdir(parents=True, exist_ok=True)
        old.touch()
        os.utime(old, (1_000_000, 1_000_000))  # an earlier stop's
    request = checkpoints.snapshot_request_path(tmp_path)
    snapshot, banked = checkpoints.snapshot_path(tmp_path, "new", 0), checkpoints.sidecar_path(tmp_path, "banks", 2)

    def two_runs_answer() -> None:
        while not request.exists():
            time.sleep(0.01)
        for path in (checkpoints.sidecar_path(tmp_path, "new", 0), snapshot, banked):
            path.parent.mkdir(parents=True, exist_ok=True)
            path.touch()
            time.sleep(0.02)  # mtimes in this order

    answer = threading.Thread(target=two_runs_answer)
    answer.start()
    assert replicate.snapshot_now(tmp_path, expect=2, wait_s=30, poll_s=0.01) == sorted([snapshot, banked])
    answer.join()
    t = time.monotonic()
    assert len(replicate.snapshot_now(tmp_path, expect=3, wait_s=0.2, poll_s=0.01)) <= 2  # "new" may predate it
    assert time.monotonic() - t >= 0.2
    monkeypatch.setattr(paths, "ROOT", tmp_path)
    assert replicate.main(["snapshot", "--exp", "room", "--scale", "ci", "--workers", "1", "--wait", "0"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "0 of 1 runs in training answered (a snapshot or a banked stage) within 0 s" in err


def test_list_says_where_a_snapshot_stands_and_how_long_its_stage_has_left(tmp_path, monkeypatch, capsys):
    """A run in training is listed with its snapshot's step (and, where its stage ends before the run, the step it
    ends at), its stage's env steps/s so far (resumes included) and the time to the stage's end at that rate; a
    snapshot that does not say its stage's start and time gives no pace."""
    monkeypatch.setattr(paths, "ROOT", tmp_path)
    run = replications.runs(get_profile("ci"), ["a"], "room")[1]  # a static arm: one stage
    steps = run.spec.stages[0].steps
    path = checkpoints.snapshot_path(paths.runs_dir("ci"), run.spec.key, 0)
    path.parent.mkdir(parents=True)
    snapshots.save(path, {"timestep": 100, "step_start": 0, "wall_s": 4.0})  # 25 env steps/s
    row = archive.run_status(Study.of("ci"), ["a"], "room").set_index("label").loc[run.label]
    assert row["snapshot_rate"] == pytest.approx(25.0)
    assert row["snapshot_stage_left_s"] == pytest.approx((steps - 100) / 25.0)
    assert replicate.main(["list", "--exp", "room", "--scale", "ci", "--settings", "a"]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith(run.label))
    assert line.endswith(f"missing (stage 0 snapshotted at step 100 of {steps:,} on {row['snapshot_at']}, 25 env "
                         f"steps/s so far: ~{prose.duration((steps - 100) / 25.0)} to the stage's end at that rate; "
                         "a rerun resumes)"), line
    grown = replications.runs(get_profile("ci"), ["a"], "room")[0]  # a grown arm: its stage 0 ends before the run
    first, total = grown.spec.stages[0].steps, grown.spec.total_steps
    assert len(grown.spec.stages) > 1 and first < total
    grown_path = checkpoints.snapshot_path(paths.runs_dir("ci"), grown.spec.key, 0)
    grown_path.parent.mkdir(parents=True)
    snapshots.save(grown_path, {"timestep": 100, "step_start": 0, "wall_s": 4.0})
    assert archive.run_status(Study.of("ci"), ["a"], "room").set_index("label").loc[
        grown.label, "snapshot_stage_end"] == first
    assert replicate.main(["list", "--exp", "room", "--scale", "ci", "--settings", "a"]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith(grown.label))
    assert f"stage 0 snapshotted at step 100 of {total:,} (the stage ends at {first:,}) on " in line, line
    assert f"~{prose.duration((first - 100) / 25.0)} to the stage's end" in line, line
    snapshots.save(path, {"timestep": 100})
    row = archive.run_status(Study.of("ci"), ["a"], "room").set_index("label").loc[run.label]
    assert np.isnan(row["snapshot_rate"]) and np.isnan(row["snapshot_stage_left_s"]) and row["snapshot_step"] == 100


@pytest.fixture(scope="module")
def shipped_ci(tmp_path_factory) -> Path:
    """A GROWLIB_ROOT where the ci replication's first two runs (setting a, grown-d8 and static-d8, seed 0) were
    trained, recorded and shipped by ``python -m growlib.replicate run`` (a child process: paths are fixed at
    import)."""
    root = tmp_path_factory.mktemp("replicate_ci")
    env = {**os.environ, "GROWLIB_ROOT": str(root), "OMP_NUM_THREADS": "1"}
    out = subprocess.run([sys.executable, "-m", "growlib.replicate", "run", "--scale", "ci", "--settings", "a",
                          "--limit", "2", "--workers", "1"], env=env, cwd=REPO, check=True, timeout=900,
                         capture_output=True, text=True).stdout
    assert "done a/grown-d8/seed0" in out and "done a/static-d8/seed0" in out, out
    return root


@pytest.fixture(scope="module")
def shipped_room_ci(tmp_path_factory) -> Path:
    """A GROWLIB_ROOT where the ci Room replication's first two runs (setting a, grown-d4 and static-d4, seed 0)
    were trained on two torch threads each, recorded and shipped by ``python -m growlib.replicate run --exp room``
    (a child process)."""
    root = tmp_path_factory.mktemp("replicate_room_ci")
    env = {**os.environ, "GROWLIB_ROOT": str(root), "OMP_NUM_THREADS": "1"}
    out = subprocess.run([sys.executable, "-m", "growlib.replicate", "run", "--exp", "room", "--scale", "ci",
                          "--settings", "a", "--limit", "2", "--workers", "1", "--threads", "2"], env=env, cwd=REPO,
                         check=True, timeout=900, capture_output=True, text=True).stdout
    assert "done a/grown-d4/seed0" in out and "done a/static-d4/seed0" in out, out
    return root


def test_ci_replication_runs_ships_checks_and_verifies(shipped_ci, tmp_path, monkeypatch):
    monkeypatch.setattr(paths, "ROOT", shipped_ci)
    assert [r.label for r in replicate.missing(Study.of("ci"), ["a"])] == ["a/static-d4@grown-d4/seed0",
                                                                 "a/grown-d4@static-d4/seed0",
                                                                 "a/grown-d4/seed0", "a/static-d4/seed0"]
    ms = {m["label"]: m for m in archive.run_manifests(Study.of("ci"), check=True)}
    assert set(ms) == {"a/grown-d8/seed0", "a/static-d8/seed0"} and not any(m["stale"] for m in ms.values())
    m = ms["a/grown-d8/seed0"]
    assert m["env_steps"] == 2048 and m["computation_version"] >= 2 and m["machine"]["cores"] >= 1
    # one worker: the first run is shipped before the second starts (not every run trained, then all shipped)
    assert m["shipped"] <= ms["a/static-d8/seed0"]["started"], (m["shipped"], ms["a/static-d8/seed0"]["started"])
    weights = np.load(Path(m["path"]) / "weights.npz")
    assert len(weights.files) == 8  # grown to depth 8
    assert set(open_store("ci").frame("runs")["status"]) == {"finished"}

    evals = archive.shipped_evaluations(Study.of("ci"))
    assert set(evals["approach"]) == {"grown-d8", "static-d8"}
    table = replicate_analysis.headline_table(evals, 50, np.random.default_rng(0), THESIS)
    row = table.set_index(["setting", "pair"]).loc[("a", "grown-d8 vs static-d8")].to_dict()
    assert row["verdict"].startswith("inconclusive: 1 seed")
    assert row["thesis_improvement_pct"] == pytest.approx(72.0, abs=0.1)

    ok = ship.verify_runs(Study.of("ci"), ["a/grown-d8/seed0"], stages=1, scratch=tmp_path)
    assert len(ok) == 1 and ok[0].startswith("OK a/grown-d8/seed0:") and "bit-identical" in ok[0], ok
    # on a copy: a shipped value changed by one ulp is a mismatch naming the row; a changed file fails its checksum
    shutil.copytree(shipped_ci / "results", tmp_path / "results")
    monkeypatch.setattr(paths, "ROOT", tmp_path)
    path = archive.shipped_dir(Study.of("ci")) / "a" / "grown-d8" / "seed0" / "evaluations.csv"
    df = pd.read_csv(path, float_precision="round_trip")
    df.loc[0, "return"] = np.nextafter(df.loc[0, "return"], np.inf)
    df.to_csv(path, index=False, float_format="%.17g")
    line = ship.verify_runs(Study.of("ci"), ["a/grown-d8/seed0"], stages=1, scratch=tmp_path)[0]
    assert line.startswith("MISMATCH a/grown-d8/seed0: evaluation row 0 return"), line
    with pytest.raises(ValueError, match="does not match its MANIFEST"):
        archive.run_manifests(Study.of("ci"), check=True)
    manifest = json.loads((path.parent / "MANIFEST.json").read_text())
    assert manifest["run_key"] == replications.runs(get_profile("ci"), ["a"])[0].spec.key


def test_verify_prefers_runs_shipped_from_this_cpu_kind(shipped_ci, tmp_path, monkeypatch):
    """By default verify retrains the run cheapest to retrain (grown-d8's 256-step first stage, static-d8's
    2,048) of those shipped from this machine's CPU kind; a difference from a run of another kind is an OTHER-CPU
    line, not a failure (`make verify-replicate`'s exit status 0). A MANIFEST that names this machine's CPU model
    but not its kind (shipped before kinds were recorded) is not taken for this kind: one model name covers
    several microarchitectures (shipping.cpu_kind_of)."""
    shutil.copytree(shipped_ci / "results", tmp_path / "results")
    monkeypatch.setattr(paths, "ROOT", tmp_path)
    folder = archive.shipped_dir(Study.of("ci")) / "a" / "grown-d8" / "seed0"
    manifest = json.loads((folder / "MANIFEST.json").read_text())
    model = shipping.machine()["cpu"]
    (folder / "MANIFEST.json").write_text(json.dumps({**manifest, "machine": {"cores": 2, "cpu": model}}))
    [line] = ship.verify_runs(Study.of("ci"), None, stages=1, scratch=tmp_path)
    assert line.startswith("OK a/static-d8/seed0:"), line  # grown-d8 is cheaper, but of a kind not recorded
    df = pd.read_csv(folder / "evaluations.csv", float_precision="round_trip")
    df.loc[0, "return"] = np.nextafter(df.loc[0, "return"], np.inf)
    df.to_csv(folder / "evaluations.csv", index=False, float_format="%.17g")
    [line] = ship.verify_runs(Study.of("ci"), ["a/grown-d8/seed0"], stages=1, scratch=tmp_path)
    assert line.startswith("OTHER-CPU a/grown-d8/seed0: evaluation row 0 return"), line
    assert f"shipped from a '{model} (family and model not recorded)' CPU" in line and shipping.verified([line])
    (folder / "MANIFEST.json").write_text(json.dumps(manifest))  # this machine's kind: the same difference fails
    [line] = ship.verify_runs(Study.of("ci"), ["a/grown-d8/seed0"], stages=1, scratch=tmp_path)
    assert line.startswith("MISMATCH a/grown-d8/seed0: evaluation row 0 return"), line
    assert not shipping.verified([line])
    monkeypatch.setattr(shipping, "machine", lambda: {"cores": 2, "cpu": "A third CPU", "python": "3"})
    # retrains grown-d8: cheapest, none from this CPU
    assert ship.main(["verify", "--exp", "ant", "--scale", "ci"]) == 0
    monkeypatch.undo()
    monkeypatch.setattr(paths, "ROOT", tmp_path)
    static = folder.parent.parent / "static-d8" / "seed0"
    other = {"cores": 2, "cpu": "Another CPU", "cpu_kind": "Another CPU (family 1, model 2)"}
    (folder / "MANIFEST.json").write_text(json.dumps({**manifest, "machine": other}))
    static_manifest = json.loads((static / "MANIFEST.json").read_text())
    (static / "MANIFEST.json").write_text(json.dumps({**static_manifest, "machine": {"cores": 2, "cpu": model}}))
    # none of this kind: the one of this model name with no kind recorded (it may be this kind), not the cheapest
    [line] = ship.verify_runs(Study.of("ci"), None, stages=1, scratch=tmp_path)
    assert line.startswith("OK a/static-d8/seed0:"), line


def test_ci_room_replication_runs_ships_lists_and_verifies(shipped_room_ci, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(paths, "ROOT", shipped_room_ci)
    assert [r.label for r in replicate.missing(Study.of("ci"), ["a"], "room")] == [
        "a/static-d1/seed0", "a/static-d4@grown-d4/seed0", "a/grown-d2/seed0", "a/static-d2/seed0"]
    # a fresh machine (the shipped results, an empty runs folder) has the same runs to train: none shipped again
    shutil.copytree(shipped_room_ci / "results", tmp_path / "fresh" / "results")
    monkeypatch.setattr(paths, "ROOT", tmp_path / "fresh")
    assert not paths.runs_dir("ci").exists()
    assert [r.label for r in replicate.missing(Study.of("ci"), ["a"], "room")] == [
        "a/static-d1/seed0", "a/static-d4@grown-d4/seed0", "a/grown-d2/seed0", "a/static-d2/seed0"]
    monkeypatch.setattr(paths, "ROOT", shipped_room_ci)
    ms = {m["label"]: m for m in archive.run_manifests(Study.of("ci"), check=True, exp="room")}
    assert set(ms) == {"a/grown-d4/seed0", "a/static-d4/seed0"} and not any(m["stale"] for m in ms.values())
    m = ms["a/grown-d4/seed0"]
    assert m["name"] == "replicate-room" and m["env_steps"] == 2048 and m["torch_threads"] == 2
    assert Path(m["path"]) == shipped_room_ci / "results" / "replicate-room" / "ci" / "a" / "grown-d4" / "seed0"
    assert m["spec"]["params"]["normalize_advantage"] is False
    assert len(np.load(Path(m["path"]) / "weights.npz").files) == 4  # grown to depth 4
    updates = pd.read_csv(Path(m["path"]) / "updates.csv")  # SB3's log of every update but each stage's last
    rollouts = m["env_steps"] // 4 // (m["spec"]["params"]["n_steps"] * m["spec"]["params"]["n_envs"])
    assert updates.groupby("stage").size().to_dict() == {k: rollouts - 1 for k in range(4)}
    assert "updates.csv" in m["files"] and {"approx_kl", "clip_fraction", "entropy_loss"} <= set(updates.columns)
    assert archive.run_manifests(Study.of("ci")) == []  # Ant's replication sees none of Room's runs

    assert replicate.main(["list", "--exp", "room", "--scale", "ci"]) == 0
    listed = [line.split() for line in capsys.readouterr().out.splitlines()]
    keys = {r.label: r.spec.key for r in replications.runs(get_profile("ci"), exp="room")}
    assert [(lbl, key) for lbl, key, _ in listed] == list(keys.items())
    assert [state for *_, state in listed] == ["shipped"] * 2 + ["missing"] * 6
    assert replicate.main(["runs", "--exp", "room", "--scale", "ci"]) == 0  # the README's table of the shipped runs
    table = capsys.readouterr().out.splitlines()
    assert "\n".join(table[:2]) == replicate_analysis.RUN_LINE_HEADER and [r.split("`")[1] for r in table[2:]] == [
        "a/grown-d4/seed0", "a/static-d4/seed0"]
    # a run interrupted after its first stage is listed with what a rerun resumes from
    a_runs = {r.label: r for r in replications.runs(get_profile("ci"), ["a"], "room")}
    partial, fresh = a_runs["a/grown-d2/seed0"], a_runs["a/static-d2/seed0"]
    train(partial.spec, paths.runs_dir("ci"), upto=1, progress=False, tensorboard=False)
    row = archive.run_status(Study.of("ci"), ["a"], "room").set_index("label").loc[partial.label]
    assert (row["state"], row["banked"], row["stages"]) == ("missing", 1, len(partial.spec.stages)), row
    assert replicate.main(["list", "--exp", "room", "--scale", "ci"]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith(partial.label))
    assert line.endswith(f"missing (1 of {len(partial.spec.stages)} stages banked here; a rerun resumes)"), line
    # who trained a run: kept once a stage is banked, rewritten over an attempt that banked nothing
    for run in (partial, fresh):
        (paths.runs_dir("ci") / run.spec.key).mkdir(parents=True, exist_ok=True)
        (paths.runs_dir("ci") / run.spec.key / "provenance.json").write_text('{"commit": "earlier attempt"}')
        # the threads it trains on: a resumed run's own (none recorded: one), a fresh attempt's those asked for
        assert replicate._provenance(paths.runs_dir("ci"), run.spec, 2) == (1 if run is partial else 2)
    prov = [json.loads((paths.runs_dir("ci") / r.spec.key / "provenance.json").read_text())
            for r in (partial, fresh)]
    assert prov[0] == {"commit": "earlier attempt"} and prov[1]["commit"] != "earlier attempt", prov
    assert set(prov[1]) == {"commit", "machine", "started", "torch_threads"} and prov[1]["torch_threads"] == 2
    # a static run (one stage) with a mid-stage snapshot: listed with it, and who trains it is kept
    checkpoints.snapshot_path(paths.runs_dir("ci"), fresh.spec.key, 0).write_bytes(b"a snapshot")
    (paths.runs_dir("ci") / fresh.spec.key / "provenance.json").write_text(
        '{"commit": "snapshotted attempt", "torch_threads": 2}')
    assert replicate._provenance(paths.runs_dir("ci"), fresh.spec, 1) == 2  # resumes on the threads it began with
    assert json.loads((paths.runs_dir("ci") / fresh.spec.key / "provenance.json").read_text()) == {
        "commit": "snapshotted attempt", "torch_threads": 2}
    row = archive.run_status(Study.of("ci"), ["a"], "room").set_index("label").loc[fresh.label]
    assert (row["banked"], row["snapshot_stage"]) == (0, 0) and row["snapshot_at"].endswith("UTC"), row
    assert pd.isna(row["snapshot_step"])  # an unreadable snapshot: no step (a rerun drops it)
    assert replicate.main(["list", "--exp", "room", "--scale", "ci"]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith(fresh.label))
    assert line.endswith(f"missing (stage 0 snapshotted on {row['snapshot_at']}; a rerun resumes)"), line
    # a readable one: listed with the step it was taken at
    snapshots.save(checkpoints.snapshot_path(paths.runs_dir("ci"), fresh.spec.key, 0), {"timestep": 1234})
    row = archive.run_status(Study.of("ci"), ["a"], "room").set_index("label").loc[fresh.label]
    assert (row["snapshot_step"], row["steps"]) == (1234, fresh.spec.stages[0].steps), row
    assert replicate.main(["list", "--exp", "room", "--scale", "ci"]) == 0
    out = capsys.readouterr().out.splitlines()
    line = next(x for x in out if x.startswith(fresh.label))
    assert f"stage 0 snapshotted at step 1,234 of {row['steps']:,} on {row['snapshot_at']}; a" in line, line
    assert sum("snapshotted" in x for x in out) == 1, out  # the runs without a snapshot say nothing of one
    # a rerun resumes the furthest along first (1,234 snapshotted steps, then a banked stage), then campaign order
    status = archive.run_status(Study.of("ci"), ["a"], "room").set_index("label")["steps_done"]
    assert (status[fresh.label], status[partial.label]) == (1234, partial.spec.stages[0].steps) and 1234 > status[
        partial.label] and status["a/static-d1/seed0"] == 0 and status["a/grown-d4/seed0"] == 0  # shipped
    assert [r.label for r in replicate.missing(Study.of("ci"), ["a"], "room")] == [
        fresh.label, partial.label, "a/static-d1/seed0", "a/static-d4@grown-d4/seed0"]
    checkpoints.snapshot_path(paths.runs_dir("ci"), fresh.spec.key, 0).unlink()

    evals = archive.shipped_evaluations(Study.of("ci"), "room")
    assert set(evals["approach"]) == {"grown-d4", "static-d4"} and evals["action_size"].isna().all()
    table = replicate_analysis.headline_table(evals, 50, np.random.default_rng(0), exp="room")
    assert list(table["pair"]) == ["grown-d4 vs static-d4", "grown-d2 vs static-d2", "grown-d4 vs static-d4"]
    row = table.iloc[0].to_dict()
    assert row["verdict"].startswith("inconclusive: 1 seed") and row["paper_max_gain_pct"] == pytest.approx(48.0)
    # THESIS_REFERENCE's Room Random costs: static-d4 +0.33, grown-d4 -0.66
    # costs of other signs give no meaningful ratio: the derived difference is given instead
    assert np.isnan(row["thesis_improvement_pct"]) and row["thesis_difference"] == pytest.approx(0.99)
    assert set(table["verdict"].iloc[1:]) == {"not run yet"}

    threads = []  # a verification retrains on the threads the run trained on (its MANIFEST's)
    monkeypatch.setattr(ship, "configure_torch", lambda n: (threads.append(n), perf.configure_torch(n)))
    ok = ship.verify_runs(Study.of("ci"), ["a/grown-d4/seed0"], stages=None, scratch=tmp_path, exp="room")
    assert threads == [2], threads
    assert len(ok) == 1 and ok[0].startswith("OK a/grown-d4/seed0:") and "of 4 stage(s) bit-identical" in ok[0], ok
    # a prefix (CI's check of a Room run): the first 1,000 env steps, rounded up to whole rollouts of 2 x 64
    assert ship.prefix_spec(a_runs["a/static-d4/seed0"].spec, 1000).stages[0].steps == 1024
    [ok] = ship.verify_runs(Study.of("ci"), ["a/static-d4/seed0"], scratch=tmp_path, exp="room", steps=1000)
    assert ok.startswith("OK a/static-d4/seed0: 6 evaluation rows of the first 1,024 env steps bit-identical"), ok
    assert ship.main(["verify", "--exp", "room", "--scale", "ci", "--steps", "1000"]) == 0
    # on a copy: a value beyond the prefix is not looked at, one inside it is a mismatch
    shutil.copytree(shipped_room_ci / "results", tmp_path / "results")
    monkeypatch.setattr(paths, "ROOT", tmp_path)
    path = archive.shipped_dir(Study.of("ci"), "room") / "a" / "static-d4" / "seed0" / "evaluations.csv"
    shipped = pd.read_csv(path, float_precision="round_trip")
    for timestep, verdict in ((1536, "OK"), (512, "MISMATCH")):
        df = shipped.copy()
        i = df.index[(df["kind"] == "periodic") & (df["timestep"] == timestep)][0]
        df.loc[i, "return"] = np.nextafter(df.loc[i, "return"], np.inf)
        df.to_csv(path, index=False, float_format="%.17g")
        [line] = ship.verify_runs(Study.of("ci"), ["a/static-d4/seed0"], scratch=tmp_path, exp="room", steps=1000)
        assert line.startswith(f"{verdict} a/static-d4/seed0"), (timestep, line)
    assert archive.nothing_shipped(Study.of("ci"), "ant").startswith(
        "replicate-ant: nothing shipped at scale=ci; `make replicate EXP=ant REPLICATE_SCALE=ci` trains its 8 runs")


def test_the_campaign_ships_a_probe_of_each_room_run_on_levels_every_mode_shares(shipped_room_ci, tmp_path,
                                                                                 monkeypatch, capsys):
    monkeypatch.setattr(paths, "ROOT", shipped_room_ci)
    study, levels = Study.of("ci"), get_profile("ci").probe_levels
    a_runs = {r.label: r for r in replications.runs(get_profile("ci"), ["a"], "room")}
    ms = {m["label"]: m for m in probes.probe_manifests(study, "room")}
    assert set(ms) == {"a/grown-d4/seed0", "a/static-d4/seed0"}, ms  # shipped by `replicate run` with each run
    for label, m in ms.items():
        spec = a_runs[label].spec
        assert (m["run_key"], m["levels"], m["matches_record"], m["stale"]) == (spec.key, levels, True, False), m
        assert m["torch_threads"] == 2  # played on the threads the run trained on
        df = pd.read_csv(Path(m["path"]) / "levels.csv")
        assert len(df) == levels * len(probes.MODES)
        # every mode played the same levels: those a fresh held-out evaluation's first episodes play
        seeds = df.pivot(index="level", columns="mode", values="level_seed")
        k = len(spec.stages) - 1
        with Evaluator(spec.stages[k].env, "heldout", spec.seed, k, levels) as fresh:
            for env in fresh.envs:
                env.reset()
            first = [env.episode_seed for env in fresh.envs]
        assert all(list(seeds[mode]) == first for mode in probes.MODES), seeds
        assert 0 <= m["entropy"]["stochastic"] <= m["uniform_entropy"] == pytest.approx(np.log(8))
    table = probes.table(study, "room")
    assert len(table) == 2 * len(probes.MODES) and table["matches_record"].all()
    assert table["solved_wilson_lo"].le(table["solved_share"]).all() and table["solved_share"].le(
        table["solved_wilson_hi"]).all()
    uniform = table[table["mode"] == "uniform"]
    assert uniform["solved_share"].nunique() == 1 and uniform["mcnemar_p_vs_uniform"].isna().all()  # fixed levels
    # the record check notices a checkpoint that is not the run's: static-d4's policy probed as grown-d4's
    other = probes.final_policy(a_runs["a/static-d4/seed0"], study)
    monkeypatch.setattr(probes, "final_policy", lambda run, st: other)
    assert probes.probe(a_runs["a/grown-d4/seed0"], study)[1]["matches_record"] is False
    monkeypatch.undo()
    # one line for what cannot be probed; a probe of a key that is not the run's is stale and left out
    monkeypatch.setattr(paths, "ROOT", shipped_room_ci)
    assert probes.main(["run", "--exp", "ant", "--scale", "ci"]) == 2
    assert "not a MiniHack replication" in capsys.readouterr().err
    assert probes.main(["run", "--scale", "ci", "--labels", "a/grown-d9/seed0"]) == 2
    assert probes.main(["run", "--scale", "ci", "--labels", "a/grown-d2/seed0"]) == 2  # not shipped
    assert capsys.readouterr().err.count("error:") == 2
    shutil.copytree(shipped_room_ci / "results", tmp_path / "results")  # results without the runs' checkpoints
    monkeypatch.setattr(paths, "ROOT", tmp_path)
    assert probes.main(["run", "--scale", "ci", "--labels", "a/grown-d4/seed0"]) == 1
    assert "no final checkpoint" in capsys.readouterr().err
    manifest = probes.probe_dir(Study.of("ci"), "room", "a/grown-d4/seed0") / shipping.MANIFEST
    manifest.write_text(json.dumps({**json.loads(manifest.read_text()), "run_key": "0" * 16}))
    assert set(probes.table(Study.of("ci"), "room")["label"]) == {"a/static-d4/seed0"}


@pytest.mark.notebook
@pytest.mark.parametrize("which", ["shipped", "nothing shipped", "room shipped"])
def test_notebook_10_runs_from_the_shipped_runs_alone(request, tmp_path, monkeypatch, which):
    import jupytext
    import nbformat
    import papermill

    root = {"shipped": lambda: request.getfixturevalue("shipped_ci"), "nothing shipped": lambda: tmp_path,
            "room shipped": lambda: request.getfixturevalue("shipped_room_ci")}[which]()
    monkeypatch.setenv("GROWLIB_ROOT", str(root))
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    notebook = REPO / "notebooks" / "10_replicate_headline.py"
    source = tmp_path / "nb.src.ipynb"
    nbformat.write(jupytext.read(notebook), source)
    papermill.execute_notebook(str(source), str(tmp_path / "nb.ipynb"), kernel_name="python3", cwd=str(REPO),
                               parameters={"scale": "ci", "replication_scale": "ci"}, progress_bar=False)
    figures = root / "data" / "ci" / "figures"
    table = pd.read_csv(figures / "tab_replicate_ant.csv")
    assert list(table["pair"]) == ["grown-d8 vs static-d8", "grown-d4 vs static-d4", "grown-d8 vs static-d8"]
    room = pd.read_csv(figures / "tab_replicate_room.csv")
    assert list(room["pair"]) == ["grown-d4 vs static-d4", "grown-d2 vs static-d2", "grown-d4 vs static-d4"]
    if which == "shipped":
        assert (figures / "replicate_ant_training_a_grown-d8.png").is_file()
        assert (figures / "replicate_ant_action_size_a.png").is_file()
        assert not list(figures.glob("replicate_ant_*success_*"))  # Ant records no success
        assert table["verdict"].iloc[0].startswith("inconclusive: 1 seed")
    else:
        assert set(table["verdict"]) == {"not run yet"}
    if which == "room shipped":
        assert (figures / "replicate_room_training_a_grown-d4.png").is_file()
        assert (figures / "replicate_room_success_a_grown-d4.png").is_file()  # MiniHack's success rate over training
        assert (figures / "replicate_room_runs_success_a.png").is_file()  # and each run's, a panel a seed
        assert room["verdict"].iloc[0].startswith("inconclusive: 1 seed")
        modes = pd.read_csv(figures / "tab_replicate_room_policy_modes.csv")  # the runs' probes, shipped with them
        assert list(modes["mode"]) == list(probes.MODES) * 2 and (figures / "replicate_room_policy_modes.png").is_file()
        assert (figures / "replicate_room_updates.png").is_file()  # the runs' PPO update logs, shipped with them
        each = pd.read_csv(figures / "tab_replicate_room_runs.csv")  # what each shipped run did
        assert list(each["label"]) == ["a/grown-d4/seed0", "a/static-d4/seed0"] and each["final_solved"].notna().all()
    else:
        assert set(room["verdict"]) == {"not run yet"}
        assert not list(figures.glob("*policy_modes*"))  # no probe shipped: no table, no figure
        assert not list(figures.glob("replicate_room_updates*"))
        assert not list(figures.glob("tab_replicate_room_runs*"))  # no run shipped: no table of runs
    growth = pd.read_csv(figures / "tab_replicate_ant_growth.csv")
    assert list(growth["approach"]) == ["grown-d8", "grown-d4", "grown-d8"]
    assert not list(figures.glob("replicate_room_action_size_*"))  # MiniHack has no action size: no figure
    assert bool(list(figures.glob("replicate_ant_*"))) == (which == "shipped")  # no figure from no data
    cells = nbformat.read(tmp_path / "nb.ipynb", 4).cells
    out = "".join(o.get("text", "") for c in cells for o in c.get("outputs", []))
    assert ("replicate-room: nothing shipped at scale=ci" in out) == (which != "room shipped"), out
    assert ("replicate-ant: nothing shipped at scale=ci" in out) == (which != "shipped"), out


def test_headline_table_on_known_scores():
    """Per-seed scores 2001, 2011, ..., 2041 (grown-d8) against 1001, ..., 1041 (static-d8), computed by hand: means
    2021 and 1021 (t 95% CI: +-t(0.975, 4) * sd / sqrt(5), sd = sqrt(250)); the pairwise differences 960..1040 (by
    10, multiplicities 1, 2, 3, 4, 5, 4, 3, 2, 1): Hodges-Lehmann 1000, exact 95% interval [D_(3), D_(23)] = [970,
    1030] (coverage 1 - 8/252); a clean sweep: exact p = 2/252, every seed pair won."""
    rows = []
    for approach, base in (("grown-d8", 2000.0), ("static-d8", 1000.0)):
        for seed in range(5):
            for ep in range(3):
                rows.append({"setting": "a", "approach": approach, "seed": seed, "stage": 0, "kind": "final",
                             "timestep": 10, "episode": ep, "return": base + 10 * seed + ep, "action_size": 1.0,
                             "forward": np.nan})
    evals = pd.DataFrame(rows)
    table = replicate_analysis.headline_table(evals, 200, np.random.default_rng(0), THESIS)
    row = table.set_index(["setting", "pair"]).loc[("a", "grown-d8 vs static-d8")]
    half = 2.7764451051977987 * np.sqrt(250.0) / np.sqrt(5)
    assert (row["grown_mean"], row["grown_mean_t_lo"], row["grown_mean_t_hi"]) == pytest.approx((2021, 2021 - half,
                                                                                                  2021 + half))
    assert row["grown_iqm"] == pytest.approx(2021) and row["grown_iqm_is"] == "mean of the middle 3 of 5"
    assert (row["hl_shift"], row["hl_exact_lo"], row["hl_exact_hi"], row["hl_exact_coverage"]) == pytest.approx(
        (1000, 970, 1030, 1 - 8 / 252))
    assert row["mean_diff"] == pytest.approx(1000) and row["mean_diff_bootstrap_t_lo"] < 1000 < row[
        "mean_diff_bootstrap_t_hi"]
    assert row["p_improvement_share_of_pairs"] == 1.0 and row["rank_test_p_exact"] == pytest.approx(2 / 252)
    assert row["verdict"] == "replicated" and row["margin"] == 100.0 and row["seeds"] == "5 vs 5"
    assert row["kept_with_2_more_seeds"] == 1.0 and row["finding"]  # no plausible seed closes a gap of 1,000
    assert row["improvement_pct_of_means"] == pytest.approx(100 * (2021 - 1021) / 1021) and row["no_ratio"] == ""
    # the thesis's derived difference, 1875 - 1090 = 785 (+72%), lies outside [970, 1030]
    assert row["thesis_difference"] == 785.0 and row["thesis_improvement_pct"] == pytest.approx(100 * 785 / 1090)
    assert row["thesis_within_hl_exact_ci"] is False and row["thesis_no_ratio"] == ""
    at_point = {"grown-d8": -2021.0, "static-d8": -1021.0}  # a thesis whose improvement is the point estimate
    assert replicate_analysis.headline_table(evals, 200, np.random.default_rng(0), at_point).iloc[0][
        "thesis_within_hl_exact_ci"] is True
    assert table.set_index(["setting", "pair"]).loc[("a", "grown-d4 vs static-d4"), "verdict"] == "not run yet"
    # each pair has its own random stream: runs added to an earlier pair leave a later pair's CIs as they were
    both = pd.concat([evals, evals.assign(setting="b")])
    later = replicate_analysis.headline_table(both, 200, np.random.default_rng(0), THESIS).iloc[2]
    d4 = evals.assign(approach=evals["approach"].str.replace("d8", "d4"), **{"return": evals["return"] * 0.5})
    again = replicate_analysis.headline_table(pd.concat([both, d4]), 200, np.random.default_rng(0), THESIS)
    assert again.iloc[1]["verdict"] == "replicated" and again.iloc[2].equals(later), (again.iloc[2], later)
    swapped = evals.assign(approach=evals["approach"].map({"grown-d8": "static-d8", "static-d8": "grown-d8"}))
    row = replicate_analysis.headline_table(swapped, 200, np.random.default_rng(0), {}).iloc[0]
    assert row["verdict"] == "not replicated: static better" and pd.isna(row["thesis_within_hl_exact_ci"])
    # grown = static + 5 on every seed: differences -35..45, exact interval [-25, 35] inside +-100: equivalent
    close = evals.assign(**{"return": np.where(evals["approach"] == "grown-d8", evals["return"] - 995.0,
                                               evals["return"])})
    row = replicate_analysis.headline_table(close, 200, np.random.default_rng(0), THESIS).iloc[0]
    assert (row["hl_exact_lo"], row["hl_exact_hi"]) == pytest.approx((-25, 35))
    assert row["verdict"] == "not replicated: equivalent within +-100"
    # 3 vs 3, a clean sweep: p = 0.10, no finite exact 95% interval: inconclusive however large the gap
    three = replicate_analysis.headline_table(evals[evals["seed"] < 3], 200, np.random.default_rng(0), THESIS).iloc[0]
    assert three["rank_test_p_exact"] == pytest.approx(0.1) and three["hl_exact_lo"] == -np.inf
    assert three["grown_iqm_is"] == "mean of all 3" and three["thesis_within_hl_exact_ci"] is True
    assert three["verdict"].startswith("inconclusive: neither a difference (rank test p = 0.10)"), three["verdict"]
    # ... which two more seeds would change: most draws make it a 5 vs 5 clean sweep, a difference
    assert three["kept_with_2_more_seeds"] < 0.5 and not three["finding"]


def test_forward_progress_table_is_judged_where_recorded_and_says_so_where_not():
    """The shipped runs predate the reward components (NaN): "not recorded", never a number; runs with them get
    the same statistics on the forward reward; an arm without runs is "not run yet"."""
    rows = [{"setting": "a", "approach": a, "seed": seed, "stage": 3, "kind": "final", "timestep": 10, "episode": 0,
             "return": 1000.0 + f, "action_size": 1.0, "forward": f}
            for a, base in (("grown-d4", 900.0), ("static-d4", 150.0)) for seed in range(5)
            for f in [base + 10 * seed]]
    evals = pd.DataFrame(rows)
    table = replicate_analysis.headline_table(evals, 200, np.random.default_rng(0), metric="forward")
    row = table.set_index(["setting", "pair"]).loc[("a", "grown-d4 vs static-d4")]
    assert row["metric"] == "forward" and row["hl_shift"] == pytest.approx(750) and row["verdict"] == "replicated"
    assert "thesis_improvement_pct" not in table.columns  # the thesis reports no forward progress
    # Room: the thesis's static-d4 cost +0.33 against grown-d4's -0.66 are of other signs: no ratio, the difference
    room = replicate_analysis.headline_table(evals.iloc[:0], 200, np.random.default_rng(0), exp="room").iloc[0]
    assert np.isnan(room["thesis_improvement_pct"]) and room["thesis_difference"] == pytest.approx(0.99)
    assert room["thesis_no_ratio"] == "no ratio: 0.66 and -0.33 have other signs" and room["verdict"] == "not run yet"
    assert table.set_index(["setting", "pair"]).loc[("a", "grown-d8 vs static-d8"), "verdict"] == "not run yet"
    old = evals.assign(forward=np.nan)
    row = replicate_analysis.headline_table(old, 200, np.random.default_rng(0), metric="forward").iloc[1]
    assert row["verdict"] == replicate_analysis.NOT_RECORDED and row["seeds"] == "0 vs 0" and "hl_shift" not in row
    # the final score is the last stage's held-out episodes only
    earlier = evals.assign(stage=0, **{"return": 0.0})
    scores = replicate_analysis.final_scores(pd.concat([evals, earlier]))
    assert scores["score"].min() == pytest.approx(1150.0) and len(scores) == 10


def test_factorial_table_on_known_scores():
    """Setting a's 2 x 2 at depth 4, three arms shipped: grown-d4 1601..1641, static-d4@grown-d4 1001..1041,
    static-d4 1003..1043 (one score per seed). Growth at grown-d4's values: a clean sweep (exact p = 2/252);
    the hyperparameters at the static schedule: a shift of -2, exact interval [-32, 28] inside +-100, equivalent;
    the rows needing grown-d4@static-d4 are "not run yet"; forward progress, not recorded, says so."""
    arms = {"grown-d4": 1600.0, "static-d4@grown-d4": 1000.0, "static-d4": 1002.0}
    evals = pd.DataFrame([{"setting": "a", "approach": a, "seed": seed, "stage": 0, "kind": "final", "timestep": 10,
                           "episode": 0, "return": base + 1 + 10 * seed, "action_size": 1.0, "forward": np.nan}
                          for a, base in arms.items() for seed in range(5)])
    table = replicate_analysis.factorial_table(evals, 200, np.random.default_rng(0))
    assert list(table["contrast"].drop_duplicates()) == [
        "grown-d4 vs static-d4@grown-d4", "grown-d4@static-d4 vs static-d4", "static-d4@grown-d4 vs static-d4",
        "grown-d4 vs grown-d4@static-d4"]
    assert list(table["effect"].drop_duplicates()) == ["growth", "hyperparameters"]
    rows = table.set_index(["contrast", "metric"])
    growth = rows.loc[("grown-d4 vs static-d4@grown-d4", "return")]
    assert growth["held_fixed"] == "grown-d4's hyperparameters" and growth["verdict"] == "grown-d4 better"
    assert growth["rank_test_p_exact"] == pytest.approx(2 / 252) and growth["hl_shift"] == pytest.approx(600)
    hp = rows.loc[("static-d4@grown-d4 vs static-d4", "return")]
    assert (hp["hl_shift"], hp["hl_exact_lo"], hp["hl_exact_hi"]) == pytest.approx((-2, -32, 28))
    assert hp["verdict"] == "equivalent within +-100" and hp["held_fixed"] == "static-d4's schedule"
    assert hp["kept_with_2_more_seeds"] > 0.95 and hp["finding"]  # sd 16 against a margin of 100
    assert rows.loc[("grown-d4@static-d4 vs static-d4", "return"), "verdict"] == "not run yet"
    assert rows.loc[("grown-d4 vs grown-d4@static-d4", "forward"), "verdict"] == "not run yet"
    assert rows.loc[("grown-d4 vs static-d4@grown-d4", "forward"), "verdict"] == replicate_analysis.NOT_RECORDED
    assert set(table["setting"]) == {"a"}  # setting b has no control arms
    room = replicate_analysis.factorial_table(evals.iloc[:0], 200, np.random.default_rng(0), exp="room")
    assert list(room["contrast"].drop_duplicates()) == ["grown-d4 vs static-d4@grown-d4",
                                                        "static-d4@grown-d4 vs static-d4"]
    assert list(room["metric"].drop_duplicates()) == ["return", "success"]
    assert set(room["verdict"]) == {"not run yet"} and set(room["margin"]) == {0.1}


def test_room_success_rate_reference_arm_and_the_paper_s_gain_on_known_episodes():
    """Room, 5 seeds x 10 held-out episodes per arm. static-d1 reaches the goal in 10 of 10 episodes on every seed
    (return 0.9), grown-d4 in 6 + seed // 2 of 10 (return 0.5 + 0.01 seed), static-d4 in 2 (return 0.3 + 0.01 seed);
    static-d4@grown-d4 and the depth-2 arms are not shipped. Success rates by hand: grown-d4 0.60 .. 0.80 (mean 0.68),
    static-d4 0.2: a clean sweep (exact p = 2/252); static-d1 1.0 beats every shipped arm; the paper's 48% of
    static-d4's mean return (0.32), 0.1536, lies outside the difference of the means (0.2, a tight CI)."""
    arms = {"static-d1": lambda seed: (10, 0.9), "grown-d4": lambda seed: (6 + seed // 2, 0.5 + 0.01 * seed),
            "static-d4": lambda seed: (2, 0.3 + 0.01 * seed)}
    evals = pd.DataFrame([{"setting": "a", "approach": a, "seed": seed, "stage": 0, "kind": "final", "timestep": 10,
                           "episode": ep, "return": f(seed)[1], "length": 20,
                           "status": "success" if ep < f(seed)[0] else "timeout"}
                          for a, f in arms.items() for seed in range(5) for ep in range(10)])
    scores = replicate_analysis.final_scores(evals, "success")
    assert scores[scores["approach"] == "grown-d4"]["score"].tolist() == pytest.approx([0.6, 0.6, 0.7, 0.7, 0.8])
    table = replicate_analysis.headline_table(evals, 200, np.random.default_rng(0), exp="room", metric="success")
    row = table.set_index(["setting", "pair"]).loc[("a", "grown-d4 vs static-d4")]
    assert (row["grown_mean"], row["static_mean"], row["margin"]) == pytest.approx((0.68, 0.2, 0.1))
    assert row["verdict"] == "replicated" and row["rank_test_p_exact"] == pytest.approx(2 / 252)
    assert "paper_gain_within_mean_diff_ci" not in row or pd.isna(row["paper_gain_within_mean_diff_ci"])
    ret = replicate_analysis.headline_table(evals, 200, np.random.default_rng(0), exp="room").set_index(
        ["setting", "pair"]).loc[("a", "grown-d4 vs static-d4")]
    assert ret["mean_diff"] == pytest.approx(0.2) and ret["paper_gain_as_difference"] == pytest.approx(0.48 * 0.32)
    assert ret["paper_gain_within_mean_diff_ci"] is False  # a constant gap of 0.2: its CI is [0.2, 0.2]
    ref = replicate_analysis.reference_table(evals, 200, np.random.default_rng(0)).set_index(["contrast", "metric"])
    assert list(ref.index.get_level_values(0).drop_duplicates()) == [
        "static-d1 vs grown-d4", "static-d1 vs static-d4", "static-d1 vs grown-d2", "static-d1 vs static-d2",
        "static-d1 vs static-d4@grown-d4"]
    assert ref.loc[("static-d1 vs grown-d4", "success"), "verdict"] == "static-d1 better"
    assert ref.loc[("static-d1 vs static-d4", "return"), "verdict"] == "static-d1 better"
    assert ref.loc[("static-d1 vs static-d4@grown-d4", "success"), "verdict"] == "not run yet"
    assert set(ref["setting"]) == {"a"}  # setting b has no reference arm


def test_falling_table_on_known_episodes():
    """Two seeds, two evaluation points in the window and one outside: lengths 100, 300 (first point) and 1000,
    200 (second), of which 100, 300 and 200 ended unhealthy: mean length 400, per point 200 and 600, 3 of 4
    episodes fallen, per point 1.0 and 0.5."""
    rows = [{"setting": "a", "approach": "grown-d8", "seed": seed, "stage": 0, "kind": "periodic", "timestep": t,
             "episode": 0, "return": float(length), "length": length, "status": status, "action_size": 1.0}
            for seed, t, length, status in [(0, 250_000, 100, "unhealthy"), (1, 250_000, 300, "unhealthy"),
                                            (0, 500_000, 1000, "healthy_end"), (1, 500_000, 200, "unhealthy"),
                                            (0, 600_000, 1000, "healthy_end")]]
    table = replicate_analysis.falling_table(pd.DataFrame(rows), (250_000, 500_000))
    row = table.iloc[0]
    assert (row["evaluations"], row["episodes"], row["mean_length"], row["length_lo"], row["length_hi"]) == (
        2, 4, 400.0, 200.0, 600.0)
    assert (row["unhealthy_share"], row["unhealthy_lo"], row["unhealthy_hi"]) == (0.75, 0.5, 1.0)
    assert replicate_analysis.falling_table(pd.DataFrame(rows), (0, 1)).empty


def test_growth_table_on_known_curves():
    """grown-d8's periodic returns change across every growth by -10 on seed 0 and +30 on seed 1: the mean change
    +10, Student's t 95% CI +-t(0.975, 1) * sd / sqrt(2) (sd = sqrt(800)) = [-244.1, 264.1], straddling Ant's
    margin -100: inconclusive. With a third seed at +10: sd 20, CI 10 +- t(0.975, 2) * 20 / sqrt(3) = [-39.7,
    59.7], above -100: no drop. Three seeds at -300, -320, -310: CI [-334.8, -285.2], below -100: a drop. An
    unrun approach says so; one seed alone is not judged."""

    def evals(steps: dict[int, float]) -> pd.DataFrame:
        rows = []
        for seed, step in steps.items():
            for stage in range(8):
                for t, base in ((0, 0.0), (1, 100.0)):  # two evaluations per stage; the stage's first starts at +step
                    rows.append({"setting": "a", "approach": "grown-d8", "seed": seed, "stage": stage,
                                 "kind": "periodic", "timestep": 1000 * stage + 500 * t, "episode": 0,
                                 "return": stage * (100.0 + step) + base, "action_size": 1.0})
        return pd.DataFrame(rows)

    table = replicate_analysis.growth_table(evals({0: -10.0, 1: 30.0}))
    row = table.set_index(["setting", "approach"]).loc[("a", "grown-d8")]
    half = 12.706204736174698 * np.sqrt(800.0) / np.sqrt(2)
    assert row["change"] == pytest.approx(10.0)
    assert (row["change_t_lo"], row["change_t_hi"]) == pytest.approx((10 - half, 10 + half))
    assert row["agrees"] == "inconclusive" and row["seeds"] == 2 and row["margin"] == 100.0
    assert table.set_index(["setting", "approach"]).loc[("a", "grown-d4"), "agrees"] == "not run yet"
    kept = replicate_analysis.growth_table(evals({0: -10.0, 1: 30.0, 2: 10.0})).iloc[0]
    assert (kept["change_t_lo"], kept["change_t_hi"]) == pytest.approx((10 - 4.302652729911275 * 20 / np.sqrt(3),
                                                                        10 + 4.302652729911275 * 20 / np.sqrt(3)))
    assert kept["agrees"] == "yes (no drop beyond the margin)" and "margin 100" in kept["criterion"]
    drop = replicate_analysis.growth_table(evals({0: -300.0, 1: -320.0, 2: -310.0})).iloc[0]
    assert drop["change"] == pytest.approx(-310.0) and drop["agrees"] == "no (a drop beyond the margin)"
    one = replicate_analysis.growth_table(evals({1: 30.0}))
    assert one.set_index(["setting", "approach"]).loc[("a", "grown-d8"), "agrees"] == "1 seed: no CI"


def test_a_run_shipped_to_one_arm_leaves_every_other_arm_s_curve_band_as_it_was():
    """Each arm's bootstrap band draws from its own stream (``arm_stream``): adding seeds to a/grown-d8, the arm
    drawn first, leaves the bands of a/static-d8, b/grown-d8 and b/static-d8 equal; the band of the arm that gained
    seeds moves. A stream shared in sequence would move every arm drawn after it."""
    rng = np.random.default_rng(7)

    def evals(arms: dict[tuple[str, str], int]) -> pd.DataFrame:
        return pd.DataFrame([{"setting": s, "approach": a, "seed": seed, "stage": 0, "kind": "periodic",
                              "timestep": t, "episode": ep, "return": float(rng.normal(100 * seed, 50)),
                              "action_size": float(rng.uniform()),
                              "status": "success" if rng.uniform() < 0.5 else "timeout"}
                             for (s, a), n in arms.items() for seed in range(n) for t in (0, 10) for ep in range(3)])

    arms = {("a", "grown-d8"): 3, ("a", "static-d8"): 3, ("b", "grown-d8"): 3, ("b", "static-d8"): 3}
    before = evals(arms)
    more = evals({("a", "grown-d8"): 5})
    after = pd.concat([more, before[~((before.setting == "a") & (before.approach == "grown-d8"))]])
    def success_curves(df, n, rng):
        return replicate_analysis.success_curves(df, n, rng, "room")

    for fn in (replicate_analysis.curves, replicate_analysis.action_size_curves, success_curves):
        was, now = (fn(df, 200, np.random.default_rng(0)) for df in (before, after))
        for arm in [k for k in arms if k != ("a", "grown-d8")]:
            pd.testing.assert_frame_equal(was[arm], now[arm])
        assert not was["a", "grown-d8"].equals(now["a", "grown-d8"])
        again = fn(after, 200, np.random.default_rng(0))
        assert all(again[k].equals(now[k]) for k in now)  # and a rerun draws the same


def test_success_curves_on_known_episodes():
    """The share of each seed's periodic episodes that reach the goal, the mean over seeds per timestep (held-out
    episodes are not periodic; a time-out and a death count 0); a replication that does not record success has
    none."""
    ends = {(0, 0): ["success", "success", "timeout", "death"], (1, 0): ["success"] * 4,
            (0, 10): ["timeout"] * 4, (1, 10): ["death"] * 4}
    evals = pd.DataFrame([{"setting": "a", "approach": "static-d1", "seed": seed, "stage": 0, "kind": "periodic",
                           "timestep": t, "episode": ep, "return": 0.0, "status": end}
                          for (seed, t), each in ends.items() for ep, end in enumerate(each)]
                         + [{"setting": "a", "approach": "static-d1", "seed": 0, "stage": 0, "kind": "final",
                             "timestep": 10, "episode": 0, "return": 1.0, "status": "success"}])
    got = replicate_analysis.success_curves(evals, 200, np.random.default_rng(0), "room")[("a", "static-d1")]
    assert list(got["timestep"]) == [0, 10] and list(got["n_seeds"]) == [2, 2]
    assert list(got["mean"]) == pytest.approx([0.75, 0.0])
    assert 0.5 <= got["lo"].iloc[0] <= 0.75 <= got["hi"].iloc[0] <= 1.0 and got["hi"].iloc[1] == 0.0
    assert replicate_analysis.success_curves(evals, 200, np.random.default_rng(0), "ant") == {}


def test_run_successes_on_known_episodes():
    """Per run and periodic evaluation, how many of its episodes reach the goal (a time-out and a death do not; a
    held-out episode is not periodic); none for a replication that does not record success."""
    ends = {("static-d1", 0, 0): ["success", "timeout", "death"], ("static-d1", 0, 10): ["success"] * 3,
            ("grown-d4", 2, 10): ["death", "timeout"]}
    evals = pd.DataFrame([{"setting": "a", "approach": a, "seed": seed, "stage": 0, "kind": "periodic",
                           "timestep": t, "episode": ep, "return": 0.0, "status": end}
                          for (a, seed, t), each in ends.items() for ep, end in enumerate(each)]
                         + [{"setting": "a", "approach": "grown-d4", "seed": 2, "stage": 0, "kind": "final",
                             "timestep": 10, "episode": 0, "return": 1.0, "status": "success"}])
    got = replicate_analysis.run_successes(evals, "room")
    assert [tuple(r) for r in got.itertuples(index=False)] == [("a", "grown-d4", 2, 10, 0, 2),
                                                               ("a", "static-d1", 0, 0, 1, 3),
                                                               ("a", "static-d1", 0, 10, 3, 3)]
    ant = replicate_analysis.run_successes(evals, "ant")
    assert ant.empty and list(ant.columns) == list(got.columns)


def test_cost_table_on_known_manifests():
    """Core-hours are wall seconds x torch threads / 3600 per run, summarised per arm; stale runs are left out."""
    def manifest(arm, seed, wall_s, threads=1, cpu="AMD EPYC", stale=False):
        return {"setting": "a", "approach": arm.split("@")[0], "arm": arm, "seed": seed, "wall_s": wall_s,
                "torch_threads": threads, "env_steps": 2_007_040, "machine": {"cpu": cpu}, "stale": stale}
    table = replicate_analysis.cost_table([
        manifest("grown-d4", 0, 3600.0), manifest("grown-d4", 1, 7200.0, cpu="Intel Xeon"),
        manifest("static-d4@grown-d4", 0, 1800.0, threads=2), manifest("grown-d4", 2, 1e9, stale=True)])
    rows = table.set_index(["setting", "arm"])
    grown = rows.loc[("a", "grown-d4")]
    assert (grown["runs"], grown["core_hours"], grown["core_hours_lo"], grown["core_hours_hi"],
            grown["core_hours_total"]) == (2, 1.5, 1.0, 2.0, 3.0)
    assert grown["env_steps_per_s"] == pytest.approx((2_007_040 / 3600 + 2_007_040 / 7200) / 2)
    assert grown["cpu"] == "AMD EPYC, Intel Xeon"
    assert rows.loc[("a", "static-d4@grown-d4"), "core_hours"] == 1.0
    assert replicate_analysis.cost_table([]).empty


def test_contrast_text_on_known_rows():
    """A judged row, one with an unbounded interval, a one-seed row and one not run, as the pages write them (rows as
    `itertuples` gives them: `name` is a field)."""
    base = {"name": "grown-d4 vs static-d4", "setting": "a", "metric": "return", "seeds": "5 vs 5",
            "mean_diff": 677.715, "mean_diff_bootstrap_t_lo": 249.951, "mean_diff_bootstrap_t_hi": 1023.152,
            "hl_shift": 707.06, "hl_exact_lo": 250.83, "hl_exact_hi": 1051.78, "hl_exact_coverage": 0.968254,
            "rank_test_p_exact": 2 / 252, fewseeds.KEPT_COLUMN: 0.995, "finding": "True",
            "verdict": "grown-d4 better"}
    row = SimpleNamespace(**base)
    assert replicate_analysis.contrast_text(row, "ant") == (
        "grown-d4 vs static-d4 (a, return, 5 vs 5): difference of means +677.7 [studentized bootstrap: +250.0, "
        "+1,023.2]; HL shift +707.1 [exact 96.8%: +250.8, +1,051.8]; exact rank test p = 0.008: grown-d4 better, "
        "kept by two more seeds per arm in 99.5% of draws (a finding)")
    room = SimpleNamespace(**{**base, "seeds": "3 vs 2", "mean_diff": 0.1734, "mean_diff_bootstrap_t_lo": -np.inf,
                      "mean_diff_bootstrap_t_hi": np.inf, "hl_shift": -0.4, "hl_exact_lo": -np.inf,
                      "hl_exact_hi": np.inf, "hl_exact_coverage": 1.0, "rank_test_p_exact": 1.0,
                      fewseeds.KEPT_COLUMN: 1.0, "finding": False,
                      "verdict": "inconclusive: neither a difference (rank test p = 1.00) nor ..."})
    assert replicate_analysis.contrast_text(room, "room") == (
        "grown-d4 vs static-d4 (a, return, 3 vs 2): difference of means +0.173 [studentized bootstrap: unbounded]; "
        "HL shift \u22120.400 [exact: unbounded]; exact rank test p = 1.00: inconclusive, kept by two more seeds per "
        "arm in 100% of draws (not a finding)")
    # the paper's gain as a difference: placed against a bounded CI, and said to be undecided by an unbounded one
    paper = {"paper_max_gain_pct": 48.0, "paper_gain_as_difference": 0.3811}
    bounded = SimpleNamespace(**{**vars(room), **paper, "mean_diff_bootstrap_t_lo": -0.5,
                                 "mean_diff_bootstrap_t_hi": 0.3, "paper_gain_within_mean_diff_ci": "False"})
    assert replicate_analysis.contrast_text(bounded, "room").endswith(
        "[studentized bootstrap: −0.500, +0.300]; HL shift −0.400 [exact: unbounded]; exact rank test "
        "p = 1.00: inconclusive, kept by two more seeds per arm in 100% of draws (not a finding); the paper's 48% as "
        "a difference of +0.381 (derived): it lies outside the bootstrap CI")
    inside = SimpleNamespace(**{**vars(bounded), "paper_gain_within_mean_diff_ci": True})
    assert replicate_analysis.contrast_text(inside, "room").endswith("(derived): it lies inside the bootstrap CI")
    assert replicate_analysis.contrast_text(SimpleNamespace(**{**vars(room), **paper,
                                                               "paper_gain_within_mean_diff_ci": True}),
                                            "room").endswith(
        "(derived): the bootstrap CI, unbounded, can neither hold nor exclude it")
    one = SimpleNamespace(**{**base, "seeds": "2 vs 1", "mean_diff": -0.195,
                             "verdict": f"inconclusive: {verdicts.ONE_SEED}"})
    assert replicate_analysis.contrast_text(one, "room") == (
        "grown-d4 vs static-d4 (a, return, 2 vs 1): difference of means \u22120.195 (1 seed: no CI)")
    not_run = SimpleNamespace(**{**base, "verdict": replicate_analysis.NOT_RUN})
    assert replicate_analysis.contrast_text(not_run, "room") == (
        "grown-d4 vs static-d4 (a, return, 5 vs 5): not run yet")


def test_growth_text_on_known_rows():
    row = SimpleNamespace(approach="grown-d4", setting="a", seeds=2, margin=0.1, change=0.6071, change_t_lo=-4.2487,
                          change_t_hi=5.4631, claim="Net2Deeper keeps performance across growth",
                          agrees="inconclusive")
    assert replicate_analysis.growth_text(row, "room") == (
        "across growth, grown-d4 (a, 2 seeds): change +0.607 [t 95%: \u22124.249, +5.463] (first evaluation after "
        "growth less the last before; margin ±0.1; the claim: Net2Deeper keeps performance across growth): "
        "inconclusive")
    not_run = SimpleNamespace(**{**vars(row), "seeds": 0, "change": np.nan, "agrees": "not run yet"})
    assert replicate_analysis.growth_text(not_run, "room") == "across growth, grown-d4 (a, 0 seeds): not run yet"


def test_run_table_on_known_episodes():
    """One grown run of two stages: periodic mean returns -1.5 (step 0), 1.0 (steps 10 and 30: the first is the
    best's step, and the first at which every episode reaches the goal), -2.0 (steps 20, 35 and 36: none does, in two
    spells, the lapses after step 10), 0.5 (step 40, the last); its stages' held-out means 0.25 and 0.8 (the last: 4
    of 5 episodes at 1.0 reach the goal, one times out at 0.0); 5 of its 14 periodic episodes reach the goal. Its
    MANIFEST: 7,200 s on 2 threads = 4 core-hours. A run without a finished last stage has no row; on Ant there is
    no success."""
    rows = [{"setting": "a", "approach": "grown-d4", "seed": 3, "stage": 0 if t < 30 else 1, "kind": "periodic",
             "timestep": t, "episode": ep, "return": r, "length": 10, "status": s}
            for t, pair in ((0, ((-1.0, "timeout"), (-2.0, "timeout"))), (10, ((1.0, "success"), (1.0, "success"))),
                            (20, ((-2.0, "timeout"),) * 2), (30, ((1.0, "success"), (1.0, "success"))),
                            (35, ((-2.0, "timeout"),) * 2), (36, ((-2.0, "timeout"),) * 2),
                            (40, ((1.0, "success"), (0.0, "timeout"))))
            for ep, (r, s) in enumerate(pair)]
    rows += [{"setting": "a", "approach": "grown-d4", "seed": 3, "stage": 0, "kind": "final", "timestep": 30,
              "episode": ep, "return": r, "length": 10, "status": "success" if r == 1.0 else "timeout"}
             for ep, r in enumerate((0.0, 0.5))]
    rows += [{"setting": "a", "approach": "grown-d4", "seed": 3, "stage": 1, "kind": "final", "timestep": 50,
              "episode": ep, "return": r, "length": 10, "status": "success" if r == 1.0 else "timeout"}
             for ep, r in enumerate((1.0, 1.0, 0.0, 1.0, 1.0))]
    rows += [{"setting": "a", "approach": "static-d4", "seed": 0, "stage": 0, "kind": "periodic", "timestep": 0,
              "episode": 0, "return": 0.0, "length": 10, "status": "timeout"}]  # no held-out episodes: unfinished
    manifests = [{"setting": "a", "approach": "grown-d4", "arm": "grown-d4", "seed": 3, "wall_s": 7200.0,
                  "torch_threads": 2, "commit": "0123456789abcdef", "machine": {"cpu": "AMD EPYC"}, "stale": False}]
    table = replicate_analysis.run_table(pd.DataFrame(rows), manifests, exp="room")
    assert len(table) == 1
    row = table.iloc[0]
    assert row["label"] == "a/grown-d4/seed3" and row["stage_final_returns"] == "0.25, 0.80"
    assert (row["final_return"], row["final_episodes"], row["final_solved"]) == (0.8, 5, 4)
    assert (row["periodic_first"], row["periodic_best"], row["periodic_best_step"], row["periodic_last"]) == (
        -1.5, 1.0, 10, 0.5)
    assert (row["periodic_success"], row["core_hours"], row["commit"], row["cpu"]) == (5 / 14, 4.0, "0123456",
                                                                                     "AMD EPYC")
    assert (row["periodic_mastered_step"], row["periodic_lapses"]) == (10, 2)
    assert replicate_analysis.run_line(next(table.itertuples())) == (
        "| `a/grown-d4/seed3` | 0.800 | 4 of 5 | 1.00 (0.01k) | 36% | 2 | 4.0 |")
    ant = replicate_analysis.run_table(pd.DataFrame(rows), [], exp="ant")
    assert ant[["final_solved", "periodic_success", "periodic_lapses", "core_hours"]].isna().all(axis=None)
    assert replicate_analysis.run_line(next(ant.itertuples())) == (
        "| `a/grown-d4/seed3` | 0.800 | -- | 1.00 (0.01k) | -- | -- | -- |")
