"""Size-as-fidelity HPO on stock SMAC 2.4.1: one successive-halving bracket over growth steps, repeated.

The fidelity of a grown approach is its growth step: budget ``b`` (an integer rung index ``1..m``, linear)
means "this configuration's agent trained through growth step ``b``". A configuration is evaluated at ``b``
only if it was evaluated at ``b - 1`` in the same bracket and promoted (thesis, Algorithm 1), so the trial
function may continue the configuration's own checkpoint, grown once, instead of retraining.

Sampling (thesis, Algorithm 2): random (SMAC's initial design, the first bracket, then SMAC's random samples)
until the configurations with results on the lowest budget EXCEED ``min_trials``, then SMAC's random-forest BO
with the surrogate fit on the highest budget that has at least ``min_trials`` results (stock SMAC's
``ConfigSelector._collect_data`` walks the budgets from the highest down), refit once per bracket, before its
first rung is drawn (:class:`ThesisConfigSelector`). The incumbent is the best configuration on the highest
budget ``m``, never across budgets.

Static baselines (the final-size network) are tuned by single-fidelity SMAC (``BlackBoxFacade``, the thesis's;
``HyperparameterOptimizationFacade``, the original code's) on the same search space; their trial function is
called with budget 1 always.

Everything stops when the experiment's budget of env interactions is spent, checked after each trial, also
in the middle of a bracket: after the trial that brings the spend nearest the budget, i.e. when less than
half of that trial's size is left. (Stopping only once the budget is crossed overshoots by up to one
trial; a static trial is 4-8 growth steps long, so at scale=small, budget 128,000 and static trials of
31,744, the static baselines got 5 trials, 124% of the budget, against 102% for the grown ones.) Finished
trials go to a JSON-lines journal (:mod:`growlib.journal`) beside SMAC's files; rerunning the same HPO replays the
journal into a fresh, identically seeded SMAC (which asks the same trials again) and continues: nothing is lost,
nothing runs twice, and SMAC never sees an old folder (so it cannot ``input()``). A journal written on another
CPU kind, where SMAC's model-based proposals differ in floating point, is replayed as recorded: SMAC is told the
recorded trials in place of its own proposals, and the HPO goes on from them (one line says so). A trial the
journal does not hold is computed only once everything replayed before it has been told, so a rerun of a
finished HPO computes nothing. One process at a time runs an HPO (a lock file beside its run folder, see
:func:`growlib.locks.hpo_lock`); another waits for it, and a killed holder's lock is free at once.

The search space is the caller's (:func:`growlib.params.search_space` for the study), as SMAC's ``Scenario``
takes its configuration space; settings, records and the incumbent rule are :mod:`growlib.tuning`'s, the SMAC
extensions :mod:`growlib.smac_ext`'s, the Dask executors :mod:`growlib.cluster`'s.
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import smac
from ConfigSpace import Configuration, ConfigurationSpace
from smac.main.config_selector import ConfigSelector
from smac.runhistory import StatusType, TrialInfo, TrialValue

from growlib.cluster import DaskExecutor, SerialExecutor, dask_client_or_none
from growlib.ids import config_id, plain_config
from growlib.journal import JOURNAL_NAME, Journal, check_replay, journal_entry
from growlib.locks import hpo_lock, lock_path
from growlib.smac_ext import make_smac
from growlib.tuning import HPOResult, HPOSettings, TrialFn, TrialRecord, TrialResult, incumbent_index

_SMAC_STATUS = {"ok": StatusType.SUCCESS, "diverged": StatusType.SUCCESS, "crashed": StatusType.CRASHED}
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


def timed_call(trial_fn: TrialFn, config: dict[str, Any], budget: int, seed: int) -> tuple[TrialResult, float, float]:
    """Run one trial where it is scheduled, timing it there (SMAC and DeepCAVE need real start/end times)."""
    start = time.time()
    result = trial_fn(config, budget, seed)
    end = time.time()
    if not isinstance(result, TrialResult):
        raise TypeError(f"the trial function must return a TrialResult, got {type(result).__name__}")
    return result, start, end


# --------------------------------------------------------------------------------------------- the loop


@dataclass(frozen=True)
class _Outcome:
    """A finished trial's result, where and when it ran."""

    result: TrialResult
    start: float
    end: float
    replayed: bool
    """Read back from the journal (not run again)."""


@dataclass
class _Pending:
    """A trial asked from SMAC and not yet told."""

    index: int
    info: TrialInfo
    config: dict[str, Any]
    cid: str
    budget: int
    bracket: int
    origin: str
    surrogate_budget: int | None
    future: Any = None
    outcome: _Outcome | None = None


def run_hpo(
    trial_fn: TrialFn,
    space: ConfigurationSpace,
    settings: HPOSettings,
    out_dir: str | Path,
    approach: str,
    *,
    on_trial: Callable[[TrialRecord], None] | None = None,
    n_workers: int = 1,
    dask_client: Any | str | None = None,
    progress: bool = True,
    logging_level: int | bool = False,
    lock_timeout_s: float | None = None,
) -> HPOResult:
    """Tune one approach over the configuration space `space`; resumes from ``<out_dir>/<approach>/<seed>/`` if
    a run with equal settings (and space) is there.

    ``on_trial`` is called in this (the driver) process, in trial order, once per finished trial of this call,
    replayed ones included (``record.replayed``): make it idempotent, e.g. an upsert keyed by config_id+budget.
    ``n_workers`` > 1 or a ``dask_client`` (a ``distributed.Client`` or a scheduler address) runs up to
    ``n_workers`` trials at once on Dask (a LocalCluster of 1-thread processes if no client is given); the trials
    and their results do not depend on it. ``logging_level`` goes to SMAC (False: leave logging alone). While
    another process runs the same HPO this one waits for it, at most `lock_timeout_s` seconds (None: as long as it
    takes; see :func:`hpo_lock`).
    """
    if not callable(trial_fn):
        raise ValueError("trial_fn must be callable: (config dict, budget, seed) -> TrialResult")
    if not isinstance(approach, str) or not _NAME_RE.match(approach):
        raise ValueError(f"approach must be a folder name of letters, digits, '_', '.', '-', got {approach!r}")
    if int(n_workers) < 1:
        raise ValueError(f"n_workers must be >= 1, got {n_workers}")
    out_dir = Path(out_dir)
    run_dir = out_dir / approach / str(settings.seed)
    with hpo_lock(lock_path(out_dir, approach, settings.seed), f"HPO {out_dir.name}/{approach}", lock_timeout_s):
        journal_path = run_dir / JOURNAL_NAME
        if not journal_path.exists() and run_dir.exists() and any(run_dir.iterdir()):
            raise ValueError(f"{run_dir} holds files but no {JOURNAL_NAME}: not a growlib.hpo run; use another folder")
        journal = Journal(journal_path, {**settings.fingerprint(space), "smac": smac.version})
        facade = make_smac(space, settings, out_dir, approach, logging_level)
        selector = facade.intensifier.config_selector
        selector.recorded = _recorded_configs(journal, settings, facade.scenario.configspace)
        parallel = n_workers > 1 or dask_client is not None
        with dask_client_or_none(parallel, int(n_workers), dask_client) as client:
            executor = DaskExecutor(client) if parallel else SerialExecutor()
            run = _Run(trial_fn, settings, facade, journal, executor, int(n_workers), on_trial, run_dir)
            return run.run(progress)


def _new_config_position(index: int, settings: HPOSettings) -> int | None:
    """Which new configuration (0, 1, ... in the order SMAC's intensifier draws them from the config selector) trial
    `index` evaluates; None for a promotion. A bracket draws its first rung's configurations, a static baseline one
    per trial."""
    if not settings.multi_fidelity:
        return index
    bracket, pos = divmod(index, sum(settings.rungs))
    return bracket * settings.rungs[0] + pos if pos < settings.rungs[0] else None


def _recorded_configs(journal: Journal, settings: HPOSettings, space: ConfigurationSpace) -> dict[int, Configuration]:
    """The journal's new configurations by position (:func:`_new_config_position`), for the config selector to
    replay as recorded."""
    out = {}
    for index, entry in journal.entries.items():
        pos = _new_config_position(index, settings)
        if pos is not None:
            out[pos] = Configuration(space, values=entry["config"], origin=entry.get("origin"))
    return out


def _segments(settings: HPOSettings) -> Iterator[tuple[int, int, int]]:
    """(bracket, budget, trials) of each segment, forever: the rungs of the bracket, or static ask batches."""
    bracket = 0
    while True:
        for budget, n in zip(settings.budgets, settings.rungs, strict=True):
            yield bracket, budget, n
        bracket += 1


@dataclass
class _Run:
    """One call of :func:`run_hpo`: asks SMAC segment by segment (a rung, or a static ask batch), runs or replays
    the trials, and tells them in ask order, checking the env budget after each."""

    trial_fn: TrialFn
    settings: HPOSettings
    facade: Any
    journal: Journal
    executor: SerialExecutor | DaskExecutor
    n_workers: int
    on_trial: Callable[[TrialRecord], None] | None
    run_dir: Path
    records: list[TrialRecord] = field(default_factory=list)
    first_seen: dict[str, int | None] = field(default_factory=dict)
    """config_id -> surrogate budget when first sampled."""
    spent: int = 0
    """Env interactions told so far, all seeds summed."""
    index: int = 0
    """Index of the next trial asked."""
    stop_reason: str = ""
    """Set when the env budget or max_trials is spent: nothing more is told."""
    exhausted: bool = False
    """SMAC found no new configuration: tell what was asked, then stop."""
    inflight: list[_Pending] = field(default_factory=list)
    """Submitted, not finished."""
    bar: Any = None
    said_replaced: bool = False
    """The line saying that SMAC proposed other configurations than the journal recorded was printed."""

    @property
    def lookahead(self) -> int:
        """Computed trials allowed ahead of the tell pointer: 1 keeps a serial run from computing past the stop;
        Dask may run ahead (its results are journaled, so a resume reuses them), by at most 2 * n_workers."""
        return 2 * self.n_workers if isinstance(self.executor, DaskExecutor) else 1

    def run(self, progress: bool) -> HPOResult:
        """Run segments until the budget, max_trials or the space is spent."""
        from tqdm.auto import tqdm

        self.bar = tqdm(total=self.settings.env_budget_per_seed, unit="step", desc=self.run_dir.parent.name,
                        disable=None if progress else True)
        try:
            for bracket, budget, size in _segments(self.settings):
                self._segment(bracket, budget, size)
                if self.stop_reason or self.exhausted:
                    break
        finally:
            self.bar.close()
            for p in self.inflight:  # trials beyond the stop (parallel only): their results are not told
                if hasattr(p.future, "cancel"):
                    p.future.cancel()
        return self._result()

    def _segment(self, bracket: int, budget: int, size: int) -> None:
        """Ask, run and tell the `size` trials of one segment (fewer when it stops).

        A static baseline's ask batch is asked whole before any of it is told (SMAC's BO proposes its second
        configuration differently once the first is told), so that its trials never depend on the number of
        workers or on a resume replaying the journal; a rung of the bracket is pulled by SMAC at once anyway."""
        segment: list[_Pending] = []
        told = 0
        whole = not self.settings.multi_fidelity
        ahead = size if whole else self.lookahead
        while told < size:
            self._ask(segment, bracket, budget, size, told, ahead)
            if told == len(segment):  # nothing asked that could still be told
                return
            may_tell = not whole or len(segment) == size or self.exhausted
            if (segment[told].outcome is None or not may_tell) and self.inflight:
                self._collect()  # wait for a trial; journal all that finish
            if may_tell:
                told = self._tell_ready(segment, told)
            if self.stop_reason:
                return

    def _ask(self, segment: list[_Pending], bracket: int, budget: int, size: int, told: int, ahead: int) -> None:
        """Ask while the segment has room and a worker is free (replayed trials need no worker), at most `ahead`
        computed trials beyond the tell pointer. A trial the journal does not hold is not asked while a finished one
        waits to be told (it may be the one that spends the budget: a rerun of a finished HPO computes nothing)."""
        while not (self.stop_reason or self.exhausted) and len(segment) < size and len(self.inflight) < self.n_workers:
            if sum(not (p.outcome and p.outcome.replayed) for p in segment[told:]) >= ahead:
                return
            if (self.settings.multi_fidelity and self.index not in self.journal.entries and told < len(segment)
                    and segment[told].outcome is not None):
                return  # (a static batch is asked whole before any of it is told, as when it was first run)
            try:
                info = self.facade.ask()
            except StopIteration:
                self.exhausted = True
                return
            selector = self.facade.intensifier.config_selector
            p = _ask_to_pending(info, self.index, bracket, budget, self.settings, selector, self.first_seen)
            self.index += 1
            segment.append(p)
            self._say_replaced(selector)
            self._start(p)

    def _say_replaced(self, selector: Any) -> None:
        """One line, once, when SMAC proposed other configurations than the journal recorded."""
        if self.said_replaced or not getattr(selector, "replaced", None):
            return
        self.said_replaced = True
        n = len(self.journal.entries)
        print(f"[hpo] {self.run_dir.parent.parent.name}/{self.run_dir.parent.name}: SMAC here proposes other "
              f"configurations than its journal recorded (its model-based proposals differ in floating point "
              f"between CPU kinds): SMAC is told the journal's {n} trials as recorded, and the HPO goes on from them",
              flush=True)

    def _start(self, p: _Pending) -> None:
        """Replay `p` from the journal, or submit it."""
        entry = self.journal.entries.get(p.index)
        if entry is not None:
            check_replay(entry, p.index, p.cid, p.budget, int(p.info.seed))
            r = entry["result"]
            res = TrialResult(r["cost"], tuple(r["seed_costs"]), r["env_steps"], r["status"])
            p.outcome = _Outcome(res, float(entry["start_time"]), float(entry["end_time"]), True)
        else:
            p.future = self.executor.submit(timed_call, self.trial_fn, p.config, p.budget, p.info.seed)
            self.inflight.append(p)

    def _collect(self) -> None:
        """Wait for at least one submitted trial; journal every finished one."""
        for fut in self.executor.wait_first([q.future for q in self.inflight]):
            q = next(q for q in self.inflight if q.future is fut)
            res, start, end = fut.result()
            self.journal.add(journal_entry(q.index, q.cid, q.config, q.budget, int(q.info.seed), q.origin, res,
                                           start, end))
            q.outcome = _Outcome(res, start, end, False)
            self.inflight.remove(q)

    def _tell_ready(self, segment: list[_Pending], told: int) -> int:
        """Tell the finished trials in ask order (as a serial run does), checking the budget after each; the new
        tell pointer."""
        while told < len(segment) and segment[told].outcome is not None and not self.stop_reason:
            rec = _tell(self.facade, segment[told], self.settings)
            told += 1
            self.records.append(rec)
            self.spent += rec.result.env_steps
            self.bar.update(rec.result.env_steps / self.settings.n_seeds)
            if self.on_trial is not None:
                self.on_trial(rec)
            self.stop_reason = self.settings.stop_reason(self.spent, rec.result.env_steps, len(self.records))
        return told

    def _result(self) -> HPOResult:
        recs = self.records
        best = incumbent_index([r.budget for r in recs], [r.result.status for r in recs],
                               [r.result.cost for r in recs], max(self.settings.budgets))
        return HPOResult(
            records=tuple(recs),
            incumbent=None if best is None else dict(recs[best].config),
            incumbent_cost=None if best is None else recs[best].result.cost,
            env_steps_per_seed=self.spent / self.settings.n_seeds,
            budget_exhausted=self.stop_reason == "env budget spent",
            run_dir=self.run_dir,
        )


def _ask_to_pending(
    info: TrialInfo,
    index: int,
    bracket: int,
    budget: int,
    settings: HPOSettings,
    selector: ConfigSelector,
    first_seen: dict[str, int | None],
) -> _Pending:
    """Check what SMAC asked against the schedule and wrap it."""
    asked = 1 if info.budget is None else info.budget
    if settings.multi_fidelity and (info.budget is None or float(info.budget) != float(budget)):
        raise RuntimeError(f"SMAC asked budget {info.budget} where the schedule expects {budget} (smac changed?)")
    config = plain_config(info.config)
    cid = config_id(config)
    if cid not in first_seen:
        if budget != 1:
            raise RuntimeError(f"SMAC asked new config {cid} at budget {budget}; promotion must start at budget 1")
        fit_budget = getattr(selector, "fit_budget", {})  # ThesisConfigSelector (multi-fidelity) records it
        first_seen[cid] = fit_budget.get(cid)
    return _Pending(
        index=index,
        info=info,
        config=config,
        cid=cid,
        budget=int(asked),
        bracket=bracket,
        origin=str(info.config.origin or "Custom"),
        surrogate_budget=first_seen[cid],
    )


def _tell(facade: Any, p: _Pending, settings: HPOSettings) -> TrialRecord:
    """Tell SMAC one finished trial (real start/end times) and make its record."""
    assert p.outcome is not None
    res, start, end, replayed = p.outcome.result, p.outcome.start, p.outcome.end, p.outcome.replayed
    cost = res.cost if math.isfinite(res.cost) else float(settings.crash_cost)
    value = TrialValue(
        cost=cost,
        time=max(end - start, 1e-6),  # DeepCAVE divides by durations
        status=_SMAC_STATUS[res.status],
        starttime=start,
        endtime=end,
        additional_info={"status": res.status, "env_steps": res.env_steps, "seed_costs": list(res.seed_costs)},
    )
    facade.tell(p.info, value)
    return TrialRecord(
        index=p.index,
        config=p.config,
        config_id=p.cid,
        budget=p.budget,
        seed=int(p.info.seed),
        result=res,
        start_time=start,
        end_time=end,
        bracket=p.bracket,
        origin=p.origin,
        surrogate_budget=p.surrogate_budget,
        replayed=replayed,
    )
