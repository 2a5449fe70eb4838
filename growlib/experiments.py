"""The thesis's experiment matrix, by name, with ci / small / full scale profiles.

An :class:`Experiment` is one environment setting with its approaches: grown networks tuned by
size-as-fidelity successive halving, and static final-size baselines tuned by single-fidelity
SMAC under the same budget of env interactions per seed. The full profile uses the thesis's
numbers (../shared/reference/PROTOCOL.md); ``small`` and ``ci`` shrink every axis at once:
steps per stage, PPO rollout, seeds, configurations per rung, the env-interaction budget,
evaluation frequency and episodes, bootstrap resamples and the MiniHack network width
(Ant's network is small already and keeps its width).

Pure data: the scale profiles, the approaches and which are compared with which
(:meth:`Experiment.same_size_static`, :meth:`Experiment.ablations`). What an approach runs at a scale (its run
specs, rung schedule, trial count and HPO settings) is :mod:`growlib.plans`'s; :mod:`growlib.runner` runs it.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

from growlib import paths
from growlib.nets import Arch
from growlib.specs import RunSpec

_WIDEN_FACTOR: int = next(f.default for f in dataclasses.fields(RunSpec) if f.name == "widen_factor")
"""How much every Net2WiderNet growth of the matrix widens (RunSpec's default; the matrix sets no other)."""

ROOM10, MONSTER10, ROOM15, ANT = "Room-Random-10x10", "Room-Monster-10x10", "Room-Random-15x15", "Ant"


@dataclass(frozen=True)
class ScaleProfile:
    """One scale profile: how much every axis of the protocol shrinks (its fields are documented here, once)."""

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
    eval_horizon: int | None = None
    """Most env steps of an evaluation episode (:attr:`growlib.specs.EvalSpec.horizon`; None: the env's own limit).
    ci and small cap it at 200 / 300, which leaves MiniHack's 200- and 300-step rooms as they are (ci: 15x15 at
    200) and shortens Ant's 1000-step episodes: uncapped, Ant's evaluations took 11x the env steps of its training
    at ci and up to 2.4x at small (5 + 5 episodes per 4,096-step stage)."""
    static_batch: int = 2
    """Static baselines: configurations SMAC proposes before it is told their results (they can run in
    parallel; results depend on this, never on the number of workers)."""
    probe_levels: int = 100
    """Held-out levels a probe of a finished MiniHack run plays in each mode (:mod:`growlib.probes`; not part of
    any run)."""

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


PROFILES: dict[str, ScaleProfile] = {
    "full": ScaleProfile(name="full", step_divisor=1, n_steps=2048, n_envs=5, seeds=5, n0=10, min_trials=10,
                  budget_per_seed=100_000_000, eval_every=25_000, eval_episodes=10, final_episodes=10,
                  width_divisor=1, bootstrap=10_000),
    "small": ScaleProfile(name="small", step_divisor=64, n_steps=256, n_envs=4, seeds=2, n0=4, min_trials=4,
                   budget_per_seed=128_000, eval_every=4096, eval_episodes=5, final_episodes=5,
                   eval_horizon=300, width_divisor=4, bootstrap=2000),
    "ci": ScaleProfile(name="ci", step_divisor=1000, n_steps=64, n_envs=2, seeds=1, n0=3, min_trials=3,
                budget_per_seed=4096, eval_every=512, eval_episodes=2, final_episodes=3,
                eval_horizon=200, width_divisor=16, bootstrap=200, probe_levels=6),
}
"""The scale profiles (docs/scales.md says what each reproduces and how long it takes)."""


def get_profile(scale: str) -> ScaleProfile:
    """The profile of the scale called `scale` (one clear error for an unknown one). Throughout growlib a
    ``scale`` is such a name, a ``profile`` the object."""
    return PROFILES[paths.check_scale(scale)]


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

    @property
    def top_budget(self) -> int:
        """The budget its incumbent is chosen on: the last rung (multi-fidelity), 1 (single-fidelity)."""
        return self.n_stages if self.multi_fidelity else 1

    @property
    def final_arch(self) -> Arch:
        """The extractor after its last growth (Net2WiderNet by :attr:`growlib.specs.RunSpec.widen_factor`'s default,
        as every run of the matrix grows)."""
        arch = self.arch
        for _ in range(self.n_stages - 1 if self.grown else 0):
            arch = arch.deeper() if self.op == "deeper" else arch.wider(_WIDEN_FACTOR)
        return arch

    @property
    def role(self) -> str:
        """``grown`` (tuned by size-as-fidelity), ``static`` (the single-fidelity baseline), ``mf-static`` (the
        schedule without growth) or ``grown-fixed`` (growth with a baseline's incumbent, no HPO)."""
        if self.grown:
            return "grown-fixed" if self.fixed_from is not None else "grown"
        return "mf-static" if self.multi_fidelity else "static"

    def switches(self) -> tuple[int, ...]:
        """Full-scale env steps at which its environment changes (a curriculum's switch)."""
        ends = [sum(self.stage_steps[: i + 1]) for i in range(self.n_stages)]
        return tuple(ends[i - 1] for i in range(1, self.n_stages) if self.envs[i] != self.envs[i - 1])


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
    """Grown approaches first, then static baselines, then the beyond-thesis ablations."""
    thesis_ids: tuple[str, ...] = field(default=())
    """Figures and tables of the thesis this experiment regenerates."""

    def approach(self, name: str) -> Approach:
        """The approach called `name` (one clear error listing the valid ones)."""
        for a in self.approaches:
            if a.name == name:
                return a
        valid = ", ".join(a.name for a in self.approaches)
        raise ValueError(f"unknown approach {name!r} of {self.name}; valid: {valid}")

    def of_role(self, role: str) -> tuple[Approach, ...]:
        """Its approaches of one :attr:`Approach.role`, in matrix order."""
        return tuple(a for a in self.approaches if a.role == role)

    def same_size_static(self, name: str) -> Approach | None:
        """The static baseline of the final size of approach `name`, on the same curriculum (the thesis's
        "static network of the same size"); None when the matrix has none."""
        a = self.approach(name)
        return next((s for s in self.of_role("static")
                     if s.arch == a.final_arch and s.switches() == a.switches() and s.envs[-1] == a.envs[-1]), None)

    def ablations(self, name: str) -> tuple[Approach, ...]:
        """The beyond-thesis ablations of grown approach `name`: the same schedule without growth (``mf-static``)
        and the same growth with its same-size baseline's incumbent (``grown-fixed``); empty when it has none."""
        a = self.approach(name)
        static = self.same_size_static(name)
        mf = [m for m in self.of_role("mf-static")
              if (m.arch, m.stage_steps, m.envs) == (a.final_arch, a.stage_steps, a.envs)]
        same = (a.arch, a.stage_steps, a.envs, a.op)
        source = None if static is None else static.name
        fixed = [f for f in self.of_role("grown-fixed") if (f.arch, f.stage_steps, f.envs, f.op) == same
                 and source is not None and f.fixed_from == source]
        return (*mf, *fixed)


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




def tuned_in(exp: Experiment, approach: Approach) -> tuple[Experiment, Approach]:
    """Where `approach` of `exp` is tuned: itself, or the experiment whose HPO it shares (``hpo_of``)."""
    if approach.hpo_of is None:
        return exp, approach
    source = experiment(approach.hpo_of)
    shared = source.approach(approach.name)
    if (shared.arch, shared.stage_steps, shared.envs) != (approach.arch, approach.stage_steps, approach.envs):
        raise ValueError(f"{exp.name}/{approach.name} shares the HPO of {source.name}, which trains something else")
    return source, shared
