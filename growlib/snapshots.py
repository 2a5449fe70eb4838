"""A stage's snapshot at a rollout boundary: what resumes an interrupted stage where it stopped, exactly.

A stage banks its checkpoint and sidecar only at its end (:mod:`growlib.checkpoints`), and a static arm is one
2M-step stage: hours on a core. :class:`Snapshotter` writes ``stage_<k>.snapshot.pt`` (atomically) every `every_s`
seconds, at the start of a rollout, right after a PPO update, and also at the first rollout start after its
*request* file (:func:`growlib.checkpoints.snapshot_request_path`) was last touched, if that was after its last
snapshot: before a planned stop, touching it banks every stage in training within one rollout. It holds

- the policy with its optimizer, pickled whole (the sparse input layer's collapsed layout and Adam state as they
  are: a reload through SB3's dense state dict would re-collapse them and round differently);
- SB3's counters and last observations, and the torch / numpy / random RNG states;
- the ``VecNormalize`` statistics (Ant);
- the periodic evaluations so far, and every evaluation env's seed stream;
- for every training env, its episode's seed and the actions taken since that episode began.

NetHack and MuJoCo cannot be pickled, so :func:`restore` rebuilds each training env by replaying its episode (the
seeded reset, then the actions; both envs are deterministic) and checks that the replay arrives at the observation
saved. A resumed stage computes what the uninterrupted one does, bit for bit (``tests/test_snapshots.py``); a
replay that arrives elsewhere raises :class:`Mismatch`, and :mod:`growlib.train` retrains the stage from its start.
Taking a snapshot only reads, so a run computes the same with snapshots or without; a finished stage's snapshot is
deleted. Nothing here knows about run specs: :mod:`growlib.train` passes plain values.
"""

from __future__ import annotations

import logging
import os
import random
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecNormalize

from growlib.envs import SeedStream
from growlib.evaluation import StageCallback

log = logging.getLogger(__name__)

VERSION = 1
"""Layout of a snapshot file; a file of another version is ignored (the stage is retrained from its start)."""
EVERY_S = 600.0
"""Default seconds between snapshots: at most ~10 minutes of a stage are lost to an interruption."""

_MODEL = ("num_timesteps", "_n_updates", "_episode_num", "_last_obs", "_last_episode_starts", "_last_original_obs",
          "_current_progress_remaining", "ep_info_buffer", "ep_success_buffer")
"""The PPO attributes that carry over from one rollout to the next (besides the policy)."""
_NORMALIZE = ("obs_rms", "ret_rms", "returns", "old_obs", "old_reward")
"""The ``VecNormalize`` attributes that carry over from one step to the next."""

Snapshot = dict[str, Any]
"""A snapshot as :func:`load` returns it (see the module docstring for what it holds)."""


class Mismatch(RuntimeError):
    """A snapshot that cannot resume its stage exactly (a replay that arrives elsewhere, another stage start)."""


@dataclass(frozen=True)
class Plan:
    """How one stage in training is snapshotted: to `path`, every `every_s` seconds (None: never), resuming
    `resumed` (None: from the stage's start). The one home of the snapshot a stage resumes: :func:`restore` and the
    :class:`Snapshotter` of :meth:`snapshotter` both take it from here."""

    path: Path
    every_s: float | None
    resumed: Snapshot | None = None
    request: Path | None = None
    """A file whose modification after the last snapshot asks for one now (None: only every `every_s`)."""

    @property
    def wall_s(self) -> float:
        """Seconds the stage trained before the interruption it resumes from (0 from its start)."""
        return float(self.resumed["wall_s"]) if self.resumed is not None else 0.0

    def from_start(self) -> Plan:
        """The same plan for a stage retrained from its start (its snapshot dropped)."""
        return replace(self, resumed=None)

    def snapshotter(self, key: str, k: int, t0: float, stage: StageCallback) -> Snapshotter:
        """The :class:`Snapshotter` of stage `k` of run `key`, started at `t0`, beside `stage` in one ``learn``."""
        return Snapshotter(self.path, key, k, self.every_s, t0, stage, resumed=self.resumed, request=self.request)


def streams(venv: VecEnv) -> list[SeedStream]:
    """The seed-streamed envs of a training vector env (a ``DummyVecEnv``, possibly in ``VecNormalize``)."""
    base = venv.venv if isinstance(venv, VecNormalize) else venv
    if not isinstance(base, DummyVecEnv) or not all(isinstance(e, SeedStream) for e in base.envs):
        raise TypeError(f"snapshots need a DummyVecEnv of SeedStream envs (growlib.envs.make_vec_env), got {venv!r}")
    return list(base.envs)  # type: ignore[arg-type]


def save(path: Path, snapshot: Snapshot) -> None:
    """Write `snapshot` to `path` atomically (a hidden temporary file beside it, synced, renamed)."""
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as f:
        torch.save(snapshot, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def load(path: Path, key: str, stage: int, device: torch.device | str = "cpu") -> Snapshot | None:
    """The snapshot of stage `stage` of run `key` at `path`; None if there is none, or (said once) if it is
    unreadable or another run's, stage's or version's."""
    if not path.is_file():
        return None
    try:
        snap = torch.load(path, map_location=device, weights_only=False)  # our own file: it pickles the policy
        if (snap["version"], snap["key"], snap["stage"]) != (VERSION, key, stage):
            raise ValueError(f"it is version {snap['version']}, run {snap['key']} stage {snap['stage']}")
    except Exception as e:  # truncated, foreign or from an incompatible version of a dependency
        log.error("run %s stage %d: snapshot %s is unusable (%s: %s); retraining the stage from its start",
                  key, stage, path, type(e).__name__, e)
        return None
    return snap


@dataclass(frozen=True)
class Progress:
    """Where a snapshot was taken: the run's env step, the step its stage began at and the seconds the stage had
    trained to it, resumes included (None where the file does not say)."""

    step: int
    step_start: int | None = None
    wall_s: float | None = None

    @property
    def rate(self) -> float:
        """Env steps per second of the stage so far (NaN where unknown)."""
        if self.step_start is None or not self.wall_s:
            return float("nan")
        return (self.step - self.step_start) / self.wall_s


def progress_of(path: Path) -> Progress | None:
    """Where the snapshot at `path` was taken (:class:`Progress`); None if it is unreadable."""
    try:  # mmap: the tensors stay on disk, only the pickled structure is read
        snap = torch.load(path, map_location="cpu", weights_only=False, mmap=True)
        start, wall = snap.get("step_start"), snap.get("wall_s")
        return Progress(int(snap["timestep"]), None if start is None else int(start),
                        None if wall is None else float(wall))
    except Exception:  # truncated, foreign or from an incompatible version of a dependency
        return None


def restore(snap: Snapshot, model: PPO, venv: VecEnv, callback: StageCallback) -> None:
    """Put `model` (the stage's agent as built at its start, on `venv`), `venv` and `callback` where `snap` was
    taken; raises :class:`Mismatch` if a training env's replay arrives at another observation (then `venv` is spent:
    make a new one)."""
    if snap["step_start"] != model.num_timesteps:
        raise Mismatch(f"it was taken in a stage that started at step {snap['step_start']}, not "
                       f"{model.num_timesteps}")
    model.policy = snap["policy"]
    for name, value in snap["model"].items():
        setattr(model, name, value)
    if snap["normalize"] is not None:
        assert isinstance(venv, VecNormalize)
        for name, value in snap["normalize"].items():
            setattr(venv, name, value)
    # what each env last returned, before normalization
    last = snap["normalize"]["old_obs"] if snap["normalize"] is not None else snap["model"]["_last_obs"]
    for i, (env, state, actions) in enumerate(zip(streams(venv), snap["envs"], snap["actions"], strict=True)):
        if not np.array_equal(env.replay(state, actions), last[i]):
            raise Mismatch(f"training env {i}'s replay of {len(actions)} actions arrives at another observation")
    for env, state in zip(callback.evaluate.envs, snap["eval_envs"], strict=True):
        env.restore(state)  # type: ignore[attr-defined]
    callback.episodes, callback.dormant = list(snap["episodes"]), list(snap["dormant"])
    callback.next_eval = snap["next_eval"]
    torch.set_rng_state(snap["rng"]["torch"])
    np.random.set_state(snap["rng"]["numpy"])
    random.setstate(snap["rng"]["random"])


class Snapshotter(BaseCallback):
    """Records every training env's actions since its episode began and writes a snapshot of the stage to `path`
    at the first rollout start `every_s` seconds after the last one (None: never), or after `request` was touched
    (later than the last snapshot, or than this stage's start in this process); see the module docstring.

    `key` / `k` name the stage, `t0` is the ``time.perf_counter()`` of its start (less the seconds it trained before
    an interruption), `stage` the :class:`StageCallback` of the same ``learn`` (its evaluations and divergence
    check; listed before this callback, so that a rollout start checks divergence first: a diverged stage is not
    saved), and `resumed` the snapshot the stage resumes, if any.
    """

    def __init__(self, path: Path, key: str, k: int, every_s: float | None, t0: float, stage: StageCallback,
                 resumed: Snapshot | None = None, request: Path | None = None) -> None:
        super().__init__()
        self.path, self.key, self.k, self.every_s, self.t0, self.stage = path, key, k, every_s, t0, stage
        self.request = request
        self._saved_wall = time.time()  # (a request file's clock: one touched before this is an old stop's)
        self.actions: list[list[Any]] = [list(a) for a in resumed["actions"]] if resumed else []
        """Per training env, the actions it took since its episode began."""
        self._saved_at = time.perf_counter()
        self._step_start = int(resumed["step_start"]) if resumed else -1
        self._saved_step = int(resumed["timestep"]) if resumed else -1

    def _on_training_start(self) -> None:
        if self._step_start < 0:
            self._step_start = self._saved_step = self.model.num_timesteps
            self.actions = [[] for _ in range(self.training_env.num_envs)]

    def _on_step(self) -> bool:
        # SB3's locals: the actions the envs were given; an env whose episode ended has been reset already
        actions, dones = self.locals["clipped_actions"], self.locals["dones"]
        for log_i, a, done in zip(self.actions, actions, dones, strict=True):
            if done:
                log_i.clear()
            else:
                log_i.append(np.array(a, copy=True))
        return True

    def _requested(self) -> bool:
        """Whether the request file was touched after the last snapshot (or this stage's start here)."""
        try:
            return self.request is not None and self.request.stat().st_mtime > self._saved_wall
        except OSError:  # no request
            return False

    def _on_rollout_start(self) -> None:
        now, t = time.perf_counter(), self.model.num_timesteps
        if self.every_s is None or self.stage.diverged or t == self._saved_step:
            return
        if now - self._saved_at < self.every_s and not self._requested():
            return
        save(self.path, self.snapshot())
        self._saved_at, self._saved_step, self._saved_wall = time.perf_counter(), t, time.time()

    def snapshot(self) -> Snapshot:
        """The stage as it stands (between two rollouts)."""
        model, venv, stage = self.model, self.training_env, self.stage
        normalize = {name: getattr(venv, name) for name in _NORMALIZE} if isinstance(venv, VecNormalize) else None
        return {
            "version": VERSION, "key": self.key, "stage": self.k, "step_start": self._step_start,
            "timestep": model.num_timesteps, "wall_s": time.perf_counter() - self.t0,
            "policy": model.policy, "model": {name: getattr(model, name) for name in _MODEL},
            "rng": {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "random": random.getstate()},
            "normalize": normalize,
            "envs": [env.state() for env in streams(venv)],
            "actions": [np.array(a) for a in self.actions],
            "eval_envs": [env.state() for env in stage.evaluate.envs],  # type: ignore[attr-defined]
            "episodes": stage.episodes, "dormant": stage.dormant, "next_eval": stage.next_eval,
        }
