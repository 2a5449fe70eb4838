"""The study's environments: MiniHack rooms (10x10, 15x15; Random / Monster) and MuJoCo Ant.

Importing :mod:`growlib` registers every env of :data:`ENVS` with gymnasium as
``growlib/<name>-v0`` (:attr:`EnvSpec.gym_id`); ``gym.make`` of such an id gives

- a MiniHack room: the 21x79 ``chars`` observation, 8 compass actions, gymnasium's seeding
  contract (:class:`~growlib.nethack.NetHackSeeding`), and an episode limit of size*20 steps;
- Ant: Ant-v5 with the thesis's 27-dim observation (no contact forces) and reward (Eq. 4.1:
  healthy + forward - control cost, no contact cost), and an episode limit of 1000 steps.

Time limits are gymnasium's ``TimeLimit`` for both, so a timeout is ``truncated=True,
terminated=False`` and SB3's PPO bootstraps from the last state (``terminal_observation``).
NLE's own limit (size*20) is switched off: NLE reports it as ``terminated=True`` (end status
ABORTED), and it quits the game inside that step, so the observation it returns is the screen
after quitting, not the last state.

Seeding: NLE ignores ``reset(seed=...)``, so :class:`~growlib.nethack.NetHackSeeding` seeds NetHack's core, disp
and lgen RNGs (and the env's ``np_random``) from the seed of ``reset(seed=s)``, and every later
``reset()`` from a generator seeded by ``s``. The study's envs (:func:`make_env`) are wrapped in
:class:`SeedStream`, which passes a fresh per-episode seed to EVERY reset, drawn from its own
generator. The generator is built from a :class:`numpy.random.SeedSequence` keyed by
``(stream, ppo_seed, env_index)``, so

- one PPO seed always sees the same level sequence;
- different PPO seeds (and different envs of one vector env) see different level streams;
- training, evaluation and held-out envs draw from disjoint seed streams.

Clock: NetHack reads the wall clock, and the moon phase, Friday the 13th, night and midnight change how the game
plays; :class:`growlib.nethack.NetHackClock` pins the local time NetHack sees (:mod:`growlib.nethack`, with
:class:`~growlib.nethack.NetHackSeeding`).

Vector envs are SB3 ``DummyVecEnv``: on this 2-core machine ``SubprocVecEnv`` was never faster
(envs cost 130-500 us a step, while inter-process communication and oversubscription cost more;
see ../shared/reference/MACHINE-FACTS.md and ``benchmarks/throughput.py``).
"""

from __future__ import annotations

import copy
import numbers
import time
import warnings
from collections.abc import Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import gymnasium as gym
import numpy as np
from gymnasium.utils import RecordConstructorArgs

from growlib.nethack import NetHackClock, NetHackSeeding

if TYPE_CHECKING:  # stable-baselines3 (torch) is imported only when a vector env is made
    from stable_baselines3.common.vec_env import VecEnv

Stream = Literal["train", "eval", "heldout"]

_STREAM_CODES: dict[str, int] = {"train": 0, "eval": 1, "heldout": 2}
_ENTROPY = 0x6752_4F57  # fixed project entropy ("gROW"): seeds are stable across machines
HELDOUT_EPISODES = 10  # fixed held-out levels for the final evaluation after each stage
_NLE_NO_LIMIT = 2**62  # NLE's own step limit, never reached: the limit is gymnasium's TimeLimit
_ANT_KWARGS: dict[str, Any] = {
    "include_cfrc_ext_in_observation": False,  # 27-dim observation (Ant-v5 adds 78 contact forces)
    "contact_cost_weight": 0.0,  # the thesis's Eq. 4.1 has no contact cost
}


@dataclass(frozen=True)
class EnvSpec:
    """One environment of the study."""

    name: str
    """Study name, e.g. ``Room-Random-10x10``."""
    kind: Literal["minihack", "mujoco"]
    """Which simulator backs it."""
    max_episode_steps: int
    """Episode limit, gymnasium's ``TimeLimit`` (MiniHack: size*20, as NLE's own; Ant: 1000)."""
    size: int = 0
    """MiniHack room side length (0 for Ant)."""
    n_monster: int = 0
    """Number of random monsters in the room."""

    @property
    def gym_id(self) -> str:
        """The id registered with gymnasium."""
        return f"growlib/{self.name}-v0"


ENVS: dict[str, EnvSpec] = {
    s.name: s
    for s in (
        EnvSpec("Room-Random-10x10", "minihack", 200, size=10),
        EnvSpec("Room-Monster-10x10", "minihack", 200, size=10, n_monster=1),
        EnvSpec("Room-Random-15x15", "minihack", 300, size=15),
        EnvSpec("Room-Monster-15x15", "minihack", 300, size=15, n_monster=1),
        EnvSpec("Ant", "mujoco", 1000),
    )
}
"""Every environment of the study, by name."""


def env_spec(name: str) -> EnvSpec:
    """Return the spec of `name`, or raise one clear error listing the valid names."""
    try:
        return ENVS[name]
    except KeyError:
        raise ValueError(f"unknown environment {name!r}; valid names: {', '.join(ENVS)}") from None


def check_seed(owner: str, seed: Any) -> None:
    """One clear error, naming `owner`'s ``seed``, unless `seed` is an int >= 0 (numpy's ``SeedSequence``, behind
    every env seed stream and ``set_random_seed``, takes no negative seed; a bool is not a seed)."""
    if not isinstance(seed, numbers.Integral) or isinstance(seed, bool) or seed < 0:
        raise ValueError(f"{owner}: seed must be an integer >= 0 (numpy seeds take no negative values), got {seed!r}")


def seed_sequence(stream: Stream, seed: int, index: int = 0, stage: int = 0) -> np.random.SeedSequence:
    """The seed sequence of one env: training / evaluation streams depend on the PPO `seed` and
    the training `stage` (a stage recomputed after a crash sees the same levels; later stages
    see new ones); the held-out stream does not (the same fixed levels for every seed,
    stage and configuration)."""
    check_seed("seed_sequence", seed)
    if stream not in _STREAM_CODES:
        raise ValueError(f"unknown seed stream {stream!r}; valid: {', '.join(_STREAM_CODES)}")
    code = _STREAM_CODES[stream]
    key = (code, index) if stream == "heldout" else (code, seed, stage, index)
    return np.random.SeedSequence(_ENTROPY, spawn_key=key)


class SeedStream(gym.Wrapper):
    """Seeds the wrapped env before every reset from a generator of per-episode seeds."""

    def __init__(self, env: gym.Env, seeds: np.random.SeedSequence) -> None:
        super().__init__(env)
        self._seeds = seeds
        self._rng = np.random.default_rng(seeds)
        self.episode_seed: int = -1
        """The seed of the current episode (for logging and tests)."""

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None:
            # gymnasium API: restart the stream from `seed`, but keyed by this env's own stream
            # too: SB3 seeds env i of a vector env with ``seed + i``, so a bare
            # ``default_rng(seed)`` gave PPO seed s's env 1 the levels of seed s+1's env 0 and
            # dropped the train / eval / held-out separation.
            key = (*self._seeds.spawn_key, int(seed))
            self._rng = np.random.default_rng(np.random.SeedSequence(self._seeds.entropy, spawn_key=key))
        self.episode_seed = int(self._rng.integers(0, 2**62))
        # MiniHack: NetHackSeeding seeds NetHack from it; Ant: gymnasium's own reset seeding.
        return self.env.reset(seed=self.episode_seed, options=options)

    def state(self) -> dict[str, Any]:
        """Where the stream stands: the current episode's seed and the generator of the next ones (a copy)."""
        return {"episode_seed": self.episode_seed, "rng": copy.deepcopy(self._rng)}

    def restore(self, state: dict[str, Any]) -> None:
        """Set the stream to where :meth:`state` found it; the env is untouched (right for an env that is reset
        before its next use, such as an evaluation env)."""
        self.episode_seed, self._rng = int(state["episode_seed"]), copy.deepcopy(state["rng"])

    def replay(self, state: dict[str, Any], actions: Iterable[Any]) -> Any:
        """Put the env and the stream where :meth:`state` found them: restart the episode it names (its seeded
        reset), take `actions`, those taken since that episode began (NetHack and MuJoCo cannot be pickled, but both
        are deterministic), and set the stream; returns the last observation."""
        obs, _ = self.env.reset(seed=int(state["episode_seed"]))
        for a in actions:
            obs, *_ = self.env.step(a)
        self.restore(state)
        return obs


class Chars(gym.ObservationWrapper, RecordConstructorArgs):
    """MiniHack dict observation -> the full 21x79 ``chars`` array (uint8), a copy: NLE returns
    views of buffers that its next step / reset overwrites (SB3's ``terminal_observation``, the
    state PPO bootstraps from at a truncation, would silently be the next episode's first one)."""

    def __init__(self, env: gym.Env) -> None:
        RecordConstructorArgs.__init__(self)
        gym.ObservationWrapper.__init__(self, env)
        self.observation_space = env.observation_space["chars"]

    def observation(self, observation: dict[str, np.ndarray]) -> np.ndarray:
        return observation["chars"].copy()


def _make_room(size: int, n_monster: int, pixels: bool = False, **kwargs: Any) -> gym.Env:
    with warnings.catch_warnings():  # minihack imports pkg_resources (deprecated)
        warnings.simplefilter("ignore")
        from minihack.envs.room import MiniHackRoom
    keys = ("chars", "pixel") if pixels else ("chars",)
    # NLE's own limit is off: gym.make adds the TimeLimit (a truncation; see the module docstring)
    env = MiniHackRoom(
        size=size, random=True, n_monster=n_monster, observation_keys=keys, max_episode_steps=_NLE_NO_LIMIT, **kwargs
    )
    env = NetHackSeeding(NetHackClock(env))
    env = env if pixels else Chars(env)
    # NLE 1.3.0's "full" render mode fails under NumPy 2 (uint8 colours & ~8 overflow): not offered.
    env.metadata = {**env.metadata, "render_modes": [m for m in env.metadata["render_modes"] if m != "full"]}
    return env


def register() -> None:
    """Register every env of :data:`ENVS` with gymnasium as :attr:`EnvSpec.gym_id` (done when
    :mod:`growlib` is imported; ids already registered are left alone)."""
    for spec in ENVS.values():
        if spec.gym_id in gym.registry:
            continue
        if spec.kind == "minihack":
            gym.register(
                spec.gym_id,
                entry_point="growlib.envs:_make_room",
                kwargs={"size": spec.size, "n_monster": spec.n_monster},
                max_episode_steps=spec.max_episode_steps,
                disable_env_checker=True,
            )
        else:
            gym.register(
                spec.gym_id,
                entry_point="gymnasium.envs.mujoco.ant_v5:AntEnv",
                kwargs=dict(_ANT_KWARGS),
                max_episode_steps=spec.max_episode_steps,
                disable_env_checker=True,
            )


register()


def make_env(name: str, stream: Stream = "train", seed: int = 0, index: int = 0, stage: int = 0) -> gym.Env:
    """One seeded env of the study by name (see the module docstring for the seed streams)."""
    spec = env_spec(name)
    check_seed("make_env", seed)
    return SeedStream(gym.make(spec.gym_id), seed_sequence(stream, seed, index, stage))


def make_vec_env(name: str, n_envs: int, stream: Stream = "train", seed: int = 0, stage: int = 0) -> VecEnv:
    """A ``DummyVecEnv`` of `n_envs` seeded envs; env i uses stream index i."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    env_spec(name)
    check_seed("make_vec_env", seed)
    if n_envs < 1:
        raise ValueError(f"n_envs must be >= 1, got {n_envs}")
    return DummyVecEnv([lambda i=i: make_env(name, stream, seed, i, stage) for i in range(n_envs)])


def is_minihack(name: str) -> bool:
    """True for the MiniHack rooms."""
    return env_spec(name).kind == "minihack"


def end_status(name: str, info: dict[str, Any], terminated: bool, truncated: bool, steps: int) -> str:
    """How an episode ended: ``success`` / ``death`` / ``timeout`` (MiniHack) or
    ``healthy_end`` / ``unhealthy`` (Ant)."""
    spec = env_spec(name)
    if spec.kind == "mujoco":
        return "unhealthy" if terminated and not truncated and steps < spec.max_episode_steps else "healthy_end"
    status = int(info.get("end_status", 0))
    # NLE StepStatus: 0 RUNNING (at gymnasium's TimeLimit), -1 ABORTED (NLE's own limit), 1 DEATH,
    # 2 TASK_SUCCESSFUL
    return {2: "success", 1: "death"}.get(status, "timeout")


def render_room(name: str, seed: int = 0, steps: int = 0) -> np.ndarray:
    """An RGB image (H, W, 3) of a MiniHack room, cropped to the room, after `steps` random moves
    (fewer if the episode ends first: the last state before its end)."""
    spec = env_spec(name)
    if spec.kind != "minihack":
        raise ValueError(f"render_room needs a MiniHack room, got {name!r}")
    # held-out level number `seed` (the held-out stream ignores the PPO seed; its index selects the level)
    env = SeedStream(_make_room(spec.size, spec.n_monster, pixels=True), seed_sequence("heldout", 0, index=seed))
    copy = lambda o: {k: v.copy() for k, v in o.items()}  # noqa: E731 - NLE overwrites its buffers in place
    obs = copy(env.reset()[0])
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        nxt, _, term, trunc, _ = env.step(int(rng.integers(env.action_space.n)))
        if term or trunc:  # NLE has quit the game: its screen no longer shows the room
            break
        obs = copy(nxt)
    env.close()
    chars, pixel = obs["chars"], obs["pixel"]
    rows, cols = np.nonzero(chars != ord(" "))
    tile_h, tile_w = pixel.shape[0] // chars.shape[0], pixel.shape[1] // chars.shape[1]
    r0, r1 = max(rows.min() - 1, 0), min(rows.max() + 2, chars.shape[0])
    c0, c1 = max(cols.min() - 1, 0), min(cols.max() + 2, chars.shape[1])
    return pixel[r0 * tile_h : r1 * tile_h, c0 * tile_w : c1 * tile_w]


def room_crop(chars: np.ndarray, margin: int = 0) -> np.ndarray:
    """The map area of a MiniHack `chars` array (21, 79): the bounding box of all non-blank
    cells plus `margin` cells each side (the thesis's Fig 4.1)."""
    rows, cols = np.nonzero(chars != ord(" "))
    if rows.size == 0:
        raise ValueError("chars has no non-blank cell")
    r0, r1 = max(rows.min() - margin, 0), min(rows.max() + 1 + margin, chars.shape[0])
    c0, c1 = max(cols.min() - margin, 0), min(cols.max() + 1 + margin, chars.shape[1])
    return chars[r0:r1, c0:c1]


def room_text(chars: np.ndarray, margin: int = 0) -> str:
    """:func:`room_crop` as text, one line per row."""
    return "\n".join(bytes(row).decode("ascii") for row in room_crop(chars, margin).astype(np.uint8))


RANDOM_STEPS: dict[str, int] = {"ci": 2_000, "small": 10_000, "full": 50_000}
"""Random-action steps per env for measuring raw env throughput, by scale."""


def random_steps_per_second(name: str, steps: int, seed: int = 0) -> float:
    """Raw env steps per second of one env of `name` under uniformly random actions (resets
    included, as in training)."""

    env = make_env(name, "train", seed)
    env.action_space.seed(seed)
    env.reset()
    start = time.perf_counter()
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            env.reset()
    elapsed = time.perf_counter() - start
    env.close()
    return steps / elapsed


def collect_observations(name: str, n: int, stream: Stream = "heldout", seed: int = 0) -> np.ndarray:
    """`n` observations (n, *obs_shape) of one env of `name` under uniformly random actions,
    across episodes (resets included): real inputs for checking networks."""
    env = make_env(name, stream, seed)
    env.action_space.seed(seed)
    obs, _ = env.reset()
    out = []
    for _ in range(n):
        out.append(np.array(obs, copy=True))
        obs, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            obs, _ = env.reset()
    env.close()
    return np.stack(out)
