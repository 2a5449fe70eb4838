"""Shipping and verifying results: finished HPOs and replication runs, written to ``results/`` and retrained
against it.

Both kinds are folders written whole with a MANIFEST (:func:`growlib.shipping.write_folder`), laid out as
:mod:`growlib.archive` (the lower layer, which reads them back and judges staleness) describes:
:func:`export_hpo` ships one finished HPO of a scale's working store, :func:`ship_run` one finished replication
run. :func:`verify_hpos` and :func:`verify_runs` retrain shipped HPO trials or replication runs in a scratch
folder and compare every evaluation row with the shipped ones bit for bit, by one comparison
(:func:`evaluation_difference`; an HPO trial's cost and per-seed costs are compared first).

``python -m growlib.ship ship|import|stale|verify [--exp ant|room]`` is the command line (:func:`main`): without
``--exp`` it acts on the HPOs of ``--scale`` (default small), with it on that replication's runs (default full).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import sys
import tempfile
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch

from growlib import archive, shipping
from growlib.checkpoints import final_weights, update_log
from growlib.experiments import ScaleProfile, experiment
from growlib.hpo_store import hpo_trials, incumbent_row
from growlib.perf import configure_torch
from growlib.replications import ReplicationRun, replication, runs
from growlib.specs import COMPUTATION_VERSION, RunResult, RunSpec
from growlib.study import Study
from growlib.train import load_result, record, train
from growlib.trials import TrialFunction

# --------------------------------------------------------------------------------------------- shipping


def export_hpo(study: Study, experiment_name: str, approach: str) -> Path:
    """Ship one complete HPO of the study's working store to :func:`growlib.archive.hpo_dir` (raises if it is not
    complete: an unfinished HPO is never shipped as if it were)."""
    scale, store = study.scale, study.store
    if not archive.finished(study, experiment_name, approach):
        raise ValueError(f"{experiment_name}/{approach} at scale={scale} has not finished: not shipped")
    trials = hpo_trials(store, experiment_name, approach)
    keys = sorted({k for ks in trials["run_keys"] for k in json.loads(ks)})
    best = incumbent_row(trials, experiment(experiment_name).approach(approach).top_budget)
    if best is None:
        raise ValueError(f"{experiment_name}/{approach} at scale={scale} has no incumbent: not shipped")

    def fill(tmp: Path) -> dict[str, Any]:
        archive.copy_hpo(store, tmp / "store.sqlite", experiment_name, approach, keys)
        smac = study.smac_dir / experiment_name / approach
        if smac.is_dir():
            shutil.copytree(smac, tmp / "smac")
        runs_of_best = store.frame("runs", json.loads(best["run_keys"]))
        weights = {f"seed{int(seed)}_layer{i}": w
                   for key, seed in zip(runs_of_best["run_key"], runs_of_best["seed"], strict=True)
                   for i, w in enumerate(final_weights(store.runs_root, store.stages(key).values(), key))}
        np.savez_compressed(tmp / "weights.npz", **weights)
        return {"scale": scale, "experiment": experiment_name, "approach": approach, "commit": shipping.commit(),
                "machine": shipping.machine(), "shipped": shipping.now(), "computation_version": COMPUTATION_VERSION,
                "trials": len(trials), "wall_s": float(trials["wall_s"].sum()),
                "env_steps": int(trials["env_steps"].sum()), "incumbent_cost": float(best["cost"]),
                "run_keys": len(keys)}

    return shipping.write_folder(archive.hpo_dir(study, experiment_name, approach), fill)


def ship_hpos(study: Study) -> list[str]:
    """:func:`export_hpo` every finished HPO of the study's working store whose trials are not shipped as they are;
    one line per HPO in the store."""
    lines = []
    trials = study.store.frame("trials")
    for exp, approach in sorted(set(zip(trials["experiment"], trials["approach"], strict=True))):
        if not archive.finished(study, exp, approach):
            lines.append(f"[ship] {exp}/{approach}: not finished, not shipped")
        elif archive.as_shipped(study, exp, approach):
            lines.append(f"[ship] {exp}/{approach}: shipped already, its trials unchanged")
        else:
            lines.append(f"[ship] {exp}/{approach} -> {export_hpo(study, exp, approach)}")
    return lines


def ship_run(run: ReplicationRun, study: Study) -> Path:
    """Export one finished replication run, recorded in the store of `study` (the replication's scale), to
    :func:`growlib.archive.shipped_dir`: ``evaluations.csv``, ``stages.csv``, ``weights.npz`` (the final extractor),
    ``updates.csv`` where the run logged its PPO updates (:func:`growlib.checkpoints.update_log`: entropy, KL, clip
    fraction, losses) and the MANIFEST (commit, scale, machine, dates, wall time, env steps, sha256 per file; who
    trained it from the run folder's ``provenance.json``)."""
    scale, store = study.scale, study.store
    key = run.spec.key
    prov_path = store.runs_root / key / "provenance.json"
    prov = json.loads(prov_path.read_text()) if prov_path.exists() else {"commit": shipping.commit(),
                                                                         "machine": shipping.machine()}

    def fill(tmp: Path) -> dict[str, Any]:
        evals = store.frame("evaluations", [key]).drop(columns=["run_key"])
        evals = evals.sort_values(EVALUATION_ORDER)
        stages = store.frame("stages", [key]).drop(columns=["run_key", "checkpoint"]).sort_values("stage")
        evals.to_csv(tmp / "evaluations.csv", index=False, float_format="%.17g")
        stages.to_csv(tmp / "stages.csv", index=False, float_format="%.17g")
        weights = final_weights(store.runs_root, store.stages(key).values(), key)
        np.savez_compressed(tmp / "weights.npz", **{f"layer{i}": w for i, w in enumerate(weights)})
        updates = update_log(store.runs_root, key)
        if not updates.empty:
            updates.to_csv(tmp / "updates.csv", index=False, float_format="%.9g")  # float32 scalars: 9 digits
        return {
            "name": replication(run.exp).name, "scale": scale, "setting": run.setting, "approach": run.approach,
            "arm": run.arm, "hyperparameters_of": run.donor or run.approach, "seed": run.seed, "run_key": key,
            "computation_version": COMPUTATION_VERSION,
            "spec": json.loads(run.spec.to_json()), "commit": prov["commit"], "machine": prov["machine"],
            "started": prov.get("started"), "shipped": shipping.now(), "torch_threads": archive.run_threads(prov),
            "wall_s": float(stages["wall_s"].sum()), "env_steps": int(stages["step_end"].max()),
            "eval_env_steps": int(evals["length"].sum()),
        }

    return shipping.write_folder(archive.shipped_dir(study, run.exp) / run.label, fill)


def finished_run(run: ReplicationRun, runs_root: Path) -> RunResult | None:
    """The run's result if every stage is in its run folder, else None."""
    try:
        return load_result(run.spec, runs_root)
    except FileNotFoundError:
        return None


def ship_finished(study: Study, settings: Iterable[str] | None = None, exp: str = "ant") -> list[ReplicationRun]:
    """Record and ship every run of replication `exp` finished in the runs folder but not shipped as it is now
    (e.g. trained by an interrupted call, or on another machine into the same folder); returns them."""
    current = {m["label"] for m in archive.run_manifests(study, exp=exp) if not m["stale"]}
    out = []
    for run in runs(study.profile, settings, exp):
        result = None if run.label in current else finished_run(run, study.runs_dir)
        if result is not None:
            record(study.store, run.spec, result)
            ship_run(run, study)
            out.append(run)
    return out


# --------------------------------------------------------------------------------------------- comparing

EVALUATION_ORDER = ["stage", "kind", "timestep", "episode"]
"""How shipped evaluation rows are sorted (``evaluations.csv``) and compared."""
COMPARED = [*EVALUATION_ORDER, "return", "length", "status"]
"""The evaluation columns a verification compares, bit for bit (those a shipped result has)."""


def evaluation_rows(df: pd.DataFrame, n: int, upto_step: int | None = None) -> pd.DataFrame:
    """The evaluation rows of `df` of stages 0..n-1, sorted by :data:`EVALUATION_ORDER`; with `upto_step`, only
    stage 0's periodic evaluations up to that env step (a prefix's)."""
    df = df[df["stage"] < n]
    if upto_step is not None:
        df = df[(df["kind"] == "periodic") & (df["timestep"] <= upto_step)]
    return df.sort_values(EVALUATION_ORDER).reset_index(drop=True)


def episode_frame(result: RunResult, n: int, upto_step: int | None = None) -> pd.DataFrame:
    """:func:`evaluation_rows` of `result`'s evaluation episodes."""
    rows = [{**dataclasses.asdict(e), "stage": k, "return": e.ret} for k, eps in enumerate(result.episodes)
            for e in eps]
    return evaluation_rows(pd.DataFrame(rows, columns=None if rows else COMPARED), n, upto_step)


def _unequal(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Where `a` and `b` differ (NaN equal to NaN)."""
    differ = a != b
    if a.dtype.kind == "f" and b.dtype.kind == "f":
        differ &= ~(np.isnan(a) & np.isnan(b))
    return differ


def evaluation_difference(shipped: pd.DataFrame, result: RunResult, n: int, upto_step: int | None = None,
                          ) -> str | None:
    """The first evaluation value in which `result`, retrained through `n` stages (or a prefix of stage 0 up to env
    step `upto_step`), differs from the `shipped` evaluation rows of the same run (None: bit-identical)."""
    shipped, mine = evaluation_rows(shipped, n, upto_step), episode_frame(result, n, upto_step)
    if len(mine) != len(shipped):
        return f"{len(mine)} evaluation rows retrained vs {len(shipped)} shipped (stages < {n})"
    for col in (c for c in COMPARED if c in shipped.columns):
        a, b = mine[col].to_numpy(), shipped[col].to_numpy()
        diff = np.flatnonzero(_unequal(a, b))
        if len(diff):
            i = int(diff[0])
            return f"evaluation row {i} {col} = {a[i]!r} retrained, {b[i]!r} shipped"
    return None


# --------------------------------------------------------------------------------------------- verifying HPOs


def _retrain_cost(row: pd.Series, profile: ScaleProfile) -> int:
    a = experiment(row["experiment"]).approach(row["approach"])
    upto = int(row["budget"]) if a.multi_fidelity else a.n_stages
    return profile.boundaries(a.stage_steps)[upto - 1] * profile.seeds


def choose(study: Study, n: int | None, seed: int = 0, cheapest: bool = False) -> pd.DataFrame:
    """The shipped trials :func:`verify_hpos` retrains: `n` drawn with `seed` (None: all), or the `n` cheapest to
    retrain (a multi-fidelity trial at budget b retrains its runs' first b stages); drawn from the trials shipped
    from the CPU nearest this machine's (:func:`growlib.shipping.cpu_rank`: this kind where there are any, since
    only those are checked bit for bit, :func:`growlib.shipping.verify_line`; else this model name)."""
    df = archive.shipped_trials(study)
    if df.empty or n is None:
        return df
    df = df[df["cpu_rank"] == df["cpu_rank"].min()].reset_index(drop=True)
    profile = study.profile
    if cheapest:
        df = df.assign(cost_steps=[_retrain_cost(r, profile) for _, r in df.iterrows()])
        return df.sort_values(["cost_steps", "experiment", "approach", "trial"], kind="stable").head(n)
    rng = np.random.default_rng(seed)
    return df.iloc[np.sort(rng.choice(len(df), size=min(n, len(df)), replace=False))]


def _same(a: float, b: float) -> bool:
    return a == b or (np.isnan(a) and np.isnan(b))


def _trial_difference(row: pd.Series, fn: TrialFunction, result: Any) -> str | None:
    """The first value in which retrained `result` (of trial function `fn`) differs from shipped trial `row`: its
    cost, a seed's cost, then each run's evaluation rows (:func:`evaluation_difference`)."""
    shipped_costs = json.loads(row["seed_costs"])
    for name, mine, theirs in [("cost", result.cost, row["cost"])] + [
            (f"seed {i} cost", c, s) for i, (c, s) in enumerate(zip(result.seed_costs, shipped_costs, strict=True))]:
        if row["status"] != "crashed" and not _same(float(mine), float(theirs)):
            return f"{name} {mine!r} retrained, {theirs!r} shipped"
    for spec, upto in fn.runs(json.loads(row["config"]), int(row["budget"])):
        shipped = archive.shipped_hpo_evaluations(row["path"], spec.key)
        difference = evaluation_difference(shipped, load_result(spec, fn.runs_root, upto), upto)
        if difference is not None:
            return f"run {spec.key} {difference}"
    return None


def verify_hpos(study: Study, n: int | None = 3, seed: int = 0, cheapest: bool = False,
                scratch: str | Path | None = None) -> list[str]:
    """Retrain shipped HPO trials (:func:`choose`) in a scratch folder and compare cost, per-seed costs and every
    evaluation row with the shipped ones, bit for bit; one line per trial (:func:`growlib.shipping.verify_line`):
    ``OK``, or ``MISMATCH`` naming the first difference (``OTHER-CPU`` for a trial shipped from another CPU kind)."""
    profile, lines = study.profile, []
    with tempfile.TemporaryDirectory(dir=scratch) as tmp:
        for _, row in choose(study, n, seed, cheapest).iterrows():
            what = f"{row['experiment']}/{row['approach']} trial {row['trial']} (budget {row['budget']})"
            fn = TrialFunction(experiment(row["experiment"]).approach(row["approach"]), profile, tmp)
            result = fn(json.loads(row["config"]), int(row["budget"]), 0)
            lines.append(shipping.verify_line(what, _trial_difference(row, fn, result), row["cpu_kind"],
                                              "cost, per-seed costs and evaluation rows bit-identical"))
    return lines


# --------------------------------------------------------------------------------------------- verifying runs


def prefix_spec(spec: RunSpec, steps: int) -> RunSpec:
    """`spec` cut to the first `steps` env steps of its stage 0, rounded up to whole rollouts (``n_steps x n_envs``)
    and at most the stage: its run is the run of `spec` up to there (its final evaluation aside)."""
    rollout = spec.params.n_steps * spec.params.n_envs
    if steps < 1:
        raise ValueError(f"verify steps must be >= 1, got {steps}")
    whole = min(-(-steps // rollout) * rollout, spec.stages[0].steps)
    return dataclasses.replace(spec, stages=(dataclasses.replace(spec.stages[0], steps=whole),))


def verify_runs(study: Study, labels: Sequence[str] | None = None, stages: int | None = 1,
                scratch: str | Path | None = None, exp: str = "ant", steps: int | None = None) -> list[str]:
    """Retrain shipped runs of replication `exp` through `stages` stages (None: all) in a scratch folder and compare
    their evaluation rows with the shipped ones (:func:`evaluation_difference`). `steps` retrains only a prefix
    instead: the first `steps` env steps of stage 0 (:func:`prefix_spec`), whose periodic evaluations are compared
    with the shipped run's up to the prefix's last (a whole Room stage is 500k-2M steps; the learning rate and clip
    range are constant, so a prefix is the run's beginning bit for bit). `labels` default to the current run
    cheapest to retrain, of those shipped from the CPU nearest this machine's (:func:`growlib.shipping.cpu_rank`:
    this kind where there are any, since only they are checked bit for bit; else this model name). One line per
    run (:func:`growlib.shipping.verify_line`; ``STALE`` runs are not retrained)."""
    by_label = {m["label"]: m for m in archive.run_manifests(study, exp=exp)}
    all_runs = {r.label: r for r in runs(study.profile, exp=exp)}

    def upto(run: ReplicationRun) -> int:
        return len(run.spec.stages) if stages is None else min(stages, len(run.spec.stages))

    def retrain_steps(label: str) -> int:
        run = all_runs[label]
        return steps if steps is not None else sum(s.steps for s in run.spec.stages[:upto(run)])

    current = [label for label, m in by_label.items() if not m["stale"]]
    # stable among equals; where every shipped run is stale, the first, which is reported so
    nearest = sorted(current, key=lambda label: (shipping.cpu_rank(by_label[label]["machine"]), retrain_steps(label)))
    chosen = list(labels) if labels else (nearest or list(by_label))[:1]
    lines = []
    with tempfile.TemporaryDirectory(dir=scratch) as tmp:
        for label in chosen:
            m, run = by_label[label], all_runs[label]
            if m["stale"]:
                lines.append(f"STALE {label}: shipped run key {m['run_key']} is not this code's {run.spec.key}")
                continue
            spec, n = (prefix_spec(run.spec, steps), 1) if steps is not None else (run.spec, upto(run))
            before = torch.get_num_threads()
            configure_torch(archive.run_threads(m))  # as the run trained
            try:
                result = train(spec, tmp, upto=n, progress=False, tensorboard=False)
            finally:
                torch.set_num_threads(before)
            upto_step = spec.stages[0].steps if steps is not None else None
            what = f"{n} stage(s)" if upto_step is None else f"the first {upto_step:,} env steps"
            ok = (f"{len(episode_frame(result, n, upto_step))} evaluation rows of {what} bit-identical "
                  "(return as %.17g)")
            shipped = pd.read_csv(Path(m["path"]) / "evaluations.csv", float_precision="round_trip")
            lines.append(shipping.verify_line(label, evaluation_difference(shipped, result, n, upto_step),
                                              shipping.cpu_kind(m["machine"]), ok))
    return lines


# --------------------------------------------------------------------------------------------- the command line


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m growlib.ship ship|import|stale|verify [--scale S] [--exp ant|room]``."""
    ap = argparse.ArgumentParser(prog="python -m growlib.ship", description=__doc__.splitlines()[0])
    ap.add_argument("action", choices=["ship", "import", "stale", "verify"])
    ap.add_argument("--exp", default=None, help="a replication (ant | room): its runs; default: the scale's HPOs")
    ap.add_argument("--scale", default=None, help="default: small for HPOs, full for a replication")
    ap.add_argument("--settings", default="a,b", help="a replication's settings (ship)")
    ap.add_argument("--n", default="3", help="verify HPOs: trials to retrain, or 'all'")
    ap.add_argument("--seed", type=int, default=0, help="verify HPOs: which trials are drawn")
    ap.add_argument("--cheapest", action="store_true", help="verify HPOs: the cheapest trials to retrain, not random")
    ap.add_argument("--stages", type=int, default=1, help="verify runs: stages to retrain (0: all)")
    ap.add_argument("--steps", type=int, default=None,
                    help="verify runs: retrain only the first STEPS env steps of stage 0 and compare their evaluations")
    args = ap.parse_args(argv)
    try:
        study = Study.of(args.scale or ("small" if args.exp is None else "full"))
        if args.exp is not None:
            runs(study.profile, [s for s in args.settings.split(",") if s], args.exp)
    except ValueError as e:  # an unknown scale, replication or setting: one line
        print(f"{ap.prog}: error: {e}", file=sys.stderr)
        return 2
    try:
        return _runs_main(args, study) if args.exp is not None else _hpos_main(args, study)
    except shipping.ManifestError as e:  # a damaged shipped folder: one line, before anything is imported
        print(f"[ship] error: {e}", file=sys.stderr)
        return 2


def _hpos_main(args: Any, study: Study) -> int:
    """:func:`main` on the HPOs of a scale."""
    scale = study.scale
    if args.action == "ship":
        print("\n".join(ship_hpos(study)))
        return 0
    if args.action == "import":
        names = archive.import_all(study)
        print(f"[ship] imported {len(names)} shipped HPO(s) of scale={scale} into {study.db_path}")
        return 0
    lines = archive.stale(study)
    if args.action == "verify":
        lines += verify_hpos(study, None if args.n == "all" else int(args.n), args.seed, args.cheapest)
    print("\n".join(lines) if lines else f"[ship] nothing shipped at scale={scale}" if not archive.shipped(study)
          else f"[ship] every shipped HPO of scale={scale} is current")
    return 0 if shipping.verified([line for line in lines if not line.startswith("STALE")]) else 1


def _runs_main(args: Any, study: Study) -> int:
    """:func:`main` on a replication's runs."""
    scale, exp = study.scale, args.exp
    settings = [s for s in args.settings.split(",") if s]
    name = replication(exp).name
    if args.action == "ship":
        for run in ship_finished(study, settings, exp=exp):
            print(f"[ship] {name} {run.label} -> {archive.shipped_dir(study, exp) / run.label}")
        return 0
    if args.action == "import":
        print(f"{name}'s runs are read from results/ where they are shipped: nothing to import", file=sys.stderr)
        return 2
    if args.action == "stale":
        lines = [f"STALE {m['label']}: shipped run key {m['run_key']}" for m in archive.run_manifests(study, exp=exp)
                 if m["stale"]]
        print("\n".join(lines) if lines else f"[ship] every shipped run of {name} at scale={scale} is current")
        return 0
    lines = verify_runs(study, None, args.stages or None, exp=exp, steps=args.steps)
    print("\n".join(lines) if lines else f"[ship] nothing of {name} shipped at scale={scale}: nothing to verify")
    return 0 if shipping.verified(lines) else 1


if __name__ == "__main__":
    raise SystemExit(main())
