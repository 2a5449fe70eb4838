"""Runs the experiment matrix: one approach's HPO or fixed-configuration run, and the
whole matrix on one Dask cluster, recording every trial and run in the scale's SQLite store.

What runs is :mod:`growlib.experiments`'s (pure data) at :mod:`growlib.plans`'s scale; the trial function is
:class:`growlib.trials.TrialFunction`; an HPO that finished is read back by :mod:`growlib.hpo_store`. Only this
module's driver writes the store (workers write only their run folders).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Collection, Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from typing import Any

from tqdm.auto import tqdm

from growlib.cluster import dask_client, n_workers_of
from growlib.experiments import Approach, Experiment, experiment, tuned_in
from growlib.hpo import run_hpo
from growlib.hpo_store import finished_hpo, stop_unpromoted
from growlib.ids import config_id
from growlib.locks import hpo_lock, lock_path
from growlib.params import search_space
from growlib.perf import check_device
from growlib.plans import hpo_settings
from growlib.progress import MEASURED_SOURCE, MEASURED_STEPS_PER_S, MatrixProgress, store_rate
from growlib.store import Store, TrialRow
from growlib.study import Study
from growlib.train import RunFailed, load_result, record, record_failure
from growlib.trials import TrialFunction
from growlib.tuning import HPOResult, TrialRecord, TrialResult


def _record_trial(store: Store, exp: Experiment, fn: TrialFunction, rec: TrialRecord) -> None:
    """Driver side: record a finished trial and its runs (read back from their run folders). A replayed trial the
    store already holds (recorded before, or imported from the shipped results, whose run folders are not here)
    is left as it is."""
    known = store.trial(exp.name, fn.approach.name, rec.index) if rec.replayed else None
    if known is not None and (known["config_id"], known["budget"]) == (rec.config_id, rec.budget):
        return
    keys = []
    for spec, upto in fn.runs(rec.config, rec.budget):
        record(store, spec, load_result(spec, fn.runs_root, upto))
        keys.append(spec.key)
    r = rec.result
    # a crashed trial's cost (NaN) is stored as the crash cost SMAC was told; its status says crashed
    cost = r.cost if math.isfinite(r.cost) else hpo_settings(fn.approach, fn.profile).crash_cost
    store.write_trial(TrialRow(
        exp.name, fn.approach.name, rec.index, rec.config_id, json.dumps(rec.config, sort_keys=True), rec.budget,
        rec.bracket, rec.seed, rec.origin, rec.surrogate_budget, cost, json.dumps(r.seed_costs), r.env_steps,
        rec.wall_time, r.status, json.dumps(keys),
    ))


@contextmanager
def _failures_recorded(store: Store) -> Iterator[None]:
    """A run that fails inside is recorded as ``failed`` with its error (by this, the driver), then re-raised:
    the HPO stops, and a rerun resumes it."""
    try:
        yield
    except RunFailed as e:
        record_failure(store, e.spec, e.error)
        raise


def run_approach(
    exp: Experiment, approach: Approach, study: Study, n_workers: int = 1, dask_client: Any | str | None = None,
    progress: bool = True, device: str = "cpu", report: MatrixProgress | None = None,
    lock_timeout_s: float | None = None,
) -> HPOResult:
    """Tune one approach of `exp` in `study` (resumes where an interrupted call stopped; an HPO that finished in
    the store, trained here or imported from the shipped results, is read back from it: nothing is asked of SMAC,
    nothing trains).

    Trials run in this process, or on Dask when `n_workers` > 1 or a client / scheduler address
    is given (every run on :data:`growlib.perf.RUN_THREADS` torch threads either way, so results do not depend
    on it). Only this process writes the store. `device` (``auto`` | ``cpu`` | ``cuda``) is where each trial's
    networks live, resolved where the trial runs. One process at a time runs an HPO of a store: another one waits
    for it (at most `lock_timeout_s` seconds, None: as long as it takes), then finds it finished. When the HPO
    ends, the runs that successive halving did not promote are marked ``stopped`` (as each bracket ends, those of
    the brackets before it).
    """
    profile, store = study.profile, study.store
    fn = TrialFunction(approach, profile, str(study.runs_dir), device=device)
    job = f"{exp.name}/{approach.name}"
    settings = hpo_settings(approach, profile)
    out_dir = study.smac_dir / exp.name
    bracket = [0]  # the bracket of the last trial recorded

    def on_trial(rec: TrialRecord) -> None:
        _record_trial(store, exp, fn, rec)
        if settings.multi_fidelity and rec.bracket > bracket[0]:
            bracket[0] = rec.bracket
            stop_unpromoted(store, exp.name, approach.name, before_bracket=rec.bracket)
        if report is not None:
            report.trial(job, rec.result.env_steps, rec.replayed)

    with hpo_lock(lock_path(out_dir, approach.name, settings.seed), f"HPO {job} (scale={study.scale})", lock_timeout_s):
        result = finished_hpo(store, exp.name, approach, profile, out_dir / approach.name / str(settings.seed))
        if result is not None:
            for rec in result.records:
                if report is not None:
                    report.trial(job, rec.result.env_steps, True)
        else:
            with _failures_recorded(store):
                result = run_hpo(
                    fn, search_space(), settings, out_dir, approach.name,
                    on_trial=on_trial, n_workers=n_workers, dask_client=dask_client, progress=progress,
                    lock_timeout_s=lock_timeout_s,
                )
        stop_unpromoted(store, exp.name, approach.name)
    if report is not None:
        report.finished(job, len(result.records), result.incumbent_cost, result.env_steps_per_seed)
    return result


def _recorded_fixed(store: Store, exp: Experiment, approach: Approach, config: dict[str, Any],
                   budget: int) -> TrialRecord | None:
    """The stage `budget` of a fixed-configuration run as the store holds it (trained before, or imported from the
    shipped results), replayed; None when it is not there."""
    row = store.trial(exp.name, approach.name, budget - 1)
    if row is None or (row["config_id"], row["budget"]) != (config_id(config), budget):
        return None
    res = TrialResult(row["cost"], tuple(json.loads(row["seed_costs"])), row["env_steps"], row["status"])
    return TrialRecord(budget - 1, config, row["config_id"], budget, 0, res, 0.0, float(row["wall_s"]), 0,
                       row["origin"], None, replayed=True)


def run_fixed(exp: Experiment, approach: Approach, study: Study, config: dict[str, Any],
              progress: bool = True, device: str = "cpu", report: MatrixProgress | None = None) -> HPOResult:
    """Train one fixed configuration through every stage of `approach` (no HPO); every stage is
    recorded as a trial at its budget, so that it plots beside the tuned approaches."""
    store = study.store
    fn = TrialFunction(approach, study.profile, str(study.runs_dir), device=device)
    records = []
    budgets = range(1, approach.n_stages + 1)
    for budget in tqdm(budgets, desc=f"{exp.name}/{approach.name}", disable=None if progress else True):
        rec = _recorded_fixed(store, exp, approach, config, budget)
        if rec is None:
            t0 = time.time()
            with _failures_recorded(store):
                res = fn(config, budget, 0)
            rec = TrialRecord(budget - 1, config, config_id(config), budget, 0, res, t0, time.time(), 0,
                              f"fixed: incumbent of {approach.fixed_from}", None)
        _record_trial(store, exp, fn, rec)
        records.append(rec)
        if report is not None:
            report.trial(f"{exp.name}/{approach.name}", rec.result.env_steps, rec.replayed)
    result = HPOResult(tuple(records), config, records[-1].result.cost,
                       sum(r.result.env_steps_per_seed for r in records), False, study.runs_dir)
    if report is not None:
        report.finished(f"{exp.name}/{approach.name}", len(records), result.incumbent_cost,
                        result.env_steps_per_seed)
    return result


def _selected(exps: list[Experiment], approaches: Collection[str] | None) -> dict[str, list[Approach]]:
    """Per experiment, its approaches named in `approaches` (all when None), plus the static
    baselines whose incumbents the selected fixed-configuration ablations train with."""
    if approaches is None:
        return {e.name: list(e.approaches) for e in exps}
    known = {a.name for e in exps for a in e.approaches}
    unknown = sorted(set(approaches) - known)
    if unknown:
        raise ValueError(f"no experiment of {[e.name for e in exps]} has the approaches {unknown}")
    out = {}
    for e in exps:
        named = [a for a in e.approaches if a.name in approaches]
        wanted = {a.name for a in named} | {a.fixed_from for a in named if a.fixed_from}
        out[e.name] = [a for a in e.approaches if a.name in wanted]
    return out


def run_matrix(
    names: list[str], study: Study, n_workers: int = 1, scheduler: str | None = None, progress: bool = True,
    approaches: Collection[str] | None = None, device: str = "cpu",
) -> dict[tuple[str, str], HPOResult]:
    """Tune every approach of the experiments `names` in `study` (or only those named in
    `approaches`, e.g. to answer one question at a larger scale first), then train the
    fixed-configuration ablations with the incumbents they name.

    An approach that shares another experiment's HPO (``hpo_of``) is tuned there, once.
    Serial in this process when ``n_workers == 1`` and no `scheduler`; otherwise every approach's
    HPO is driven by its own thread here while all trials share ONE Dask cluster: a LocalCluster
    of `n_workers` single-thread processes, or the cluster at `scheduler` (e.g. dask-jobqueue's
    SLURMCluster, see docs/scaling-out.md). Each approach's trials are the same either way. `device` (``auto`` |
    ``cpu`` | ``cuda``) is where every trial's networks live, resolved on the worker running it (one worker per
    GPU, see docs/scaling-out.md, *GPU workers*); it is how runs are executed, not part of their keys.
    """
    check_device(device)
    exps = [experiment(n) for n in names]
    chosen = _selected(exps, approaches)
    jobs = list({(t[0].name, t[1].name): t for t in (tuned_in(e, a) for e in exps for a in chosen[e.name]
                                                      if a.fixed_from is None)}.values())
    fixed = [(e, a) for e in exps for a in chosen[e.name] if a.fixed_from is not None]
    report = _announce(exps, jobs, fixed, study, n_workers) if progress else None
    # an HPO that finished in the store is read back from it in this process: no Dask cluster starts for it
    done = [(e, a) for e, a in jobs if finished_hpo(study.store, e.name, a, study.profile) is not None]
    serial = jobs if n_workers <= 1 and not scheduler else done
    out = {(e.name, a.name): run_approach(e, a, study, progress=progress, device=device, report=report)
           for e, a in serial}
    rest = [j for j in jobs if j not in serial]
    if rest:
        out |= _run_parallel(rest, study, n_workers, scheduler, progress, device, report)
    out = {(e.name, a.name): out[(e.name, a.name)] for e, a in jobs}  # in the matrix's order
    for e in exps:
        for a in chosen[e.name]:
            if a.hpo_of is not None:
                out[(e.name, a.name)] = out[(a.hpo_of, a.name)]
            elif a.fixed_from is not None:
                incumbent = out[(e.name, a.fixed_from)].incumbent
                if incumbent is None:
                    raise RuntimeError(f"{e.name}/{a.fixed_from} has no incumbent to train {a.name} with")
                out[(e.name, a.name)] = run_fixed(e, a, study, incumbent, progress, device, report)
    return out


def _announce(exps: list[Experiment], jobs: list[tuple[Experiment, Approach]],
              fixed: list[tuple[Experiment, Approach]], study: Study, n_workers: int) -> MatrixProgress:
    """The matrix's progress reporter, after its first line: what will run and how long it should take.
    HPOs that already finished in this store (imported from ``results/<scale>/`` or cached) are replayed, not
    trained: they count neither in the env steps nor in the expected time."""
    profile, store = study.profile, study.store
    totals = {f"{e.name}/{a.name}": hpo_settings(a, profile).env_budget_total for e, a in jobs}
    totals |= {f"{e.name}/{a.name}": profile.boundaries(a.stage_steps)[-1] * profile.seeds for e, a in fixed}
    finished = [f"{e.name}/{a.name}" for e, a in [*jobs, *fixed] if finished_hpo(store, e.name, a, profile) is not None]
    report = MatrixProgress(study.scale, {k: v for k, v in totals.items() if k not in finished}, n_workers)
    stages = store.frame("stages")
    measured = store_rate(list(zip(stages["step_end"] - stages["step_start"], stages["wall_s"], strict=True)),
                          n_workers) if len(stages) else None
    rate, source = (measured, "this store's finished stages") if measured else (
        MEASURED_STEPS_PER_S[study.scale], MEASURED_SOURCE)
    covered = f"{len(finished)} of them finished already (shipped or cached): replayed, not trained" if finished \
        else "nothing finished yet"
    what = f"{len(exps)} experiment(s), {len(jobs)} HPO(s) + {len(fixed)} fixed-configuration run(s)"
    report.announce(what, rate, source, covered)
    return report


def _run_parallel(jobs: list[tuple[Experiment, Approach]], study: Study, n_workers: int, scheduler: str | None,
                  progress: bool, device: str = "cpu", report: MatrixProgress | None = None,
                  ) -> dict[tuple[str, str], HPOResult]:
    """Every job's HPO driven by its own thread here, all trials on ONE Dask cluster."""
    with dask_client(n_workers, scheduler) as client, ThreadPoolExecutor(max_workers=len(jobs)) as pool:
        workers = n_workers_of(client, n_workers)
        futures = {(e.name, a.name): pool.submit(run_approach, e, a, study, workers, client, progress, device, report)
                   for e, a in jobs}
        return {k: f.result() for k, f in futures.items()}
