"""Bad input gets one clear error before any work starts (table-driven); corrupt sidecars and failures inside
training are handled like corrupt checkpoints: reported once, recomputed, never a `running` row left behind."""

from __future__ import annotations

import contextlib
import io
import json
import logging
import math
import os
import sqlite3
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import pytest

from growlib import experiments as ex
from growlib import nets, paths, runner, trials
from growlib.envs import make_env, make_vec_env
from growlib.nets import Arch, build_ppo
from growlib.params import PPOParams
from growlib.specs import EvalSpec, RunSpec, StageSpec, _n_params
from growlib.store import Store
from growlib.study import Study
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
    return lambda root: trials.TrialFunction(exp.approach("static-d1"), ex.get_profile("ci"), str(root))(config, 1, 0)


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
    # below RunSpec: numpy's SeedSequence rejected these 9-15 frames deep
    ("negative seed of an env", lambda: make_env(ANT, "train", -1), "make_env: seed"),
    ("negative seed of a vector env", lambda: make_vec_env(ANT, 2, "train", -3), "make_vec_env: seed"),
    ("negative seed of an agent", lambda: build_ppo(ANT, Arch((16,)), seed=-1), "build_ppo: seed"),
    ("negative seed of an agent on its env",
     lambda: build_ppo(ANT, Arch((16,)), seed=-1, env=make_vec_env(ANT, 1)), "build_ppo: seed"),
    # Arch coerced these silently: (16.7,) -> (16,), ("16",) -> (16,), (True, 4) -> (1, 4)
    ("float width", lambda: Arch((16.7,)), "Arch.sizes"),
    ("string width", lambda: Arch(("16",)), "Arch.sizes"),
    ("bool width", lambda: Arch((True, 4)), "Arch.sizes"),
    # sizes that passed validation, then failed in torch's allocator or got the process killed for memory
    ("width that cannot fit", lambda: Arch((2**31,)), "Arch.sizes (2147483648,) cannot fit"),
    ("run width that cannot fit", lambda: _run(width=10**7), "RunSpec.width=10000000"),
    ("extractor that cannot fit once grown", lambda: RunSpec.grown(ROOM, Arch((2**13, 2**13)), "wider", 5, 128, OK),
     "Arch.sizes (131072, 8192) cannot fit"),
]


def _snapshot(root: Path) -> tuple[list[str], list[tuple]]:
    files = sorted(str(p.relative_to(root)) for p in root.rglob("*")) if root.exists() else []
    rows = []
    db = root / "results.sqlite"
    if db.exists():
        store = Store(db)
        rows = [tuple(r) for t in ("runs", "stages", "evaluations") for r in store.frame(t).itertuples(index=False)]
    return files, rows


STATED_MEMORY = 12 * 2**30
"""The machine memory the table's cases are refused against (this VM has ~23 GiB, the GPU hosts 128 GiB)."""


@pytest.mark.parametrize("case, action, field", CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_one_clear_error_and_writes_nothing(tmp_path, monkeypatch, case, action, field):
    monkeypatch.setattr(nets, "memory_bytes", lambda: STATED_MEMORY, raising=False)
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


def test_what_cannot_fit_is_measured_against_this_machines_memory():
    assert nets.memory_bytes() == os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") > 2**30
    with pytest.raises(ValueError, match=r"needs at least 2,048.00 GiB .* this machine has"):
        Arch((2**36,))  # on any machine
    _run(width=2048)  # the study's largest is 512: well within
    # the count behind a run's check is a lower bound of the real network's, close to it
    for env, params in ((ROOM, OK), (ANT, PPOParams.for_env(ANT, n_steps=64, n_envs=2, batch_size=64))):
        real = sum(p.numel() for p in build_ppo(env, Arch((16, 8)), params, width=32).policy.parameters())
        assert 0.99 * real < _n_params(env, Arch((16, 8)), 32) <= real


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
        runner.run_approach(exp, approach, Study.of("ci"), progress=False)
    store = Store(paths.db_path("ci"))
    runs = store.frame("runs")
    assert len(runs) == 1 and runs.status.iloc[0] == "failed"
    key = runs.run_key.iloc[0]
    assert store.run_error(key) == "RuntimeError: disk full"
    assert not (paths.runs_dir("ci") / key).exists()  # nothing finished: no empty run folder
    monkeypatch.setattr(train_mod, "_train_stage", real)
    runner.run_approach(exp, approach, Study.of("ci"), progress=False)
    assert store.run_status(key) == "finished" and store.run_error(key) is None


# --------------------------------------------------------------------------------------------- bad files


def _not_a_database(root: Path) -> Path:
    db = root / "data" / "ci" / "results.sqlite"
    db.parent.mkdir(parents=True)
    db.write_bytes(b"these are not the bytes of an SQLite database\n" * 40)
    return db


def _foreign_store(root: Path) -> Path:
    db = root / "data" / "ci" / "results.sqlite"
    db.parent.mkdir(parents=True)
    con = sqlite3.connect(db)
    # growlib's runs table but for its key: run_approach trained a whole trial, then failed to record it
    con.execute("CREATE TABLE runs (id INTEGER PRIMARY KEY, spec_json TEXT, seed INTEGER, n_stages INTEGER, "
                "status TEXT, created REAL)")
    con.execute("INSERT INTO runs VALUES (1, '{}', 0, 1, 'finished', 0.0)")
    con.commit()
    con.close()
    return db


def _manifest(text: str) -> Callable[[Path], Path]:
    """A shipped ci HPO whose MANIFEST.json is `text` (a real store beside it)."""

    def setup(root: Path) -> Path:
        folder = root / "results" / "ci" / "deeper-ant" / "grown-d4"
        folder.mkdir(parents=True)
        Store(folder / "store.sqlite")
        (folder / "MANIFEST.json").write_text(text)
        return folder / "MANIFEST.json"

    return setup


_GOOD = json.dumps({"scale": "ci", "experiment": "deeper-ant", "approach": "grown-d4", "commit": "abc",
                    "computation_version": 2, "machine": {"cpu": "x"}, "files": {}}, indent=1)


def _cli(*argv: str) -> None:
    """``python -m growlib.ship ARGV``: it must exit 2 with one line on stderr, raised here as the error."""
    from growlib import ship

    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        rc = ship.main(list(argv))
    assert rc == 2, (rc, err.getvalue())
    raise ValueError(err.getvalue().removesuffix("\n"))


def _run_approach() -> None:
    exp = ex.experiment("deeper-ant")
    runner.run_approach(exp, exp.approach("static-d2"), Study.of("ci"), progress=False)


def _archive(name: str) -> Callable[[], object]:
    from growlib import archive

    return lambda: getattr(archive, name)(Study.of("ci"))


# (case id, setup: (root) -> the bad file, action under GROWLIB root `root`, text the message must hold besides the
# file's path)
FILE_CASES: list[tuple[str, Callable[[Path], Path], Callable[[], object], str]] = [
    ("store that is not a database", _not_a_database, lambda: Store(paths.db_path("ci")), "not a results store"),
    ("HPO on a store that is not a database", _not_a_database, _run_approach, "not a results store"),
    ("store of a foreign schema", _foreign_store, lambda: Store(paths.db_path("ci")),
     "its table runs has no column run_key"),
    ("HPO on a store of a foreign schema", _foreign_store, _run_approach, "its table runs has no column run_key"),
    ("truncated MANIFEST: shipped", _manifest(_GOOD[: len(_GOOD) // 2]), _archive("shipped"), "not valid JSON"),
    ("truncated MANIFEST: import_all", _manifest(_GOOD[: len(_GOOD) // 2]), _archive("import_all"), "not valid JSON"),
    ("truncated MANIFEST: stale", _manifest(_GOOD[: len(_GOOD) // 2]), _archive("stale"), "not valid JSON"),
    ("truncated MANIFEST: CLI stale", _manifest(_GOOD[:-3]), lambda: _cli("stale", "--scale", "ci"),
     "not valid JSON"),
    ("truncated MANIFEST: CLI import", _manifest(_GOOD[:-3]), lambda: _cli("import", "--scale", "ci"),
     "not valid JSON"),
    ("empty MANIFEST", _manifest(""), _archive("import_all"), "not valid JSON"),
    ("MANIFEST without files", _manifest(json.dumps({k: v for k, v in json.loads(_GOOD).items() if k != "files"})),
     _archive("import_all"), 'has no "files" table'),
    ("MANIFEST without files: CLI stale",
     _manifest(json.dumps({k: v for k, v in json.loads(_GOOD).items() if k != "files"})),
     lambda: _cli("stale", "--scale", "ci"), 'has no "files" table'),
    ("MANIFEST not an object", _manifest("[1, 2]"), _archive("shipped"), "is a JSON list"),
    ("MANIFEST without its experiment",
     _manifest(json.dumps({k: v for k, v in json.loads(_GOOD).items() if k != "experiment"})),
     _archive("stale"), "has no experiment"),
]


@pytest.mark.parametrize("case, setup, action, text", FILE_CASES, ids=[c[0] for c in FILE_CASES])
def test_a_bad_file_is_one_line_naming_it_and_writes_nothing(tmp_path, monkeypatch, case, setup, action, text):
    monkeypatch.setattr(paths, "ROOT", tmp_path)
    bad = setup(tmp_path)
    before = sorted((str(p.relative_to(tmp_path)), p.is_file() and p.read_bytes()) for p in tmp_path.rglob("*"))
    with pytest.raises(ValueError) as err:
        action()
    message = str(err.value)
    assert str(bad) in message and text in message and "\n" not in message, message
    after = sorted((str(p.relative_to(tmp_path)), p.is_file() and p.read_bytes()) for p in tmp_path.rglob("*"))
    assert after == before  # no store made or migrated, no run folder, nothing imported
