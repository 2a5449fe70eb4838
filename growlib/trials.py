"""The HPO's trial function: one configuration of an approach trained through a budget, every PPO seed, in this
process or as Dask tasks; it writes only its run folders, never the store.

Below the HPO (:mod:`growlib.hpo` calls it, :mod:`growlib.runner` records what it returns) and beside the archive,
which retrains shipped trials with it (:func:`growlib.archive.verify`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from growlib.checks import check_config
from growlib.cluster import worker_client
from growlib.experiments import Approach, ScaleProfile
from growlib.params import search_space
from growlib.perf import RUN_THREADS, check_device, configure_torch
from growlib.plans import run_spec
from growlib.specs import RunResult, RunSpec
from growlib.train import train_or_fail
from growlib.tuning import TrialResult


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
