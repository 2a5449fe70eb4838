"""What an HPO is told and what it tells: its settings, trial results and records, the rung schedule and the
incumbent rule. Pure data, no SMAC: :mod:`growlib.hpo` runs an HPO from these, :mod:`growlib.results` reads
its records back from the store with the same incumbent rule.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

FACADES: tuple[str, ...] = ("multi_fidelity", "blackbox", "hpo")
"""``multi_fidelity``: the grown approach (SH bracket); ``blackbox`` / ``hpo``: static single-fidelity baselines."""

STATUSES: tuple[str, ...] = ("ok", "diverged", "crashed")
"""Valid values of :attr:`TrialResult.status`."""


@dataclass(frozen=True)
class TrialResult:
    """What one trial (one configuration at one budget, all PPO seeds) returns to the HPO."""

    cost: float
    """Mean over seeds of -(mean final evaluation return); lower is better."""
    seed_costs: tuple[float, ...]
    """Cost of each PPO seed, in seed order."""
    env_steps: int
    """Env interactions this trial spent, SUMMED over its seeds (a grown trial: only its own growth step)."""
    status: str = "ok"
    """``ok`` | ``diverged`` (trained but unstable; cost still ranks it) | ``crashed`` (SMAC's CRASHED)."""

    def __post_init__(self) -> None:
        if self.status not in STATUSES:
            raise ValueError(f"unknown trial status {self.status!r}; valid: {', '.join(STATUSES)}")
        if int(self.env_steps) < 0:
            raise ValueError(f"env_steps must be >= 0, got {self.env_steps}")
        object.__setattr__(self, "cost", float(self.cost))
        object.__setattr__(self, "seed_costs", tuple(float(c) for c in self.seed_costs))
        object.__setattr__(self, "env_steps", int(self.env_steps))

    @property
    def env_steps_per_seed(self) -> float:
        """Env interactions per seed (``env_steps / len(seed_costs)``; all of them if no seed reported)."""
        return self.env_steps / max(1, len(self.seed_costs))


TrialFn = Callable[[dict[str, Any], int, int], TrialResult]
"""``(config as a plain dict, budget 1..m, SMAC seed) -> TrialResult``. The checkpoint of a config is
found by :func:`config_id` of the dict. Static baselines always get budget 1. Report failures through
``TrialResult.status``; an exception aborts the HPO (rerun to resume)."""


@dataclass(frozen=True)
class TrialRecord:
    """One finished trial as the HPO saw it: handed to ``on_trial`` and kept in :class:`HPOResult`."""

    index: int
    """Position in the HPO's deterministic trial sequence (SMAC's ask order), from 0."""
    config: dict[str, Any]
    """The configuration as a plain dict (JSON types)."""
    config_id: str
    """Stable id of the configuration: :func:`config_id` of ``config``."""
    budget: int
    """Rung index 1..m given to the trial function (1 for static baselines)."""
    seed: int
    """SMAC's seed of the trial (the trial function derives its PPO seeds from it or ignores it)."""
    result: TrialResult
    """What the trial function returned."""
    start_time: float
    """Wall-clock start (Unix seconds, measured where the trial ran)."""
    end_time: float
    """Wall-clock end (Unix seconds)."""
    bracket: int
    """Bracket number from 0 (static baselines: the ask batch)."""
    origin: str
    """SMAC's origin of the configuration (``Initial Design: Random``, ``Acquisition Function Maximizer: ...``)."""
    surrogate_budget: int | None
    """Budget SMAC's surrogate was last fit on when this config was sampled; None before the first fit / static."""
    replayed: bool = False
    """True if read back from the journal on resume (the trial function was not called again)."""

    @property
    def wall_time(self) -> float:
        """Seconds the trial took."""
        return self.end_time - self.start_time


@dataclass(frozen=True)
class HPOSettings:
    """One HPO run: method, schedule, sampler and budget. Everything but the budgets is checked on resume."""

    facade: str = "multi_fidelity"
    """``multi_fidelity`` (grown, SH bracket), ``blackbox`` or ``hpo`` (static baselines)."""
    n_rungs: int = 4
    """m: number of budgets (growth steps) 1..m of the bracket; static baselines ignore it."""
    n0: int = 10
    """Configurations in the first rung of the default schedule."""
    eta: float = 1.3
    """Reduction factor of the default schedule floor(n0 / eta**i)."""
    schedule: tuple[int, ...] | None = None
    """Explicit configurations per rung (non-increasing, >= 1); overrides n_rungs / n0 / eta."""
    min_trials: int = 10
    """BO starts once the lowest budget has MORE results than this; the surrogate is then fit on the highest
    budget with at least this many (Algorithm 2)."""
    env_budget_per_seed: int = 100_000_000
    """Env interactions per PPO seed for the whole experiment; the HPO stops after the trial that brings its
    spend nearest to it (when less than half of that trial's size is left)."""
    n_seeds: int = 5
    """PPO seeds each trial runs (converts the summed TrialResult.env_steps to per-seed interactions)."""
    max_trials: int = 10_000
    """Cap on trials (SMAC's Scenario.n_trials). A static baseline's default initial design is 25% of it, so give
    static baselines their real trial count (budget / steps per trial)."""
    seed: int = 0
    """SMAC's seed (search space, initial design, surrogate, acquisition, SMAC's trial seeds)."""
    crash_cost: float = 1000.0
    """Cost told to SMAC for a trial whose cost is not finite; choose it worse than any real cost."""
    retrain_after: int | None = None
    """Configurations SMAC yields per surrogate fit; None: the first rung's size (one fit per bracket) for the
    grown approach, the facade's default for static baselines (BlackBoxFacade 1, HPO facade 8)."""
    static_batch: int = 1
    """Static baselines: configurations asked before their results are told (parallel BO); results depend on
    it, never on the number of workers."""

    def __post_init__(self) -> None:
        if self.facade not in FACADES:
            raise ValueError(f"unknown facade {self.facade!r}; valid: {', '.join(FACADES)}")
        if self.schedule is not None:
            s = tuple(int(n) for n in self.schedule)
            if not s or any(n < 1 for n in s) or any(b > a for a, b in zip(s, s[1:], strict=False)):
                raise ValueError(f"schedule must be non-empty, non-increasing, of ints >= 1; got {self.schedule!r}")
            object.__setattr__(self, "schedule", s)
        for name in ("env_budget_per_seed", "n_seeds", "max_trials", "min_trials", "retrain_after", "static_batch"):
            if getattr(self, name) is not None and int(getattr(self, name)) <= 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not math.isfinite(self.crash_cost):
            raise ValueError(f"crash_cost must be finite (SMAC's surrogate cannot fit inf), got {self.crash_cost}")
        if self.multi_fidelity:
            if self.schedule is None:
                rung_sizes(self.n_rungs, self.n0, self.eta)  # validates m, n0, eta
            if self.max_trials < self.rungs[0]:
                raise ValueError(f"max_trials ({self.max_trials}) must be >= the first rung ({self.rungs[0]})")

    @property
    def multi_fidelity(self) -> bool:
        """True for the grown approach (successive halving over growth steps)."""
        return self.facade == "multi_fidelity"

    @property
    def rungs(self) -> tuple[int, ...]:
        """Configurations per rung of the bracket (static baselines: ``(static_batch,)``)."""
        if not self.multi_fidelity:
            return (self.static_batch,)
        return self.schedule if self.schedule is not None else tuple(rung_sizes(self.n_rungs, self.n0, self.eta))

    @property
    def budgets(self) -> tuple[int, ...]:
        """Budgets of the bracket, linear: 1..m (static baselines: (1,))."""
        return tuple(range(1, len(self.rungs) + 1)) if self.multi_fidelity else (1,)

    @property
    def env_budget_total(self) -> int:
        """Env interactions of all seeds together: env_budget_per_seed * n_seeds."""
        return self.env_budget_per_seed * self.n_seeds

    def stop_reason(self, spent: int, last: int, n_trials: int) -> str:
        """THE stop rule, checked after each told trial: why an HPO that has told `n_trials` trials, spending
        `spent` env interactions in all (seeds summed), the last of them `last`, stops there ('' : it goes on).
        The env budget is spent when less than half of the last trial's size is left."""
        if 2 * (self.env_budget_total - int(spent)) < int(last):
            return "env budget spent"
        return "max_trials reached" if int(n_trials) >= self.max_trials else ""

    def fingerprint(self, space: Any) -> dict[str, Any]:
        """What must not change when a run is resumed; the env budget (and n_workers) may: a run can be extended."""
        keep = ("facade", "min_trials", "n_seeds", "seed", "crash_cost", "retrain_after")
        fp: dict[str, Any] = {k: getattr(self, k) for k in keep}
        fp["rungs"] = list(self.rungs)
        if not self.multi_fidelity:  # SMAC sizes a static baseline's initial design from n_trials
            fp["max_trials"] = self.max_trials
        fp["search_space"] = str(space)
        return fp


@dataclass(frozen=True)
class HPOResult:
    """The outcome of :func:`run_hpo`."""

    records: tuple[TrialRecord, ...]
    """Every finished trial in tell order (replayed ones included)."""
    incumbent: dict[str, Any] | None
    """Best configuration on the highest budget (static: overall); None if no trial reached it."""
    incumbent_cost: float | None
    """Its cost."""
    env_steps_per_seed: float
    """Env interactions per seed spent by the recorded trials."""
    budget_exhausted: bool
    """True if it stopped because env_budget_per_seed was spent (else max_trials or an exhausted space)."""
    run_dir: Path
    """SMAC's run folder ``<out>/<approach>/<seed>`` (DeepCAVE's ``SMAC3v2Run.from_path`` reads it)."""


def rung_sizes(m: int, n0: int = 10, eta: float = 1.3) -> tuple[int, ...]:
    """Configurations per rung of a bracket: floor(n0 / eta**i) for i = 0..m-1, at least 1 (full scale: the
    thesis's [10, 7, 5, 4], [10, 7], [10, 7, 5, 4, 3, 2, 2, 1]; small, m = 8: [4, 3, 2, 1, 1, 1, 1, 1])."""
    if int(m) < 1 or int(n0) < 1 or not eta > 1.0:
        raise ValueError(f"rung_sizes needs m >= 1, n0 >= 1, eta > 1; got m={m}, n0={n0}, eta={eta}")
    return tuple(max(1, math.floor(n0 / eta**i + 1e-9)) for i in range(int(m)))  # 1e-9: float error at exact powers


def counts(status: str | None, cost: float) -> bool:
    """Whether a trial counts as a result (for the incumbent, its trajectory and the budget correlations): it did
    not crash and its cost is finite. A crashed trial's stored cost is the finite crash cost SMAC was told
    (growlib.runner), so its status, not its cost, says it crashed; a missing status (None) counts by the cost."""
    return status != "crashed" and math.isfinite(float(cost))


def incumbent_index(budgets: Sequence[int], statuses: Sequence[str], costs: Sequence[float], top: int) -> int | None:
    """THE incumbent rule: the position of the trial with the lowest cost on budget `top` (the approach's
    highest) among those that :func:`counts`, the earliest of equals; None when no trial qualifies."""
    best: int | None = None
    for i, (budget, status, cost) in enumerate(zip(budgets, statuses, costs, strict=True)):
        if int(budget) == int(top) and counts(status, cost):
            if best is None or float(cost) < float(costs[best]):
                best = i
    return best
