"""PPO's hyperparameters: the protocol's fixed values (:class:`PPOParams`) and the tuned ones' search space.

The search space (thesis Table 4.1) is defined here, once, beside the parameters it tunes; the HPO
(:mod:`growlib.hpo`) is generic and receives it, as SMAC's ``Scenario`` receives its configuration space.
:meth:`PPOParams.from_config` turns a configuration of it into a run's parameters.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields, replace
from typing import Any

from ConfigSpace import Categorical, ConfigurationSpace, Float, Integer

from growlib import checks
from growlib.envs import is_minihack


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


TUNED: tuple[str, ...] = tuple(search_space().keys())
"""Names of the tuned :class:`PPOParams` fields (the search space's names)."""


@dataclass(frozen=True)
class PPOParams:
    """PPO hyperparameters: the four tuned ones first, then the protocol's fixed values.

    The fixed values are the thesis's (4.2.2): "the default values provided by Stable-Baselines3 for
    MiniHack and well-performing defaults reported by Raffin, 2020 for Ant", i.e. rl-baselines3-zoo's
    Ant entry: SB3's defaults with ``VecNormalize`` on observations and rewards. (The authors' code
    differed: MiniHack without advantage normalisation; Ant with vf_coef 0.001 and no VecNormalize.)
    """

    learning_rate: float = 3e-4
    """Adam step size (tuned: uniform [1e-4, 1e-2], Table 4.1)."""
    ent_coef: float = 0.0
    """Entropy bonus (tuned: uniform [0, 0.3])."""
    n_epochs: int = 10
    """Epochs per update (tuned: int [5, 20])."""
    batch_size: int = 64
    """Minibatch size (tuned: {32, 64, 128, 256})."""
    n_steps: int = 2048
    """Rollout length per env per update."""
    n_envs: int = 5
    """Parallel training envs."""
    gamma: float = 0.99
    """Discount."""
    gae_lambda: float = 0.95
    """GAE lambda."""
    clip_range: float = 0.2
    """PPO clip."""
    max_grad_norm: float = 0.5
    """Gradient clipping."""
    vf_coef: float = 0.5
    """Value loss weight."""
    normalize_advantage: bool = True
    """Advantage normalisation (SB3's default)."""
    normalize_env: bool = False
    """``VecNormalize`` on observations and rewards (Ant: True). Its statistics are part of the agent: saved in
    every checkpoint, carried through growth, frozen in evaluations."""

    def __post_init__(self) -> None:
        own = "PPOParams"
        checks.real(own, "learning_rate", self.learning_rate, 0.0, lo_open=True)
        checks.real(own, "ent_coef", self.ent_coef, 0.0)
        checks.integer(own, "n_epochs", self.n_epochs, 1)
        checks.integer(own, "n_steps", self.n_steps, 1)
        checks.integer(own, "n_envs", self.n_envs, 1)
        # SB3 normalises advantages within a minibatch (batch 1: NaN std) and needs batch <= rollout
        checks.integer(own, "batch_size", self.batch_size, 2, max(2, self.n_steps * self.n_envs))
        checks.real(own, "gamma", self.gamma, 0.0, 1.0, lo_open=True)
        checks.real(own, "gae_lambda", self.gae_lambda, 0.0, 1.0)
        checks.real(own, "clip_range", self.clip_range, 0.0, lo_open=True)
        checks.real(own, "max_grad_norm", self.max_grad_norm, 0.0, lo_open=True)
        checks.real(own, "vf_coef", self.vf_coef, 0.0)
        checks.flag(own, "normalize_advantage", self.normalize_advantage)
        checks.flag(own, "normalize_env", self.normalize_env)

    @classmethod
    def for_env(cls, env_name: str, **overrides: Any) -> PPOParams:
        """The protocol's fixed values for `env_name` (thesis 4.2.2), with `overrides` applied."""
        base = cls() if is_minihack(env_name) else cls(normalize_env=True)
        return replace(base, **overrides)

    def sb3_kwargs(self) -> dict[str, Any]:
        """Keyword arguments for ``stable_baselines3.PPO``."""
        kw = asdict(self)
        kw.pop("n_envs")
        kw.pop("normalize_env")
        return kw

    @classmethod
    def from_config(cls, env_name: str, config: Mapping[str, Any], *, n_steps: int, n_envs: int) -> PPOParams:
        """The protocol's values for `env_name` with the rollout `n_steps` x `n_envs` and `config`'s tuned ones
        (a partial configuration keeps the defaults of the names it lacks).

        A batch size larger than the rollout is clipped to it (ci only: SB3 needs batch <= rollout).
        """
        checks.check_config(config, search_space(), complete=False)  # values outside the space are refused
        defaults = {f.name: f.default for f in fields(cls)}
        tuned = {k: config.get(k, defaults[k]) for k in TUNED}
        tuned["n_epochs"], tuned["batch_size"] = int(tuned["n_epochs"]), int(tuned["batch_size"])
        tuned["batch_size"] = min(tuned["batch_size"], n_steps * n_envs)
        return cls.for_env(env_name, n_steps=n_steps, n_envs=n_envs, **tuned)
