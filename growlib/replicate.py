"""The thesis's headlines, replicated with its own incumbents: training the runs.

What a replication is, its settings, arms and runs, is :mod:`growlib.replications`'s (pure data); this module
trains the runs that are missing (:func:`run_missing`) and ships each the moment it finishes
(:func:`growlib.ship.ship_run`, and a MiniHack run's probe while its final checkpoint is on this machine:
:func:`growlib.probes.ship_probe`; :mod:`growlib.archive` reads them back and says every run's state,
:func:`growlib.ship.verify_runs` retrains one and compares it bit for bit). Every function takes the replication
by its key (``exp``, default ``ant``); ``python -m growlib.replicate run|list`` is its command line (:func:`main`).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Iterable, Sequence
from pathlib import Path

import pandas as pd

from growlib import archive, checkpoints, probes, prose, replicate_analysis, shipping, snapshots
from growlib.archive import run_status, run_threads
from growlib.cluster import DaskExecutor, SerialExecutor, dask_client_or_none
from growlib.paths import report_dir
from growlib.perf import RUN_THREADS, configure_torch
from growlib.replications import REPLICATIONS, ReplicationRun, replication, runs
from growlib.ship import finished_run, ship_finished, ship_run
from growlib.specs import RunResult, RunSpec
from growlib.study import Study
from growlib.train import record, train

# --------------------------------------------------------------------------------------------- running


def _provenance(runs_root: Path, spec: RunSpec, threads: int) -> int:
    """Write who trains the run (commit, machine, start time, torch threads) into its folder and return the threads
    it trains on. Once its first stage or snapshot is banked the record is kept across resumes, and so are its
    threads (a resumed stage computes as the stage began, whatever `threads` the rerun asks for); before that it is
    rewritten, so an attempt killed before it banked anything does not name its commit, start time and threads in
    the MANIFEST of the attempt that trained the run."""
    path = runs_root / spec.key / "provenance.json"
    n = len(spec.stages)
    if path.exists() and (checkpoints.read_sidecars(runs_root, spec.key, n)
                          or checkpoints.snapshot_of(runs_root, spec.key, n)):
        return run_threads(json.loads(path.read_text()))
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"commit": shipping.commit(), "machine": shipping.machine(),
                                "started": shipping.now(), "torch_threads": threads}, indent=1))
    return threads


def _train_one(spec: RunSpec, runs_root: str, threads: int = RUN_THREADS) -> RunResult:
    """Train one run where it is scheduled (resumes its finished stages) on `threads` torch threads, or on those it
    began with if it resumes (:func:`_provenance`; its MANIFEST says which)."""
    configure_torch(_provenance(Path(runs_root), spec, threads))
    return train(spec, runs_root, progress=False)


def _probe(run: ReplicationRun, study: Study) -> None:
    """Ship the probe of a just shipped MiniHack run (:mod:`growlib.probes`): only now is its final checkpoint
    surely on this machine."""
    if probes.applies(run):
        probes.ship_probe(run, study)


def missing(study: Study, settings: Iterable[str] | None = None, exp: str = "ant") -> list[ReplicationRun]:
    """Replication `exp`'s runs still to train at `study`'s scale: neither shipped with their current run key (a fresh
    machine's empty runs folder does not make a shipped run missing) nor finished in the runs folder of `study`. In the
    order a rerun trains them: those it resumes first, the furthest along first (``steps_done`` of
    :func:`growlib.archive.run_status`), then the rest in campaign order; an interrupted campaign finishes what it
    began before it starts more, so a session stop on a machine that is replaced loses as little as it can."""
    status = run_status(study, settings, exp).set_index("label")
    todo = [r for r in runs(study.profile, settings, exp)
            if status.at[r.label, "state"] != "shipped" and finished_run(r, study.runs_dir) is None]
    return sorted(todo, key=lambda r: -status.at[r.label, "steps_done"])  # stable: campaign order among equals


def run_missing(study: Study, settings: Iterable[str] | None = None, n_workers: int = 1,
                limit: int | None = None, progress: bool = True, labels: Iterable[str] | None = None,
                exp: str = "ant", threads: int = RUN_THREADS) -> list[ReplicationRun]:
    """Train replication `exp`'s unfinished runs (only those of `labels` if given; at most `limit`; those a rerun
    resumes first, the furthest along first, then in campaign order: :func:`missing`) on `n_workers` Dask
    workers (1: in this process, one after the other), each run on `threads` torch threads (a run that resumes keeps
    those it began with), recording and shipping each as soon as it finishes, before the next one starts on its
    worker. Returns the runs finished by this call.

    Two 1-thread runs side by side train more env steps per second than one 2-thread run: at full width a 2-thread
    Room run is 1.38x as fast as a 1-thread one for static-d4, 1.15x for grown-d4 at depth 4 (batch 32) and 1.05x for
    static-d1 (2026-12-24, AMD EPYC). Two threads are for finishing one run within a window shorter than its
    one-thread time (a static-d4 run within a 3-hour session on a fresh machine)."""
    runs_root, store = study.runs_dir, study.store
    for run in ship_finished(study, settings, exp):
        _probe(run, study)
    todo = missing(study, settings, exp)
    if labels is not None:
        wanted = set(labels)
        unknown = wanted - {r.label for r in runs(study.profile, settings, exp)}
        if unknown:
            raise ValueError(f"no {replication(exp).name} run {sorted(unknown)}; "
                             f"`python -m growlib.replicate list --exp {exp}` names them")
        todo = [r for r in todo if r.label in wanted]
    todo = todo[:limit]
    if progress:
        print(f"[replicate] {replication(exp).name} scale={study.scale}: {len(todo)} run(s) to train on {n_workers} "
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
                pending[executor.submit(_train_one, run.spec, str(runs_root), threads)] = run

        submit_more()
        while pending:
            for fut in executor.wait_first(list(pending)):
                run = pending.pop(fut)
                result = fut.result()
                record(store, run.spec, result)
                ship_run(run, study)
                _probe(run, study)
                done.append(run)
                if progress:
                    print(f"[replicate] done {run.label}: final return {result.stages[-1].final_return:.1f} "
                          f"({len(done)}/{len(todo)})", flush=True)
            submit_more()
    return done


def snapshot_now(runs_root: Path, expect: int, wait_s: float, poll_s: float = 5.0) -> list[Path]:
    """Ask every stage training under `runs_root` for a snapshot at its next rollout start (touch
    :func:`growlib.checkpoints.snapshot_request_path`) and wait until `expect` runs have answered, or `wait_s`
    seconds; returns each answering run's newest snapshot, or banked stage record, newer than the request (a stage
    that banks in the meantime answers with its record: its successor began after the request and ignores it). Before
    a planned stop: what a stop then loses is the rollout in progress, not up to :data:`growlib.snapshots.EVERY_S`."""
    request = checkpoints.snapshot_request_path(runs_root)
    request.parent.mkdir(parents=True, exist_ok=True)
    request.touch()
    asked, deadline = request.stat().st_mtime, time.monotonic() + wait_s
    while True:
        newer = sorted((t, p) for p in Path(runs_root).glob("*/stage_*") if p.name.endswith((".snapshot.pt", ".json"))
                       and (t := _mtime(p)) is not None and t >= asked)
        answered = {p.parent: p for _, p in newer}  # each run's newest
        if len(answered) >= expect or time.monotonic() >= deadline:
            return sorted(answered.values())
        time.sleep(poll_s)


def _mtime(path: Path) -> float | None:
    """`path`'s modification time; None if it is gone (a stage that banks removes its snapshot)."""
    try:
        return path.stat().st_mtime
    except FileNotFoundError:
        return None


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m growlib.replicate run|list|runs|contrasts|snapshot [--exp ant|room]``: train what is missing
    (shipping each run), list every run's state (shipping and verifying by hand: ``python -m growlib.ship ship|verify
    --exp ant|room``), snapshot every run in training now (:func:`snapshot_now`: before a planned stop), print what
    each shipped run did as the README's Markdown table (:func:`growlib.replicate_analysis.run_line`), or print each
    contrast of the committed report's tables that has runs on both sides, and the return across each growth, as the
    pages' Markdown bullets (:func:`growlib.replicate_analysis.contrast_text`,
    :func:`~growlib.replicate_analysis.growth_text`)."""
    ap = argparse.ArgumentParser(prog="python -m growlib.replicate", description=__doc__.splitlines()[0])
    ap.add_argument("action", choices=["run", "list", "runs", "contrasts", "snapshot"])
    ap.add_argument("--exp", default="ant", help=f"the replication: {' | '.join(REPLICATIONS)}")
    ap.add_argument("--scale", default="full")
    ap.add_argument("--settings", default="a,b", help="comma-separated settings, in campaign order")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--threads", type=int, default=RUN_THREADS,
                    help=f"torch threads per run (default {RUN_THREADS}; a resumed run keeps its own)")
    ap.add_argument("--limit", type=int, default=None, help="train at most this many runs")
    ap.add_argument("--labels", default=None, help="comma-separated runs to train, e.g. a/grown-d8/seed1")
    ap.add_argument("--wait", type=float, default=300.0,
                    help="snapshot: seconds to wait for --workers snapshots (default 300: a few rollouts)")
    args = ap.parse_args(argv)
    settings, exp = [s for s in args.settings.split(",") if s], args.exp
    try:
        study = Study.of(args.scale)
        runs(study.profile, settings, exp)  # one line for an unknown replication, scale or setting
        if args.threads < 1 or args.workers < 1:
            raise ValueError(f"--workers and --threads must be >= 1, got {args.workers} and {args.threads}")
        if args.workers * args.threads > (cores := os.cpu_count() or 1):
            raise ValueError(f"--workers {args.workers} x --threads {args.threads} needs {args.workers * args.threads}"
                             f" cores; this machine has {cores}")
    except ValueError as e:
        print(f"{ap.prog}: error: {e}", file=sys.stderr)
        return 2
    if args.action == "run":
        labels = [x for x in args.labels.split(",") if x] if args.labels else None
        run_missing(study, settings, args.workers, args.limit, labels=labels, exp=exp, threads=args.threads)
    elif args.action == "snapshot":
        written = snapshot_now(study.runs_dir, args.workers, args.wait)
        for path in written:
            snap = path.name.endswith(".snapshot.pt")
            got = snapshots.progress_of(path) if snap else None
            print(f"[replicate] {'snapshot' if snap else 'banked'} {path.parent.name} {path.name.split('.')[0]}"
                  + ("" if got is None else f" at step {got.step:,}"), flush=True)
        if len(written) < args.workers:
            print(f"{ap.prog}: error: {len(written)} of {args.workers} runs in training answered (a snapshot or a "
                  f"banked stage) within {args.wait:g} s", file=sys.stderr)
            return 1
    elif args.action == "contrasts":
        try:
            lines = replicate_analysis.contrast_lines(exp, report_dir() / "tables", settings)
        except FileNotFoundError as e:
            print(f"{ap.prog}: error: {e}", file=sys.stderr)
            return 2
        print("\n".join(f"- {line}" for line in lines))
    elif args.action == "runs":
        each = replicate_analysis.run_table(archive.shipped_evaluations(study, exp),
                                            archive.run_manifests(study, exp=exp), exp)
        print("\n".join([replicate_analysis.RUN_LINE_HEADER, *map(replicate_analysis.run_line,
                                                                  each[each["setting"].isin(settings)].itertuples())]))
    else:
        status = run_status(study, settings, exp)
        width = max(map(len, status["label"]), default=0)
        for row in status.itertuples():
            banked = [f"{row.banked} of {row.stages} stages banked here"] if row.banked else []
            if not pd.isna(row.snapshot_stage):  # (pandas' str column holds NaN, which is truthy, for none)
                ends = "" if row.snapshot_stage_end == row.steps else f" (the stage ends at {row.snapshot_stage_end:,})"
                step = "" if pd.isna(row.snapshot_step) else f" at step {row.snapshot_step:,} of {row.steps:,}{ends}"
                pace = "" if pd.isna(row.snapshot_stage_left_s) else (
                    f", {row.snapshot_rate:,.0f} env steps/s so far: ~{prose.duration(row.snapshot_stage_left_s)} to"
                    f" the stage's end at that rate")
                banked += [f"stage {row.snapshot_stage} snapshotted{step} on {row.snapshot_at}{pace}"]
            banked = f" ({', '.join(banked)}; a rerun resumes)" if banked else ""
            print(f"{row.label:{width}}  {row.run_key}  " + ("STALE" if row.state == "stale" else row.state) + banked)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
