"""One run: one PPO agent (one configuration, one seed) trained stage by stage.

Between stages the extractor may grow (:mod:`growlib.morph`) and the environment may switch
(the 10x10 -> 15x15 curriculum); the timestep axis is continuous. Every stage

1. starts from the previous stage's checkpoint (SB3 zip, loaded even in an uninterrupted run,
   so that a run resumed after a crash takes exactly the same path), with torch / numpy /
   random seeded from ``(seed, stage)`` and fresh env seed streams keyed by ``(seed, stage)``;
2. trains with periodic evaluations (deterministic policy, evaluation seed stream);
3. ends with a final evaluation on the fixed held-out levels, a checkpoint written atomically
   and checksummed, then a JSON sidecar ``stage_<k>.json`` (the stage record and its episodes)
   written atomically after it: a stage is finished exactly when its sidecar exists. The run
   folder ``<runs root>/<run key>/`` is the run's source of truth; a :class:`Store`, if given,
   is updated after each stage in one transaction (on a cluster the driver does it instead,
   from the returned :class:`RunResult`).

A finished stage is never recomputed; an interrupted stage is recomputed from its start; a
checkpoint that is missing or fails its checksum is reported once and recomputed. A diverging
configuration (non-finite parameters or a NaN distribution) ends the run with status
``diverged`` and the environment's worst cost.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import time
import zipfile
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.preprocessing import preprocess_obs
from stable_baselines3.common.utils import set_random_seed
from stable_baselines3.common.vec_env import VecEnv, VecNormalize
from tqdm.auto import tqdm

from growlib import checks
from growlib.envs import HELDOUT_EPISODES, end_status, env_spec, is_minihack, make_env
from growlib.ids import canonical_json, digest
from growlib.morph import DEFAULT_NOISE, GROWTH_OPS, grow_agent
from growlib.nets import Arch, PPOParams, build_ppo, extractor_mlp, training_env
from growlib.perf import fast_numerics, resolve_device, rollout_flops_per_step, update_flops
from growlib.stats import dormant_fraction
from growlib.store import DormantRecord, EpisodeRecord, StageRecord, Store

log = logging.getLogger(__name__)

COMPUTATION_VERSION = 2
"""What a run computes, beyond its spec: part of every run key. Bump it in any commit that changes a run's
results for the same spec (``tests/test_train.py::test_a_known_tiny_run_is_unchanged_or_the_version_bumped``
pins a tiny run's result to it). 1: up to 9548595. 2: the thesis's protocol as written (issue 12: SB3's
defaults, VecNormalize on Ant, Eq. 4.1 reward, MiniHack timeouts truncate) and fused Adam with denormals
flushed (issue 13)."""

TAUS: tuple[float, ...] = (0.0, 0.1)
"""Dormancy thresholds recorded at every periodic evaluation (0: dead ReLU units; 0.1: Sokar et al.)."""
DORMANT_OBS = 256
"""Observations of an evaluation on which dormancy is measured."""


@dataclass(frozen=True)
class StageSpec:
    """One stage of a run."""

    env: str
    """Environment trained on during the stage."""
    steps: int
    """Env steps of the stage (SB3 rounds up to whole rollouts of n_steps * n_envs)."""
    grow: str | None = None
    """Growth op (``deeper`` / ``wider``) applied at the stage's start; None for no growth."""

    def __post_init__(self) -> None:
        env_spec(self.env)  # one clear error listing the valid names
        checks.integer("StageSpec", "steps", self.steps, 1)
        if self.grow is not None and self.grow not in GROWTH_OPS:
            raise ValueError(f"StageSpec.grow must be None or one of {', '.join(GROWTH_OPS)}; got {self.grow!r}")


@dataclass(frozen=True)
class EvalSpec:
    """The evaluation protocol."""

    every: int = 25_000
    """Periodic evaluation interval in env steps (also one at step 0)."""
    episodes: int = 10
    """Episodes per periodic evaluation (evaluation seed stream)."""
    final_episodes: int = HELDOUT_EPISODES
    """Episodes of the final evaluation after each stage (fixed held-out levels)."""

    def __post_init__(self) -> None:
        for name in ("every", "episodes", "final_episodes"):
            checks.integer("EvalSpec", name, getattr(self, name), 1)


@dataclass(frozen=True)
class RunSpec:
    """Everything that determines a run; its identity is the hash of its canonical JSON."""

    arch: Arch
    """Extractor architecture of the first stage."""
    stages: tuple[StageSpec, ...]
    """The stages in order."""
    params: PPOParams
    """PPO hyperparameters."""
    seed: int = 0
    """PPO seed (network init, sampling, env seed streams)."""
    evaluation: EvalSpec = field(default_factory=EvalSpec)
    """Evaluation protocol."""
    widen_factor: int = 2
    """Net2WiderNet factor."""
    widen_noise: float = DEFAULT_NOISE
    """Net2WiderNet symmetry-breaking noise."""
    width: int | None = None
    """Preprocessing / head width (None: the protocol's, see :func:`growlib.nets.default_width`)."""

    def __post_init__(self) -> None:
        own = "RunSpec"
        checks.instance(own, "arch", self.arch, Arch)
        checks.instance(own, "params", self.params, PPOParams)
        checks.instance(own, "evaluation", self.evaluation, EvalSpec)
        if not isinstance(self.stages, tuple) or not self.stages:
            raise ValueError(f"RunSpec.stages must be a non-empty tuple of StageSpec, got {self.stages!r}")
        for s in self.stages:
            checks.instance(own, "stages[i]", s, StageSpec)
        checks.integer(own, "seed", self.seed, 0)
        checks.integer(own, "widen_factor", self.widen_factor, 2)
        checks.real(own, "widen_noise", self.widen_noise, 0.0)
        if self.width is not None:
            checks.integer(own, "width", self.width, 1)
        kinds = {env_spec(s.env).kind for s in self.stages}
        if len(kinds) > 1:
            raise ValueError(f"all stages of a run must use one environment family, got {sorted(kinds)}")
        if self.stages[0].grow is not None:
            raise ValueError("the first stage cannot grow (there is nothing trained to grow yet)")
        _ = self.archs  # validates that every growth is possible

    @property
    def archs(self) -> tuple[Arch, ...]:
        """Extractor architecture during each stage."""
        out = [self.arch]
        for s in self.stages[1:]:
            a = out[-1]
            out.append(a.deeper() if s.grow == "deeper" else a.wider(self.widen_factor) if s.grow else a)
        return tuple(out)

    @property
    def total_steps(self) -> int:
        """Env steps over all stages (before SB3's rounding to whole rollouts)."""
        return sum(s.steps for s in self.stages)

    def to_json(self) -> str:
        """Canonical JSON (sorted keys, no whitespace)."""
        return canonical_json(asdict(self))

    @property
    def key(self) -> str:
        """The run's identity: sha256 of the computation version and its canonical JSON (seed included),
        16 hex digits."""
        return digest(f"v{COMPUTATION_VERSION}:{self.to_json()}")

    @classmethod
    def grown(
        cls,
        envs: str | list[str],
        arch: Arch,
        op: str | None,
        n_stages: int,
        steps_per_stage: int,
        params: PPOParams,
        **kwargs: Any,
    ) -> RunSpec:
        """`n_stages` stages of `steps_per_stage`, growing by `op` before every stage but the
        first; `envs` is one env name or one per stage (a curriculum). `op=None` keeps the
        network static across stages (multi-fidelity without growth)."""
        names = [envs] * n_stages if isinstance(envs, str) else list(envs)
        if len(names) != n_stages:
            raise ValueError(f"need one env per stage: {n_stages} stages, {len(names)} envs")
        stages = tuple(StageSpec(e, steps_per_stage, op if i else None) for i, e in enumerate(names))
        return cls(arch=arch, stages=stages, params=params, **kwargs)


@dataclass(frozen=True)
class RunResult:
    """The outcome of training a run up to some stage."""

    key: str
    """Run identity."""
    status: str
    """``ok`` (trained up to the requested stage) or ``diverged``."""
    stages: tuple[StageRecord, ...]
    """Recorded stages (0..upto-1, or up to the divergence)."""
    episodes: tuple[tuple[EpisodeRecord, ...], ...]
    """Evaluation episodes of each recorded stage."""
    dormant: tuple[tuple[DormantRecord, ...], ...]
    """Dormancy of each recorded stage's extractor layers at its periodic evaluations."""
    final_return: float
    """Mean held-out return after the last requested stage (worst return if diverged)."""

    @property
    def cost(self) -> float:
        """The thesis's cost: -(mean final evaluation return); lower is better."""
        return -self.final_return

    @property
    def env_steps(self) -> int:
        """Env steps of the recorded stages."""
        return sum(s.step_end - s.step_start for s in self.stages)


def worst_return(env_name: str) -> float:
    """The lowest return an episode can get: MiniHack -0.01 per step for the whole episode;
    Ant -4 per step (the control cost 0.5*||a||^2 with 8 actions in [-1, 1]) for 1000 steps."""
    spec = env_spec(env_name)
    per_step = 0.01 if is_minihack(env_name) else 4.0
    return -per_step * spec.max_episode_steps


def stage_seed(seed: int, stage: int) -> int:
    """The deterministic torch / numpy / random seed of one stage of one run."""
    return int(np.random.SeedSequence(seed, spawn_key=(stage,)).generate_state(1)[0])


def _params_finite(model: PPO) -> bool:
    return all(bool(torch.isfinite(p).all()) for p in model.policy.parameters())


class Evaluator:
    """Deterministic-policy evaluation of `episodes` episodes, one env per episode, batched.

    `normalize` maps raw observations to what the policy sees (a training ``VecNormalize``'s frozen
    ``normalize_obs``: its statistics are used, never updated); returns are always the env's raw rewards.
    """

    def __init__(self, env_name: str, stream: str, seed: int, stage: int, episodes: int,
                 normalize: Callable[[np.ndarray], np.ndarray] | None = None) -> None:
        self.env_name = env_name
        self.envs = [make_env(env_name, stream, seed, i, stage) for i in range(episodes)]  # type: ignore[arg-type]
        self.normalize = normalize
        self.observations: list[np.ndarray] = []
        """Observations the policy saw in the last evaluation (at most DORMANT_OBS), for dormancy."""

    def __call__(self, model: PPO, kind: str, timestep: int) -> list[EpisodeRecord]:
        n = len(self.envs)
        obs = [env.reset()[0] for env in self.envs]
        self.observations = []
        returns, lengths, sq_norm = np.zeros(n), np.zeros(n, dtype=int), np.zeros(n)
        status: list[str | None] = [None] * n
        continuous = not is_minihack(self.env_name)
        space = self.envs[0].action_space
        policy = model.policy
        policy.set_training_mode(False)
        while (active := [i for i in range(n) if status[i] is None]):
            # the policy's deterministic action, as SB3's predict() computes it, without its per-call overhead
            seen = np.stack([obs[i] for i in active])
            if self.normalize is not None:
                seen = self.normalize(seen)
            with torch.no_grad():
                batch, _ = policy.obs_to_tensor(seen)
                actions = policy.get_distribution(batch).get_actions(deterministic=True).cpu().numpy()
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
                if terminated or truncated:
                    status[i] = end_status(self.env_name, info, terminated, truncated, int(lengths[i]))
        return [
            EpisodeRecord(kind, timestep, i, float(returns[i]), int(lengths[i]), str(status[i]),
                          float(sq_norm[i] / lengths[i]) if continuous else None)
            for i in range(n)
        ]

    def close(self) -> None:
        for env in self.envs:
            env.close()


def dormancy(model: PPO, observations: list[np.ndarray], timestep: int) -> list[DormantRecord]:
    """Share of tau-dormant units of every extractor layer on `observations` (for each of TAUS)."""
    policy = model.policy
    with torch.no_grad():
        batch, _ = policy.obs_to_tensor(np.stack(observations))
        x = preprocess_obs(batch, policy.observation_space, normalize_images=policy.normalize_images)
        acts = extractor_mlp(model).activations(policy.features_extractor.pre(x))  # type: ignore[union-attr]
    return [DormantRecord(timestep, i, tau, dormant_fraction(a.cpu().numpy(), tau)) for i, a in enumerate(acts)
            for tau in TAUS]


class _StageCallback(BaseCallback):
    """Periodic evaluations (with dormancy), divergence checks and the progress bar of one stage."""

    def __init__(self, evaluate: Evaluator, every: int, next_eval: int, bar: tqdm) -> None:
        super().__init__()
        self.evaluate, self.every, self.next_eval, self.bar = evaluate, every, next_eval, bar
        self.episodes: list[EpisodeRecord] = []
        self.dormant: list[DormantRecord] = []
        self.diverged = False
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
        self.diverged = self.diverged or not _params_finite(self.model)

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


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _checkpoint_ok(runs_root: Path, rec: StageRecord) -> bool:
    """True if the stage's checkpoint exists and matches its checksum (else says why, once)."""
    if rec.status != "ok":
        return True  # a diverged stage has no checkpoint to reuse
    path = runs_root / (rec.checkpoint or "")
    if not rec.checkpoint or not path.is_file():
        log.error("run %s stage %d: checkpoint %s is missing; recomputing the stage", rec.run_key, rec.stage, path)
        return False
    if _sha256(path) != rec.checkpoint_sha256 or not zipfile.is_zipfile(path):
        log.error("run %s stage %d: checkpoint %s is corrupt (checksum mismatch); recomputing the stage",
                  rec.run_key, rec.stage, path)
        return False
    return True


def run_dir(runs_root: Path, spec: RunSpec) -> Path:
    """The run's folder (checkpoints, sidecars, TensorBoard logs): <runs root>/<run key>."""
    return Path(runs_root) / spec.key


def _sidecar(runs_root: Path, spec: RunSpec, k: int) -> Path:
    return run_dir(runs_root, spec) / f"stage_{k}.json"


Finished = tuple[StageRecord, list[EpisodeRecord], list[DormantRecord]]


def _write_sidecar(path: Path, done: Finished) -> None:
    rec, episodes, dormant = done
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps({"stage": asdict(rec), "episodes": [asdict(e) for e in episodes],
                               "dormant": [asdict(d) for d in dormant]}))
    with open(tmp, "rb") as f:
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _parse_sidecar(path: Path, spec: RunSpec, k: int) -> Finished:
    """One stage's sidecar; raises ValueError if it is not a complete sidecar of stage `k` of `spec`."""
    try:
        d = json.loads(path.read_text())
        rec = StageRecord(**{**d["stage"], "arch": tuple(d["stage"]["arch"])})
        episodes = [EpisodeRecord(**e) for e in d["episodes"]]
        dormant = [DormantRecord(**x) for x in d.get("dormant", [])]
    except (ValueError, KeyError, TypeError, AttributeError) as e:  # truncated JSON, foreign keys, wrong types
        raise ValueError(f"{type(e).__name__}: {e}") from None
    if (rec.run_key, rec.stage) != (spec.key, k):
        raise ValueError(f"it is stage {rec.stage} of run {rec.run_key}")
    return rec, episodes, dormant


def _read_sidecars(runs_root: Path, spec: RunSpec) -> dict[int, Finished]:
    """The finished stages, in order, up to the first missing or unreadable sidecar (reported once)."""
    out = {}
    for k in range(len(spec.stages)):
        path = _sidecar(runs_root, spec, k)
        if not path.is_file():
            break
        try:
            out[k] = _parse_sidecar(path, spec, k)
        except ValueError as e:
            log.error("run %s stage %d: sidecar %s is corrupt (%s); recomputing the stage", spec.key, k, path, e)
            break
    return out


def _drop_stages_from(runs_root: Path, spec: RunSpec, k: int, done: dict[int, Finished], store: Store | None) -> None:
    """Forget stage `k` and every later one: their sidecars, their rows."""
    for j in range(k, len(spec.stages)):
        _sidecar(runs_root, spec, j).unlink(missing_ok=True)
        done.pop(j, None)
    if store is not None:
        store.delete_stages_from(spec.key, k)


NORMALIZATION = "vecnormalize.json"
"""Member of a checkpoint zip holding the training ``VecNormalize`` statistics (SB3's loader ignores it)."""


def _save_normalization(checkpoint: Path, venv: VecEnv) -> None:
    """Add `venv`'s observation / return statistics (if it normalizes) to the checkpoint zip, exactly (JSON floats
    round-trip)."""
    if not isinstance(venv, VecNormalize):
        return
    stats = {name: {"mean": rms.mean.tolist(), "var": rms.var.tolist(), "count": rms.count}
             for name, rms in (("obs", venv.obs_rms), ("ret", venv.ret_rms))}
    with zipfile.ZipFile(checkpoint, "a") as z:
        z.writestr(NORMALIZATION, json.dumps(stats))


def _load_normalization(checkpoint: Path, venv: VecEnv) -> None:
    """Restore the statistics saved by :func:`_save_normalization` into `venv` (a fresh ``VecNormalize``)."""
    if not isinstance(venv, VecNormalize):
        return
    with zipfile.ZipFile(checkpoint) as z:
        stats = json.loads(z.read(NORMALIZATION))
    for name, rms in (("obs", venv.obs_rms), ("ret", venv.ret_rms)):
        rms.mean = np.asarray(stats[name]["mean"], dtype=np.float64)
        rms.var = np.asarray(stats[name]["var"], dtype=np.float64)
        rms.count = float(stats[name]["count"])


def _train_stage(
    spec: RunSpec, k: int, runs_root: Path, prev: StageRecord | None, bar: tqdm, tensorboard: bool,
    device: torch.device,
) -> Finished:
    stage, folder = spec.stages[k], run_dir(runs_root, spec)
    folder.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    set_random_seed(stage_seed(spec.seed, k))
    fast_numerics()
    venv = training_env(stage.env, spec.params, spec.seed, stage=k)
    normalize = venv.normalize_obs if isinstance(venv, VecNormalize) else None
    tb = str(folder / "tb") if tensorboard else None
    evaluate = Evaluator(stage.env, "eval", spec.seed, k, spec.evaluation.episodes, normalize)
    every = spec.evaluation.every
    if k == 0:
        model = build_ppo(stage.env, spec.arch, spec.params, seed=stage_seed(spec.seed, 0), env=venv,
                          tensorboard_log=tb, width=spec.width, device=device)
    else:
        assert prev is not None and prev.checkpoint
        _load_normalization(runs_root / prev.checkpoint, venv)  # carried through growth unchanged
        # SB3 checkpoints are device-independent: tensors (Adam state included) are mapped to `device` on load
        model = PPO.load(runs_root / prev.checkpoint, env=venv, device=device, tensorboard_log=tb)
        if stage.grow:
            gen = torch.Generator().manual_seed(stage_seed(spec.seed, k))
            grow_agent(model, stage.grow, spec.widen_factor, spec.widen_noise, gen)  # type: ignore[arg-type]
    start = model.num_timesteps
    callback = _StageCallback(evaluate, every, (start // every + 1) * every, bar)
    if k == 0:
        callback.evaluate_now(model, 0)
    bar.set_description(f"run {spec.key[:8]} stage {k + 1}/{len(spec.stages)}")
    try:
        model.learn(stage.steps, callback=callback, reset_num_timesteps=False, tb_log_name=f"stage_{k}",
                    progress_bar=False)
        diverged = callback.diverged or not _params_finite(model)
    except ValueError:
        # torch.distributions rejects NaN logits / means: a diverged update, if parameters say so
        if _params_finite(model):
            raise
        diverged = True
    episodes = callback.episodes
    evaluate.close()
    arch, n_params = extractor_mlp(model).arch, sum(p.numel() for p in model.policy.parameters())
    common = dict(run_key=spec.key, stage=k, env=stage.env, grow=stage.grow, arch=arch.sizes, n_params=n_params,
                  step_start=start, step_end=model.num_timesteps)
    if diverged:
        wall = time.perf_counter() - t0
        return StageRecord(**common, wall_s=wall, steps_per_s=(model.num_timesteps - start) / wall,  # type: ignore[arg-type]
                           status="diverged", final_return=None, checkpoint=None, checkpoint_sha256=None), \
            episodes, callback.dormant
    steps = model.num_timesteps - start
    flops = steps // model.n_steps // model.n_envs * update_flops(model) + steps // model.n_envs * \
        rollout_flops_per_step(model)
    heldout = Evaluator(stage.env, "heldout", spec.seed, k, spec.evaluation.final_episodes, normalize)
    final = heldout(model, "final", model.num_timesteps)
    heldout.close()
    ckpt = folder / f"stage_{k}.zip"
    tmp = folder / f".stage_{k}.tmp.zip"
    model.save(tmp)
    _save_normalization(tmp, venv)
    os.replace(tmp, ckpt)
    venv.close()
    wall = time.perf_counter() - t0
    rec = StageRecord(**common, wall_s=wall, steps_per_s=(model.num_timesteps - start) / wall,  # type: ignore[arg-type]
                      status="ok", final_return=float(np.mean([e.ret for e in final])),
                      checkpoint=str(ckpt.relative_to(runs_root)), checkpoint_sha256=_sha256(ckpt),
                      train_flops=float(flops))
    return rec, episodes + final, callback.dormant


def train(
    spec: RunSpec,
    runs_root: str | Path,
    upto: int | None = None,
    store: Store | None = None,
    progress: bool = True,
    tensorboard: bool = True,
    device: str | torch.device = "cpu",
) -> RunResult:
    """Train `spec` through stage ``upto`` (1-based count; default all), reusing finished stages.

    Checkpoints and sidecars go to ``<runs_root>/<run key>/``; `store`, if given, records the
    run and each stage as it finishes. A diverged run returns the worst return. `device` (``auto`` |
    ``cpu`` | ``cuda``) is where the networks are built, loaded, grown and evaluated; it is not part of the
    run's key. Results are bit-reproducible on the CPU; on a GPU they differ in the last bits (and CUDA's
    atomic-add kernels, e.g. the embedding backward's ``bincount``, are not bit-deterministic).
    """
    runs_root = Path(runs_root)
    n = len(spec.stages) if upto is None else upto
    if not 1 <= n <= len(spec.stages):
        raise ValueError(f"upto must be in 1..{len(spec.stages)}, got {upto}")
    device = resolve_device(device)
    spec_dict = json.loads(spec.to_json())
    done = _read_sidecars(runs_root, spec)
    # the first unusable checkpoint, or a sidecar file past the readable ones (unreadable), invalidates its stage
    # and every later one; a run that merely has stages left to train is left alone (no store write)
    bad = next((k for k in sorted(done) if not _checkpoint_ok(runs_root, done[k][0])), None)
    if bad is None and any(_sidecar(runs_root, spec, j).exists() for j in range(len(done), len(spec.stages))):
        bad = len(done)  # done holds stages 0..len(done)-1: _read_sidecars stops at the first unreadable one
    if bad is not None:
        _drop_stages_from(runs_root, spec, bad, done, store)
    if store is not None:
        store.record_run(spec.key, spec_dict, spec.seed, len(spec.stages), "running",
                         [done[k] for k in sorted(done)])
    initial = sum(d[0].step_end - d[0].step_start for j, d in done.items() if j < n)
    total = sum(s.steps for s in spec.stages[:n])
    try:
        with tqdm(total=total, initial=min(initial, total), unit="step", disable=not progress, leave=False,
                  dynamic_ncols=True) as bar:
            _train_stages(spec, n, runs_root, done, store, bar, tensorboard, device)
    except Exception as e:
        # no `running` row is left behind: the run says it failed and why; the next call retries it
        if store is not None:
            store.set_run_status(spec.key, "failed", error=f"{type(e).__name__}: {e}")
        folder = run_dir(runs_root, spec)
        if folder.is_dir() and not any(folder.glob("stage_*.json")):
            shutil.rmtree(folder)  # nothing finished: no empty run folder either
        raise
    result = _result(spec, done, n)
    if store is not None:
        store.set_run_status(spec.key, _run_status(spec, result))
    return result


def _train_stages(spec: RunSpec, n: int, runs_root: Path, done: dict[int, Finished], store: Store | None, bar: tqdm,
                  tensorboard: bool, device: torch.device) -> None:
    """Train the stages of 0..n-1 that are not in `done` (until one diverges), recording each as it finishes."""
    for k in range(n):
        if k in done:
            if done[k][0].status == "diverged":
                break
            continue
        finished = _train_stage(spec, k, runs_root, done[k - 1][0] if k else None, bar, tensorboard, device)
        _write_sidecar(_sidecar(runs_root, spec, k), finished)
        done[k] = finished
        if store is not None:
            store.write_stage(*finished)
        if finished[0].status == "diverged":
            break


def _result(spec: RunSpec, done: dict[int, Finished], n: int) -> RunResult:
    kept = [done[k] for k in range(n) if k in done]
    recs = tuple(r for r, _, _ in kept)
    eps, dormant = tuple(tuple(e) for _, e, _ in kept), tuple(tuple(d) for _, _, d in kept)
    if any(r.status == "diverged" for r in recs):
        # the worst return of the env the cost is measured on: that of the last requested stage (a curriculum's
        # 15x15 worst is -3.0; the 10x10 worst, -2.0, would rank a diverged run above a real 15x15 one)
        return RunResult(spec.key, "diverged", recs, eps, dormant, worst_return(spec.stages[n - 1].env))
    return RunResult(spec.key, "ok", recs, eps, dormant, float(recs[-1].final_return))  # type: ignore[arg-type]


def _run_status(spec: RunSpec, result: RunResult) -> str:
    if result.status == "diverged":
        return "diverged"
    return "finished" if len(result.stages) == len(spec.stages) else "running"


def load_result(spec: RunSpec, runs_root: str | Path, upto: int | None = None) -> RunResult:
    """The result of a run trained elsewhere, read from its run folder (raises if unfinished)."""
    n = len(spec.stages) if upto is None else upto
    done = _read_sidecars(Path(runs_root), spec)
    result = _result(spec, done, n)
    if result.status != "diverged" and len(result.stages) < n:
        raise FileNotFoundError(f"run {spec.key} has {len(result.stages)} of {n} stages in "
                                f"{run_dir(Path(runs_root), spec)}")
    return result


def record(store: Store, spec: RunSpec, result: RunResult) -> None:
    """Record a result computed elsewhere (e.g. on a Dask worker) in the driver's store."""
    store.record_run(spec.key, json.loads(spec.to_json()), spec.seed, len(spec.stages), _run_status(spec, result),
                     list(zip(result.stages, result.episodes, result.dormant, strict=True)))
