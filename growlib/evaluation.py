"""Evaluating an agent during and after a stage: deterministic-policy episodes, dormancy, divergence.

:class:`Evaluator` plays a fixed set of episodes (one env per episode, batched) with the policy's
deterministic action, as every recorded evaluation does (SB3's ``EvalCallback`` default and the thesis authors'
code), or with another :data:`Actor` (:func:`policy_actor` sampling from the policy, :func:`uniform_actor`);
:func:`dormancy` measures the extractor's dormant units on what the policy saw; :class:`StageCallback` runs both
periodically inside SB3's ``learn`` and stops a stage whose parameters stop being finite. Nothing here knows
about run specs: :mod:`growlib.train` passes plain values.
"""

from __future__ import annotations

from collections.abc import Callable
from types import TracebackType

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.preprocessing import preprocess_obs
from stable_baselines3.common.vec_env import VecEnv, VecNormalize
from tqdm.auto import tqdm

from growlib.envs import end_status, env_spec, is_minihack, make_env
from growlib.nets import extractor_mlp
from growlib.stats import dormant_fraction
from growlib.store import DormantRecord, EpisodeRecord

TAUS: tuple[float, ...] = (0.0, 0.1)
"""Dormancy thresholds recorded at every periodic evaluation (0: dead ReLU units; 0.1: Sokar et al.)."""
DORMANT_OBS = 256
"""Observations of an evaluation on which dormancy is measured."""

_ANT_PARTS: tuple[str, ...] = ("reward_forward", "reward_survive", "reward_ctrl")
"""Ant-v5's per-step reward components, in the order of :data:`growlib.schema.EPISODE_COMPONENTS` (forward, healthy,
ctrl); the contact cost is off (the thesis's reward), so they sum to the step's reward."""

Normalize = Callable[[np.ndarray], np.ndarray]
"""Maps a batch of raw observations to what the policy sees."""
Actor = Callable[[np.ndarray], np.ndarray]
"""Maps a batch of observations (as the policy sees them) to a batch of actions."""


def episode_limit(env_name: str, horizon: int | None = None) -> int:
    """Most env steps of an evaluation episode: the env's own limit, or `horizon` where that is shorter."""
    limit = env_spec(env_name).max_episode_steps
    return limit if horizon is None else min(limit, horizon)


def worst_return(env_name: str, horizon: int | None = None) -> float:
    """The lowest return an evaluation episode can get: MiniHack -0.01 per step for the whole episode;
    Ant -4 per step (the control cost 0.5*||a||^2 with 8 actions in [-1, 1]) for 1000 steps (or `horizon`)."""
    per_step = 0.01 if is_minihack(env_name) else 4.0
    return -per_step * episode_limit(env_name, horizon)


def _finite_or_none(x: float) -> float | None:
    """`x` as a float, or None where the env did not report it (NaN)."""
    return float(x) if np.isfinite(x) else None


def params_finite(model: PPO) -> bool:
    """True if every policy parameter is finite (False: the agent diverged)."""
    return all(bool(torch.isfinite(p).all()) for p in model.policy.parameters())


def normalizer(venv: VecEnv) -> Normalize | None:
    """What evaluations apply to raw observations: the training ``VecNormalize``'s ``normalize_obs`` (its
    statistics frozen: evaluations never update them), or None where the env does not normalize."""
    return venv.normalize_obs if isinstance(venv, VecNormalize) else None


class Evaluator:
    """Deterministic-policy evaluation of `episodes` episodes, one env per episode, batched.

    `normalize` maps raw observations to what the policy sees (a training ``VecNormalize``'s frozen
    ``normalize_obs``: its statistics are used, never updated); returns are always the env's raw rewards.
    `horizon` ends (truncates) an episode after that many steps where the env's own limit is longer (smaller scale
    profiles cap Ant's 1000-step episodes, :class:`growlib.specs.EvalSpec`); None plays to the env's limit.
    Use it as a context manager (or call :meth:`close`) so that its envs are closed.
    """

    def __init__(self, env_name: str, stream: str, seed: int, stage: int, episodes: int,
                 normalize: Normalize | None = None, horizon: int | None = None) -> None:
        self.env_name = env_name
        """Environment evaluated on."""
        self.envs: list[gym.Env] = []
        """One env per episode, seeded from the `stream` of `(seed, stage)` and the episode index."""
        try:
            for i in range(episodes):
                self.envs.append(make_env(env_name, stream, seed, i, stage))  # type: ignore[arg-type]
        except BaseException:
            self.close()  # the envs made before the failing one
            raise
        self.normalize = normalize
        """Observation normalization applied before the policy (None: raw observations)."""
        self.limit = episode_limit(env_name, horizon)
        """Steps after which an episode is truncated (the env's own limit, or a shorter horizon)."""
        self.observations: list[np.ndarray] = []
        """Observations the policy saw in the last evaluation (at most DORMANT_OBS), for dormancy."""

    def __call__(self, model: PPO, kind: str, timestep: int) -> list[EpisodeRecord]:
        """Play one episode in every env with `model`'s deterministic policy; records them as `kind` at
        `timestep`."""
        return self.play(policy_actor(model), kind, timestep)

    def play(self, act: Actor, kind: str, timestep: int) -> list[EpisodeRecord]:
        """Play one episode in every env, each step's actions from `act`; records them as `kind` at `timestep`."""
        n = len(self.envs)
        resets = [env.reset() for env in self.envs]
        obs = [o for o, _ in resets]
        self.observations = []
        returns, lengths, sq_norm = np.zeros(n), np.zeros(n, dtype=int), np.zeros(n)
        status: list[str | None] = [None] * n
        continuous = not is_minihack(self.env_name)
        # Ant's reward components (forward, healthy, control) summed over the episode, and its start x position
        parts = np.zeros((n, len(_ANT_PARTS)))
        x_start = np.array([float(info.get("x_position", np.nan)) for _, info in resets])
        x_end = x_start.copy()
        space = self.envs[0].action_space
        while (active := [i for i in range(n) if status[i] is None]):
            seen = np.stack([obs[i] for i in active])
            if self.normalize is not None:
                seen = self.normalize(seen)
            actions = act(seen)
            if continuous:
                actions = np.clip(actions, space.low, space.high)
            if len(self.observations) < DORMANT_OBS:
                self.observations += list(seen[: DORMANT_OBS - len(self.observations)])
            for i, a in zip(active, actions, strict=True):
                obs[i], r, terminated, truncated, info = self.envs[i].step(a)
                returns[i] += r
                lengths[i] += 1
                if continuous:
                    sq_norm[i] += float(np.sum(np.square(a)))
                    parts[i] += [float(info.get(k, np.nan)) for k in _ANT_PARTS]
                    x_end[i] = float(info.get("x_position", np.nan))
                truncated = truncated or (not terminated and lengths[i] >= self.limit)
                if terminated or truncated:
                    status[i] = end_status(self.env_name, info, terminated, truncated, int(lengths[i]))
        return [
            EpisodeRecord(kind, timestep, i, float(returns[i]), int(lengths[i]), str(status[i]),
                          *((float(sq_norm[i] / lengths[i]), *map(_finite_or_none, parts[i]),
                             _finite_or_none(x_end[i] - x_start[i])) if continuous else ()))
            for i in range(n)
        ]

    def close(self) -> None:
        """Close the envs."""
        for env in self.envs:
            env.close()

    def __enter__(self) -> Evaluator:
        """The evaluator itself; its envs are closed on leaving the block."""
        return self

    def __exit__(self, kind: type[BaseException] | None, error: BaseException | None,
                 trace: TracebackType | None) -> None:
        """Close the envs (also when the block raised)."""
        self.close()


def policy_actor(model: PPO, generator: torch.Generator | None = None) -> Actor:
    """`model`'s policy as an :data:`Actor`, in evaluation mode: its deterministic action (the distribution's mode,
    as SB3's ``predict(deterministic=True)`` computes it, without its per-call overhead), or with `generator` an
    action drawn from the distribution (the policy PPO acts by in training), every draw from `generator`."""
    policy = model.policy
    policy.set_training_mode(False)

    def act(seen: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            batch, _ = policy.obs_to_tensor(seen)
            dist = policy.get_distribution(batch)
            actions = dist.get_actions(deterministic=True) if generator is None else _draw(dist.distribution,
                                                                                            generator)
        return actions.cpu().numpy()

    return act


def _draw(dist: torch.distributions.Distribution, generator: torch.Generator) -> torch.Tensor:
    """One action per row of `dist` (SB3's categorical or diagonal Gaussian), drawn with `generator`."""
    if isinstance(dist, torch.distributions.Categorical):
        return torch.multinomial(dist.probs, 1, generator=generator).squeeze(-1)  # (batch,)
    if isinstance(dist, torch.distributions.Normal):
        return dist.loc + dist.scale * torch.randn(dist.loc.shape, generator=generator, dtype=dist.loc.dtype)
    raise TypeError(f"cannot draw actions from a {type(dist).__name__} policy (categorical or Gaussian only)")


def uniform_actor(space: gym.Space, rng: np.random.Generator) -> Actor:
    """The uniform random policy over `space` (discrete, or a box), every draw from `rng`: what a policy that has
    learned nothing does."""
    if isinstance(space, gym.spaces.Discrete):
        return lambda seen: space.start + rng.integers(int(space.n), size=len(seen))
    if isinstance(space, gym.spaces.Box):
        return lambda seen: rng.uniform(space.low, space.high, size=(len(seen), *space.shape)).astype(space.dtype)
    raise TypeError(f"no uniform policy over a {type(space).__name__} action space (discrete or box only)")


def policy_entropy(model: PPO, observations: list[np.ndarray] | np.ndarray) -> float:
    """Mean entropy (nats) of `model`'s action distribution on `observations` (as the policy sees them; a list of
    them, or a batch)."""
    policy = model.policy
    with torch.no_grad():
        batch, _ = policy.obs_to_tensor(np.stack(observations))
        return float(policy.get_distribution(batch).entropy().mean())


def dormancy(model: PPO, observations: list[np.ndarray], timestep: int) -> list[DormantRecord]:
    """Share of tau-dormant units of every extractor layer on `observations` (for each of TAUS)."""
    policy = model.policy
    with torch.no_grad():
        batch, _ = policy.obs_to_tensor(np.stack(observations))
        x = preprocess_obs(batch, policy.observation_space, normalize_images=policy.normalize_images)
        acts = extractor_mlp(model).activations(policy.features_extractor.pre(x))  # type: ignore[union-attr]
    return [DormantRecord(timestep, i, tau, dormant_fraction(a.cpu().numpy(), tau)) for i, a in enumerate(acts)
            for tau in TAUS]


class StageCallback(BaseCallback):
    """Periodic evaluations (with dormancy), divergence checks and the progress bar of one stage."""

    def __init__(self, evaluate: Evaluator, every: int, next_eval: int, bar: tqdm) -> None:
        super().__init__()
        self.evaluate = evaluate
        """The periodic evaluation (evaluation seed stream)."""
        self.every = every
        """Periodic evaluation interval in env steps."""
        self.next_eval = next_eval
        """Timestep of the next periodic evaluation."""
        self.bar = bar
        """Progress bar advanced by the env steps taken."""
        self.episodes: list[EpisodeRecord] = []
        """Episodes of the periodic evaluations so far."""
        self.dormant: list[DormantRecord] = []
        """Dormancy measured at the periodic evaluations so far."""
        self.diverged = False
        """Whether an update left a non-finite parameter (training stops at the next step)."""
        self._last = 0

    def evaluate_now(self, model: PPO, t: int) -> list[EpisodeRecord]:
        """One periodic evaluation at timestep `t`, recorded with the extractor's dormancy."""
        eps = self.evaluate(model, "periodic", t)
        self.episodes += eps
        self.dormant += dormancy(model, self.evaluate.observations, t)
        return eps

    def _on_training_start(self) -> None:
        self._last = self.model.num_timesteps

    def _on_rollout_start(self) -> None:  # runs right after each PPO update
        self.diverged = self.diverged or not params_finite(self.model)

    def _on_step(self) -> bool:
        t = self.model.num_timesteps
        self.bar.update(t - self._last)
        self._last = t
        if self.diverged:
            return False
        if t >= self.next_eval:
            eps = self.evaluate_now(self.model, t)
            self.bar.set_postfix(ret=f"{np.mean([e.ret for e in eps]):.3g}", refresh=False)
            self.next_eval = (t // self.every + 1) * self.every
        return True
