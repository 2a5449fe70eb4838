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
trials go to a JSON-lines journal (fsynced) beside SMAC's files; rerunning the same HPO replays the journal
into a fresh, identically seeded SMAC (which asks the same trials again) and continues: nothing is lost,
nothing runs twice, and SMAC never sees an old folder (so it cannot ``input()``).

SMAC internals relied on (pinned by ``SMAC_VERSION`` and tests/test_hpo.py): ``SuccessiveHalving.__post_init__``
sets ``_max_iterations``, ``_n_configs_in_stage``, ``_budgets_in_stage`` (overwritten here); SH pulls a bracket's
first-rung configurations at once and promotes only when the whole rung is told; ``ConfigSelector._considered_budgets``
names the budget of the last surrogate fit and ``_previous_entries`` caches it (see
:class:`ThesisConfigSelector`); ``LocalAndSortedRandomSearch._local_search`` is a ``LocalSearch`` whose
``_get_initial_points`` we reorder (see :class:`DeterministicLocalSearch`).
"""

from __future__ import annotations

import json
import math
import os
import re
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import Future
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import smac
from ConfigSpace import Categorical, Configuration, ConfigurationSpace, Float, Integer
from smac import BlackBoxFacade, HyperparameterOptimizationFacade, MultiFidelityFacade, Scenario
from smac.acquisition.maximizer.local_search import LocalSearch
from smac.intensifier.successive_halving import SuccessiveHalving
from smac.main.config_selector import ConfigSelector
from smac.runhistory import StatusType, TrialInfo, TrialValue

from growlib.ids import stable_id

SMAC_VERSION = "2.4.1"
"""The SMAC version whose private intensifier / config-selector attributes this module relies on."""

FACADES: tuple[str, ...] = ("multi_fidelity", "blackbox", "hpo")
"""``multi_fidelity``: the grown approach (SH bracket); ``blackbox`` / ``hpo``: static single-fidelity baselines."""

STATUSES: tuple[str, ...] = ("ok", "diverged", "crashed")
"""Valid values of :attr:`TrialResult.status`."""

JOURNAL_NAME = "growlib_journal.jsonl"
"""File name of the journal of finished trials, inside SMAC's run folder ``<out>/<approach>/<seed>/``."""

_SMAC_STATUS = {"ok": StatusType.SUCCESS, "diverged": StatusType.SUCCESS, "crashed": StatusType.CRASHED}
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")

if smac.version != SMAC_VERSION:  # the private attributes below are only known to hold for this version
    raise ImportError(f"growlib.hpo needs smac=={SMAC_VERSION} (private SMAC attributes), got {smac.version}")


# --------------------------------------------------------------------------------------------- data types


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

    def fingerprint(self) -> dict[str, Any]:
        """What must not change when a run is resumed; the env budget (and n_workers) may: a run can be extended."""
        keep = ("facade", "min_trials", "n_seeds", "seed", "crash_cost", "retrain_after")
        fp: dict[str, Any] = {k: getattr(self, k) for k in keep}
        fp["rungs"] = list(self.rungs)
        if not self.multi_fidelity:  # SMAC sizes a static baseline's initial design from n_trials
            fp["max_trials"] = self.max_trials
        fp["search_space"] = str(search_space(self.seed))
        fp["smac"] = smac.version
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


# --------------------------------------------------------------------------------------------- small pure pieces


def search_space(seed: int = 0) -> ConfigurationSpace:
    """PPO's tuned hyperparameters (thesis Table 4.1): ent_coef uniform [0, 0.3], learning_rate uniform
    [1e-4, 1e-2] (uniform, not log-uniform), n_epochs uniform int [5, 20], batch_size {32, 64, 128, 256};
    seeded (its sampler draws SMAC's random configurations)."""
    cs = ConfigurationSpace(seed=seed)
    cs.add(
        [
            Float("ent_coef", (0.0, 0.3)),
            Float("learning_rate", (1e-4, 1e-2)),
            Integer("n_epochs", (5, 20)),
            Categorical("batch_size", [32, 64, 128, 256]),
        ]
    )
    return cs


def check_config(config: Mapping[str, Any], space: ConfigurationSpace | None = None, complete: bool = True) -> None:
    """Raise one clear ValueError if `config` is not a configuration of `space` (default :func:`search_space`):
    an unknown name, a value outside its range or choices, or (when `complete`) a missing name."""
    space = space if space is not None else search_space()
    names = list(space.keys())
    unknown = sorted(set(config) - set(names))
    if unknown:
        raise ValueError(f"config has names outside the search space: {unknown}; valid: {', '.join(names)}")
    for name in names:
        if name not in config:
            if complete:
                raise ValueError(f"config lacks {name!r} (the search space tunes {', '.join(names)})")
            continue
        hp, value = space[name], _plain(config[name])
        if isinstance(value, bool) or not hp.legal_value(value):
            where = f"choices {list(hp.choices)}" if hasattr(hp, "choices") else f"range [{hp.lower}, {hp.upper}]"
            raise ValueError(f"config {name}={value!r} is outside the search space ({where})")


def rung_sizes(m: int, n0: int = 10, eta: float = 1.3) -> list[int]:
    """Configurations per rung of the bracket: floor(n0 / eta**i) for i = 0..m-1 (e.g. [10, 7, 5, 4] for m=4)."""
    if int(m) < 1 or int(n0) < 1 or not eta > 1.0:
        raise ValueError(f"rung_sizes needs m >= 1, n0 >= 1, eta > 1; got m={m}, n0={n0}, eta={eta}")
    sizes = [math.floor(n0 / eta**i + 1e-9) for i in range(int(m))]  # 1e-9: float error at exact powers
    if sizes[-1] < 1:
        raise ValueError(f"rung {m} would hold no configuration (n0={n0}, eta={eta}); use fewer rungs or a larger n0")
    return sizes


def _plain(value: Any) -> Any:
    """A ConfigSpace value as a JSON type (ConfigSpace returns numpy scalars for categoricals)."""
    if isinstance(value, np.generic):
        return value.item()
    return value


def plain_config(config: Configuration | Mapping[str, Any]) -> dict[str, Any]:
    """A configuration as a plain, key-sorted dict of JSON types."""
    return {k: _plain(v) for k, v in sorted(dict(config).items())}


def config_id(config: Configuration | Mapping[str, Any]) -> str:
    """Stable id of a configuration: the first 16 hex digits of sha256 over its canonical JSON."""
    return stable_id(plain_config(config))


def _timed_call(trial_fn: TrialFn, config: dict[str, Any], budget: int, seed: int) -> tuple[TrialResult, float, float]:
    """Run one trial where it is scheduled, timing it there (SMAC and DeepCAVE need real start/end times)."""
    start = time.time()
    result = trial_fn(config, budget, seed)
    end = time.time()
    if not isinstance(result, TrialResult):
        raise TypeError(f"the trial function must return a TrialResult, got {type(result).__name__}")
    return result, start, end


# --------------------------------------------------------------------------------------------- SMAC pieces


class ScheduledSuccessiveHalving(SuccessiveHalving):
    """SMAC's SuccessiveHalving with an explicit schedule: budgets 1..m (linear) and given configs per rung."""

    def __init__(self, scenario: Scenario, schedule: Sequence[int], seed: int | None = None) -> None:
        # eta only feeds SMAC's own (overwritten) geometric schedule; 2 keeps its sanity checks quiet
        super().__init__(scenario, eta=2, n_seeds=1, incumbent_selection="highest_budget", seed=seed)
        self._schedule = [int(n) for n in schedule]

    def __post_init__(self) -> None:
        super().__post_init__()
        m = len(self._schedule)
        # private in SMAC 2.4.1 (bracket 0 is SH's only bracket); tests/test_hpo.py pins them
        self._max_iterations = {0: m}
        self._n_configs_in_stage = {0: list(self._schedule)}
        self._budgets_in_stage = {0: [float(b) for b in range(1, m + 1)]}

    @property
    def meta(self) -> dict[str, Any]:  # noqa: D102
        meta = super().meta
        meta["schedule"] = list(self._schedule)
        return meta


class DeterministicLocalSearch(LocalSearch):
    """SMAC's LocalSearch with its start points in a fixed order.

    SMAC 2.4.1 dedups the start points through a ``set`` of Configurations, whose hash is the hash of a string:
    the order, and with it the local search's random stream, changed with PYTHONHASHSEED, so a resumed process
    asked other BO configurations than the killed one. Sorting by repr is order-free and hash-free.
    """

    def _get_initial_points(self, *args: Any, **kwargs: Any) -> list[Configuration]:
        return sorted(super()._get_initial_points(*args, **kwargs), key=repr)


class ThesisConfigSelector(ConfigSelector):
    """SMAC's ConfigSelector with Algorithm 2's start rule, refits on every change of the fit budget, and a
    record of the budget each proposed configuration's surrogate was really fit on.

    - Random configurations until the results on the lowest budget EXCEED ``min_trials`` (Algorithm 2, line 3:
      ``if min_trials >= t_0: SampleRandom()``); stock SMAC starts BO once they reach it, one bracket early.
    - Then stock SMAC's rule: the surrogate is fit on the highest budget with at least ``min_trials`` results.
    - Stock SMAC skips a refit when the number of data points is unchanged, even if they now come from another
      budget (e.g. 6 results on budget 2, then 6 on budget 3): that kept proposing from the old budget's fit
      while ``_considered_budgets`` named the new one. Here a change of budget always refits.
    - :attr:`fit_budget` maps each proposed configuration (by :func:`config_id`) to the budget of the fit that
      proposed it (None: initial design or random before BO). A configuration is proposed once.
    """

    def __init__(self, scenario: Scenario, *, retrain_after: int, min_trials: int) -> None:
        super().__init__(scenario, retrain_after=retrain_after, min_trials=min_trials)
        self.fit_budget: dict[str, int | None] = {}
        self._current: int | None = None  # budget of the data the surrogate is fit on now (None: no fit yet)

    def __iter__(self) -> Iterator[Configuration]:
        for config in super().__iter__():
            cid = config_id(config)
            if cid in self.fit_budget:
                # SMAC's no-data random sample does not check for repeats, and its sampler restarts the sequence
                # of the random initial design: a repeat would be a config already evaluated in an earlier bracket
                continue
            if config.origin is None:
                config.origin = "Random: before BO (Algorithm 2)"
            self.fit_budget[cid] = self._current
            yield config

    def _collect_data(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        assert self._runhistory is not None and self._runhistory_encoder is not None
        budgets = sorted({k.budget for k in self._runhistory if k.budget is not None})
        lowest = self._runhistory_encoder.transform(budget_subset=[budgets[0]])[0].shape[0] if budgets else 0
        if lowest <= self._min_trials:  # not enough data on the lowest budget yet: SMAC samples at random
            self._current = None
            return np.empty((0, 0)), np.empty((0,)), np.empty((0, 0))
        X, Y, configs = super()._collect_data()
        budget = self._considered_budgets[0]
        fit = None if budget is None or X.shape[0] == 0 else int(budget)
        if fit != self._current:
            self._previous_entries = -1  # force SMAC's refit: same count, other budget's data
        self._current = fit
        return X, Y, configs


def _deterministic_maximizer(facade: type, scenario: Scenario) -> Any:
    """The facade's own acquisition maximizer with its LocalSearch made hash-order free."""
    maximizer = facade.get_acquisition_maximizer(scenario)
    maximizer._local_search.__class__ = DeterministicLocalSearch  # private in 2.4.1; only the order changes
    return maximizer


def _make_smac(settings: HPOSettings, out_dir: Path, approach: str, logging_level: int | bool) -> Any:
    """A fresh SMAC facade (overwrite=True: never loads, never prompts; the journal is what resumes)."""
    cs = search_space(settings.seed)
    mf = settings.multi_fidelity
    scenario = Scenario(
        cs,
        name=approach,
        output_directory=out_dir,
        deterministic=True,  # one SMAC seed per trial: the trial function runs all PPO seeds itself
        n_trials=settings.max_trials,
        min_budget=1 if mf else None,
        max_budget=len(settings.rungs) if mf else None,
        seed=settings.seed,
        crash_cost=float(settings.crash_cost),
    )
    common: dict[str, Any] = {"overwrite": True, "logging_level": logging_level}
    if mf:
        return MultiFidelityFacade(
            scenario,
            None,  # ask/tell only
            intensifier=ScheduledSuccessiveHalving(scenario, settings.rungs, seed=settings.seed),
            acquisition_maximizer=_deterministic_maximizer(MultiFidelityFacade, scenario),
            # the first bracket is SMAC's random initial design; max_ratio 1 so that n_trials does not shrink it
            initial_design=MultiFidelityFacade.get_initial_design(scenario, n_configs=settings.rungs[0], max_ratio=1.0),
            config_selector=ThesisConfigSelector(
                scenario, retrain_after=settings.retrain_after or settings.rungs[0], min_trials=settings.min_trials
            ),
            **common,
        )
    facade = BlackBoxFacade if settings.facade == "blackbox" else HyperparameterOptimizationFacade
    retrain = {} if settings.retrain_after is None else {"retrain_after": settings.retrain_after}
    return facade(
        scenario,
        None,
        intensifier=facade.get_intensifier(scenario, max_config_calls=1),  # one evaluation per config
        acquisition_maximizer=_deterministic_maximizer(facade, scenario),
        config_selector=facade.get_config_selector(scenario, **retrain),
        **common,
    )


# --------------------------------------------------------------------------------------------- journal


class _Journal:
    """JSON lines: a header (the settings' fingerprint), then one line per finished trial, fsynced."""

    def __init__(self, path: Path, fingerprint: dict[str, Any]) -> None:
        self.path = path
        self.entries: dict[int, dict[str, Any]] = {}
        if path.exists():
            self._load(fingerprint)
        else:
            path.parent.mkdir(parents=True, exist_ok=True)
            self._append({"header": fingerprint})

    def _load(self, fingerprint: dict[str, Any]) -> None:
        raw = self.path.read_bytes()
        good = raw.rfind(b"\n") + 1  # a SIGKILL can leave a partial last line: drop it
        if good < len(raw):
            with open(self.path, "r+b") as f:
                f.truncate(good)
        lines = [json.loads(line) for line in raw[:good].decode().splitlines() if line.strip()]
        if not lines or "header" not in lines[0]:
            raise ValueError(f"{self.path} is not a growlib.hpo journal (no header line); move it away")
        old = lines[0]["header"]
        if old != json.loads(json.dumps(fingerprint)):
            diff = sorted(k for k in set(old) | set(fingerprint) if old.get(k) != fingerprint.get(k))
            where = self.path.parent
            raise ValueError(f"{where} holds an HPO run with other settings ({', '.join(diff)}); use another folder")
        for entry in lines[1:]:
            self.entries[int(entry["index"])] = entry

    def _append(self, obj: dict[str, Any]) -> None:
        with open(self.path, "a") as f:
            f.write(json.dumps(obj) + "\n")
            f.flush()
            os.fsync(f.fileno())

    def add(self, entry: dict[str, Any]) -> None:
        """Persist one finished trial (before anything else learns of it)."""
        self._append(entry)
        self.entries[int(entry["index"])] = entry


# --------------------------------------------------------------------------------------------- executors


class _SerialExecutor:
    """Runs each trial in this process at submission."""

    def submit(self, trial_fn: TrialFn, config: dict[str, Any], budget: int, seed: int) -> Future:
        fut: Future = Future()
        fut.set_result(_timed_call(trial_fn, config, budget, seed))
        return fut

    def wait_first(self, futures: list[Any]) -> list[Any]:
        return [f for f in futures if f.done()]

    def close(self) -> None:
        pass


class _DaskExecutor:
    """Runs trials on a Dask cluster (LocalCluster by default; any scheduler address or Client, e.g. jobqueue)."""

    def __init__(self, n_workers: int, client: Any | str | None) -> None:
        from distributed import Client, LocalCluster

        self._own: list[Any] = []
        if client is None:
            cluster = LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True, dashboard_address=None)
            client = Client(cluster)
            self._own = [client, cluster]
        elif isinstance(client, str):
            client = Client(client)
            self._own = [client]
        self.client = client

    def submit(self, trial_fn: TrialFn, config: dict[str, Any], budget: int, seed: int) -> Any:
        return self.client.submit(_timed_call, trial_fn, config, budget, seed, pure=False)

    def wait_first(self, futures: list[Any]) -> list[Any]:
        from distributed import wait

        done, _ = wait(futures, return_when="FIRST_COMPLETED")
        return list(done)

    def close(self) -> None:
        for obj in self._own:
            obj.close()


# --------------------------------------------------------------------------------------------- the loop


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
    outcome: tuple[TrialResult, float, float, bool] | None = None  # result, start, end, replayed


def run_hpo(
    trial_fn: TrialFn,
    settings: HPOSettings,
    out_dir: str | Path,
    approach: str,
    *,
    on_trial: Callable[[TrialRecord], None] | None = None,
    n_workers: int = 1,
    dask_client: Any | str | None = None,
    progress: bool = True,
    logging_level: int | bool = False,
) -> HPOResult:
    """Tune one approach; resumes from ``<out_dir>/<approach>/<seed>/`` if a run with equal settings is there.

    ``on_trial`` is called in this (the driver) process, in trial order, once per finished trial of this call,
    replayed ones included (``record.replayed``): make it idempotent, e.g. an upsert keyed by config_id+budget.
    ``n_workers`` > 1 or a ``dask_client`` (a ``distributed.Client`` or a scheduler address) runs up to
    ``n_workers`` trials at once on Dask (a LocalCluster of 1-thread processes if no client is given); the trials
    and their results do not depend on it. ``logging_level`` goes to SMAC (False: leave logging alone).
    """
    if not callable(trial_fn):
        raise ValueError("trial_fn must be callable: (config dict, budget, seed) -> TrialResult")
    if not isinstance(approach, str) or not _NAME_RE.match(approach):
        raise ValueError(f"approach must be a folder name of letters, digits, '_', '.', '-', got {approach!r}")
    if int(n_workers) < 1:
        raise ValueError(f"n_workers must be >= 1, got {n_workers}")
    out_dir = Path(out_dir)
    run_dir = out_dir / approach / str(settings.seed)
    journal_path = run_dir / JOURNAL_NAME
    if not journal_path.exists() and run_dir.exists() and any(run_dir.iterdir()):
        raise ValueError(f"{run_dir} holds files but no {JOURNAL_NAME}: not a growlib.hpo run; use another folder")
    journal = _Journal(journal_path, settings.fingerprint())
    facade = _make_smac(settings, out_dir, approach, logging_level)
    parallel = n_workers > 1 or dask_client is not None
    executor: _SerialExecutor | _DaskExecutor = _DaskExecutor(n_workers, dask_client) if parallel else _SerialExecutor()
    try:
        return _loop(trial_fn, settings, facade, journal, executor, int(n_workers), on_trial, progress, run_dir)
    finally:
        executor.close()


def _segments(settings: HPOSettings) -> Iterator[tuple[int, int, int]]:
    """(bracket, budget, trials) of each segment, forever: the rungs of the bracket, or static ask batches."""
    bracket = 0
    while True:
        for budget, n in zip(settings.budgets, settings.rungs, strict=True):
            yield bracket, budget, n
        bracket += 1


def _loop(
    trial_fn: TrialFn,
    settings: HPOSettings,
    facade: Any,
    journal: _Journal,
    executor: _SerialExecutor | _DaskExecutor,
    n_workers: int,
    on_trial: Callable[[TrialRecord], None] | None,
    progress: bool,
    run_dir: Path,
) -> HPOResult:
    from tqdm.auto import tqdm

    records: list[TrialRecord] = []
    first_seen: dict[str, int | None] = {}  # config_id -> surrogate budget when sampled
    spent = 0  # env interactions, all seeds summed
    index = 0
    stop_reason = ""  # set when the env budget or max_trials is spent: nothing more is told
    exhausted = False  # SMAC found no new configuration: tell what was asked, then stop
    selector = facade.intensifier.config_selector
    bar = tqdm(total=settings.env_budget_per_seed, unit="step", desc=run_dir.parent.name, disable=not progress)
    inflight: list[_Pending] = []  # submitted, not finished
    # computed trials ahead of the tell pointer: 1 keeps a serial run from computing past the stop; Dask may run
    # ahead (its results are journaled, so a resume reuses them) but at most 2 * n_workers trials
    lookahead = 2 * n_workers if isinstance(executor, _DaskExecutor) else 1
    try:
        for bracket, budget, size in _segments(settings):
            segment: list[_Pending] = []
            told = 0
            while told < size:
                # ask while the segment has room and a worker is free (replayed trials need no worker)
                while not (stop_reason or exhausted) and len(segment) < size and len(inflight) < n_workers:
                    if sum(not (p.outcome and p.outcome[3]) for p in segment[told:]) >= lookahead:
                        break
                    try:
                        info = facade.ask()
                    except StopIteration:
                        exhausted = True
                        break
                    p = _ask_to_pending(info, index, bracket, budget, settings, selector, first_seen)
                    index += 1
                    segment.append(p)
                    entry = journal.entries.get(p.index)
                    if entry is not None:
                        _check_replay(entry, p)
                        r = entry["result"]
                        res = TrialResult(r["cost"], tuple(r["seed_costs"]), r["env_steps"], r["status"])
                        p.outcome = (res, float(entry["start_time"]), float(entry["end_time"]), True)
                    else:
                        p.future = executor.submit(trial_fn, p.config, p.budget, p.info.seed)
                        inflight.append(p)
                if told == len(segment):  # nothing asked that could still be told
                    break
                if segment[told].outcome is None:  # wait for the next trial to tell; journal all that finish
                    for fut in executor.wait_first([q.future for q in inflight]):
                        q = next(q for q in inflight if q.future is fut)
                        res, start, end = fut.result()
                        journal.add(_journal_entry(q, res, start, end))
                        q.outcome = (res, start, end, False)
                        inflight.remove(q)
                # tell in ask order (as a serial run does), checking the budget after each trial
                while told < len(segment) and segment[told].outcome is not None and not stop_reason:
                    rec = _tell(facade, segment[told], settings)
                    told += 1
                    records.append(rec)
                    spent += rec.result.env_steps
                    bar.update(rec.result.env_steps / settings.n_seeds)
                    if on_trial is not None:
                        on_trial(rec)
                    if 2 * (settings.env_budget_total - spent) < rec.result.env_steps:
                        stop_reason = "env budget spent"
                    elif len(records) >= settings.max_trials:
                        stop_reason = "max_trials reached"
                if stop_reason:
                    break
            if stop_reason or exhausted:
                break
    finally:
        bar.close()
        for p in inflight:  # trials beyond the stop (parallel only): their results are not told
            if hasattr(p.future, "cancel"):
                p.future.cancel()
    incumbent, inc_cost = _incumbent(records, max(settings.budgets))
    return HPOResult(
        records=tuple(records),
        incumbent=incumbent,
        incumbent_cost=inc_cost,
        env_steps_per_seed=spent / settings.n_seeds,
        budget_exhausted=stop_reason == "env budget spent",
        run_dir=run_dir,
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


def _check_replay(entry: dict[str, Any], p: _Pending) -> None:
    """A resumed SMAC must ask exactly what the journal says it asked; anything else is a changed setup."""
    if (entry["config_id"], int(entry["budget"]), int(entry["seed"])) != (p.cid, p.budget, int(p.info.seed)):
        raise RuntimeError(
            f"journal trial {p.index} was config {entry['config_id']} budget {entry['budget']} seed {entry['seed']}, "
            f"but SMAC now asks {p.cid} budget {p.budget} seed {p.info.seed}: SMAC is not deterministic here"
        )


def _journal_entry(p: _Pending, res: TrialResult, start: float, end: float) -> dict[str, Any]:
    return {
        "index": p.index,
        "config_id": p.cid,
        "config": p.config,
        "budget": p.budget,
        "seed": int(p.info.seed),
        "result": asdict(res),
        "start_time": start,
        "end_time": end,
    }


def _tell(facade: Any, p: _Pending, settings: HPOSettings) -> TrialRecord:
    """Tell SMAC one finished trial (real start/end times) and make its record."""
    assert p.outcome is not None
    res, start, end, replayed = p.outcome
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


def _incumbent(records: Sequence[TrialRecord], top: int) -> tuple[dict[str, Any] | None, float | None]:
    """Best non-crashed trial on the highest budget (first of equals in trial order)."""
    best: TrialRecord | None = None
    for rec in records:
        if rec.budget == top and rec.result.status != "crashed" and math.isfinite(rec.result.cost):
            if best is None or rec.result.cost < best.result.cost:
                best = rec
    return (None, None) if best is None else (dict(best.config), best.result.cost)
