"""Mid-stage snapshots (growlib.snapshots): a stage interrupted between two rollouts resumes where it stopped, in a
new process, and computes exactly what the uninterrupted stage does; a snapshot that cannot resume its stage is
dropped, said once, and the stage retrained from its start."""

from __future__ import annotations

import dataclasses
import logging
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch
from stable_baselines3 import PPO

from growlib import checkpoints, snapshots
from growlib.specs import RunResult, RunSpec
from growlib.train import load_result, train
from tests.test_train import tiny_ant_spec, tiny_sparse_spec, tiny_spec

STEPS = 512
"""Env steps per stage: 4 rollouts of 2 envs x 64 steps, periodic evaluations every 128."""
STOP_AT = STEPS + 256
"""Where the interrupted run stops: right after its snapshot at the 3rd rollout of stage 1 (grown, loaded)."""


def long_spec(kind: str) -> RunSpec:
    """The tests' tiny two-stage run (`kind`: room | sparse | ant) with longer stages."""
    spec = {"room": tiny_spec, "sparse": tiny_sparse_spec, "ant": tiny_ant_spec}[kind](n_stages=2)
    return dataclasses.replace(spec, stages=tuple(dataclasses.replace(s, steps=STEPS) for s in spec.stages))


class _Stop(Exception):
    pass


def _interrupted(spec: RunSpec, root: Path) -> Path:
    """Train `spec` with a snapshot at every rollout start, stopping right after the one at :data:`STOP_AT`; returns
    that snapshot's path."""
    save = snapshots.save

    def save_then_stop(path: Path, snap: snapshots.Snapshot) -> None:
        save(path, snap)
        if snap["timestep"] == STOP_AT:
            raise _Stop

    with pytest.MonkeyPatch.context() as m:
        m.setattr(snapshots, "save", save_then_stop)
        with pytest.raises(_Stop):
            train(spec, root, progress=False, tensorboard=False, snapshot_every_s=0.0)
    path = checkpoints.snapshot_path(root, spec.key, 1)
    assert path.is_file() and not checkpoints.sidecar_path(root, spec.key, 1).exists()
    return path


_RUNS: dict[tuple[str, str], Path] = {}


def _trained(kind: str, how: str, factory: pytest.TempPathFactory) -> Path:
    """The runs folder of `long_spec(kind)` trained uninterrupted without snapshots (`how` ``ref``) or interrupted
    at :data:`STOP_AT` (``cut``), once per session: tests copy a ``cut`` folder before they resume it."""
    if (kind, how) not in _RUNS:
        root = factory.mktemp(f"{kind}-{how}")
        if how == "ref":
            with pytest.MonkeyPatch.context() as m:  # every_s=None takes no snapshot
                m.setattr(snapshots, "save", lambda path, snap: pytest.fail(f"a snapshot at {snap['timestep']}"))
                train(long_spec(kind), root, progress=False, tensorboard=False, snapshot_every_s=None)
        else:
            _interrupted(long_spec(kind), root)
        _RUNS[kind, how] = root
    return _RUNS[kind, how]


def _cut_copy(kind: str, factory: pytest.TempPathFactory, tmp_path: Path) -> Path:
    """A copy of the interrupted run's folder to resume, and the path of its snapshot there."""
    shutil.copytree(_trained(kind, "cut", factory), tmp_path / "cut")
    return tmp_path / "cut"


def _assert_same_run(spec: RunSpec, a_root: Path, a: RunResult, b_root: Path, b: RunResult) -> None:
    assert a.episodes == b.episodes and a.dormant == b.dormant and a.final_return == b.final_return  # every field
    assert [(s.step_start, s.step_end, s.arch, s.final_return) for s in a.stages] == \
        [(s.step_start, s.step_end, s.arch, s.final_return) for s in b.stages]
    final = [PPO.load(root / r.stages[-1].checkpoint, device="cpu") for root, r in ((a_root, a), (b_root, b))]
    for p, q in zip(final[0].policy.parameters(), final[1].policy.parameters(), strict=True):
        assert torch.equal(p, q)


RESUME = textwrap.dedent(
    """
    import sys, torch
    torch.set_num_threads(1)
    sys.path.insert(0, {root!r})
    from growlib import snapshots
    from growlib.train import train
    from tests.test_snapshots import long_spec
    restore = snapshots.restore
    def restore_and_say(snap, model, venv, callback):
        restore(snap, model, venv, callback)
        print("resumed at", model.num_timesteps, flush=True)
    snapshots.restore = restore_and_say
    train(long_spec({kind!r}), {runs!r}, progress=False, tensorboard=False, snapshot_every_s=0.0)
    """
)


# Room (dense input layer), Room with the sparse one (its layout and Adam state), Ant (VecNormalize, MuJoCo replay)
@pytest.mark.parametrize("kind", ["room", "sparse", "ant"])
def test_a_stage_resumed_from_its_snapshot_in_a_new_process_equals_the_uninterrupted_one(tmp_path, kind,
                                                                                       tmp_path_factory):
    spec, ref = long_spec(kind), _trained(kind, "ref", tmp_path_factory)
    cut = _cut_copy(kind, tmp_path_factory, tmp_path)
    script = RESUME.format(root=str(Path(__file__).resolve().parent.parent), kind=kind, runs=str(cut))
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=600,
                          env={"OMP_NUM_THREADS": "1", "PATH": "/usr/bin:/bin"})
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert f"resumed at {STOP_AT}" in proc.stdout  # from the snapshot, not from the stage's start
    resumed = load_result(spec, cut)
    _assert_same_run(spec, ref, load_result(spec, ref), cut, resumed)
    assert not checkpoints.snapshot_path(cut, spec.key, 1).exists()  # a finished stage's snapshot is deleted
    assert resumed.stages[1].wall_s > 0


@pytest.mark.parametrize("damage", ["replay", "truncated", "other_stage_start"])
def test_a_snapshot_that_cannot_resume_its_stage_is_dropped_and_the_stage_retrained(tmp_path, damage, caplog,
                                                                                 tmp_path_factory):
    spec, ref = long_spec("room"), _trained("room", "ref", tmp_path_factory)
    cut = _cut_copy("room", tmp_path_factory, tmp_path)
    path = checkpoints.snapshot_path(cut, spec.key, 1)
    snap = torch.load(path, weights_only=False)
    if damage == "replay":  # env 0's episode replayed on another level: it arrives at another observation
        snap["envs"][0]["episode_seed"] += 1
        snapshots.save(path, snap)
    elif damage == "other_stage_start":
        snap["step_start"] += 128
        snapshots.save(path, snap)
    else:
        path.write_bytes(path.read_bytes()[:1000])
    with caplog.at_level(logging.ERROR):
        resumed = train(spec, cut, progress=False, tensorboard=False, snapshot_every_s=None)
    said = "unusable" if damage == "truncated" else "cannot resume the stage"
    assert sum(said in r.getMessage() for r in caplog.records) == 1, [r.getMessage() for r in caplog.records]
    assert not path.exists()
    _assert_same_run(spec, ref, load_result(spec, ref), cut, resumed)


def test_snapshots_are_taken_every_so_often_and_only_between_rollouts(tmp_path, monkeypatch):
    """With ``every_s=0``, a snapshot at every rollout start but each stage's first (``every_s=None`` takes none:
    :func:`_trained`'s reference runs fail if one does)."""
    spec = long_spec("room")
    taken: list[tuple[int, int]] = []
    save = snapshots.save
    monkeypatch.setattr(snapshots, "save", lambda path, snap: (taken.append((snap["stage"], snap["timestep"])),
                                                              save(path, snap)))
    train(spec, tmp_path / "a", progress=False, tensorboard=False, snapshot_every_s=0.0)
    rollout = spec.params.n_steps * spec.params.n_envs
    assert taken == [(k, k * STEPS + j * rollout) for k in range(2) for j in range(1, STEPS // rollout)]
    assert not list((tmp_path / "a").rglob("*.snapshot.pt"))  # deleted as each stage finished


@pytest.mark.parametrize("touched", ["before", "after"])
def test_a_request_touched_after_the_last_snapshot_takes_one_at_the_next_rollout_start(tmp_path, monkeypatch,
                                                                                        touched):
    """A request file touched before the stage began (an earlier stop's) takes no snapshot; one touched after each
    snapshot (its time set an hour ahead) takes one at every rollout start, as ``every_s=0`` does, though the
    interval is never due."""
    spec = long_spec("room")
    taken: list[tuple[int, int]] = []
    save = snapshots.save
    monkeypatch.setattr(snapshots, "save", lambda path, snap: (taken.append((snap["stage"], snap["timestep"])),
                                                              save(path, snap)))
    request = checkpoints.snapshot_request_path(tmp_path)
    request.touch()
    when = request.stat().st_mtime + (-3600 if touched == "before" else 3600)
    os.utime(request, (when, when))
    train(spec, tmp_path, progress=False, tensorboard=False, snapshot_every_s=1e9)
    rollout = spec.params.n_steps * spec.params.n_envs
    every = [(k, k * STEPS + j * rollout) for k in range(2) for j in range(1, STEPS // rollout)]
    assert taken == ([] if touched == "before" else every)


def test_the_update_log_keeps_one_row_per_update_of_a_resumed_stage(tmp_path):
    """Two event files of one stage (a stage resumed from its snapshot logs the updates after it again) give one row
    per (stage, timestep), the later file's value kept; stages come from the folder names, rows sorted."""
    from torch.utils.tensorboard import SummaryWriter

    folder = checkpoints.run_dir(tmp_path, "k")
    logged = {("stage_0_0", "first"): {256: 0.1, 384: 0.2, 512: 0.3}, ("stage_0_0", "resumed"): {384: 0.25, 512: 0.35},
              ("stage_1_0", "first"): {768: 0.9}}
    for n, ((stage, _), values) in enumerate(logged.items()):
        writer = SummaryWriter(str(folder / "tb" / stage), filename_suffix=f".{n}")
        for step, v in values.items():
            writer.add_scalar("train/clip_fraction", v, step)
            writer.add_scalar("time/fps", 100.0, step)  # not an update's: left out
        writer.close()
        for events in (folder / "tb" / stage).glob(f"events.out.tfevents.*.{n}"):
            os.utime(events, (1_000_000 + n, 1_000_000 + n))  # written in this order
    log = checkpoints.update_log(tmp_path, "k")
    assert list(log.columns) == ["stage", "timestep", "clip_fraction"]
    assert log[["stage", "timestep"]].values.tolist() == [[0, 256], [0, 384], [0, 512], [1, 768]]
    assert log["clip_fraction"].tolist() == pytest.approx([0.1, 0.25, 0.35, 0.9])  # float32 in the log
    assert checkpoints.update_log(tmp_path, "none").empty


def test_a_run_logs_every_update_but_each_stage_s_last(tmp_path):
    """SB3 writes a rollout's log before that rollout's update: a stage of R rollouts has R - 1 rows, at the ends of
    rollouts 2..R, each with what SB3's PPO logs of an update."""
    spec = long_spec("room")
    train(spec, tmp_path, progress=False, tensorboard=True, snapshot_every_s=None)
    log = checkpoints.update_log(tmp_path, spec.key)
    rollout = spec.params.n_steps * spec.params.n_envs
    per_stage = STEPS // rollout
    assert log.groupby("stage").size().to_dict() == {0: per_stage - 1, 1: per_stage - 1}
    assert log["timestep"].tolist() == [k * STEPS + i * rollout for k in (0, 1) for i in range(2, per_stage + 1)]
    assert {"entropy_loss", "approx_kl", "clip_fraction", "value_loss", "policy_gradient_loss"} <= set(log.columns)
    assert log["entropy_loss"].lt(0).all() and log["clip_fraction"].between(0, 1).all()
