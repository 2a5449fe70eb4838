"""What an approach of the matrix runs at a scale profile: its run specs, rung schedule, trial count, growth and
switch timeline, and the settings its HPO is given.

Pure functions of an :class:`~growlib.experiments.Approach` and a :class:`~growlib.experiments.ScaleProfile`
(:mod:`growlib.experiments` is the matrix, this module its plan at a scale); :mod:`growlib.runner` runs them,
:mod:`growlib.archive` and :mod:`growlib.hpo_store` read finished ones back by them.
"""

from __future__ import annotations

from typing import Any

from growlib.envs import is_minihack
from growlib.experiments import Approach, ScaleProfile
from growlib.nets import Arch, default_width
from growlib.params import PPOParams
from growlib.specs import EvalSpec, RunSpec, StageSpec
from growlib.tuning import HPOSettings, rung_sizes


def _scaled_width(width: int, env: str, profile: ScaleProfile) -> int:
    """A full-scale network width at `profile`: MiniHack widths shrink, Ant keeps its (small) ones."""
    return max(1, width // profile.width_divisor) if is_minihack(env) else width


def run_spec(approach: Approach, config: dict[str, Any], seed: int, profile: ScaleProfile) -> RunSpec:
    """The run of one configuration and PPO seed of `approach` at `profile` (stage ends rounded by
    :meth:`ScaleProfile.boundaries`, so equal full-scale steps are equal steps at every scale)."""
    env = approach.envs[0]
    stages = tuple(
        StageSpec(name, steps, approach.op if i else None)
        for i, (name, steps) in enumerate(zip(approach.envs, profile.stage_steps(approach.stage_steps), strict=True))
    )
    return RunSpec(
        arch=Arch(tuple(_scaled_width(w, env, profile) for w in approach.arch.sizes)),
        stages=stages,
        params=PPOParams.from_config(env, config, n_steps=profile.n_steps, n_envs=profile.n_envs),
        seed=seed,
        evaluation=EvalSpec(profile.eval_every, profile.eval_episodes, profile.final_episodes, profile.eval_horizon),
        width=_scaled_width(default_width(env), env, profile),
    )


def rung_schedule(approach: Approach, profile: ScaleProfile) -> tuple[int, ...]:
    """Configurations per rung of a multi-fidelity approach at `profile` (:func:`growlib.tuning.rung_sizes` of its
    stages, the profile's n0 and eta; full scale: the thesis's [10, 7, 5, 4], [10, 7], [10, 7, 5, 4, 3, 2, 2, 1])."""
    return rung_sizes(approach.n_stages, profile.n0, profile.eta)


def static_trials(approach: Approach, profile: ScaleProfile) -> int:
    """Trials a single-fidelity approach gets at `profile`: its env budget per seed over one trial's
    steps, to the nearest (full scale: 100M / 2,007,040 = 50, the thesis's 50 trials)."""
    return max(1, round(profile.budget_per_seed / profile.boundaries(approach.stage_steps)[-1]))


def timeline(approach: Approach, profile: ScaleProfile) -> dict[str, tuple[int, ...]]:
    """The approach's growth and env-switch timesteps at `profile` (vertical lines in plots)."""
    at = profile.boundaries(approach.stage_steps)[:-1]
    grow = tuple(at) if approach.grown else ()
    switch = tuple(t for i, t in enumerate(at, 1) if approach.envs[i] != approach.envs[i - 1])
    return {"growth": grow, "switch": switch}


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
