"""Runs the experiment matrix: the HPO's trial function, one approach's HPO or fixed-configuration run, and the
whole matrix on one Dask cluster, recording every trial and run in the scale's SQLite store.

What runs is :mod:`growlib.experiments`'s (pure data); only this module's driver writes the store (workers
write only their run folders, see :class:`TrialFunction`).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Collection, Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

from tqdm.auto import tqdm

from growlib import paths
from growlib.checks import check_config
from growlib.cluster import dask_client, n_workers_of, worker_client
from growlib.experiments import (
    Approach,
    Experiment,
    ScaleProfile,
    experiment,
    get_profile,
    run_spec,
    rung_schedule,
    static_trials,
    tuned_in,
)
from growlib.hpo import run_hpo
from growlib.ids import config_id
from growlib.params import search_space
from growlib.perf import RUN_THREADS, check_device, configure_torch
from growlib.progress import MEASURED_STEPS_PER_S, MatrixProgress, store_rate
from growlib.specs import RunResult, RunSpec
from growlib.store import Store, TrialRow, open_store
from growlib.train import RunFailed, load_result, record, record_failure, train_or_fail
from growlib.tuning import HPOResult, HPOSettings, TrialRecord, TrialResult


@dataclass(frozen=True)
class TrialFunction:
    """The HPO's target for one approach: trains a configuration's seeds through `budget` stages.

    A multi-fidelity trial at budget b continues each seed's run from its checkpoint of stage
    b-1 (grown once by the run's schedule); a single-fidelity trial trains all stages. PPO
    seeds are 0..seeds-1 for every configuration (SMAC's trial seed is not used), so that
    configurations are compared on the same seeds. Picklable, for Dask workers; it writes
    only its run folders, never the store.
    """

    approach: Approach
    """What to train."""
    profile: ScaleProfile
    """At which scale."""
    runs_root: str
    """Folder of the run folders (shared by driver and workers)."""
    threads: int | None = RUN_THREADS
    """Torch threads of the process running the trial (:data:`growlib.perf.RUN_THREADS`: results do not depend on
    the number of workers; None: leave as is)."""
    device: str = "cpu"
    """``auto`` | ``cpu`` | ``cuda``: where the trial's networks live, resolved on the process running it (a GPU
    worker sees its own GPU as ``cuda``); not part of any run key."""

    def __post_init__(self) -> None:
        check_device(self.device)  # a typo fails on the driver, before any trial is sent out

    def runs(self, config: dict[str, Any], budget: int) -> list[tuple[RunSpec, int]]:
        """(run spec, stages to train) of every seed of a trial."""
        upto = budget if self.approach.multi_fidelity else self.approach.n_stages
        return [(run_spec(self.approach, config, s, self.profile), upto) for s in range(self.profile.seeds)]

    def __call__(self, config: dict[str, Any], budget: int, smac_seed: int) -> TrialResult:
        check_config(config, search_space())  # a configuration outside the search space is refused before anything runs
        runs = self.runs(config, budget)
        client = worker_client()
        if client is None:  # in this process, one seed after the other
            results = [_train_seed(spec, self.runs_root, upto, self.threads, self.device) for spec, upto in runs]
        else:
            # on a Dask worker each seed is a task of its own: a one-configuration rung keeps every worker busy;
            # the trial's own task secedes from its worker slot while it waits (worker_client)
            with client as c:
                futures = [c.submit(_train_seed, spec, self.runs_root, upto, self.threads, self.device, pure=False)
                           for spec, upto in runs]
                results = c.gather(futures)
        # a multi-fidelity trial spends only its own stage; a single-fidelity one all stages
        steps = sum(_trial_steps(r, self.approach.multi_fidelity) for r in results)
        status = "diverged" if any(r.status == "diverged" for r in results) else "ok"
        costs = tuple(r.cost for r in results)
        return TrialResult(sum(costs) / len(costs), costs, steps, status)


def _train_seed(spec: RunSpec, runs_root: str, upto: int, threads: int | None, device: str) -> RunResult:
    """One PPO seed of a trial, where it is scheduled (`threads`: torch threads of that process)."""
    if threads is not None:
        configure_torch(threads)
    return train_or_fail(spec, runs_root, upto=upto, progress=False, device=device)


def _trial_steps(result: RunResult, multi_fidelity: bool) -> int:
    stages = result.stages[-1:] if multi_fidelity else result.stages
    return sum(s.step_end - s.step_start for s in stages)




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


def hpo_settings(approach: Approach, profile: ScaleProfile) -> HPOSettings:
    """SMAC settings of one approach at `profile`.

    A static baseline tells SMAC its real number of trials, so that SMAC's default initial design is
    its own ``max_ratio`` (25%) share of them (full scale: 12 of 50 trials; it was 32 of 50 when
    SMAC was told 10,000). A grown approach refits its surrogate once per bracket, before the
    bracket's first rung is drawn (``retrain_after`` = the first rung's size), so that no
    configuration of a bracket comes from a fit older than the previous bracket's results.
    """
    mf = approach.multi_fidelity
    schedule = rung_schedule(approach, profile) if mf else None
    return HPOSettings(
        facade="multi_fidelity" if mf else approach.facade,
        schedule=schedule,
        min_trials=profile.min_trials,
        env_budget_per_seed=profile.budget_per_seed,
        n_seeds=profile.seeds,
        max_trials=HPOSettings.max_trials if mf else static_trials(approach, profile),
        seed=0,
        retrain_after=schedule[0] if schedule else None,
        static_batch=profile.static_batch,
    )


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
    exp: Experiment, approach: Approach, scale: str, n_workers: int = 1, dask_client: Any | str | None = None,
    progress: bool = True, device: str = "cpu", report: MatrixProgress | None = None,
) -> HPOResult:
    """Tune one approach of `exp` at `scale` (resumes where an interrupted call stopped).

    Trials run in this process, or on Dask when `n_workers` > 1 or a client / scheduler address
    is given (every run on :data:`growlib.perf.RUN_THREADS` torch threads either way, so results do not depend
    on it). Only this process writes the store. `device` (``auto`` | ``cpu`` | ``cuda``) is where each trial's
    networks live, resolved where the trial runs.
    """
    profile = get_profile(scale)
    store = open_store(scale)
    fn = TrialFunction(approach, profile, str(paths.runs_dir(scale)), device=device)
    job = f"{exp.name}/{approach.name}"

    def on_trial(rec: TrialRecord) -> None:
        _record_trial(store, exp, fn, rec)
        if report is not None:
            report.trial(job, rec.result.env_steps, rec.replayed)

    with _failures_recorded(store):
        result = run_hpo(
            fn, search_space(), hpo_settings(approach, profile), paths.smac_dir(scale) / exp.name, approach.name,
            on_trial=on_trial, n_workers=n_workers, dask_client=dask_client, progress=progress,
        )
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


def run_fixed(exp: Experiment, approach: Approach, scale: str, config: dict[str, Any],
              progress: bool = True, device: str = "cpu", report: MatrixProgress | None = None) -> HPOResult:
    """Train one fixed configuration through every stage of `approach` (no HPO); every stage is
    recorded as a trial at its budget, so that it plots beside the tuned approaches."""
    profile = get_profile(scale)
    store = open_store(scale)
    fn = TrialFunction(approach, profile, str(paths.runs_dir(scale)), device=device)
    records = []
    for budget in tqdm(range(1, approach.n_stages + 1), desc=f"{exp.name}/{approach.name}", disable=not progress):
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
                       sum(r.result.env_steps_per_seed for r in records), False, paths.runs_dir(scale))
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
    names: list[str], scale: str, n_workers: int = 1, scheduler: str | None = None, progress: bool = True,
    approaches: Collection[str] | None = None, device: str = "cpu",
) -> dict[tuple[str, str], HPOResult]:
    """Tune every approach of the experiments `names` at `scale` (or only those named in
    `approaches`, e.g. to answer one question at a larger scale first), then train the
    fixed-configuration ablations with the incumbents they name.

    An approach that shares another experiment's HPO (``hpo_of``) is tuned there, once.
    Serial in this process when ``n_workers == 1`` and no `scheduler`; otherwise every approach's
    HPO is driven by its own thread here while all trials share ONE Dask cluster: a LocalCluster
    of `n_workers` single-thread processes, or the cluster at `scheduler` (e.g. dask-jobqueue's
    SLURMCluster, see the README). Each approach's trials are the same either way. `device` (``auto`` |
    ``cpu`` | ``cuda``) is where every trial's networks live, resolved on the worker running it (one worker per
    GPU, see the README's *GPU workers*); it is how runs are executed, not part of their keys.
    """
    check_device(device)
    exps = [experiment(n) for n in names]
    chosen = _selected(exps, approaches)
    jobs = list({(t[0].name, t[1].name): t for t in (tuned_in(e, a) for e in exps for a in chosen[e.name]
                                                      if a.fixed_from is None)}.values())
    fixed = [(e, a) for e in exps for a in chosen[e.name] if a.fixed_from is not None]
    report = _announce(exps, jobs, fixed, scale, n_workers) if progress else None
    if n_workers <= 1 and not scheduler:
        out = {(e.name, a.name): run_approach(e, a, scale, progress=progress, device=device, report=report)
               for e, a in jobs}
    else:
        out = _run_parallel(jobs, scale, n_workers, scheduler, progress, device, report)
    for e in exps:
        for a in chosen[e.name]:
            if a.hpo_of is not None:
                out[(e.name, a.name)] = out[(a.hpo_of, a.name)]
            elif a.fixed_from is not None:
                incumbent = out[(e.name, a.fixed_from)].incumbent
                if incumbent is None:
                    raise RuntimeError(f"{e.name}/{a.fixed_from} has no incumbent to train {a.name} with")
                out[(e.name, a.name)] = run_fixed(e, a, scale, incumbent, progress, device, report)
    return out


def _announce(exps: list[Experiment], jobs: list[tuple[Experiment, Approach]],
              fixed: list[tuple[Experiment, Approach]], scale: str, n_workers: int) -> MatrixProgress:
    """The matrix's progress reporter, after its first line: what will run and how long it should take.
    HPOs that already finished in this store (imported from ``results/<scale>/`` or cached) are replayed, not
    trained: they count neither in the env steps nor in the expected time."""
    from growlib.archive import complete

    profile, store = get_profile(scale), open_store(scale)
    totals = {f"{e.name}/{a.name}": hpo_settings(a, profile).env_budget_total for e, a in jobs}
    totals |= {f"{e.name}/{a.name}": profile.boundaries(a.stage_steps)[-1] * profile.seeds for e, a in fixed}
    finished = [f"{e.name}/{a.name}" for e, a in [*jobs, *fixed] if complete(scale, e.name, a.name, store)]
    report = MatrixProgress(scale, {k: v for k, v in totals.items() if k not in finished}, n_workers)
    stages = store.frame("stages")
    measured = store_rate(list(zip(stages["step_end"] - stages["step_start"], stages["wall_s"], strict=True)),
                          n_workers) if len(stages) else None
    rate, source = (measured, "this store's finished stages") if measured else (
        MEASURED_STEPS_PER_S[scale], "measured here on 2026-12-16, 2 workers")
    covered = f"{len(finished)} of them finished already (shipped or cached): replayed, not trained" if finished \
        else "nothing finished yet"
    what = f"{len(exps)} experiment(s), {len(jobs)} HPO(s) + {len(fixed)} fixed-configuration run(s)"
    report.announce(what, rate, source, covered)
    return report


def _run_parallel(jobs: list[tuple[Experiment, Approach]], scale: str, n_workers: int, scheduler: str | None,
                  progress: bool, device: str = "cpu", report: MatrixProgress | None = None,
                  ) -> dict[tuple[str, str], HPOResult]:
    """Every job's HPO driven by its own thread here, all trials on ONE Dask cluster."""
    with dask_client(n_workers, scheduler) as client, ThreadPoolExecutor(max_workers=len(jobs)) as pool:
        workers = n_workers_of(client, n_workers)
        futures = {(e.name, a.name): pool.submit(run_approach, e, a, scale, workers, client, progress, device, report)
                   for e, a in jobs}
        return {k: f.result() for k, f in futures.items()}
