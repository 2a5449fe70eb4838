"""Finished HPOs shipped in the repository: ``results/<scale>/<experiment>/<approach>/`` (tracked by git).

One HPO (one approach of one experiment) is shipped whole or not at all: ``store.sqlite`` (its trials and every
row of its runs: stages, evaluations, dormancy), ``smac/`` (SMAC's run folder with growlib's journal, which
DeepCAVE reads; fixed-configuration ablations have none), ``weights.npz`` (the final extractor weights of the
incumbent's runs, ``seed<k>_layer<i>``: what the heatmaps need, no checkpoint, no optimizer state) and the
MANIFEST (:mod:`growlib.shipping`). :func:`export` writes one from the scale's working store, :func:`import_all`
merges every shipped HPO into it (the notebooks then read them as if they had run here), :func:`stale` names the
shipped HPOs whose run keys are not what this code would run, and :func:`verify` retrains shipped trials in a
scratch folder and compares them value for value.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sqlite3
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from growlib import paths, shipping
from growlib.checkpoints import extractor_weights, final_checkpoint
from growlib.experiments import experiment, get_profile
from growlib.hpo_store import finished_hpo, hpo_trials, incumbent_row, stop_unpromoted
from growlib.plans import run_spec
from growlib.specs import COMPUTATION_VERSION
from growlib.store import Store, open_store
from growlib.train import load_result
from growlib.trials import TrialFunction


def hpo_dir(scale: str, experiment_name: str, approach: str) -> Path:
    """Where one HPO of `scale` is shipped."""
    return paths.ROOT / "results" / paths.check_scale(scale) / experiment_name / approach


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
    with target.attached(source) as con:
        before = con.execute("SELECT COUNT(*) FROM main.trials").fetchone()[0]
        for table in (*RUN_TABLES, "trials"):
            cols = _shared_columns(con, table)
            con.execute(f"INSERT OR IGNORE INTO main.{table} ({cols}) SELECT {cols} FROM src.{table}")  # noqa: S608
        added = con.execute("SELECT COUNT(*) FROM main.trials").fetchone()[0] - before
    return int(added)


def _finished(scale: str, experiment_name: str, approach: str, store: Store) -> bool:
    """Whether an HPO of `scale` finished in `store` (:func:`growlib.hpo_store.finished_hpo`)."""
    return finished_hpo(store, experiment_name, experiment(experiment_name).approach(approach),
                        get_profile(scale)) is not None


_TRIAL_IDENTITY = ["trial", "config_id", "budget", "cost", "seed_costs", "run_keys"]


def as_shipped(scale: str, experiment_name: str, approach: str, store: Store | None = None) -> bool:
    """Whether the working store's trials of an HPO are exactly its shipped ones (imported by ``make hpo``, or
    shipped before): ``make ship`` leaves those as they are (an imported HPO has no checkpoints to export)."""
    path = hpo_dir(scale, experiment_name, approach) / "store.sqlite"
    if not path.is_file():
        return False
    store = store if store is not None else open_store(scale)
    mine = hpo_trials(store, experiment_name, approach)[_TRIAL_IDENTITY].reset_index(drop=True)
    # immutable: a shipped file is checksummed, and a reader must not leave -wal / -shm files beside it
    con = sqlite3.connect(f"{path.resolve().as_uri()}?immutable=1", uri=True)
    try:
        theirs = pd.read_sql_query("SELECT * FROM trials WHERE experiment = ? AND approach = ? ORDER BY trial", con,
                                   params=(experiment_name, approach))[_TRIAL_IDENTITY]
    finally:
        con.close()
    return mine.equals(theirs)


def export(scale: str, experiment_name: str, approach: str, store: Store | None = None) -> Path:
    """Ship one complete HPO of the scale's working store (raises if it is not complete: an unfinished HPO is
    never shipped as if it were)."""
    store = store if store is not None else open_store(scale)
    if not _finished(scale, experiment_name, approach, store):
        raise ValueError(f"{experiment_name}/{approach} at scale={scale} has not finished: not shipped")
    trials = hpo_trials(store, experiment_name, approach)
    keys = sorted({k for ks in trials["run_keys"] for k in json.loads(ks)})
    best = incumbent_row(trials, experiment(experiment_name).approach(approach).top_budget)
    if best is None:
        raise ValueError(f"{experiment_name}/{approach} at scale={scale} has no incumbent: not shipped")

    def fill(tmp: Path) -> dict[str, Any]:
        copy_hpo(store, tmp / "store.sqlite", experiment_name, approach, keys)
        smac = paths.smac_dir(scale) / experiment_name / approach
        if smac.is_dir():
            shutil.copytree(smac, tmp / "smac")
        np.savez_compressed(tmp / "weights.npz", **_incumbent_weights(store, json.loads(best["run_keys"])))
        return {"scale": scale, "experiment": experiment_name, "approach": approach, "commit": shipping.commit(),
                "machine": shipping.machine(), "shipped": shipping.now(), "computation_version": COMPUTATION_VERSION,
                "trials": len(trials), "wall_s": float(trials["wall_s"].sum()),
                "env_steps": int(trials["env_steps"].sum()), "incumbent_cost": float(best["cost"]),
                "run_keys": len(keys)}

    return shipping.write_folder(hpo_dir(scale, experiment_name, approach), fill)


def _incumbent_weights(store: Store, run_keys: Sequence[str]) -> dict[str, np.ndarray]:
    runs = store.frame("runs", run_keys)
    out = {}
    for key, seed in zip(runs["run_key"], runs["seed"], strict=True):
        last = final_checkpoint(store.runs_root, store.stages(key).values())
        if last is None:
            raise ValueError(f"run {key} has no checkpoint: its weights cannot be shipped")
        for i, w in enumerate(extractor_weights(last)):
            out[f"seed{int(seed)}_layer{i}"] = w
    return out


_HPO_FIELDS = ("scale", "experiment", "approach", "commit", "computation_version", "machine")
"""What every shipped HPO's MANIFEST holds beside its files (:func:`export`), and what its readers use."""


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


def shipped(scale: str, check: bool = True) -> list[dict[str, Any]]:
    """The MANIFEST of every shipped HPO of `scale` (`check`: every file verified against it)."""
    root = paths.ROOT / "results" / paths.check_scale(scale)
    return [_hpo_manifest(p.parent, check) for p in sorted(root.glob(f"*/*/{shipping.MANIFEST}"))]


def import_all(scale: str) -> list[str]:
    """Merge every shipped HPO of `scale` into its working store (rows it has are kept) and copy the SMAC folders
    it lacks; returns ``experiment/approach`` of each. The runs of a finished shipped HPO that successive halving
    did not promote (shipped as ``running`` before issue 33) are marked ``stopped`` in the working store."""
    manifests = shipped(scale)  # every MANIFEST read and checked before the store is opened or written
    store, out = open_store(scale), []
    for m in manifests:
        merge_store(store, Path(m["path"]) / "store.sqlite")
        if _finished(scale, m["experiment"], m["approach"], store):
            stop_unpromoted(store, m["experiment"], m["approach"])
        smac, target = Path(m["path"]) / "smac", paths.smac_dir(scale) / m["experiment"] / m["approach"]
        if smac.is_dir() and not target.exists():
            shutil.copytree(smac, target)
        out.append(f"{m['experiment']}/{m['approach']}")
    return out


def shipped_weights(scale: str, experiment_name: str, approach: str, seed: int = 0) -> list[np.ndarray] | None:
    """The shipped final extractor weights of an HPO's incumbent run with PPO seed `seed` (None: not shipped)."""
    path = hpo_dir(scale, experiment_name, approach) / "weights.npz"
    if not path.is_file():
        return None
    with np.load(path) as z:
        names = sorted((n for n in z.files if n.startswith(f"seed{seed}_")), key=lambda n: int(n.rsplit("layer")[1]))
        return [z[n] for n in names]


def _is_stale(m: dict[str, Any]) -> bool:
    """Whether a shipped HPO's run keys differ from what this code would run for its configurations."""
    a, profile = experiment(m["experiment"]).approach(m["approach"]), get_profile(m["scale"])
    con = sqlite3.connect(Path(m["path"]) / "store.sqlite")
    try:
        rows = con.execute("SELECT config, run_keys FROM trials WHERE experiment = ? AND approach = ?",
                           (m["experiment"], m["approach"])).fetchall()
    finally:
        con.close()
    want = {k for cfg, _ in rows for k in _keys(a, json.loads(cfg), profile)}
    return want != {k for _, ks in rows for k in json.loads(ks)}


def stale(scale: str) -> list[str]:
    """One line per shipped HPO whose trials' run keys are not what this code would run for the same
    configurations (a result-changing commit since), naming the commit that made them."""
    return [f"STALE {m['experiment']}/{m['approach']} (scale={scale}): shipped by {m['commit']} at computation "
            f"version {m['computation_version']}, this code is at {COMPUTATION_VERSION}"
            for m in shipped(scale, check=False) if _is_stale(m)]


def _keys(approach: Any, config: dict[str, Any], profile: Any) -> list[str]:
    return [run_spec(approach, config, s, profile).key for s in range(profile.seeds)]


# --------------------------------------------------------------------------------------------- verifying


def _shipped_trials(scale: str) -> pd.DataFrame:
    """Every trial of the current (not stale) shipped HPOs, with its HPO's MANIFEST path and CPU."""
    frames = []
    for m in shipped(scale):
        if _is_stale(m):  # what this code would not run cannot be compared with what it runs
            continue
        con = sqlite3.connect(Path(m["path"]) / "store.sqlite")
        try:
            df = pd.read_sql_query("SELECT * FROM trials", con)
        finally:
            con.close()
        frames.append(df.assign(path=m["path"], cpu=m["machine"]["cpu"]))
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()


def _retrain_cost(row: pd.Series, profile: Any) -> int:
    a = experiment(row["experiment"]).approach(row["approach"])
    upto = int(row["budget"]) if a.multi_fidelity else a.n_stages
    return profile.boundaries(a.stage_steps)[upto - 1] * profile.seeds


def choose(scale: str, n: int | None, seed: int = 0, cheapest: bool = False) -> pd.DataFrame:
    """The shipped trials :func:`verify` retrains: `n` drawn with `seed` (None: all), or the `n` cheapest to
    retrain (a multi-fidelity trial at budget b retrains its runs' first b stages); drawn from the trials shipped
    from this machine's CPU kind where there are any, since only those are checked bit for bit
    (:func:`growlib.shipping.verify_line`)."""
    df = _shipped_trials(scale)
    if df.empty or n is None:
        return df
    here = df["cpu"].map(shipping.same_cpu)
    df = df[here].reset_index(drop=True) if here.any() else df
    profile = get_profile(scale)
    if cheapest:
        df = df.assign(cost_steps=[_retrain_cost(r, profile) for _, r in df.iterrows()])
        return df.sort_values(["cost_steps", "experiment", "approach", "trial"], kind="stable").head(n)
    rng = np.random.default_rng(seed)
    return df.iloc[np.sort(rng.choice(len(df), size=min(n, len(df)), replace=False))]


def verify(scale: str, n: int | None = 3, seed: int = 0, cheapest: bool = False,
           scratch: str | Path | None = None) -> list[str]:
    """Retrain shipped trials (:func:`choose`) in a scratch folder and compare cost, per-seed costs and every
    evaluation row with the shipped ones, bit for bit; one line per trial (:func:`growlib.shipping.verify_line`):
    ``OK``, or ``MISMATCH`` naming the first difference (``OTHER-CPU`` for a trial shipped from another CPU kind)."""
    profile, lines = get_profile(scale), []
    with tempfile.TemporaryDirectory(dir=scratch) as tmp:
        for _, row in choose(scale, n, seed, cheapest).iterrows():
            what = f"{row['experiment']}/{row['approach']} trial {row['trial']} (budget {row['budget']})"
            a = experiment(row["experiment"]).approach(row["approach"])
            fn = TrialFunction(a, profile, tmp)
            result = fn(json.loads(row["config"]), int(row["budget"]), 0)
            lines.append(shipping.verify_line(what, _difference(row, fn, result), row["cpu"],
                                              "cost, per-seed costs and evaluation returns bit-identical"))
    return lines


def _same(a: float, b: float) -> bool:
    return a == b or (np.isnan(a) and np.isnan(b))


def _difference(row: pd.Series, fn: Any, result: Any) -> str | None:
    """The first value in which retrained `result` (of trial function `fn`) differs from shipped trial `row`."""
    shipped_costs = json.loads(row["seed_costs"])
    for name, mine, theirs in [("cost", result.cost, row["cost"])] + [
            (f"seed {i} cost", c, s) for i, (c, s) in enumerate(zip(result.seed_costs, shipped_costs, strict=True))]:
        if row["status"] != "crashed" and not _same(float(mine), float(theirs)):
            return f"{name} {mine!r} retrained, {theirs!r} shipped"
    con = sqlite3.connect(Path(row["path"]) / "store.sqlite")
    try:
        shipped_evals = pd.read_sql_query("SELECT * FROM evaluations", con)
    finally:
        con.close()
    for spec, upto in fn.runs(json.loads(row["config"]), int(row["budget"])):
        mine = load_result(spec, fn.runs_root, upto)
        theirs = shipped_evals[(shipped_evals["run_key"] == spec.key) & (shipped_evals["stage"] < upto)]
        theirs = theirs.sort_values(["stage", "kind", "timestep", "episode"])["return"].to_numpy(float)
        eps = [e for k, stage in enumerate(mine.episodes) for e in sorted(stage, key=lambda e: (e.kind, e.timestep,
                                                                                                e.episode))]
        ours = np.array([e.ret for e in eps], float)
        if len(ours) != len(theirs):
            return f"run {spec.key} has {len(ours)} evaluation rows retrained, {len(theirs)} shipped"
        for i, (x, y) in enumerate(zip(ours, theirs, strict=True)):
            if not _same(x, y):
                return f"run {spec.key} evaluation row {i} return {x!r} retrained, {y!r} shipped"
    return None


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m growlib.archive ship|import|stale|verify --scale S``."""
    ap = argparse.ArgumentParser(prog="python -m growlib.archive", description=__doc__.splitlines()[0])
    ap.add_argument("action", choices=["ship", "import", "stale", "verify"])
    ap.add_argument("--scale", default="small")
    ap.add_argument("--n", default="3", help="verify: trials to retrain, or 'all'")
    ap.add_argument("--seed", type=int, default=0, help="verify: which trials are drawn")
    ap.add_argument("--cheapest", action="store_true", help="verify: the cheapest trials to retrain, not random")
    args = ap.parse_args(argv)
    try:
        return _main(args)
    except shipping.ManifestError as e:  # a damaged shipped folder: one line, before anything is imported
        print(f"[ship] error: {e}", file=sys.stderr)
        return 2


def _main(args: Any) -> int:
    """The action of :func:`main`'s parsed `args`."""
    if args.action == "ship":
        store = open_store(args.scale)
        trials = store.frame("trials")
        for exp, approach in sorted(set(zip(trials["experiment"], trials["approach"], strict=True))):
            if not _finished(args.scale, exp, approach, store):
                print(f"[ship] {exp}/{approach}: not finished, not shipped")
            elif as_shipped(args.scale, exp, approach, store):
                print(f"[ship] {exp}/{approach}: shipped already, its trials unchanged")
            else:
                print(f"[ship] {exp}/{approach} -> {export(args.scale, exp, approach, store)}")
        return 0
    if args.action == "import":
        names = import_all(args.scale)
        print(f"[ship] imported {len(names)} shipped HPO(s) of scale={args.scale} into {paths.db_path(args.scale)}")
        return 0
    lines = stale(args.scale)
    if args.action == "verify":
        lines += verify(args.scale, None if args.n == "all" else int(args.n), args.seed, args.cheapest)
    print("\n".join(lines) if lines else f"[ship] nothing shipped at scale={args.scale}" if not shipped(args.scale)
          else f"[ship] every shipped HPO of scale={args.scale} is current")
    return 0 if shipping.verified([line for line in lines if not line.startswith("STALE")]) else 1


if __name__ == "__main__":
    raise SystemExit(main())
