"""The thesis's experiment matrix, by name, with ci / small / full scale profiles.

An :class:`Experiment` is one environment setting with its approaches: grown networks tuned by
size-as-fidelity successive halving, and static final-size baselines tuned by single-fidelity
SMAC under the same budget of env interactions per seed. The full profile uses the thesis's
numbers (../shared/reference/PROTOCOL.md); ``small`` and ``ci`` shrink every axis at once:
steps per stage, PPO rollout, seeds, configurations per rung, the env-interaction budget,
evaluation frequency and episodes, bootstrap resamples and the MiniHack network width
(Ant's network is small already and keeps its width). :func:`run_experiment` runs an
experiment's HPOs and records every trial and run in the scale's SQLite store.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Collection, Sequence
from dataclasses import dataclass, field
from typing import Any

from tqdm.auto import tqdm

from growlib import paths
from growlib.envs import is_minihack
from growlib.hpo import HPOResult, HPOSettings, TrialRecord, TrialResult, check_config, config_id, run_hpo
from growlib.nets import Arch, PPOParams, default_width
from growlib.perf import check_device, configure_torch
from growlib.progress import MEASURED_STEPS_PER_S, MatrixProgress, store_rate
from growlib.store import Store, TrialRow
from growlib.train import EvalSpec, RunResult, RunSpec, StageSpec, load_result, record, train

log = logging.getLogger(__name__)

ROOM10, MONSTER10, ROOM15, ANT = "Room-Random-10x10", "Room-Monster-10x10", "Room-Random-15x15", "Ant"


@dataclass(frozen=True)
class Scale:
    """One scale profile: how much every axis of the protocol shrinks."""

    name: str
    """``ci``, ``small`` or ``full``."""
    step_divisor: int
    """Every stage's env steps are divided by this (then rounded up to whole rollouts, see :meth:`boundaries`)."""
    n_steps: int
    """PPO rollout length per env."""
    n_envs: int
    """Parallel training envs."""
    seeds: int
    """PPO seeds per configuration (0..seeds-1)."""
    n0: int
    """Configurations in the first rung of a bracket."""
    min_trials: int
    """Results on a budget before SMAC's surrogate is fit on it."""
    budget_per_seed: int
    """Env interactions per seed for each approach's HPO."""
    eval_every: int
    """Periodic evaluation interval (env steps)."""
    eval_episodes: int
    """Episodes per periodic evaluation."""
    final_episodes: int
    """Episodes of the final (held-out) evaluation of each stage."""
    width_divisor: int
    """MiniHack network widths are divided by this."""
    bootstrap: int
    """Bootstrap resamples for confidence intervals."""
    eta: float = 1.3
    """Successive-halving reduction factor."""
    static_batch: int = 2
    """Static baselines: configurations SMAC proposes before it is told their results (they can run in
    parallel; results depend on this, never on the number of workers)."""

    @property
    def rollout(self) -> int:
        """Env steps per PPO update."""
        return self.n_steps * self.n_envs

    def boundaries(self, full_stage_steps: Sequence[int]) -> tuple[int, ...]:
        """Env step at which each stage of a run ends, at this scale: the full-scale cumulative
        boundaries shrunk by `step_divisor` and rounded UP to whole rollouts (strictly increasing).

        Rounding the cumulative step, not each stage, puts equal full-scale positions on equal
        steps at every scale: every approach's run ends on the same step (a baseline trial is
        never shorter than its grown counterpart, 4.2.2's "equal to or greater"), and a baseline's
        curriculum switch falls on its grown counterpart's switch. Full scale: 500k stages end at
        501,760, 1,003,520, ... and every 2M run at 2,007,040 (196 rollouts of 10,240).
        """
        ends: list[int] = []  # in rollouts
        total = 0
        for steps in full_stage_steps:
            total += int(steps)
            rollouts = math.ceil(total / self.step_divisor / self.rollout - 1e-9)  # 1e-9: exact multiples
            ends.append(max(rollouts, ends[-1] + 1 if ends else 1))
        return tuple(n * self.rollout for n in ends)

    def stage_steps(self, full_stage_steps: Sequence[int]) -> tuple[int, ...]:
        """Env steps of each stage of a run at this scale (differences of :meth:`boundaries`)."""
        ends = self.boundaries(full_stage_steps)
        return tuple(b - a for a, b in zip((0, *ends[:-1]), ends, strict=True))


SCALES: dict[str, Scale] = {
    "full": Scale(name="full", step_divisor=1, n_steps=2048, n_envs=5, seeds=5, n0=10, min_trials=10,
                  budget_per_seed=100_000_000, eval_every=25_000, eval_episodes=10, final_episodes=10,
                  width_divisor=1, bootstrap=10_000),
    "small": Scale(name="small", step_divisor=64, n_steps=256, n_envs=4, seeds=2, n0=4, min_trials=4,
                   budget_per_seed=128_000, eval_every=4096, eval_episodes=5, final_episodes=5,
                   width_divisor=4, bootstrap=2000),
    "ci": Scale(name="ci", step_divisor=1000, n_steps=64, n_envs=2, seeds=1, n0=3, min_trials=3,
                budget_per_seed=4096, eval_every=512, eval_episodes=2, final_episodes=3,
                width_divisor=16, bootstrap=200),
}
"""The scale profiles (see the README for what each reproduces and how long it takes)."""


def scale_profile(name: str) -> Scale:
    """The profile of scale `name` (one clear error for an unknown one)."""
    return SCALES[paths.check_scale(name)]


@dataclass(frozen=True)
class Approach:
    """One approach of an experiment, at full scale."""

    name: str
    """Short name, e.g. ``grown-d4`` or ``static-d4``; also its SMAC folder name."""
    arch: Arch
    """Extractor of the first stage (full-scale widths)."""
    stage_steps: tuple[int, ...]
    """Full-scale env steps of each stage."""
    envs: tuple[str, ...]
    """Environment of each stage."""
    op: str | None = None
    """Growth op between stages (None: the network never grows)."""
    multi_fidelity: bool = False
    """Tuned by successive halving with stages as budgets (else single-fidelity: all stages per trial)."""
    facade: str = "blackbox"
    """SMAC facade of a single-fidelity approach (``blackbox`` as the thesis says, or ``hpo``)."""
    fixed_from: str | None = None
    """No HPO: train only the incumbent configuration of the named approach (an ablation)."""
    hpo_of: str | None = None
    """Not tuned here: the HPO of the approach of the same name in the named experiment is this one's
    (the same runs, shared rather than run twice; its trials are read from there)."""

    @property
    def grown(self) -> bool:
        """True if the network grows between stages."""
        return self.op is not None

    @property
    def n_stages(self) -> int:
        """Number of stages (the rungs of a multi-fidelity approach)."""
        return len(self.stage_steps)


@dataclass(frozen=True)
class Experiment:
    """One experiment of the thesis: an environment setting and the approaches compared on it."""

    name: str
    """Registry name, e.g. ``deeper-room-random``."""
    family: str
    """``deeper-room``, ``wider-room``, ``deeper-ant`` or ``curriculum`` (``make`` runs one alone)."""
    env: str
    """The environment of the first stage (curricula switch later)."""
    approaches: tuple[Approach, ...]
    """Grown approaches first, then static baselines."""
    thesis_ids: tuple[str, ...] = field(default=())
    """Figures and tables of the thesis this experiment regenerates."""

    def approach(self, name: str) -> Approach:
        """The approach called `name` (one clear error listing the valid ones)."""
        for a in self.approaches:
            if a.name == name:
                return a
        valid = ", ".join(a.name for a in self.approaches)
        raise ValueError(f"unknown approach {name!r} of {self.name}; valid: {valid}")


TRAIN_STEPS = 2_000_000
"""Env steps of every agent, grown or static, at full scale (thesis 4.2.2)."""


def _grown(name: str, env: str | tuple[str, ...], arch: Arch, op: str, m: int) -> Approach:
    """Grown `m - 1` times: m stages of 2M / m steps, so that it trains the baselines' 2M in all (4.2.2;
    depth 2 grows "At 1,000,000 timesteps", Fig 5.3's text)."""
    envs = (env,) * m if isinstance(env, str) else env
    return Approach(name, arch, (TRAIN_STEPS // m,) * m, envs, op, multi_fidelity=True)


def _static(name: str, env: str, arch: Arch, stage_steps: tuple[int, ...] = (TRAIN_STEPS,),
            envs: tuple[str, ...] | None = None, hpo_of: str | None = None) -> Approach:
    return Approach(name, arch, stage_steps, envs or (env,) * len(stage_steps), hpo_of=hpo_of)


def _ablations(env: str, width: int, depth: int) -> tuple[Approach, ...]:
    """Beyond the thesis: separate growth from the multi-fidelity schedule at final depth `depth`.

    ``mf-static-d<depth>``: the same successive-halving schedule, but the final-size static network
    continues training rung to rung (multi-fidelity without growth). ``grown-d<depth>-fixed``: the
    same growth schedule with the static baseline's incumbent configuration and no HPO (growth
    without multi-fidelity).
    """
    stages = (TRAIN_STEPS // depth,) * depth
    return (
        Approach(f"mf-static-d{depth}", Arch.static(depth, width), stages, (env,) * len(stages), None, True),
        Approach(f"grown-d{depth}-fixed", Arch.static(1, width), stages, (env,) * len(stages), "deeper", True,
                 fixed_from=f"static-d{depth}"),
    )


def _deeper_room(name: str, env: str, ids: tuple[str, ...], ablations: bool = False) -> Experiment:
    d = Arch.static
    return Experiment(name, "deeper-room", env, (
        _grown("grown-d2", env, d(1, 512), "deeper", 2),
        _grown("grown-d4", env, d(1, 512), "deeper", 4),
        _static("static-d1", env, d(1, 512)),
        _static("static-d2", env, d(2, 512)),
        _static("static-d4", env, d(4, 512)),
        *(_ablations(env, 512, 4) if ablations else ()),
    ), ids)


def _wider_room(name: str, env: str, deeper: str, ids: tuple[str, ...]) -> Experiment:
    w = lambda width: Arch.static(2, width, out=512)  # noqa: E731 - hidden width, output kept at 512
    return Experiment(name, "wider-room", env, (
        _grown("grown-w1024", env, w(512), "wider", 2),
        _grown("grown-w4096", env, w(512), "wider", 4),
        # "Baseline 1" is static depth 1 (Tab A.6 repeats Tab A.3's depth-1 row; Fig 5.9-5.12: "constant
        # depths one and two"): the deeper-room experiment's HPO of the same env, not tuned twice
        _static("static-d1", env, Arch.static(1, 512), hpo_of=deeper),
        _static("static-w1024", env, w(1024)),
        _static("static-w4096", env, w(4096)),
    ), ids)


def _deeper_ant() -> Experiment:
    d = lambda depth: Arch.static(depth, 64)  # noqa: E731
    return Experiment("deeper-ant", "deeper-ant", ANT, (
        _grown("grown-d4", ANT, d(1), "deeper", 4),
        _grown("grown-d8", ANT, d(1), "deeper", 8),
        _static("static-d2", ANT, d(2)),
        _static("static-d4", ANT, d(4)),
        _static("static-d8", ANT, d(8)),
        *_ablations(ANT, 64, 4),
        *_ablations(ANT, 64, 8),
    ), ("Fig 5.14", "Fig 5.15", "Fig 5.16", "Fig 5.17", "Fig 5.18", "Fig A.11", "Tab A.7", "Tab A.8", "Tab A.9"))


def _curriculum() -> Experiment:
    d = lambda depth: Arch.static(depth, 512)  # noqa: E731
    mid, end = (1_000_000, 1_000_000), (1_500_000, 500_000)
    return Experiment("curriculum", "curriculum", ROOM10, (
        _grown("grown-d2-mid", (ROOM10, ROOM15), d(1), "deeper", 2),
        _grown("grown-d4-mid", (ROOM10, ROOM10, ROOM15, ROOM15), d(1), "deeper", 4),
        _grown("grown-d4-end", (ROOM10, ROOM10, ROOM10, ROOM15), d(1), "deeper", 4),
        _static("static-d1-mid", ROOM10, d(1), mid, (ROOM10, ROOM15)),
        _static("static-d1-end", ROOM10, d(1), end, (ROOM10, ROOM15)),
        _static("static-d2-mid", ROOM10, d(2), mid, (ROOM10, ROOM15)),
        _static("static-d4-mid", ROOM10, d(4), mid, (ROOM10, ROOM15)),
        _static("static-d4-end", ROOM10, d(4), end, (ROOM10, ROOM15)),
    ), ("Fig 5.19", "Fig 5.20", "Fig 5.21", "Fig 5.22", "Fig 5.23", "Fig A.12", "Fig A.13",
        "Tab A.10", "Tab A.11", "Tab A.12", "Tab A.13"))


EXPERIMENTS: dict[str, Experiment] = {
    e.name: e
    for e in (
        _deeper_room("deeper-room-random", ROOM10, ("Fig 5.1", "Fig 5.3", "Fig 5.6", "Fig A.1", "Fig A.5", "Tab A.1",
                                                    "Tab A.3"), ablations=True),
        _deeper_room("deeper-room-monster", MONSTER10, ("Fig 5.2", "Fig 5.4", "Fig 5.5", "Fig A.2", "Fig A.6",
                                                        "Fig A.7", "Tab A.2", "Tab A.3")),
        _wider_room("wider-room-random", ROOM10, "deeper-room-random",
                    ("Fig 5.7", "Fig 5.9", "Fig 5.10", "Fig 5.13", "Fig A.3", "Fig A.4", "Fig A.8", "Tab A.4",
                     "Tab A.6")),
        _wider_room("wider-room-monster", MONSTER10, "deeper-room-monster",
                    ("Fig 5.8", "Fig 5.11", "Fig 5.12", "Fig A.9", "Fig A.10", "Tab A.5", "Tab A.6")),
        _deeper_ant(),
        _curriculum(),
    )
}
"""Every experiment of the thesis, by name."""

FAMILIES: tuple[str, ...] = ("deeper-room", "wider-room", "deeper-ant", "curriculum")
"""Experiment families (``make reproduce FAMILY=...`` runs one alone)."""


def experiment(name: str) -> Experiment:
    """The experiment called `name` (one clear error listing the valid ones)."""
    try:
        return EXPERIMENTS[name]
    except KeyError:
        raise ValueError(f"unknown experiment {name!r}; valid: {', '.join(EXPERIMENTS)}") from None


def experiments(family: str | None = None) -> list[Experiment]:
    """All experiments, or those of one family."""
    if family is not None and family not in FAMILIES:
        raise ValueError(f"unknown family {family!r}; valid: {', '.join(FAMILIES)}")
    return [e for e in EXPERIMENTS.values() if family is None or e.family == family]


# --- from an approach at a scale to runs and trials ------------------------------------------


def _scaled_width(width: int, env: str, scale: Scale) -> int:
    """A full-scale network width at `scale`: MiniHack widths shrink, Ant keeps its (small) ones."""
    return max(1, width // scale.width_divisor) if is_minihack(env) else width


def ppo_params(env: str, config: dict[str, Any], scale: Scale) -> PPOParams:
    """PPO hyperparameters: the protocol's fixed values for `env`, the scale's rollout, `config`'s tuned ones.

    A batch size larger than the scale's rollout is clipped to it (ci only: SB3 needs batch <= rollout).
    """
    check_config(config, complete=False)  # values outside the search space are refused
    tuned = {k: config[k] for k in ("learning_rate", "ent_coef", "n_epochs", "batch_size") if k in config}
    tuned = {**tuned, "n_epochs": int(tuned.get("n_epochs", 10)), "batch_size": int(tuned.get("batch_size", 64))}
    tuned["batch_size"] = min(tuned["batch_size"], scale.rollout)
    return PPOParams.for_env(env, n_steps=scale.n_steps, n_envs=scale.n_envs, **tuned)


def run_spec(approach: Approach, config: dict[str, Any], seed: int, scale: Scale) -> RunSpec:
    """The run of one configuration and PPO seed of `approach` at `scale` (stage ends rounded by
    :meth:`Scale.boundaries`, so equal full-scale steps are equal steps at every scale)."""
    env = approach.envs[0]
    stages = tuple(
        StageSpec(name, steps, approach.op if i else None)
        for i, (name, steps) in enumerate(zip(approach.envs, scale.stage_steps(approach.stage_steps), strict=True))
    )
    return RunSpec(
        arch=Arch(tuple(_scaled_width(w, env, scale) for w in approach.arch.sizes)),
        stages=stages,
        params=ppo_params(env, config, scale),
        seed=seed,
        evaluation=EvalSpec(scale.eval_every, scale.eval_episodes, scale.final_episodes),
        width=_scaled_width(default_width(env), env, scale),
    )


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
    scale: Scale
    """At which scale."""
    runs_root: str
    """Folder of the run folders (shared by driver and workers)."""
    threads: int | None = None
    """Torch threads of the process running the trial (None: leave as is; 1 per Dask worker)."""
    device: str = "cpu"
    """``auto`` | ``cpu`` | ``cuda``: where the trial's networks live, resolved on the process running it (a GPU
    worker sees its own GPU as ``cuda``); not part of any run key."""

    def __post_init__(self) -> None:
        check_device(self.device)  # a typo fails on the driver, before any trial is sent out

    def runs(self, config: dict[str, Any], budget: int) -> list[tuple[RunSpec, int]]:
        """(run spec, stages to train) of every seed of a trial."""
        upto = budget if self.approach.multi_fidelity else self.approach.n_stages
        return [(run_spec(self.approach, config, s, self.scale), upto) for s in range(self.scale.seeds)]

    def __call__(self, config: dict[str, Any], budget: int, smac_seed: int) -> TrialResult:
        check_config(config)  # a configuration outside the search space is refused before anything runs
        runs = self.runs(config, budget)
        client = _worker_client()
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
    return train(spec, runs_root, upto=upto, progress=False, device=device)


def _worker_client() -> Any | None:
    """``distributed.worker_client()`` when this runs inside a Dask worker's task, else None."""
    try:
        from distributed import get_worker, worker_client
    except ImportError:
        return None
    try:
        get_worker()
    except ValueError:  # not on a worker
        return None
    return worker_client()


def _trial_steps(result: RunResult, multi_fidelity: bool) -> int:
    stages = result.stages[-1:] if multi_fidelity else result.stages
    return sum(s.step_end - s.step_start for s in stages)




def _record_trial(store: Store, exp: Experiment, fn: TrialFunction, rec: TrialRecord) -> None:
    """Driver side: record a finished trial and its runs (read back from their run folders)."""
    keys = []
    for spec, upto in fn.runs(rec.config, rec.budget):
        record(store, spec, load_result(spec, fn.runs_root, upto))
        keys.append(spec.key)
    r = rec.result
    # a crashed trial's cost (NaN) is stored as the crash cost SMAC was told; its status says crashed
    cost = r.cost if math.isfinite(r.cost) else hpo_settings(fn.approach, fn.scale).crash_cost
    store.write_trial(TrialRow(
        exp.name, fn.approach.name, rec.index, rec.config_id, json.dumps(rec.config, sort_keys=True), rec.budget,
        rec.bracket, rec.seed, rec.origin, rec.surrogate_budget, cost, json.dumps(r.seed_costs), r.env_steps,
        rec.wall_time, r.status, json.dumps(keys),
    ))


def open_store(scale: str) -> Store:
    """The scale's results store."""
    return Store(paths.db_path(scale))


def rung_schedule(m: int, scale: Scale) -> tuple[int, ...]:
    """Configurations per rung: floor(n0 / eta**i) for i < m, at least 1 (full scale: the thesis's
    [10, 7, 5, 4], [10, 7], [10, 7, 5, 4, 3, 2, 2, 1])."""
    return tuple(max(1, math.floor(scale.n0 / scale.eta**i + 1e-9)) for i in range(m))


def static_trials(approach: Approach, scale: Scale) -> int:
    """Trials a single-fidelity approach gets at `scale`: its env budget per seed over one trial's
    steps, to the nearest (full scale: 100M / 2,007,040 = 50, the thesis's 50 trials)."""
    return max(1, round(scale.budget_per_seed / scale.boundaries(approach.stage_steps)[-1]))


def hpo_settings(approach: Approach, scale: Scale) -> HPOSettings:
    """SMAC settings of one approach at `scale`.

    A static baseline tells SMAC its real number of trials, so that SMAC's default initial design is
    its own ``max_ratio`` (25%) share of them (full scale: 12 of 50 trials; it was 32 of 50 when
    SMAC was told 10,000). A grown approach refits its surrogate once per bracket, before the
    bracket's first rung is drawn (``retrain_after`` = the first rung's size), so that no
    configuration of a bracket comes from a fit older than the previous bracket's results.
    """
    mf = approach.multi_fidelity
    schedule = rung_schedule(approach.n_stages, scale) if mf else None
    return HPOSettings(
        facade="multi_fidelity" if mf else approach.facade,
        schedule=schedule,
        min_trials=scale.min_trials,
        env_budget_per_seed=scale.budget_per_seed,
        n_seeds=scale.seeds,
        max_trials=HPOSettings.max_trials if mf else static_trials(approach, scale),
        seed=0,
        retrain_after=schedule[0] if schedule else None,
        static_batch=scale.static_batch,
    )


def run_approach(
    exp: Experiment, approach: Approach, scale: str, n_workers: int = 1, dask_client: Any | str | None = None,
    progress: bool = True, device: str = "cpu", report: MatrixProgress | None = None,
) -> HPOResult:
    """Tune one approach of `exp` at `scale` (resumes where an interrupted call stopped).

    Trials run in this process, or on Dask when `n_workers` > 1 or a client / scheduler address
    is given (one torch thread per worker). Only this process writes the store. `device` (``auto`` |
    ``cpu`` | ``cuda``) is where each trial's networks live, resolved where the trial runs.
    """
    prof = scale_profile(scale)
    store = open_store(scale)
    parallel = n_workers > 1 or dask_client is not None
    fn = TrialFunction(approach, prof, str(paths.runs_dir(scale)), threads=1 if parallel else None, device=device)
    job = f"{exp.name}/{approach.name}"

    def on_trial(rec: TrialRecord) -> None:
        _record_trial(store, exp, fn, rec)
        if report is not None:
            report.trial(job, rec.result.env_steps, rec.replayed)

    result = run_hpo(
        fn, hpo_settings(approach, prof), paths.smac_dir(scale) / exp.name, approach.name,
        on_trial=on_trial, n_workers=n_workers, dask_client=dask_client, progress=progress,
    )
    if report is not None:
        report.finished(job, len(result.records), result.incumbent_cost, result.env_steps_per_seed)
    return result


def run_fixed(exp: Experiment, approach: Approach, scale: str, config: dict[str, Any],
              progress: bool = True, device: str = "cpu", report: MatrixProgress | None = None) -> HPOResult:
    """Train one fixed configuration through every stage of `approach` (no HPO); every stage is
    recorded as a trial at its budget, so that it plots beside the tuned approaches."""
    prof = scale_profile(scale)
    store = open_store(scale)
    fn = TrialFunction(approach, prof, str(paths.runs_dir(scale)), device=device)
    records = []
    for budget in tqdm(range(1, approach.n_stages + 1), desc=f"{exp.name}/{approach.name}", disable=not progress):
        t0 = time.time()
        res = fn(config, budget, 0)
        rec = TrialRecord(budget - 1, config, config_id(config), budget, 0, res, t0, time.time(), 0,
                          f"fixed: incumbent of {approach.fixed_from}", None)
        _record_trial(store, exp, fn, rec)
        records.append(rec)
        if report is not None:
            report.trial(f"{exp.name}/{approach.name}", res.env_steps, False)
    result = HPOResult(tuple(records), config, records[-1].result.cost,
                       sum(r.result.env_steps_per_seed for r in records), False, paths.runs_dir(scale))
    if report is not None:
        report.finished(f"{exp.name}/{approach.name}", len(records), result.incumbent_cost,
                        result.env_steps_per_seed)
    return result


def tuned_in(exp: Experiment, approach: Approach) -> tuple[Experiment, Approach]:
    """Where `approach` of `exp` is tuned: itself, or the experiment whose HPO it shares (``hpo_of``)."""
    if approach.hpo_of is None:
        return exp, approach
    source = experiment(approach.hpo_of)
    shared = source.approach(approach.name)
    if (shared.arch, shared.stage_steps, shared.envs) != (approach.arch, approach.stage_steps, approach.envs):
        raise ValueError(f"{exp.name}/{approach.name} shares the HPO of {source.name}, which trains something else")
    return source, shared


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
    """The matrix's progress reporter, after its first line: what will run and how long it should take."""
    prof = scale_profile(scale)
    totals = {f"{e.name}/{a.name}": hpo_settings(a, prof).env_budget_total for e, a in jobs}
    totals |= {f"{e.name}/{a.name}": prof.boundaries(a.stage_steps)[-1] * prof.seeds for e, a in fixed}
    report = MatrixProgress(scale, totals, n_workers)
    stages = open_store(scale).frame("stages")
    measured = store_rate(list(zip(stages["step_end"] - stages["step_start"], stages["wall_s"], strict=True)),
                          n_workers) if len(stages) else None
    rate, source = (measured, "this store's finished stages") if measured else (
        MEASURED_STEPS_PER_S[scale], "measured here on 2026-12-16, 2 workers")
    shipped = paths.ROOT / "results" / scale
    covered = f"shipped results in {shipped} are not used yet" if shipped.is_dir() else "no shipped results"
    what = f"{len(exps)} experiment(s), {len(jobs)} HPO(s) + {len(fixed)} fixed-configuration run(s)"
    report.announce(what, rate, source, covered)
    return report


def _run_parallel(jobs: list[tuple[Experiment, Approach]], scale: str, n_workers: int, scheduler: str | None,
                  progress: bool, device: str = "cpu", report: MatrixProgress | None = None,
                  ) -> dict[tuple[str, str], HPOResult]:
    from concurrent.futures import ThreadPoolExecutor

    from distributed import Client, LocalCluster

    cluster = None if scheduler else LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True,
                                                  dashboard_address=None)
    client = Client(scheduler or cluster)
    workers = max(n_workers, len(client.scheduler_info().get("workers", {})))
    try:
        with ThreadPoolExecutor(max_workers=len(jobs)) as pool:
            futures = {(e.name, a.name): pool.submit(run_approach, e, a, scale, workers, client, progress, device,
                                                     report) for e, a in jobs}
            return {k: f.result() for k, f in futures.items()}
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def run_experiment(
    name: str, scale: str, n_workers: int = 1, scheduler: str | None = None, progress: bool = True,
    device: str = "cpu",
) -> dict[str, HPOResult]:
    """Tune every approach of experiment `name` at `scale`; returns the HPO result per approach."""
    return {a: r for (_, a), r in run_matrix([name], scale, n_workers, scheduler, progress, device=device).items()}


def timeline(approach: Approach, scale: Scale) -> dict[str, tuple[int, ...]]:
    """The approach's growth and env-switch timesteps at `scale` (vertical lines in plots)."""
    at = scale.boundaries(approach.stage_steps)[:-1]
    grow = tuple(at) if approach.grown else ()
    switch = tuple(t for i, t in enumerate(at, 1) if approach.envs[i] != approach.envs[i - 1])
    return {"growth": grow, "switch": switch}


