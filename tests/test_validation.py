"""Bad input gets one clear error before any work starts (table-driven); corrupt sidecars and failures inside
training are handled like corrupt checkpoints: reported once, recomputed, never a `running` row left behind."""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import pytest

from growlib import experiments as ex
from growlib import runner
from growlib.nets import Arch
from growlib.params import PPOParams
from growlib.specs import EvalSpec, RunSpec, StageSpec
from growlib.store import Store
from growlib.train import record, train

ROOM, ANT = "Room-Random-10x10", "Ant"
OK = PPOParams.for_env(ROOM, n_steps=64, n_envs=2, batch_size=64, n_epochs=1)
EVAL = EvalSpec(every=128, episodes=1, final_episodes=1)
CONFIG = {"learning_rate": 0.001, "ent_coef": 0.01, "n_epochs": 5, "batch_size": 64}


def _run(**kw) -> RunSpec:
    base = {"arch": Arch((16, 16)), "stages": (StageSpec(ROOM, 128), StageSpec(ROOM, 128, "wider")), "params": OK,
            "evaluation": EVAL}
    return RunSpec(**{**base, **kw})


def _params(env: str = ROOM, **kw) -> Callable[[], object]:
    return lambda: PPOParams.for_env(env, **{"n_steps": 64, "n_envs": 2, "batch_size": 64, **kw})


def _trial(config: dict) -> Callable[[Path], object]:
    exp = ex.experiment("deeper-room-random")
    return lambda root: runner.TrialFunction(exp.approach("static-d1"), ex.get_profile("ci"), str(root))(config, 1, 0)


# (case id, action: () -> spec | (runs root) -> anything, field the message must name)
CASES: list[tuple[str, Callable, str]] = [
    ("gamma above 1", _params(gamma=1.5), "PPOParams.gamma"),
    ("gamma 0", _params(gamma=0.0), "PPOParams.gamma"),
    ("gae_lambda negative", _params(gae_lambda=-0.5), "PPOParams.gae_lambda"),
    ("clip_range negative", _params(clip_range=-0.2), "PPOParams.clip_range"),
    ("ent_coef negative", _params(ent_coef=-1.0), "PPOParams.ent_coef"),
    ("max_grad_norm negative", _params(max_grad_norm=-1.0), "PPOParams.max_grad_norm"),
    ("vf_coef negative", _params(vf_coef=-0.5), "PPOParams.vf_coef"),
    ("batch larger than the rollout", _params(batch_size=256), "PPOParams.batch_size"),
    ("batch of 1 on Room", _params(batch_size=1), "PPOParams.batch_size"),
    ("batch of 1 on Ant", _params(ANT, batch_size=1), "PPOParams.batch_size"),
    ("batch as float", _params(batch_size=64.0), "PPOParams.batch_size"),
    ("no epochs", _params(n_epochs=0), "PPOParams.n_epochs"),
    ("negative learning rate", _params(learning_rate=-1.0), "PPOParams.learning_rate"),
    ("NaN learning rate", _params(learning_rate=math.nan), "PPOParams.learning_rate"),
    ("no rollout steps", _params(n_steps=0), "PPOParams.n_steps"),
    ("no envs", _params(n_envs=0), "PPOParams.n_envs"),
    ("normalize_env not a bool", _params(normalize_env=1), "PPOParams.normalize_env"),
    ("learning rate outside the search space",
     lambda: PPOParams.from_config(ROOM, {"learning_rate": 5}, n_steps=64, n_envs=2), "learning_rate=5"),
    ("batch outside the search space", lambda: PPOParams.from_config(ROOM, {"batch_size": 33}, n_steps=64, n_envs=2),
     "batch_size=33"),
    ("unknown tuned name", lambda: PPOParams.from_config(ROOM, {"lr": 1e-3}, n_steps=64, n_envs=2), "'lr'"),
    ("trial outside the search space", _trial({**CONFIG, "learning_rate": 5}), "learning_rate=5"),
    ("trial with a missing name", _trial({k: v for k, v in CONFIG.items() if k != "n_epochs"}), "'n_epochs'"),
    ("widen factor 1", lambda: _run(widen_factor=1), "RunSpec.widen_factor"),
    ("widen factor 0", lambda: _run(widen_factor=0), "RunSpec.widen_factor"),
    ("widen factor 2.0", lambda: _run(widen_factor=2.0), "RunSpec.widen_factor"),
    ("widen noise negative", lambda: _run(widen_noise=-1.0), "RunSpec.widen_noise"),
    ("widen noise NaN", lambda: _run(widen_noise=math.nan), "RunSpec.widen_noise"),
    ("negative seed", lambda: _run(seed=-1), "RunSpec.seed"),
    ("width 0", lambda: _run(width=0), "RunSpec.width"),
    ("no stages", lambda: _run(stages=()), "RunSpec.stages"),
    ("stages as a list", lambda: _run(stages=[StageSpec(ROOM, 128)]), "RunSpec.stages"),
    ("params not PPOParams", lambda: _run(params={"learning_rate": 1e-3}), "RunSpec.params"),
    ("evaluation every 0", lambda: EvalSpec(every=0), "EvalSpec.every"),
    ("evaluation every -5", lambda: EvalSpec(every=-5), "EvalSpec.every"),
    ("no evaluation episodes", lambda: EvalSpec(episodes=0), "EvalSpec.episodes"),
    ("no final episodes", lambda: EvalSpec(final_episodes=0), "EvalSpec.final_episodes"),
    ("evaluation horizon 0", lambda: EvalSpec(horizon=0), "EvalSpec.horizon"),
    ("stage of 0 steps", lambda: StageSpec(ROOM, 0), "StageSpec.steps"),
    ("stage of float steps", lambda: StageSpec(ROOM, 128.0), "StageSpec.steps"),
    ("unknown growth op", lambda: StageSpec(ROOM, 128, "taller"), "StageSpec.grow"),
    ("unknown env", lambda: StageSpec("Room-9x9", 128), "unknown environment 'Room-9x9'"),
]


def _snapshot(root: Path) -> tuple[list[str], list[tuple]]:
    files = sorted(str(p.relative_to(root)) for p in root.rglob("*")) if root.exists() else []
    rows = []
    db = root / "results.sqlite"
    if db.exists():
        store = Store(db)
        rows = [tuple(r) for t in ("runs", "stages", "evaluations") for r in store.frame(t).itertuples(index=False)]
    return files, rows


@pytest.mark.parametrize("case, action, field", CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_one_clear_error_and_writes_nothing(tmp_path, case, action, field):
    store = Store(tmp_path / "results.sqlite")
    before = _snapshot(tmp_path)

    def attempt():
        made = action(store.runs_root) if action.__code__.co_argcount == 1 else action()
        if isinstance(made, RunSpec):  # a spec that slipped through would train: it must not get this far
            record(store, made, train(made, store.runs_root, progress=False, tensorboard=False))

    with pytest.raises(ValueError) as err:
        attempt()
    message = str(err.value)
    assert field in message and "\n" not in message, message
    assert _snapshot(tmp_path) == before  # no run folder, no store row


def test_widen_factor_2_is_the_only_key_of_factor_two():
    assert _run(widen_factor=2).key == _run().key  # 2.0 is refused rather than given another run key


# --------------------------------------------------------------------------------------------- sidecars


def _tiny(tmp_path: Path) -> tuple[RunSpec, Store]:
    spec = RunSpec.grown(ROOM, Arch((16,)), "deeper", 2, 128, OK, evaluation=EVAL)
    return spec, Store(tmp_path / "results.sqlite")


@pytest.mark.parametrize("damage", ["truncated", "foreign keys", "another stage", "not an object"])
def test_a_corrupt_sidecar_is_reported_once_and_recomputed(tmp_path, caplog, damage):
    spec, store = _tiny(tmp_path)
    ref = train(spec, store.runs_root, progress=False, tensorboard=False)
    sidecar = store.runs_root / spec.key / "stage_0.json"
    text = sidecar.read_text()
    sidecar.write_text({
        "truncated": text[: len(text) // 2],
        "foreign keys": '{"stage": {"run": 1}, "episodes": []}',
        "another stage": (store.runs_root / spec.key / "stage_1.json").read_text(),
        "not an object": "[1, 2, 3]",
    }[damage])
    with caplog.at_level(logging.ERROR, logger="growlib.train"):
        again = train(spec, store.runs_root, progress=False, tensorboard=False)
        record(store, spec, again)
    corrupt = [r for r in caplog.records if "sidecar" in r.getMessage() and "corrupt" in r.getMessage()]
    assert len(corrupt) == 1 and "stage 0" in corrupt[0].getMessage()
    timing = ("wall_s", "steps_per_s", "checkpoint_sha256")  # all else is recomputed identically
    assert again.stages == tuple(replace(a, **{f: getattr(b, f) for f in timing})
                                 for a, b in zip(ref.stages, again.stages, strict=True))
    assert again.episodes == ref.episodes and store.run_status(spec.key) == "finished"


def test_a_failure_inside_training_is_recorded_by_the_driver_and_retried(tmp_path, monkeypatch):
    """A run that raises while it trains stops the HPO; the driver records it ``failed`` with its one-line error,
    leaves no empty run folder, and a rerun trains and records it ``finished``."""
    from growlib import paths
    from growlib import train as train_mod

    monkeypatch.setattr(paths, "ROOT", tmp_path)
    exp = ex.experiment("deeper-room-random")
    approach = exp.approach("static-d1")
    real = train_mod._train_stage
    monkeypatch.setattr(train_mod, "_train_stage", lambda *a, **k: (_ for _ in ()).throw(RuntimeError("disk full")))
    with pytest.raises(RuntimeError, match="disk full"):
        runner.run_approach(exp, approach, "ci", progress=False)
    store = Store(paths.db_path("ci"))
    runs = store.frame("runs")
    assert len(runs) == 1 and runs.status.iloc[0] == "failed"
    key = runs.run_key.iloc[0]
    assert store.run_error(key) == "RuntimeError: disk full"
    assert not (paths.runs_dir("ci") / key).exists()  # nothing finished: no empty run folder
    monkeypatch.setattr(train_mod, "_train_stage", real)
    runner.run_approach(exp, approach, "ci", progress=False)
    assert store.run_status(key) == "finished" and store.run_error(key) is None
