"""Stock SMAC 2.4.1, extended where the thesis's method needs it: an explicit successive-halving schedule over
growth steps, Algorithm 2's configuration selector, a hash-order-free local search, and the facade of each
approach kind (:func:`make_smac`).

SMAC internals relied on (pinned by ``SMAC_VERSION`` and tests/test_hpo.py): ``SuccessiveHalving.__post_init__``
sets ``_max_iterations``, ``_n_configs_in_stage``, ``_budgets_in_stage`` (overwritten here); SH pulls a bracket's
first-rung configurations at once and promotes only when the whole rung is told; ``ConfigSelector._considered_budgets``
names the budget of the last surrogate fit and ``_previous_entries`` caches it (see
:class:`ThesisConfigSelector`); ``LocalAndSortedRandomSearch._local_search`` is a ``LocalSearch`` whose
``_get_initial_points`` we reorder (see :class:`DeterministicLocalSearch`).
"""

from __future__ import annotations

import copy
import inspect
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import smac
from ConfigSpace import Configuration, ConfigurationSpace
from smac import BlackBoxFacade, HyperparameterOptimizationFacade, MultiFidelityFacade, Scenario
from smac.acquisition.maximizer.local_search import LocalSearch
from smac.intensifier.successive_halving import SuccessiveHalving
from smac.main.config_selector import ConfigSelector

from growlib.ids import config_id
from growlib.tuning import HPOSettings

SMAC_VERSION = "2.4.1"
"""The SMAC version whose private intensifier / config-selector attributes this module relies on."""

if smac.version != SMAC_VERSION:  # the private attributes below are only known to hold for this version
    raise ImportError(f"growlib.smac_ext needs smac=={SMAC_VERSION} (private SMAC attributes), got {smac.version}")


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


class _JournalReplay:
    """What a config selector yields when a resumed HPO replays its journal: at each position (the n-th new
    configuration the intensifier draws) where the journal recorded a configuration, that one.

    On the machine that wrote the journal SMAC proposes exactly what it recorded, and nothing is replaced. On
    another CPU kind SMAC's model-based proposals (the random forest, the acquisition search) differ in floating
    point; the recorded configuration is then yielded in place of the proposal, so that the HPO tells SMAC the
    trials it ran and goes on from them. A configuration yielded in place of a proposal is never yielded again
    (SMAC itself only knows the proposal it made)."""

    recorded: dict[int, Configuration]
    """Position among the new configurations -> the configuration the journal recorded there."""
    replaced: list[int]
    """Positions where SMAC proposed another configuration than the recorded one."""

    def _start_replay(self) -> None:
        self.recorded, self.replaced = {}, []
        self._n_yielded = 0
        self._put_in: set[str] = set()

    def _replayed(self, config: Configuration) -> Configuration | None:
        """The configuration to yield for SMAC's proposal `config` (None: skip it, it was yielded already)."""
        cid = config_id(config)
        if cid in self._put_in:
            return None
        want = self.recorded.get(self._n_yielded)
        self._n_yielded += 1
        if want is None or config_id(want) == cid:
            return config
        self.replaced.append(self._n_yielded - 1)
        self._put_in.add(config_id(want))
        if want.origin is None:
            want.origin = config.origin
        return want


class JournalConfigSelector(_JournalReplay, ConfigSelector):
    """Stock SMAC's ConfigSelector (a static baseline's), replaying a resumed HPO's journal (:class:`_JournalReplay`);
    with nothing recorded it is stock SMAC's."""

    def __init__(self, scenario: Scenario, *, retrain_after: int, retries: int) -> None:
        super().__init__(scenario, retrain_after=retrain_after, max_new_config_tries=retries)
        self._start_replay()

    def __iter__(self) -> Iterator[Configuration]:
        for config in super().__iter__():
            out = self._replayed(config)
            if out is not None:
                yield out


class ThesisConfigSelector(_JournalReplay, ConfigSelector):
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
    - A resumed HPO's journal is replayed as recorded (:class:`_JournalReplay`).
    """

    def __init__(self, scenario: Scenario, *, retrain_after: int, min_trials: int) -> None:
        super().__init__(scenario, retrain_after=retrain_after, min_trials=min_trials)
        self.fit_budget: dict[str, int | None] = {}
        self._current: int | None = None  # budget of the data the surrogate is fit on now (None: no fit yet)
        self._start_replay()

    def __iter__(self) -> Iterator[Configuration]:
        for proposed in super().__iter__():
            if config_id(proposed) in self.fit_budget:
                # SMAC's no-data random sample does not check for repeats, and its sampler restarts the sequence
                # of the random initial design: a repeat would be a config already evaluated in an earlier bracket
                continue
            config = self._replayed(proposed)
            if config is None:
                continue
            cid = config_id(config)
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


def make_smac(space: ConfigurationSpace, settings: HPOSettings, out_dir: Path, approach: str,
              logging_level: int | bool) -> Any:
    """A fresh SMAC facade on a copy of `space` seeded with the settings' seed (overwrite=True: never loads,
    never prompts; growlib.hpo's journal is what resumes)."""
    cs = copy.deepcopy(space)
    cs.seed(settings.seed)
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
    # the facade's own defaults (BlackBoxFacade retrain_after 1, HPO facade 8; retries 16), read from SMAC, unless the
    # settings give a retrain_after
    defaults = {k: p.default for k, p in inspect.signature(facade.get_config_selector).parameters.items()
                if k in ("retrain_after", "retries")}
    retrain_after = defaults["retrain_after"] if settings.retrain_after is None else settings.retrain_after
    return facade(
        scenario,
        None,
        intensifier=facade.get_intensifier(scenario, max_config_calls=1),  # one evaluation per config
        acquisition_maximizer=_deterministic_maximizer(facade, scenario),
        config_selector=JournalConfigSelector(scenario, retrain_after=retrain_after, retries=defaults["retries"]),
        **common,
    )
