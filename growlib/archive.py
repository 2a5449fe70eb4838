"""Shipped results, read back: the finished HPOs and the replication runs under ``results/`` (tracked by git).

This is the lower layer of shipping (:mod:`growlib.ship` writes and verifies): it finds every shipped folder and
reads its MANIFEST (:mod:`growlib.shipping`), reads a shipped store only by
:func:`growlib.store.read_only_frame` (immutable: nothing is written beside a checksummed file), merges shipped
HPOs into the working store (:func:`import_all`: the notebooks then read them as if they had run here) and says
which shipped results are stale: their run keys are not what this code would run.

- An HPO (one approach of one experiment) is shipped whole, ``results/<scale>/<experiment>/<approach>/``:
  ``store.sqlite`` (its trials and every row of its runs: stages, evaluations, dormancy), ``smac/`` (SMAC's run
  folder with growlib's journal, which DeepCAVE reads; fixed-configuration ablations have none), ``weights.npz``
  (the final extractor weights of the incumbent's runs, ``seed<k>_layer<i>``) and the MANIFEST.
- A replication run, ``results/<replication>/<scale>/<setting>/<arm>/seed<k>/``: ``evaluations.csv``,
  ``stages.csv``, ``weights.npz`` (``layer<i>``) and the MANIFEST (:func:`run_manifests`, :func:`run_status`,
  :func:`shipped_evaluations`).
"""

from __future__ import annotations

import json
import shutil
import sqlite3
from collections.abc import Iterable, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from growlib import paths, shipping, snapshots
from growlib.checkpoints import read_sidecars, snapshot_of
from growlib.experiments import ScaleProfile, experiment
from growlib.hpo_store import finished_hpo, hpo_trials, stop_unpromoted
from growlib.perf import RUN_THREADS
from growlib.plans import run_spec
from growlib.replications import replication, runs
from growlib.schema import EPISODE_COMPONENTS
from growlib.specs import COMPUTATION_VERSION
from growlib.store import Store, read_only_frame
from growlib.study import Study


def hpo_dir(study: Study, experiment_name: str, approach: str) -> Path:
    """Where one HPO of `study` is shipped."""
    return paths.shipped_dir() / study.scale / experiment_name / approach


RUN_TABLES: tuple[str, ...] = ("runs", "stages", "evaluations", "dormant")
"""The tables keyed by run (``run_key``); ``trials`` is keyed by (experiment, approach, trial)."""


def _columns(con: sqlite3.Connection, table: str, schema: str = "main") -> list[str]:
    return [r[1] for r in con.execute(f"PRAGMA {schema}.table_info({table})")]


def _shared_columns(con: sqlite3.Connection, table: str) -> str:
    """The columns of `table` in both the store and the attached ``src`` one (an older store may lack some)."""
    theirs = set(_columns(con, table, "src"))
    return ", ".join(c for c in _columns(con, table) if c in theirs)


def copy_hpo(source: Store, target: Path, experiment: str, approach: str, run_keys: Sequence[str]) -> None:
    """Write one HPO's rows, its trials and every row of its runs, from `source` into a new store at `target`."""
    with Store(target).attached(source.path) as con:
        keys = json.dumps(sorted(set(run_keys)))
        for table in RUN_TABLES:
            cols = _shared_columns(con, table)
            con.execute(f"INSERT INTO main.{table} ({cols}) SELECT {cols} FROM src.{table} "  # noqa: S608 - ours
                        "WHERE run_key IN (SELECT value FROM json_each(?))", (keys,))
        cols = _shared_columns(con, "trials")
        con.execute(f"INSERT INTO main.trials ({cols}) SELECT {cols} FROM src.trials "  # noqa: S608
                    "WHERE experiment = ? AND approach = ?", (experiment, approach))


def merge_store(target: Store, source: Path) -> int:
    """Add every row of the store at `source` (a shipped HPO's) to `target` in one transaction, keeping rows it
    already has; returns the number of trial rows added."""
    with target.attached(source, read_only=True) as con:
        before = con.execute("SELECT COUNT(*) FROM main.trials").fetchone()[0]
        for table in (*RUN_TABLES, "trials"):
            cols = _shared_columns(con, table)
            con.execute(f"INSERT OR IGNORE INTO main.{table} ({cols}) SELECT {cols} FROM src.{table}")  # noqa: S608
        added = con.execute("SELECT COUNT(*) FROM main.trials").fetchone()[0] - before
    return int(added)


def finished(study: Study, experiment_name: str, approach: str) -> bool:
    """Whether an HPO finished in `study`'s store (:func:`growlib.hpo_store.finished_hpo`)."""
    return finished_hpo(study.store, experiment_name, experiment(experiment_name).approach(approach),
                        study.profile) is not None


_TRIAL_IDENTITY = ["trial", "config_id", "budget", "cost", "seed_costs", "run_keys"]


def as_shipped(study: Study, experiment_name: str, approach: str) -> bool:
    """Whether the working store's trials of an HPO are exactly its shipped ones (imported by ``make hpo``, or
    shipped before): ``make ship`` leaves those as they are (an imported HPO has no checkpoints to export)."""
    path = hpo_dir(study, experiment_name, approach) / "store.sqlite"
    if not path.is_file():
        return False
    mine = hpo_trials(study.store, experiment_name, approach)[_TRIAL_IDENTITY].reset_index(drop=True)
    theirs = read_only_frame(path, "SELECT * FROM trials WHERE experiment = ? AND approach = ? ORDER BY trial",
                             (experiment_name, approach))[_TRIAL_IDENTITY]
    return mine.equals(theirs)


_HPO_FIELDS = ("scale", "experiment", "approach", "commit", "computation_version", "machine")
"""What every shipped HPO's MANIFEST holds beside its files (:func:`growlib.ship.export_hpo`), and what its readers
use."""


def _hpo_manifest(folder: Path, check: bool) -> dict[str, Any]:
    """One shipped HPO's MANIFEST (:func:`growlib.shipping.read_manifest`); one lacking a field of
    :data:`_HPO_FIELDS` raises :class:`growlib.shipping.ManifestError`, naming it."""
    m = shipping.read_manifest(folder, check)
    missing = [f for f in _HPO_FIELDS if f not in m]
    if missing:
        path = folder / shipping.MANIFEST
        raise shipping.ManifestError(f"{path} has no {', '.join(missing)}: restore it (git checkout -- {path}) or "
                                     "ship the folder again")
    return m


def shipped(study: Study, check: bool = True) -> list[dict[str, Any]]:
    """The MANIFEST of every shipped HPO of `study`'s scale (`check`: every file verified against it)."""
    root = paths.shipped_dir() / study.scale
    return [_hpo_manifest(p.parent, check) for p in sorted(root.glob(f"*/*/{shipping.MANIFEST}"))]


def import_all(study: Study) -> list[str]:
    """Merge every shipped HPO of `study`'s scale into the study's store (rows it has are kept) and copy the SMAC
    folders it lacks; returns ``experiment/approach`` of each. The runs of a finished shipped HPO that successive
    halving did not promote (shipped as ``running`` before issue 33) are marked ``stopped`` in the working store."""
    manifests = shipped(study)  # every MANIFEST read and checked before the store is opened or written
    out = []
    for m in manifests:
        merge_store(study.store, Path(m["path"]) / "store.sqlite")
        if finished(study, m["experiment"], m["approach"]):
            stop_unpromoted(study.store, m["experiment"], m["approach"])
        smac, target = Path(m["path"]) / "smac", study.smac_dir / m["experiment"] / m["approach"]
        if smac.is_dir() and not target.exists():
            shutil.copytree(smac, target)
        out.append(f"{m['experiment']}/{m['approach']}")
    return out


def shipped_weights(study: Study, experiment_name: str, approach: str, seed: int = 0) -> list[np.ndarray] | None:
    """The shipped final extractor weights of an HPO's incumbent run with PPO seed `seed` (None: not shipped)."""
    path = hpo_dir(study, experiment_name, approach) / "weights.npz"
    if not path.is_file():
        return None
    with np.load(path) as z:
        names = sorted((n for n in z.files if n.startswith(f"seed{seed}_")), key=lambda n: int(n.rsplit("layer")[1]))
        return [z[n] for n in names]


def _is_stale(m: dict[str, Any], profile: ScaleProfile) -> bool:
    """Whether a shipped HPO's run keys differ from what this code would run for its configurations at `profile`
    (its MANIFEST's scale)."""
    a = experiment(m["experiment"]).approach(m["approach"])
    rows = read_only_frame(Path(m["path"]) / "store.sqlite", "SELECT config, run_keys FROM trials WHERE "
                           "experiment = ? AND approach = ?", (m["experiment"], m["approach"])).itertuples(index=False)
    rows = [(r.config, r.run_keys) for r in rows]
    want = {k for cfg, _ in rows for k in _keys(a, json.loads(cfg), profile)}
    return want != {k for _, ks in rows for k in json.loads(ks)}


def stale(study: Study) -> list[str]:
    """One line per shipped HPO whose trials' run keys are not what this code would run for the same
    configurations (a result-changing commit since), naming the commit that made them."""
    return [f"STALE {m['experiment']}/{m['approach']} (scale={study.scale}): shipped by {m['commit']} at computation "
            f"version {m['computation_version']}, this code is at {COMPUTATION_VERSION}"
            for m in shipped(study, check=False) if _is_stale(m, study.profile)]


def _keys(approach: Any, config: dict[str, Any], profile: ScaleProfile) -> list[str]:
    return [run_spec(approach, config, s, profile).key for s in range(profile.seeds)]


def shipped_trials(study: Study) -> pd.DataFrame:
    """Every trial of the current (not stale) shipped HPOs of `study`'s scale, with its HPO's MANIFEST ``path``,
    ``cpu`` (the model name), ``cpu_kind`` (:func:`growlib.shipping.cpu_kind`) and ``cpu_rank`` (how near that is to
    this machine's: :func:`growlib.shipping.cpu_rank`)."""
    frames = [read_only_frame(Path(m["path"]) / "store.sqlite", "SELECT * FROM trials").assign(
        path=m["path"], cpu=m["machine"]["cpu"], cpu_kind=shipping.cpu_kind(m["machine"]),
        cpu_rank=shipping.cpu_rank(m["machine"]))
        for m in shipped(study) if not _is_stale(m, study.profile)]
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()


def shipped_hpo_evaluations(path: str | Path, run_key: str) -> pd.DataFrame:
    """The evaluation rows of run `run_key` in the shipped HPO at `path` (a MANIFEST's ``path``)."""
    return read_only_frame(Path(path) / "store.sqlite", "SELECT * FROM evaluations WHERE run_key = ?", (run_key,))


# --------------------------------------------------------------------------------------------- replication runs


def shipped_dir(study: Study, exp: str = "ant") -> Path:
    """Where replication `exp`'s finished runs at `study`'s scale are shipped: ``results/<name>/<scale>``."""
    return paths.shipped_dir() / replication(exp).name / study.scale


def run_manifests(study: Study, check: bool = False, exp: str = "ant") -> list[dict[str, Any]]:
    """The MANIFEST of every shipped run of replication `exp` (`check`: its files verified), with ``label`` and a
    ``stale`` flag: its run key is not what this code would run."""
    keys = {r.label: r.spec.key for r in runs(study.profile, exp=exp)}
    out = []
    for path in sorted(shipped_dir(study, exp).glob(f"*/*/seed*/{shipping.MANIFEST}")):
        m = shipping.read_manifest(path.parent, check)
        label = f"{m['setting']}/{m.get('arm', m['approach'])}/seed{m['seed']}"
        out.append({**m, "label": label, "stale": keys.get(label) != m["run_key"]})
    return out


def run_threads(record: dict[str, Any]) -> int:
    """The torch threads a run trained on, from its ``provenance.json`` or shipped MANIFEST (`record`): what a resume,
    a verification and a probe must use to compute as it did (a matmul split over more threads can round otherwise).
    :data:`growlib.perf.RUN_THREADS` for a record that names none (every run before the field)."""
    return int(record.get("torch_threads", RUN_THREADS))


def shipped_run_threads(study: Study, exp: str, label: str) -> int:
    """:func:`run_threads` of shipped run `label` of replication `exp` (its MANIFEST, unchecked)."""
    return run_threads(shipping.read_manifest(shipped_dir(study, exp) / label, False))


def run_status(study: Study, settings: Iterable[str] | None = None, exp: str = "ant", check: bool = False,
               ) -> pd.DataFrame:
    """One row per run of replication `exp` at `study`'s scale, in campaign order: ``label``, ``run_key``, ``state``
    (``shipped``, ``stale``: shipped with another key, or ``missing``), ``stages`` (its stage count), ``banked`` (the
    stages of a run not shipped that are finished in this machine's runs folder, which a rerun resumes after; 0 for a
    shipped run), ``steps`` (the run's env steps), ``snapshot_stage`` / ``snapshot_step`` / ``snapshot_at`` (the
    stage in training whose snapshot a rerun resumes, the env step and UTC time it was taken at; None if none or,
    the step, if unreadable), ``snapshot_rate`` (that stage's env steps/s up to its snapshot, resumes included) and
    ``snapshot_stage_left_s`` (the seconds to the stage's end at that rate; NaN where either is unknown),
    ``snapshot_stage_end`` (the env step that stage ends at),
    ``steps_done`` (the env steps of a run not shipped that a rerun resumes after: its
    snapshot's step, else its banked stages' steps; 0 for a shipped run), and the shipped run's ``commit`` and
    ``wall_s`` (`check`: every shipped file verified against its MANIFEST)."""
    shipped_runs = {m["label"]: m for m in run_manifests(study, check, exp)}
    rows = []
    for r in runs(study.profile, settings, exp):
        m = shipped_runs.get(r.label)
        state = "missing" if m is None else "stale" if m["stale"] else "shipped"
        banked = 0 if state == "shipped" else len(read_sidecars(study.runs_dir, r.spec.key, len(r.spec.stages)))
        snap = None if state == "shipped" else snapshot_of(study.runs_dir, r.spec.key, len(r.spec.stages))
        got = None if snap is None else snapshots.progress_of(snap[1])
        snap_step = None if got is None else got.step
        rate = np.nan if got is None else got.rate
        end = None if snap is None else sum(s.steps for s in r.spec.stages[:snap[0] + 1])
        left = (np.nan if got is None or got.step_start is None or not rate > 0 else
                max(0, end - got.step) / rate)
        rows.append({"label": r.label, "run_key": r.spec.key, "state": state, "stages": len(r.spec.stages),
                     "steps": r.spec.total_steps, "banked": banked,
                     "snapshot_stage": None if snap is None else snap[0], "snapshot_step": snap_step,
                     "steps_done": snap_step if snap_step is not None else sum(s.steps for s in r.spec.stages[:banked]),
                     "snapshot_at": None if snap is None else datetime.fromtimestamp(
                         snap[1].stat().st_mtime, UTC).strftime("%Y-%m-%d %H:%M UTC"),
                     "snapshot_rate": rate, "snapshot_stage_left_s": left, "snapshot_stage_end": end,
                     "commit": None if m is None else m["commit"], "wall_s": np.nan if m is None else m["wall_s"]})
    return pd.DataFrame(rows, columns=["label", "run_key", "state", "stages", "steps", "banked", "snapshot_stage",
                                       "snapshot_step", "snapshot_at", "snapshot_rate", "snapshot_stage_left_s",
                                       "snapshot_stage_end", "steps_done", "commit", "wall_s"]).astype(
        {"snapshot_stage": "Int64", "snapshot_step": "Int64", "snapshot_stage_end": "Int64"})


def nothing_shipped(study: Study, exp: str = "ant") -> str:
    """The line that says replication `exp` has nothing shipped at `study`'s scale, and what training it takes."""
    scale, todo = study.scale, runs(study.profile, exp=exp)
    steps = sum(r.spec.total_steps for r in todo)
    make = f"make replicate EXP={exp}" + ("" if scale == "full" else f" REPLICATE_SCALE={scale}")
    return (f"{replication(exp).name}: nothing shipped at scale={scale}; `{make}` trains its {len(todo)} runs "
            f"({steps:,} env steps of training" + (", a cluster job here" if scale == "full" else "") + ")")


def _shipped_rows(study: Study, exp: str, name: str) -> list[pd.DataFrame]:
    """File `name` of every current (not stale), checksum-verified shipped run of replication `exp` that has it,
    read exactly (floats round-trip), with ``setting``, ``approach`` and ``seed`` columns."""
    return [pd.read_csv(Path(m["path"]) / name, float_precision="round_trip").assign(
                setting=m["setting"], approach=m.get("arm", m["approach"]), seed=m["seed"])
            for m in run_manifests(study, check=True, exp=exp) if not m["stale"] and name in m["files"]]


def shipped_updates(study: Study, exp: str = "ant") -> pd.DataFrame:
    """SB3's log of the PPO updates (``updates.csv``, :func:`growlib.checkpoints.update_log`) of every current,
    checksum-verified shipped run of replication `exp` that has one, with ``setting``, ``approach`` and ``seed``
    columns (runs shipped before it was recorded have none)."""
    frames = _shipped_rows(study, exp, "updates.csv")
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(
        columns=["setting", "approach", "seed", "stage", "timestep"])


def shipped_evaluations(study: Study, exp: str = "ant") -> pd.DataFrame:
    """The evaluation rows of every current (not stale), checksum-verified shipped run of replication `exp`, with
    ``setting``, ``approach`` and ``seed`` columns."""
    frames = _shipped_rows(study, exp, "evaluations.csv")
    cols = ["setting", "approach", "seed", "stage", "kind", "timestep", "episode", "return", "length", "status",
            "action_size", *EPISODE_COMPONENTS]
    # runs shipped before the reward components were recorded lack their columns: NaN there
    return pd.concat(frames, ignore_index=True).reindex(columns=cols) if frames else pd.DataFrame(columns=cols)


