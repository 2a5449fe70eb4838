"""The thesis's headlines, replicated with its own incumbents: training the runs, shipping them, verifying them.

What a replication is, its settings, arms and runs, is :mod:`growlib.replications`'s (pure data); this module
trains the runs that are missing (:func:`run_missing`), exports each finished run (:func:`ship`) to
``results/<replication name>/<scale>/<setting>/<approach>/seed<k>/`` with its evaluation and stage rows, the final
extractor weights and a MANIFEST, says every run's state (:func:`status`), and retrains a shipped run and compares
it bit for bit (:func:`verify`). Every function takes the replication by its key (``exp``, default ``ant``);
``python -m growlib.replicate run|ship|verify|list`` is its command line (:func:`main`).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch

from growlib import checkpoints, paths, shipping
from growlib.cluster import DaskExecutor, SerialExecutor, dask_client_or_none
from growlib.experiments import experiment, get_profile
from growlib.perf import RUN_THREADS, configure_torch
from growlib.plans import timeline
from growlib.replications import REPLICATIONS, ReplicationRun, arm_parts, replication, runs
from growlib.schema import EPISODE_COMPONENTS
from growlib.specs import COMPUTATION_VERSION, RunResult, RunSpec
from growlib.store import Store, open_store
from growlib.train import load_result, record, train

TORCH_THREADS = RUN_THREADS
"""Torch threads of every replication run, trained or verified (:data:`growlib.perf.RUN_THREADS`), written into
each MANIFEST."""


# --------------------------------------------------------------------------------------------- running


def _provenance(runs_root: Path, spec: RunSpec) -> None:
    """Write who trains the run (commit, machine, start time) into its folder: once its first stage is banked it
    is kept across resumes; before that it is rewritten, so an attempt killed before it banked anything does not
    name its commit and start time in the MANIFEST of the attempt that trained the run."""
    path = runs_root / spec.key / "provenance.json"
    if not path.exists() or not checkpoints.read_sidecars(runs_root, spec.key, len(spec.stages)):
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps({"commit": shipping.commit(), "machine": shipping.machine(),
                                    "started": shipping.now()}, indent=1))


def _train_one(spec: RunSpec, runs_root: str) -> RunResult:
    """Train one run where it is scheduled (resumes its finished stages), on :data:`TORCH_THREADS` threads."""
    configure_torch(TORCH_THREADS)
    _provenance(Path(runs_root), spec)
    return train(spec, runs_root, progress=False)


def finished(run: ReplicationRun, runs_root: Path) -> RunResult | None:
    """The run's result if every stage is in its run folder, else None."""
    try:
        return load_result(run.spec, runs_root)
    except FileNotFoundError:
        return None


def missing(scale: str = "full", settings: Iterable[str] | None = None, exp: str = "ant") -> list[ReplicationRun]:
    """Replication `exp`'s runs not finished in the scale's runs folder, in campaign order."""
    return [r for r in runs(scale, settings, exp) if finished(r, paths.runs_dir(scale)) is None]


def run_missing(scale: str = "full", settings: Iterable[str] | None = None, n_workers: int = 1,
                limit: int | None = None, progress: bool = True, labels: Iterable[str] | None = None,
                exp: str = "ant") -> list[ReplicationRun]:
    """Train replication `exp`'s unfinished runs (only those of `labels` if given; at most `limit`, in campaign
    order) on `n_workers` Dask workers (one torch thread each; 1: in this process, one after the other), recording
    and shipping each as soon as it finishes, before the next one starts on its worker. Returns the runs finished by
    this call."""
    runs_root, store = paths.runs_dir(scale), open_store(scale)
    ship_finished(scale, settings, store, exp)
    todo = missing(scale, settings, exp)
    if labels is not None:
        wanted = set(labels)
        unknown = wanted - {r.label for r in runs(scale, settings, exp)}
        if unknown:
            raise ValueError(f"no {replication(exp).name} run {sorted(unknown)}; "
                             f"`python -m growlib.replicate list --exp {exp}` names them")
        todo = [r for r in todo if r.label in wanted]
    todo = todo[:limit]
    if progress:
        print(f"[replicate] {replication(exp).name} scale={scale}: {len(todo)} run(s) to train on {n_workers} "
              f"worker(s)", flush=True)
    done: list[ReplicationRun] = []
    with dask_client_or_none(n_workers > 1, n_workers) as client:
        executor = DaskExecutor(client) if client is not None else SerialExecutor()
        queue, pending = list(todo), {}

        def submit_more() -> None:
            # at most one run per worker in flight: a serial executor trains at submission, so submitting every run
            # at once would train them all before the first is shipped
            while queue and len(pending) < max(1, n_workers):
                run = queue.pop(0)
                pending[executor.submit(_train_one, run.spec, str(runs_root))] = run

        submit_more()
        while pending:
            for fut in executor.wait_first(list(pending)):
                run = pending.pop(fut)
                result = fut.result()
                record(store, run.spec, result)
                ship(run, scale, store)
                done.append(run)
                if progress:
                    print(f"[replicate] done {run.label}: final return {result.stages[-1].final_return:.1f} "
                          f"({len(done)}/{len(todo)})", flush=True)
            submit_more()
    return done


def ship_finished(scale: str = "full", settings: Iterable[str] | None = None, store: Store | None = None,
                  exp: str = "ant") -> list[ReplicationRun]:
    """Record and ship every run of replication `exp` finished in the runs folder but not shipped as it is now
    (e.g. trained by an interrupted call, or on another machine into the same folder); returns them."""
    store = store if store is not None else open_store(scale)
    current = {m["label"] for m in manifests(scale, exp=exp) if not m["stale"]}
    out = []
    for run in runs(scale, settings, exp):
        result = None if run.label in current else finished(run, paths.runs_dir(scale))
        if result is not None:
            record(store, run.spec, result)
            ship(run, scale, store)
            out.append(run)
    return out


# --------------------------------------------------------------------------------------------- shipping


def shipped_dir(scale: str = "full", exp: str = "ant") -> Path:
    """Where replication `exp`'s finished runs are shipped (tracked by git): ``results/<name>/<scale>``."""
    return paths.ROOT / "results" / replication(exp).name / paths.check_scale(scale)


def _final_weights(store: Store, run_key: str) -> dict[str, np.ndarray]:
    """The final stage's extractor weight matrices (no optimizer state, no heads)."""
    last = checkpoints.final_checkpoint(store.runs_root, store.stages(run_key).values())
    if last is None:
        raise ValueError(f"run {run_key} has no checkpoint: its weights cannot be shipped")
    return {f"layer{i}": w for i, w in enumerate(checkpoints.extractor_weights(last))}


def ship(run: ReplicationRun, scale: str = "full", store: Store | None = None) -> Path:
    """Export one finished, recorded run to its replication's :func:`shipped_dir`: ``evaluations.csv``,
    ``stages.csv``, ``weights.npz`` (the final extractor) and the MANIFEST (commit, scale, machine, dates, wall
    time, env steps, sha256 per file), written whole or not at all (:func:`growlib.shipping.write_folder`)."""
    store = store if store is not None else open_store(scale)
    key = run.spec.key
    prov_path = store.runs_root / key / "provenance.json"
    prov = json.loads(prov_path.read_text()) if prov_path.exists() else {"commit": shipping.commit(),
                                                                         "machine": shipping.machine()}

    def fill(tmp: Path) -> dict[str, Any]:
        evals = store.frame("evaluations", [key]).drop(columns=["run_key"])
        evals = evals.sort_values(["stage", "kind", "timestep", "episode"])
        stages = store.frame("stages", [key]).drop(columns=["run_key", "checkpoint"]).sort_values("stage")
        evals.to_csv(tmp / "evaluations.csv", index=False, float_format="%.17g")
        stages.to_csv(tmp / "stages.csv", index=False, float_format="%.17g")
        np.savez_compressed(tmp / "weights.npz", **_final_weights(store, key))
        return {
            "name": replication(run.exp).name, "scale": scale, "setting": run.setting, "approach": run.approach,
            "arm": run.arm, "hyperparameters_of": run.donor or run.approach, "seed": run.seed, "run_key": key,
            "computation_version": COMPUTATION_VERSION,
            "spec": json.loads(run.spec.to_json()), "commit": prov["commit"], "machine": prov["machine"],
            "started": prov.get("started"), "shipped": shipping.now(), "torch_threads": TORCH_THREADS,
            "wall_s": float(stages["wall_s"].sum()), "env_steps": int(stages["step_end"].max()),
            "eval_env_steps": int(evals["length"].sum()),
        }

    return shipping.write_folder(shipped_dir(scale, run.exp) / run.label, fill)


def manifests(scale: str = "full", check: bool = False, exp: str = "ant") -> list[dict[str, Any]]:
    """The MANIFEST of every shipped run of replication `exp` (`check`: its files verified), with ``label`` and a
    ``stale`` flag: its run key is not what this code would run."""
    keys = {r.label: r.spec.key for r in runs(scale, exp=exp)}
    out = []
    for path in sorted(shipped_dir(scale, exp).glob(f"*/*/seed*/{shipping.MANIFEST}")):
        m = shipping.read_manifest(path.parent, check)
        label = f"{m['setting']}/{m.get('arm', m['approach'])}/seed{m['seed']}"
        out.append({**m, "label": label, "stale": keys.get(label) != m["run_key"]})
    return out


def status(scale: str = "full", settings: Iterable[str] | None = None, exp: str = "ant", check: bool = False,
           ) -> pd.DataFrame:
    """One row per run of replication `exp` at `scale`, in campaign order: ``label``, ``run_key``, ``state``
    (``shipped``, ``stale``: shipped with another key, or ``missing``), ``stages`` (its stage count), ``banked`` (the
    stages of a run not shipped that are finished in this machine's runs folder, which a rerun resumes after; 0 for a
    shipped run), and the shipped run's ``commit`` and ``wall_s`` (`check`: every shipped file verified against
    its MANIFEST)."""
    shipped = {m["label"]: m for m in manifests(scale, check, exp)}
    runs_root = paths.runs_dir(scale)
    rows = []
    for r in runs(scale, settings, exp):
        m = shipped.get(r.label)
        state = "missing" if m is None else "stale" if m["stale"] else "shipped"
        banked = 0 if state == "shipped" else len(checkpoints.read_sidecars(runs_root, r.spec.key, len(r.spec.stages)))
        rows.append({"label": r.label, "run_key": r.spec.key, "state": state, "stages": len(r.spec.stages),
                     "banked": banked, "commit": None if m is None else m["commit"],
                     "wall_s": np.nan if m is None else m["wall_s"]})
    return pd.DataFrame(rows, columns=["label", "run_key", "state", "stages", "banked", "commit", "wall_s"])


def nothing_shipped(scale: str = "full", exp: str = "ant") -> str:
    """The line that says replication `exp` has nothing shipped at `scale`, and what training it takes."""
    todo = runs(scale, exp=exp)
    steps = sum(s.steps for r in todo for s in r.spec.stages)
    make = f"make replicate EXP={exp}" + ("" if scale == "full" else f" REPLICATE_SCALE={scale}")
    return (f"{replication(exp).name}: nothing shipped at scale={scale}; `{make}` trains its {len(todo)} runs "
            f"({steps:,} env steps of training" + (", a cluster job here" if scale == "full" else "") + ")")


def shipped_evaluations(scale: str = "full", exp: str = "ant") -> pd.DataFrame:
    """The evaluation rows of every current (not stale), checksum-verified shipped run of replication `exp`, with
    ``setting``, ``approach`` and ``seed`` columns."""
    frames = []
    for m in manifests(scale, check=True, exp=exp):
        if m["stale"]:
            continue
        df = pd.read_csv(Path(m["path"]) / "evaluations.csv", float_precision="round_trip")
        frames.append(df.assign(setting=m["setting"], approach=m.get("arm", m["approach"]), seed=m["seed"]))
    cols = ["setting", "approach", "seed", "stage", "kind", "timestep", "episode", "return", "length", "status",
            "action_size", *EPISODE_COMPONENTS]
    # runs shipped before the reward components were recorded lack their columns: NaN there
    return pd.concat(frames, ignore_index=True).reindex(columns=cols) if frames else pd.DataFrame(columns=cols)


def growth_steps(approach: str, scale: str = "full", exp: str = "ant") -> tuple[int, ...]:
    """The env steps at which `approach` (or an arm of it, :func:`growlib.replications.arm_name`) of replication
    `exp` grows at `scale` (vertical lines in the curves)."""
    name = arm_parts(approach)[0]
    return timeline(experiment(replication(exp).experiment).approach(name), get_profile(scale))["growth"]


# --------------------------------------------------------------------------------------------- verifying


def verify(scale: str = "full", labels: Sequence[str] | None = None, stages: int | None = 1,
           scratch: str | Path | None = None, exp: str = "ant", steps: int | None = None) -> list[str]:
    """Retrain shipped runs of replication `exp` through `stages` stages (None: all) in a scratch folder and compare
    their stage and evaluation rows with the shipped ones, value for value. `steps` retrains only a prefix instead:
    the first `steps` env steps of stage 0 (:func:`prefix_spec`), whose periodic evaluations are compared with the
    shipped run's up to the prefix's last (a whole Room stage is 500k-2M steps; the learning rate and clip range are
    constant, so a prefix is the run's beginning bit for bit). `labels` default to the current run cheapest to
    retrain, of those shipped from this machine's CPU kind where there are any (only they are checked bit for bit).
    Returns one line per run (:func:`growlib.shipping.verify_line`: ``OK``, or ``MISMATCH`` naming the first
    differing value, ``OTHER-CPU`` for a run shipped from another CPU kind; ``STALE`` not retrained)."""
    by_label = {m["label"]: m for m in manifests(scale, exp=exp)}
    all_runs = {r.label: r for r in runs(scale, exp=exp)}

    def upto(run: ReplicationRun) -> int:
        return len(run.spec.stages) if stages is None else min(stages, len(run.spec.stages))

    def retrain_steps(label: str) -> int:
        run = all_runs[label]
        return steps if steps is not None else sum(s.steps for s in run.spec.stages[:upto(run)])

    current = [label for label, m in by_label.items() if not m["stale"]]
    here = [label for label in current if shipping.same_cpu(by_label[label]["machine"]["cpu"])]
    # stable among equals; where every shipped run is stale, the first, which is reported so
    chosen = list(labels) if labels else (sorted(here or current, key=retrain_steps) or list(by_label))[:1]
    lines = []
    with tempfile.TemporaryDirectory(dir=scratch) as tmp:
        for label in chosen:
            m, run = by_label[label], all_runs[label]
            if m["stale"]:
                lines.append(f"STALE {label}: shipped run key {m['run_key']} is not this code's {run.spec.key}")
                continue
            spec, n = (prefix_spec(run.spec, steps), 1) if steps is not None else (run.spec, upto(run))
            before = torch.get_num_threads()
            configure_torch(TORCH_THREADS)
            try:
                result = train(spec, tmp, upto=n, progress=False, tensorboard=False)
            finally:
                torch.set_num_threads(before)
            upto_step = spec.stages[0].steps if steps is not None else None
            what = f"{n} stage(s)" if upto_step is None else f"the first {upto_step:,} env steps"
            ok = (f"{len(_episode_frame(result, n, upto_step))} evaluation rows of {what} bit-identical "
                  "(return as %.17g)")
            lines.append(shipping.verify_line(label, _difference(m, result, n, upto_step), m["machine"]["cpu"], ok))
    return lines


def prefix_spec(spec: RunSpec, steps: int) -> RunSpec:
    """`spec` cut to the first `steps` env steps of its stage 0, rounded up to whole rollouts (``n_steps x n_envs``)
    and at most the stage: its run is the run of `spec` up to there (its final evaluation aside)."""
    rollout = spec.params.n_steps * spec.params.n_envs
    if steps < 1:
        raise ValueError(f"verify steps must be >= 1, got {steps}")
    whole = min(-(-steps // rollout) * rollout, spec.stages[0].steps)
    return dataclasses.replace(spec, stages=(dataclasses.replace(spec.stages[0], steps=whole),))


def _evaluation_rows(df: pd.DataFrame, n: int, upto_step: int | None = None) -> pd.DataFrame:
    """The evaluation rows of `df` of stages 0..n-1, sorted like a shipped ``evaluations.csv``; with `upto_step`, only
    stage 0's periodic evaluations up to that env step (a prefix's)."""
    df = df[df["stage"] < n]
    if upto_step is not None:
        df = df[(df["kind"] == "periodic") & (df["timestep"] <= upto_step)]
    return df.sort_values(["stage", "kind", "timestep", "episode"]).reset_index(drop=True)


def _episode_frame(result: RunResult, n: int, upto_step: int | None = None) -> pd.DataFrame:
    """:func:`_evaluation_rows` of `result`'s episodes."""
    mine = pd.DataFrame([{**dataclasses.asdict(e), "stage": k, "return": e.ret}
                         for k, eps in enumerate(result.episodes) for e in eps])
    return _evaluation_rows(mine, n, upto_step)


def _difference(manifest: dict[str, Any], result: RunResult, n: int, upto_step: int | None = None) -> str | None:
    """The first evaluation value in which `result`, retrained through `n` stages (or a prefix of stage 0 up to env
    step `upto_step`), differs from its shipped run."""
    shipped = pd.read_csv(Path(manifest["path"]) / "evaluations.csv", float_precision="round_trip")
    shipped, mine = _evaluation_rows(shipped, n, upto_step), _episode_frame(result, n, upto_step)
    cols = ["stage", "kind", "timestep", "episode", "return", "length", "status"]
    if len(mine) != len(shipped):
        return f"{len(mine)} evaluation rows retrained vs {len(shipped)} shipped (stages < {n})"
    for col in cols:
        a, b = mine[col].to_numpy(), shipped[col].to_numpy()
        diff = np.flatnonzero(a != b)
        if len(diff):
            i = int(diff[0])
            return f"evaluation row {i} {col} = {a[i]!r} retrained, {b[i]!r} shipped"
    return None


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m growlib.replicate run|ship|verify|list [--exp ant|room]``: train what is missing (shipping each
    run), ship what finished elsewhere, verify a shipped run, or list every run's state."""
    ap = argparse.ArgumentParser(prog="python -m growlib.replicate", description=__doc__.splitlines()[0])
    ap.add_argument("action", choices=["run", "ship", "verify", "list"])
    ap.add_argument("--exp", default="ant", help=f"the replication: {' | '.join(REPLICATIONS)}")
    ap.add_argument("--scale", default="full")
    ap.add_argument("--settings", default="a,b", help="comma-separated settings, in campaign order")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--limit", type=int, default=None, help="train at most this many runs")
    ap.add_argument("--labels", default=None, help="comma-separated runs to train, e.g. a/grown-d8/seed1")
    ap.add_argument("--stages", type=int, default=1, help="verify: stages to retrain (0: all)")
    ap.add_argument("--steps", type=int, default=None,
                    help="verify: retrain only the first STEPS env steps of stage 0 and compare their evaluations")
    args = ap.parse_args(argv)
    settings, exp = [s for s in args.settings.split(",") if s], args.exp
    try:
        runs(args.scale, settings, exp)  # one line for an unknown replication, scale or setting
    except ValueError as e:
        print(f"{ap.prog}: error: {e}", file=sys.stderr)
        return 2
    if args.action == "run":
        labels = [x for x in args.labels.split(",") if x] if args.labels else None
        run_missing(args.scale, settings, args.workers, args.limit, labels=labels, exp=exp)
    elif args.action == "ship":
        for run in ship_finished(args.scale, settings, exp=exp):
            print(f"[replicate] shipped {run.label} -> {shipped_dir(args.scale, exp) / run.label}")
    elif args.action == "list":
        for row in status(args.scale, settings, exp).itertuples():
            banked = f" ({row.banked} of {row.stages} stages banked here; a rerun resumes)" if row.banked else ""
            print(f"{row.label:24} {row.run_key}  " + ("STALE" if row.state == "stale" else row.state) + banked)
    else:
        lines = verify(args.scale, None, args.stages or None, exp=exp, steps=args.steps)
        print("\n".join(lines) if lines else
              f"[replicate] nothing of {replication(exp).name} shipped at scale={args.scale}: nothing to verify")
        return 0 if shipping.verified(lines) else 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
