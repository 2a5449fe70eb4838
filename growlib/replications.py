"""The thesis's headlines, replicated with its own incumbents: no HPO, fixed configurations, full length.

A :class:`Replication` is one headline of the thesis (grown beats static of the same size) tested without an HPO,
from the incumbent configurations the thesis lists per approach, at the thesis's own stage lengths: each
approach trained and evaluated as :mod:`growlib.experiments` defines it at a scale profile (``full``: the
thesis's; ``ci``: the same code path with tiny steps, for the tests). :data:`REPLICATIONS` holds them:

- ``ant``: Ant's network grown to depth 8 beats the static depth-8 network by up to 72% (Fig 5.15, 5.16), with
  Tab A.9's incumbents: grown-d8 (8 stages of ~250k, Net2Deeper after each) against static-d8 (2M), and grown-d4
  (4 x ~500k) against static-d4;
- ``room``: grown beats static of the same size by 48% on MiniHack Room (Fig 5.1, A.1), on Room Random 10x10
  with Tab A.3's incumbents: grown-d4 (4 x ~500k) against static-d4 (2M), and grown-d2 (2 x ~1M) against
  static-d2.

Each has settings of PPO's fixed values, part of every run's identity (its :class:`~growlib.specs.RunSpec`):
``a``, the authors' code, which produced the thesis's numbers (Ant: vf_coef 0.001, no VecNormalize, advantage
normalisation on, no contact cost and the 27-dim observation as everywhere in growlib; MiniHack: no advantage
normalisation), and ``b``, the thesis's text (SB3's defaults; Ant with VecNormalize: growlib's protocol), on the
deepest pair only.

Runs are the unit of work and of shipping (:func:`runs`); :mod:`growlib.replicate` trains them, :mod:`growlib.ship`
ships and verifies them, :mod:`growlib.archive` reads them back. Every function takes the replication by its key
(``exp``, default ``ant``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any, Literal

from growlib.experiments import ScaleProfile, experiment
from growlib.plans import run_spec, timeline
from growlib.specs import RunSpec


@dataclass(frozen=True)
class Setting:
    """One setting of PPO's fixed values and the pairs and seeds run in it."""

    name: str
    """``a`` or ``b``."""
    description: str
    """What it is, in a line."""
    overrides: dict[str, Any]
    """:class:`~growlib.params.PPOParams` fields changed from growlib's protocol values."""
    pairs: tuple[tuple[str, str], ...]
    """(grown, static of the same size) approach names, in campaign order."""
    seeds: int
    """PPO seeds per arm at full scale (other scales: at most the profile's)."""
    references: tuple[str, ...] = ()
    """Static approaches run beside the pairs without a grown partner (Room's static-d1, Tab A.3's Baseline 1)."""
    controls: tuple[tuple[str, str], ...] = ()
    """(approach, donor) arms: `approach` trained with the donor approach's incumbent hyperparameters, which with
    the two arms of a pair make a 2 x 2 of schedule x hyperparameters (see :func:`arm_name`)."""

    @property
    def arms(self) -> tuple[tuple[str, str], ...]:
        """Every (approach, hyperparameters' approach) of the setting: the pairs' (grown before static), the
        references', then the controls'."""
        own = [(a, a) for pair in self.pairs for a in pair] + [(a, a) for a in self.references]
        return (*own, *self.controls)


def arm_name(approach: str, donor: str) -> str:
    """An arm's name, its folder below the setting: the approach itself, or ``<approach>@<donor>`` for `approach`
    trained with `donor`'s incumbent hyperparameters (``static-d4@grown-d4``)."""
    return approach if approach == donor else f"{approach}@{donor}"


def arm_parts(arm: str) -> tuple[str, str]:
    """(approach, donor) of an arm name: the inverse of :func:`arm_name`."""
    approach, _, donor = arm.partition("@")
    return approach, donor or approach


@dataclass(frozen=True)
class Replication:
    """One headline of the thesis replicated with the thesis's own incumbents, no HPO."""

    name: str
    """Its folder under ``results/`` (``replicate-ant``), written into every MANIFEST."""
    experiment: str
    """The experiment of the matrix (:func:`growlib.experiments.experiment`) whose approaches are replicated."""
    incumbents: dict[str, dict[str, Any]]
    """The thesis's incumbent configuration (its four tuned values) of each grown and static approach."""
    settings: dict[str, Setting]
    """Its settings of PPO's fixed values by name, in campaign order (the first pair of ``a`` is the headline)."""
    description: str
    """What it replicates, in a line (its table's caption)."""
    thesis_costs: Literal["ant_cost", "room_random_cost"]
    """The key of :data:`growlib.thesis.THESIS_REFERENCE` holding the thesis's final cost per approach."""
    chars_input: str = "dense"
    """MiniHack's input layer of every run (:attr:`growlib.specs.RunSpec.chars_input`; Ant has none: ``dense``)."""

    @property
    def stem(self) -> str:
        """Its figures' and tables' file-name prefix (``replicate_ant``)."""
        return self.name.replace("-", "_")

    @property
    def env(self) -> str:
        """Its experiment's environment, as a title names it (``Room Random 10x10``)."""
        return experiment(self.experiment).env.replace("-", " ")


_ANT = Replication(
    name="replicate-ant",
    experiment="deeper-ant",
    incumbents={
        # thesis Tab A.9 ("selected hyperparameter configurations for Ant"), row by row
        "static-d2": {"batch_size": 256, "ent_coef": 0.0020, "learning_rate": 0.0001, "n_epochs": 8},  # Baseline 2
        "static-d4": {"batch_size": 64, "ent_coef": 0.0017, "learning_rate": 0.0001, "n_epochs": 6},  # Baseline 4
        "static-d8": {"batch_size": 32, "ent_coef": 0.0017, "learning_rate": 0.0006, "n_epochs": 5},  # Baseline 8
        "grown-d4": {"batch_size": 32, "ent_coef": 0.0010, "learning_rate": 0.0001, "n_epochs": 5},  # Grow 4
        "grown-d8": {"batch_size": 256, "ent_coef": 0.0028, "learning_rate": 0.0001, "n_epochs": 12},  # Grow 8
    },
    settings={
        "a": Setting("a", "the authors' code: vf_coef 0.001, no VecNormalize",
                     {"vf_coef": 0.001, "normalize_env": False},
                     (("grown-d8", "static-d8"), ("grown-d4", "static-d4")), 5,
                     # growth or hyperparameters? the depth-4 pair's 2 x 2 (schedule x Tab A.9 values)
                     controls=(("static-d4", "grown-d4"), ("grown-d4", "static-d4"))),
        "b": Setting("b", "the thesis's text: SB3 defaults with VecNormalize", {}, (("grown-d8", "static-d8"),), 5),
    },
    description="Ant headline replicated with Tab A.9's incumbents",
    thesis_costs="ant_cost",
)
"""Ant: grown-d8 beats static-d8 by up to 72% (Fig 5.15, 5.16); the depth-8 pair of ``a`` is the headline."""

_ROOM = Replication(
    name="replicate-room",
    experiment="deeper-room-random",
    incumbents={
        # thesis Tab A.3 ("selected hyperparameter configurations for Net2DeeperNet"), its "Room" rows
        "static-d1": {"batch_size": 32, "ent_coef": 0.0011, "learning_rate": 0.00014, "n_epochs": 5},  # Baseline 1
        "static-d2": {"batch_size": 128, "ent_coef": 0.0010, "learning_rate": 0.00031, "n_epochs": 8},  # Baseline 2
        "static-d4": {"batch_size": 256, "ent_coef": 0.0013, "learning_rate": 0.00017, "n_epochs": 16},  # Baseline 4
        "grown-d2": {"batch_size": 32, "ent_coef": 0.0005, "learning_rate": 0.00020, "n_epochs": 10},  # Grow 2
        "grown-d4": {"batch_size": 32, "ent_coef": 0.0019, "learning_rate": 0.00010, "n_epochs": 8},  # Grow 4
    },
    settings={
        # PROTOCOL.md: the authors' code ran MiniHack with normalize_advantage False
        "a": Setting("a", "the authors' code: no advantage normalisation", {"normalize_advantage": False},
                     (("grown-d4", "static-d4"), ("grown-d2", "static-d2")), 5,
                     references=("static-d1",), controls=(("static-d4", "grown-d4"),)),
        "b": Setting("b", "the thesis's text: SB3 defaults", {}, (("grown-d4", "static-d4"),), 3),
    },
    description="Room Random 10x10 headline replicated with Tab A.3's incumbents",
    thesis_costs="room_random_cost",
    chars_input="sparse",  # the same network as dense, ~3x faster at full width (issue 28)
)
"""MiniHack Room Random 10x10: grown beats static of the same size by 48% (Fig 5.1, A.1); the depth-4 pair of
``a`` is the headline (Fig A.1's)."""

REPLICATIONS: dict[str, Replication] = {"ant": _ANT, "room": _ROOM}
"""Every replication by key (``--exp``), Ant's first."""

def replication(exp: str = "ant") -> Replication:
    """The replication of key `exp`; one clear error naming the valid keys for another."""
    if exp not in REPLICATIONS:
        raise ValueError(f"unknown replication {exp!r}; valid: {', '.join(REPLICATIONS)}")
    return REPLICATIONS[exp]


@dataclass(frozen=True)
class ReplicationRun:
    """One (setting, approach, seed) run of a replication."""

    exp: str
    """The key of its replication in :data:`REPLICATIONS`."""
    setting: str
    approach: str
    """The approach of the matrix trained (its architecture and growth schedule)."""
    seed: int
    spec: RunSpec
    donor: str = ""
    """The approach whose incumbent hyperparameters it is trained with ("": its own)."""

    @property
    def arm(self) -> str:
        """Its arm (:func:`arm_name`): the approach, or ``<approach>@<donor>`` for a control."""
        return arm_name(self.approach, self.donor or self.approach)

    @property
    def label(self) -> str:
        """``<setting>/<arm>/seed<k>``: its folder below the shipped scale folder."""
        return f"{self.setting}/{self.arm}/seed{self.seed}"


def _pairs_checked(rep: Replication, setting: Setting) -> None:
    exp = experiment(rep.experiment)
    for grown, static in setting.pairs:
        same = exp.same_size_static(grown)
        if same is None or same.name != static:
            raise ValueError(f"{rep.name} setting {setting.name}: {static} is not the same-size static of {grown} "
                             f"in {rep.experiment}")


def runs(profile: ScaleProfile, settings: Iterable[str] | None = None, exp: str = "ant") -> list[ReplicationRun]:
    """Every run of replication `exp` at the scale of `profile`, in campaign order (setting by setting, pair by
    pair, seed by seed, grown before static)."""
    rep = replication(exp)
    matrix_exp = experiment(rep.experiment)
    out = []
    for name in settings or rep.settings:
        if name not in rep.settings:
            raise ValueError(f"unknown setting {name!r}; valid: {', '.join(rep.settings)}")
        setting = rep.settings[name]
        _pairs_checked(rep, setting)
        seeds = setting.seeds if profile.name == "full" else min(setting.seeds, profile.seeds)
        # the first pair seed by seed (grown before static), each reference and control arm seed by seed, then the
        # other pairs (Room: the headline pair and its reference and control before the depth-2 pair)
        pairs = [[(a, a) for a in pair] for pair in setting.pairs]
        groups = pairs[:1] + [[arm] for arm in setting.arms[2 * len(setting.pairs):]] + pairs[1:]
        for group in groups:
            for seed in range(seeds):
                for approach, donor in group:
                    spec = run_spec(matrix_exp.approach(approach), rep.incumbents[donor], seed, profile)
                    spec = dataclasses.replace(spec, params=dataclasses.replace(spec.params, **setting.overrides),
                                               chars_input=rep.chars_input)
                    out.append(ReplicationRun(exp, name, approach, seed, spec, "" if donor == approach else donor))
    return out


def growth_steps(approach: str, profile: ScaleProfile, exp: str = "ant") -> tuple[int, ...]:
    """The env steps at which `approach` (or an arm of it, :func:`arm_name`) of replication `exp` grows at `profile`
    (vertical lines in the curves)."""
    name = arm_parts(approach)[0]
    return timeline(experiment(replication(exp).experiment).approach(name), profile)["growth"]
