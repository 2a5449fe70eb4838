"""A run's folder on disk: stage checkpoints, their checksums, and the JSON sidecar of each finished stage.

``<runs root>/<run key>/`` holds, per finished stage `k`, an SB3 zip ``stage_<k>.zip`` (written
atomically; with the training ``VecNormalize`` statistics where the env normalizes) and, written
atomically after it, ``stage_<k>.json``: the stage record, its evaluation episodes and dormancy. A
stage is finished exactly when its sidecar exists. Nothing here knows about run specs: functions take
the run key and its stage count (:mod:`growlib.train` passes them). A finished run's final extractor weights are
read from its last checkpoint here too (:func:`extractor_weights`: heatmaps, shipped ``weights.npz``), and what SB3
logged of each PPO update to the folder's TensorBoard logs (:func:`update_log`: shipped ``updates.csv``).
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import zipfile
from collections.abc import Iterable
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pandas as pd
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

from growlib.nets import extractor_mlp
from growlib.store import DormantRecord, EpisodeRecord, StageRecord

log = logging.getLogger(__name__)

Finished = tuple[StageRecord, list[EpisodeRecord], list[DormantRecord]]
"""A finished stage: its record, evaluation episodes and dormancy (what its sidecar holds)."""

NORMALIZATION = "vecnormalize.json"
"""Member of a checkpoint zip holding the training ``VecNormalize`` statistics (SB3's loader ignores it)."""


def sha256(path: Path) -> str:
    """Hex sha256 of a file's bytes (read in 1 MiB chunks)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def run_dir(runs_root: Path, key: str) -> Path:
    """The run's folder (checkpoints, sidecars, TensorBoard logs): <runs root>/<run key>."""
    return Path(runs_root) / key


def sidecar_path(runs_root: Path, key: str, k: int) -> Path:
    """The sidecar of stage `k` of run `key`."""
    return run_dir(runs_root, key) / f"stage_{k}.json"


def snapshot_path(runs_root: Path, key: str, k: int) -> Path:
    """The mid-stage snapshot of stage `k` of run `key` while it trains (:mod:`growlib.snapshots`)."""
    return run_dir(runs_root, key) / f"stage_{k}.snapshot.pt"


def snapshot_request_path(runs_root: Path) -> Path:
    """The file that asks every stage training under `runs_root` for a snapshot at its next rollout start
    (:mod:`growlib.snapshots`; ``python -m growlib.replicate snapshot`` writes it before a planned stop)."""
    return Path(runs_root) / "snapshot-now"


def snapshot_of(runs_root: Path, key: str, n_stages: int) -> tuple[int, Path] | None:
    """The stage of run `key` (of `n_stages`) in training and its snapshot, which a rerun resumes; None if none."""
    found = [(k, p) for k in range(n_stages) if (p := snapshot_path(runs_root, key, k)).is_file()]
    return found[-1] if found else None


# --- checkpoints ---------------------------------------------------------------------------------------------


def checkpoint_ok(runs_root: Path, rec: StageRecord) -> bool:
    """True if the stage's checkpoint exists and matches its checksum (else says why, once)."""
    if rec.status != "ok":
        return True  # a diverged stage has no checkpoint to reuse
    path = runs_root / (rec.checkpoint or "")
    if not rec.checkpoint or not path.is_file():
        log.error("run %s stage %d: checkpoint %s is missing; recomputing the stage", rec.run_key, rec.stage, path)
        return False
    if sha256(path) != rec.checkpoint_sha256 or not zipfile.is_zipfile(path):
        log.error("run %s stage %d: checkpoint %s is corrupt (checksum mismatch); recomputing the stage",
                  rec.run_key, rec.stage, path)
        return False
    return True


def final_checkpoint(runs_root: Path, stages: Iterable[StageRecord]) -> Path | None:
    """The checkpoint of a run's last stage that has one (`stages`: its stage records; None: no stage has one)."""
    done = [s for s in stages if s.checkpoint]
    return None if not done else Path(runs_root) / str(max(done, key=lambda s: s.stage).checkpoint)


def extractor_weights(checkpoint: str | Path) -> list[np.ndarray]:
    """Weight matrices ``(out_features, in_features)`` of every layer of the growable extractor of
    an SB3 PPO checkpoint, first layer first (loaded on the CPU)."""
    model = PPO.load(str(checkpoint), device="cpu")
    return [layer.weight.detach().cpu().numpy().copy() for layer in extractor_mlp(model).layers]


def final_weights(runs_root: Path, stages: Iterable[StageRecord], run_key: str) -> list[np.ndarray]:
    """The extractor weight matrices of run `run_key`'s last checkpoint (:func:`final_checkpoint`,
    :func:`extractor_weights`): what a shipped result keeps of a run's network; raises if it has none."""
    last = final_checkpoint(runs_root, stages)
    if last is None:
        raise ValueError(f"run {run_key} has no checkpoint: its weights cannot be shipped")
    return extractor_weights(last)


UPDATE_PREFIX = "train/"
"""The TensorBoard tag prefix of what SB3's PPO logs once per update (entropy, KL, clip fraction, losses, ...)."""


def update_log(runs_root: Path, key: str) -> pd.DataFrame:
    """What SB3 logged of the PPO updates of run `key` to its TensorBoard logs (``tb/stage_<k>_<n>/``): one row per
    update, ``stage``, ``timestep`` and one column per ``train/`` scalar, sorted by stage and timestep.

    SB3 writes a rollout's log before that rollout's update, so the row at ``timestep`` T holds the update made
    after the rollout that ended one rollout (``n_steps x n_envs`` env steps) before T, and a stage's last update is
    in no row (a stage of R rollouts has R - 1 rows). A stage resumed from a snapshot logs the updates after the
    snapshot again, in another event file; a resumed stage is bit-identical, so the rows of one (stage, timestep)
    are one (the last written kept), and the update right before the snapshot can be missing. Empty where the run
    logged nothing (trained without TensorBoard)."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    rows: dict[tuple[int, int], dict[str, float]] = {}
    for folder in sorted((run_dir(runs_root, key) / "tb").glob("stage_*_*")):
        stage = int(folder.name.split("_")[1])
        for events in sorted(folder.glob("events.out.tfevents.*"), key=lambda p: p.stat().st_mtime):
            acc = EventAccumulator(str(events), size_guidance={"scalars": 0})  # 0: keep every value
            acc.Reload()
            for tag in acc.Tags()["scalars"]:
                if tag.startswith(UPDATE_PREFIX):
                    for e in acc.Scalars(tag):
                        rows.setdefault((stage, int(e.step)), {})[tag.removeprefix(UPDATE_PREFIX)] = float(e.value)
    df = pd.DataFrame([{"stage": k, "timestep": t, **v} for (k, t), v in sorted(rows.items())])
    return df if not df.empty else pd.DataFrame(columns=["stage", "timestep"])


def save_checkpoint(model: PPO, venv: VecEnv, path: Path) -> Path:
    """Write `model` and `venv`'s normalization statistics to `path` atomically (a hidden temporary zip beside
    it, renamed); returns `path`."""
    tmp = path.with_name(f".{path.stem}.tmp.zip")
    model.save(tmp)
    save_normalization(tmp, venv)
    os.replace(tmp, path)
    return path


def save_normalization(checkpoint: Path, venv: VecEnv) -> None:
    """Add `venv`'s observation / return statistics (if it normalizes) to the checkpoint zip, exactly (JSON floats
    round-trip)."""
    if not isinstance(venv, VecNormalize):
        return
    stats = {name: {"mean": rms.mean.tolist(), "var": rms.var.tolist(), "count": rms.count}
             for name, rms in (("obs", venv.obs_rms), ("ret", venv.ret_rms))}
    with zipfile.ZipFile(checkpoint, "a") as z:
        z.writestr(NORMALIZATION, json.dumps(stats))


def load_normalization(checkpoint: Path, venv: VecEnv) -> None:
    """Restore the statistics saved by :func:`save_normalization` into `venv` (a fresh ``VecNormalize``)."""
    if not isinstance(venv, VecNormalize):
        return
    with zipfile.ZipFile(checkpoint) as z:
        stats = json.loads(z.read(NORMALIZATION))
    for name, rms in (("obs", venv.obs_rms), ("ret", venv.ret_rms)):
        rms.mean = np.asarray(stats[name]["mean"], dtype=np.float64)
        rms.var = np.asarray(stats[name]["var"], dtype=np.float64)
        rms.count = float(stats[name]["count"])


# --- sidecars ------------------------------------------------------------------------------------------------


def write_sidecar(path: Path, done: Finished) -> None:
    """Write a finished stage's sidecar atomically (a temporary file, synced, renamed)."""
    rec, episodes, dormant = done
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps({"stage": asdict(rec), "episodes": [asdict(e) for e in episodes],
                               "dormant": [asdict(d) for d in dormant]}))
    with open(tmp, "rb") as f:
        os.fsync(f.fileno())
    os.replace(tmp, path)


def parse_sidecar(path: Path, key: str, k: int) -> Finished:
    """One stage's sidecar; raises ValueError if it is not a complete sidecar of stage `k` of run `key`."""
    try:
        d = json.loads(path.read_text())
        rec = StageRecord(**{**d["stage"], "arch": tuple(d["stage"]["arch"])})
        episodes = [EpisodeRecord(**e) for e in d["episodes"]]
        dormant = [DormantRecord(**x) for x in d.get("dormant", [])]
    except (ValueError, KeyError, TypeError, AttributeError) as e:  # truncated JSON, foreign keys, wrong types
        raise ValueError(f"{type(e).__name__}: {e}") from None
    if (rec.run_key, rec.stage) != (key, k):
        raise ValueError(f"it is stage {rec.stage} of run {rec.run_key}")
    return rec, episodes, dormant


def read_sidecars(runs_root: Path, key: str, n_stages: int) -> dict[int, Finished]:
    """The finished stages of run `key` (of `n_stages`), in order, up to the first missing or unreadable sidecar
    (reported once)."""
    out = {}
    for k in range(n_stages):
        path = sidecar_path(runs_root, key, k)
        if not path.is_file():
            break
        try:
            out[k] = parse_sidecar(path, key, k)
        except ValueError as e:
            log.error("run %s stage %d: sidecar %s is corrupt (%s); recomputing the stage", key, k, path, e)
            break
    return out


# --- reuse ---------------------------------------------------------------------------------------------------


def first_unusable(runs_root: Path, key: str, n_stages: int, done: dict[int, Finished]) -> int | None:
    """The first stage of `done` (read by :func:`read_sidecars`) that must be recomputed with every later one:
    the first whose checkpoint is unusable or, failing that, the first unreadable sidecar (a sidecar file past
    the readable ones); None if there is none (a run that merely has stages left to train)."""
    bad = next((k for k in sorted(done) if not checkpoint_ok(runs_root, done[k][0])), None)
    if bad is None and any(sidecar_path(runs_root, key, j).exists() for j in range(len(done), n_stages)):
        bad = len(done)  # done holds stages 0..len(done)-1: read_sidecars stops at the first unreadable one
    return bad


def drop_stages_from(runs_root: Path, key: str, k: int, n_stages: int, done: dict[int, Finished]) -> None:
    """Forget stage `k` and every later one: their sidecars and snapshots, and their entries in `done`."""
    for j in range(k, n_stages):
        sidecar_path(runs_root, key, j).unlink(missing_ok=True)
        snapshot_path(runs_root, key, j).unlink(missing_ok=True)
        done.pop(j, None)


def reusable_stages(runs_root: Path, key: str, n_stages: int) -> dict[int, Finished]:
    """The finished stages of run `key` that can be reused as they are; from the first unusable one on (see
    :func:`first_unusable`), stages are dropped so that they are recomputed."""
    done = read_sidecars(runs_root, key, n_stages)
    bad = first_unusable(runs_root, key, n_stages, done)
    if bad is not None:
        drop_stages_from(runs_root, key, bad, n_stages, done)
    return done
