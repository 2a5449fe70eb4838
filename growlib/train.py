"""One run: one PPO agent (one configuration, one seed) trained stage by stage.

Between stages the extractor may grow (:mod:`growlib.morph`) and the environment may switch
(the 10x10 -> 15x15 curriculum); the timestep axis is continuous. Every stage

1. starts from the previous stage's checkpoint (SB3 zip, loaded even in an uninterrupted run,
   so that a run resumed after a crash takes exactly the same path), with torch / numpy /
   random seeded from ``(seed, stage)`` and fresh env seed streams keyed by ``(seed, stage)``;
2. trains with periodic evaluations (deterministic policy, evaluation seed stream; see
   :mod:`growlib.evaluation`) and, every ~10 minutes, a snapshot ``stage_<k>.snapshot.pt`` taken
   between two rollouts (:mod:`growlib.snapshots`);
3. ends with a final evaluation on the fixed held-out levels, a checkpoint written atomically
   and checksummed, then a JSON sidecar ``stage_<k>.json`` (the stage record and its episodes)
   written atomically after it: a stage is finished exactly when its sidecar exists (see
   :mod:`growlib.checkpoints`). The run folder ``<runs root>/<run key>/`` is the run's source of
   truth; :func:`train` never writes a :class:`Store`: :func:`record` does, from a
   :class:`RunResult` (the one returned by :func:`train`, or :func:`load_result` on a driver whose
   runs were trained elsewhere).

A finished stage is never recomputed; an interrupted stage resumes from its snapshot, exactly (from its start
if it has none, or one that cannot resume it); a
checkpoint that is missing or fails its checksum is reported once and recomputed. A diverging
configuration (non-finite parameters or a NaN distribution) ends the run with status
``diverged`` and the environment's worst cost.
"""

from __future__ import annotations

import json
import logging
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import CallbackList
from stable_baselines3.common.utils import set_random_seed
from stable_baselines3.common.vec_env import VecEnv
from tqdm.auto import tqdm

from growlib import checkpoints, snapshots
from growlib.checkpoints import Finished
from growlib.evaluation import Evaluator, Normalize, StageCallback, normalizer, params_finite, worst_return
from growlib.morph import grow_agent
from growlib.nets import build_ppo, extractor_mlp, parameter_count, training_env
from growlib.perf import fast_numerics, resolve_device, rollout_flops_per_step, update_flops
from growlib.specs import RunResult, RunSpec
from growlib.store import EpisodeRecord, StageRecord, Store

log = logging.getLogger(__name__)


def stage_seed(seed: int, stage: int) -> int:
    """The deterministic torch / numpy / random seed of one stage of one run."""
    return int(np.random.SeedSequence(seed, spawn_key=(stage,)).generate_state(1)[0])


# --- one stage -----------------------------------------------------------------------------------------------
def _train_stage(
    spec: RunSpec, k: int, runs_root: Path, prev: StageRecord | None, bar: tqdm, tensorboard: bool,
    device: torch.device, snapshot_every_s: float | None,
) -> Finished:
    """Train stage `k` of `spec` from `prev`'s checkpoint (None: stage 0, built fresh), or from where its snapshot
    left it (:mod:`growlib.snapshots`), and evaluate it: periodic evaluations, then, unless it diverged, the held-out
    evaluation and its checkpoint. A snapshot that cannot resume the stage exactly is dropped (said once) and the
    stage is retrained from its start."""
    path = checkpoints.snapshot_path(runs_root, spec.key, k)
    plan = snapshots.Plan(path, snapshot_every_s, snapshots.load(path, spec.key, k, device),
                          request=checkpoints.snapshot_request_path(runs_root))
    try:
        return _train_stage_from(spec, k, runs_root, prev, bar, tensorboard, device, plan)
    except snapshots.Mismatch as e:
        log.error("run %s stage %d: snapshot %s cannot resume the stage (%s); retraining the stage from its start",
                  spec.key, k, path, e)
        path.unlink(missing_ok=True)
        return _train_stage_from(spec, k, runs_root, prev, bar, tensorboard, device, plan.from_start())


def _train_stage_from(
    spec: RunSpec, k: int, runs_root: Path, prev: StageRecord | None, bar: tqdm, tensorboard: bool,
    device: torch.device, plan: snapshots.Plan,
) -> Finished:
    """:func:`_train_stage` from the stage's start or from the snapshot `plan` resumes, snapshotting as `plan`
    says; the training env is closed whatever happens."""
    folder = checkpoints.run_dir(runs_root, spec.key)
    folder.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter() - plan.wall_s  # the stage's wall time goes on
    set_random_seed(stage_seed(spec.seed, k))
    fast_numerics()
    venv = training_env(spec.stages[k].env, spec.params, spec.seed, stage=k)
    try:
        model, start, callback, diverged = _learn_stage(
            spec, k, runs_root, prev, venv, bar, str(folder / "tb") if tensorboard else None, device, plan, t0)
        final: list[EpisodeRecord] = []
        checkpoint, flops = None, None
        if not diverged:
            flops = _train_flops(model, model.num_timesteps - start)
            final = _final_evaluation(spec, k, model, normalizer(venv))
            checkpoint = checkpoints.save_checkpoint(model, venv, folder / f"stage_{k}.zip")
    finally:
        venv.close()
    rec = _stage_record(spec, k, model, start, time.perf_counter() - t0, final, checkpoint, runs_root, flops)
    return rec, callback.episodes + final, callback.dormant


def _learn_stage(
    spec: RunSpec, k: int, runs_root: Path, prev: StageRecord | None, venv: VecEnv, bar: tqdm, tb: str | None,
    device: torch.device, plan: snapshots.Plan, t0: float,
) -> tuple[PPO, int, StageCallback, bool]:
    """Build or load the stage's agent on `venv` (restored from the snapshot `plan` resumes, if any) and train it
    with periodic evaluations (one at step 0 in stage 0) and `plan`'s snapshots (the stage started at `t0`);
    returns the agent, its timestep at the stage's start, the callback (episodes, dormancy) and whether it
    diverged."""
    stage, every = spec.stages[k], spec.evaluation.every
    with Evaluator(stage.env, "eval", spec.seed, k, spec.evaluation.episodes, normalizer(venv),
                   spec.evaluation.horizon) as evaluate:
        model = _stage_agent(spec, k, runs_root, prev, venv, tb, device)
        start = model.num_timesteps
        callback = StageCallback(evaluate, every, (start // every + 1) * every, bar)
        if plan.resumed is not None:
            snapshots.restore(plan.resumed, model, venv, callback)
            bar.update(model.num_timesteps - start)
        elif k == 0:
            callback.evaluate_now(model, 0)
        bar.set_description(f"run {spec.key[:8]} stage {k + 1}/{len(spec.stages)}")
        diverged = _learn(model, start + stage.steps - model.num_timesteps, k, callback,
                          plan.snapshotter(spec.key, k, t0, callback))
    return model, start, callback, diverged


def _stage_agent(
    spec: RunSpec, k: int, runs_root: Path, prev: StageRecord | None, venv: VecEnv, tb: str | None,
    device: torch.device,
) -> PPO:
    """Stage 0: a new agent; later stages: the previous stage's checkpoint (with its normalization statistics),
    grown by the stage's growth op."""
    stage = spec.stages[k]
    if k == 0:
        return build_ppo(stage.env, spec.arch, spec.params, seed=stage_seed(spec.seed, 0), env=venv,
                         tensorboard_log=tb, width=spec.width, device=device, chars_input=spec.chars_input)
    assert prev is not None and prev.checkpoint
    checkpoints.load_normalization(runs_root / prev.checkpoint, venv)  # carried through growth unchanged
    # SB3 checkpoints are device-independent: tensors (Adam state included) are mapped to `device` on load
    model = PPO.load(runs_root / prev.checkpoint, env=venv, device=device, tensorboard_log=tb)
    if stage.grow:
        gen = torch.Generator().manual_seed(stage_seed(spec.seed, k))
        grow_agent(model, stage.grow, spec.widen_factor, spec.widen_noise, gen)  # type: ignore[arg-type]
    return model


def _learn(model: PPO, steps: int, k: int, callback: StageCallback, saver: snapshots.Snapshotter) -> bool:
    """Train `model` of stage `k` for `steps` more env steps; True if it diverged (non-finite parameters, or the NaN
    distribution torch.distributions rejects). `callback` runs before `saver` at each rollout start, so that a
    diverged stage is not saved."""
    try:
        model.learn(steps, callback=CallbackList([callback, saver]), reset_num_timesteps=False,
                    tb_log_name=f"stage_{k}", progress_bar=False)
        return callback.diverged or not params_finite(model)
    except ValueError:
        # torch.distributions rejects NaN logits / means: a diverged update, if parameters say so
        if params_finite(model):
            raise
        return True


def _train_flops(model: PPO, steps: int) -> float:
    """Counted matmul FLOPs of `steps` env steps of training: the rollouts and one update per whole rollout."""
    return float(steps // model.n_steps // model.n_envs * update_flops(model) + steps // model.n_envs *
                 rollout_flops_per_step(model))


def _final_evaluation(spec: RunSpec, k: int, model: PPO, normalize: Normalize | None) -> list[EpisodeRecord]:
    """The final evaluation of stage `k` on the fixed held-out levels."""
    with Evaluator(spec.stages[k].env, "heldout", spec.seed, k, spec.evaluation.final_episodes, normalize,
                   spec.evaluation.horizon) as heldout:
        return heldout(model, "final", model.num_timesteps)


def _stage_record(
    spec: RunSpec, k: int, model: PPO, start: int, wall: float, final: list[EpisodeRecord], checkpoint: Path | None,
    runs_root: Path, flops: float | None,
) -> StageRecord:
    """The record of stage `k` after training: ``ok`` with its held-out return and checksummed `checkpoint`, or
    ``diverged`` when it has no checkpoint."""
    stage, ok = spec.stages[k], checkpoint is not None
    return StageRecord(
        run_key=spec.key, stage=k, env=stage.env, grow=stage.grow, arch=extractor_mlp(model).arch.sizes,
        n_params=parameter_count(model.policy), step_start=start, step_end=model.num_timesteps,
        wall_s=wall, steps_per_s=(model.num_timesteps - start) / wall, status="ok" if ok else "diverged",
        final_return=float(np.mean([e.ret for e in final])) if ok else None,
        checkpoint=str(checkpoint.relative_to(runs_root)) if checkpoint is not None else None,
        checkpoint_sha256=checkpoints.sha256(checkpoint) if checkpoint is not None else None,
        train_flops=flops,
    )


# --- a run ---------------------------------------------------------------------------------------------------
def train(
    spec: RunSpec,
    runs_root: str | Path,
    upto: int | None = None,
    progress: bool = True,
    tensorboard: bool = True,
    device: str | torch.device = "cpu",
    snapshot_every_s: float | None = snapshots.EVERY_S,
) -> RunResult:
    """Train `spec` through stage ``upto`` (1-based count; default all), reusing finished stages.

    Checkpoints and sidecars go to ``<runs_root>/<run key>/``; the store is written by :func:`record`, from the
    returned result. A diverged run returns the worst return. `device` (``auto`` | ``cpu`` | ``cuda``) is where the
    networks are built, loaded, grown and evaluated; it is not part of the run's key. Results are bit-reproducible
    on the CPU; on a GPU they differ in the last bits (and CUDA's atomic-add kernels, e.g. the embedding backward's
    ``bincount``, are not bit-deterministic). A stage in training is snapshotted every `snapshot_every_s` seconds
    (None: never; :mod:`growlib.snapshots`), so that an interrupted stage resumes where it stopped, exactly.
    """
    runs_root = Path(runs_root)
    n = _stage_count(spec, upto)
    device = resolve_device(device)
    done = checkpoints.reusable_stages(runs_root, spec.key, len(spec.stages))
    try:
        with _progress_bar(spec, done, n, progress) as bar:
            _train_stages(spec, n, runs_root, done, bar, tensorboard, device, snapshot_every_s)
    except Exception:
        folder = checkpoints.run_dir(runs_root, spec.key)
        if folder.is_dir() and not any(folder.glob("stage_*.json")) and not checkpoints.snapshot_of(
                runs_root, spec.key, len(spec.stages)):
            shutil.rmtree(folder)  # nothing finished or snapshotted: no empty run folder either
        raise
    return _result(spec, done, n)


def _stage_count(spec: RunSpec, upto: int | None) -> int:
    """The number of stages to train or read: `upto`, checked, or all."""
    n = len(spec.stages) if upto is None else upto
    if not 1 <= n <= len(spec.stages):
        raise ValueError(f"upto must be in 1..{len(spec.stages)}, got {upto}")
    return n


def _progress_bar(spec: RunSpec, done: dict[int, Finished], n: int, progress: bool) -> tqdm:
    """A progress bar over the env steps of stages 0..n-1, starting at those of the finished ones; drawn only on a
    terminal (tqdm's ``disable=None``), so that logs get no carriage-return bars."""
    initial = sum(d[0].step_end - d[0].step_start for j, d in done.items() if j < n)
    total = sum(s.steps for s in spec.stages[:n])
    return tqdm(total=total, initial=min(initial, total), unit="step", disable=None if progress else True, leave=False,
                dynamic_ncols=True)


def _train_stages(spec: RunSpec, n: int, runs_root: Path, done: dict[int, Finished], bar: tqdm, tensorboard: bool,
                  device: torch.device, snapshot_every_s: float | None) -> None:
    """Train the stages of 0..n-1 that are not in `done` (until one diverges), writing each one's sidecar as it
    finishes (then dropping its snapshot) and adding it to `done`."""
    for k in range(n):
        if k in done:
            if done[k][0].status == "diverged":
                break
            continue
        finished = _train_stage(spec, k, runs_root, done[k - 1][0] if k else None, bar, tensorboard, device,
                                snapshot_every_s)
        checkpoints.write_sidecar(checkpoints.sidecar_path(runs_root, spec.key, k), finished)
        checkpoints.snapshot_path(runs_root, spec.key, k).unlink(missing_ok=True)
        done[k] = finished
        if finished[0].status == "diverged":
            break


def _result(spec: RunSpec, done: dict[int, Finished], n: int) -> RunResult:
    """The result of stages 0..n-1 of `done` (up to a divergence)."""
    kept = [done[k] for k in range(n) if k in done]
    recs = tuple(r for r, _, _ in kept)
    eps, dormant = tuple(tuple(e) for _, e, _ in kept), tuple(tuple(d) for _, _, d in kept)
    if any(r.status == "diverged" for r in recs):
        # the worst return of the env the cost is measured on: that of the last requested stage (a curriculum's
        # 15x15 worst is -3.0; the 10x10 worst, -2.0, would rank a diverged run above a real 15x15 one)
        worst = worst_return(spec.stages[n - 1].env, spec.evaluation.horizon)
        return RunResult(spec.key, "diverged", recs, eps, dormant, worst)
    return RunResult(spec.key, "ok", recs, eps, dormant, float(recs[-1].final_return))  # type: ignore[arg-type]


def _run_status(spec: RunSpec, result: RunResult) -> str:
    """The store's status of a run with `result`: diverged, finished (all stages) or running (stages left)."""
    if result.status == "diverged":
        return "diverged"
    return "finished" if len(result.stages) == len(spec.stages) else "running"


def load_result(spec: RunSpec, runs_root: str | Path, upto: int | None = None) -> RunResult:
    """The result of a run trained elsewhere, read from its run folder (raises if unfinished)."""
    n = len(spec.stages) if upto is None else upto
    done = checkpoints.read_sidecars(Path(runs_root), spec.key, len(spec.stages))
    if 0 not in done:
        folder = checkpoints.run_dir(Path(runs_root), spec.key)
        raise FileNotFoundError(f"run {spec.key} has no finished stage in {folder}")
    result = _result(spec, done, n)
    if result.status != "diverged" and len(result.stages) < n:
        raise FileNotFoundError(f"run {spec.key} has {len(result.stages)} of {n} stages in "
                                f"{checkpoints.run_dir(Path(runs_root), spec.key)}")
    return result


def record(store: Store, spec: RunSpec, result: RunResult) -> None:
    """Record a result (returned by :func:`train`, or computed elsewhere, e.g. on a Dask worker, and read back with
    :func:`load_result`) in the store: the run, its status and its stages, in one transaction. A recorded stage's
    rows are replaced, so a stage that was dropped and recomputed (its checkpoint was unusable) is recorded anew."""
    store.record_run(spec.key, json.loads(spec.to_json()), spec.seed, len(spec.stages), _run_status(spec, result),
                     list(zip(result.stages, result.episodes, result.dormant, strict=True)))


class RunFailed(RuntimeError):
    """A run raised while it trained: carries its spec and the one-line error, so that the driver that owns the
    store records it (:func:`record_failure`); picklable, so it crosses from a Dask worker."""

    def __init__(self, spec: RunSpec, error: str) -> None:
        super().__init__(f"run {spec.key} failed: {error}")
        self.spec, self.error = spec, error

    def __reduce__(self) -> tuple[Any, ...]:
        return (RunFailed, (self.spec, self.error))


def train_or_fail(spec: RunSpec, runs_root: str | Path, **kwargs: Any) -> RunResult:
    """:func:`train`, an exception turned into :class:`RunFailed` (the run and why)."""
    try:
        return train(spec, runs_root, **kwargs)
    except Exception as e:
        raise RunFailed(spec, f"{type(e).__name__}: {e}") from e


def record_failure(store: Store, spec: RunSpec, error: str) -> None:
    """Record that a run failed (status ``failed`` and its one-line `error`); a rerun that finishes it records it
    with :func:`record`, which sets its status anew."""
    store.register_run(spec.key, json.loads(spec.to_json()), spec.seed, len(spec.stages))
    store.set_run_status(spec.key, "failed", error)
