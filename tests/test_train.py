"""The runner: stages, growth, curriculum, resume after SIGKILL, divergence, the store."""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import textwrap
import threading
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import torch
from stable_baselines3 import PPO

from growlib import shipping
from growlib.evaluation import Evaluator, worst_return
from growlib.morph import grow_agent
from growlib.nets import Arch
from growlib.params import PPOParams
from growlib.specs import EvalSpec, RunSpec, StageSpec
from growlib.store import Store
from growlib.train import load_result, record, train

ROOM = "Room-Random-10x10"
TINY = PPOParams.for_env(ROOM, n_steps=64, n_envs=2, batch_size=64, n_epochs=2)
EVAL = EvalSpec(every=128, episodes=2, final_episodes=3)


def tiny_spec(n_stages: int = 2, op: str | None = "deeper", envs: str | list[str] = ROOM, **kw) -> RunSpec:
    return RunSpec.grown(envs, Arch.static(1, 32), op, n_stages, 256, TINY, evaluation=EVAL, **kw)


TINY_ANT = PPOParams.for_env("Ant", n_steps=64, n_envs=2, batch_size=64, n_epochs=2)


def tiny_sparse_spec(n_stages: int = 2) -> RunSpec:
    """The tiny Room run with MiniHack's sparse input layer (growlib.chars.BlankCollapsedLinear)."""
    return tiny_spec(n_stages, chars_input="sparse")


def tiny_ant_spec(n_stages: int = 2) -> RunSpec:
    """Ant with the thesis's VecNormalize (observations and rewards); short evaluations."""
    return RunSpec.grown("Ant", Arch.static(1, 16), "deeper", n_stages, 256, TINY_ANT, evaluation=EvalSpec(256, 1, 1))


def test_spec_identity_and_validation():
    a, b = tiny_spec(), tiny_spec()
    assert a.key == b.key and len(a.key) == 16
    assert tiny_spec(seed=1).key != a.key
    assert tiny_spec().archs == (Arch((32,)), Arch((32, 32)))
    with pytest.raises(ValueError, match="depth >= 2"):
        tiny_spec(op="wider")  # widening a depth-1 extractor is impossible
    with pytest.raises(ValueError, match="StageSpec.grow must be"):
        RunSpec(Arch((8,)), (StageSpec(ROOM, 10), StageSpec(ROOM, 10, "taller")), TINY)
    with pytest.raises(ValueError, match="one environment family"):
        RunSpec(Arch((8,)), (StageSpec(ROOM, 10), StageSpec("Ant", 10)), TINY)
    with pytest.raises(ValueError, match="unknown environment"):
        RunSpec(Arch((8,)), (StageSpec("Room-9x9", 10),), TINY)


def test_growth_mid_run_keeps_timesteps_and_returns(tmp_path):
    spec = tiny_spec(n_stages=2, op="deeper")
    store = Store(tmp_path / "r.sqlite")
    result = train(spec, store.runs_root, progress=False, tensorboard=False)
    record(store, spec, result)
    s0, s1 = result.stages
    assert result.status == "ok"
    assert s0.step_start == 0 and s1.step_start == s0.step_end  # one continuous timestep axis
    assert s0.arch == (32,) and s1.arch == (32, 32)
    # Right after growth the agent returns exactly what it returned right before growth.
    model = PPO.load(store.runs_root / s0.checkpoint, device="cpu")
    before = Evaluator(ROOM, "heldout", spec.seed, 0, 3)(model, "final", 0)
    grow_agent(model, "deeper")
    after = Evaluator(ROOM, "heldout", spec.seed, 0, 3)(model, "final", 0)
    assert [e.ret for e in before] == [e.ret for e in after]
    assert [e.length for e in before] == [e.length for e in after]
    assert [e.ret for e in before] == [e.ret for e in store.episodes(spec.key, 0) if e.kind == "final"]


def test_finished_runs_are_not_recomputed(tmp_path):
    spec = tiny_spec(n_stages=2)
    store = Store(tmp_path / "r.sqlite")
    first = train(spec, store.runs_root, upto=1, progress=False, tensorboard=False)
    record(store, spec, first)
    assert len(first.stages) == 1 and store.run_status(spec.key) == "running"
    full = train(spec, store.runs_root, progress=False, tensorboard=False)
    record(store, spec, full)
    assert full.stages[0] == first.stages[0]  # stage 0 reused, not retrained
    t0 = time.perf_counter()
    again = train(spec, store.runs_root, progress=False, tensorboard=False)
    record(store, spec, again)
    assert again == full and time.perf_counter() - t0 < 2.0
    assert store.run_status(spec.key) == "finished"


def test_curriculum_switches_env_at_stage(tmp_path):
    spec = tiny_spec(n_stages=2, op=None, envs=[ROOM, "Room-Random-15x15"])
    store = Store(tmp_path / "r.sqlite")
    result = train(spec, store.runs_root, progress=False, tensorboard=False)
    record(store, spec, result)
    assert [s.env for s in result.stages] == [ROOM, "Room-Random-15x15"]
    assert result.stages[1].step_start == result.stages[0].step_end == 256
    assert result.stages[1].arch == (32,)
    # 15x15 episodes are limited to 300 steps, 10x10 ones to 200
    lengths = store.frame("evaluations").groupby("stage")["length"].max()
    assert lengths[0] <= 200 and lengths[1] <= 300


def test_corrupt_checkpoint_is_recomputed(tmp_path, caplog):
    spec = tiny_spec(n_stages=2)
    store = Store(tmp_path / "r.sqlite")
    ref = train(spec, store.runs_root, progress=False, tensorboard=False)
    record(store, spec, ref)
    ckpt = store.runs_root / ref.stages[1].checkpoint
    ckpt.write_bytes(b"not a zip")
    again = train(spec, store.runs_root, progress=False, tensorboard=False)
    record(store, spec, again)
    assert "corrupt" in caplog.text and caplog.text.count("recomputing") == 1
    assert again.final_return == ref.final_return  # same deterministic stage recomputed
    (store.runs_root / ref.stages[0].checkpoint).unlink()
    caplog.clear()
    third = train(spec, store.runs_root, progress=False, tensorboard=False)
    record(store, spec, third)
    assert "missing" in caplog.text and third.final_return == ref.final_return
    # the dropped and recomputed stages are recorded anew (record() replaces a stage's rows): store == result
    assert list(store.stages(spec.key).values()) == list(third.stages)
    assert Counter(store.episodes(spec.key)) == Counter(e for eps in third.episodes for e in eps)


def _train_poisoned(spec: RunSpec, store: Store, monkeypatch, upto: int | None = None):
    """Train `spec` with its policy poisoned after the first update (as a NaN loss would)."""
    from growlib.evaluation import StageCallback

    original = StageCallback._on_rollout_start

    def poison(self):
        if self.model.num_timesteps > 0:
            with torch.no_grad():
                next(self.model.policy.parameters()).fill_(float("nan"))
        original(self)

    with monkeypatch.context() as m:
        m.setattr(StageCallback, "_on_rollout_start", poison)
        result = train(spec, store.runs_root, upto=upto, progress=False, tensorboard=False)
    record(store, spec, result)
    return result


def test_divergence_ends_run_with_worst_cost(tmp_path, monkeypatch):
    params = PPOParams.for_env("Ant", n_steps=32, n_envs=1, batch_size=32, n_epochs=1)
    spec = RunSpec.grown("Ant", Arch.static(1, 16), "deeper", 2, 64, params, evaluation=EvalSpec(64, 1, 1))
    store = Store(tmp_path / "r.sqlite")
    result = _train_poisoned(spec, store, monkeypatch)  # the run must not crash
    assert result.status == "diverged"
    assert result.final_return == worst_return("Ant") and result.cost == 4000.0
    assert store.run_status(spec.key) == "diverged"
    assert len(result.stages) == 1 and result.stages[0].status == "diverged"
    # asking again returns the same verdict without training
    again = train(spec, store.runs_root, progress=False, tensorboard=False)
    record(store, spec, again)
    assert again.status == "diverged" and store.run_status(spec.key) == "diverged"


def test_a_diverged_curriculum_run_costs_the_worst_of_its_last_stage(tmp_path, monkeypatch):
    """Diverged in its 10x10 stage, a 10x10 -> 15x15 run is ranked where its cost is measured: by the 15x15
    room's worst return (-3.0: 300 steps at -0.01), not the 10x10's -2.0, which beat real 15x15 runs."""
    spec = tiny_spec(n_stages=2, envs=[ROOM, "Room-Random-15x15"])
    result = _train_poisoned(spec, Store(tmp_path / "r.sqlite"), monkeypatch)
    assert result.status == "diverged" and len(result.stages) == 1
    assert result.final_return == worst_return("Room-Random-15x15") == -3.0
    at_budget_1 = train(spec, tmp_path / "runs", upto=1, progress=False, tensorboard=False)
    assert at_budget_1.final_return == worst_return(ROOM) == -2.0  # a budget-1 trial is measured on 10x10


RUNNER = textwrap.dedent(
    """
    import sys, torch
    torch.set_num_threads(1)
    sys.path.insert(0, {root!r})
    from tests.test_train import tiny_spec
    from tests.test_train import tiny_ant_spec
    from tests.test_train import tiny_sparse_spec
    from growlib.store import Store
    from growlib.train import record, train
    store = Store(sys.argv[1])
    spec = {spec}(n_stages=3)
    for upto in (1, 2, 3):  # recorded stage by stage, as successive rungs are
        record(store, spec, train(spec, store.runs_root, upto=upto, progress=False, tensorboard=False))
    """
)


def _run_script(tmp_path: Path, db: Path, spec: str = "tiny_spec") -> subprocess.Popen:
    script = tmp_path / "runner.py"
    script.write_text(RUNNER.format(root=str(Path(__file__).resolve().parent.parent), spec=spec))
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.Popen([sys.executable, str(script), str(db)], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def _dump(db: Path) -> tuple[list, list]:
    con = sqlite3.connect(db)
    # (checkpoint checksums differ between runs: SB3's zip stores file times and system info)
    stages = con.execute("SELECT stage, env, arch, step_start, step_end, final_return, checkpoint "
                         "FROM stages ORDER BY stage").fetchall()
    evals = con.execute("SELECT stage, kind, timestep, episode, return, length, status FROM evaluations "
                        "ORDER BY stage, kind, timestep, episode").fetchall()
    con.close()
    return stages, evals


# Ant: VecNormalize statistics resume too; sparse: the sparse layer (collapsed columns, Adam state) resumes exactly
@pytest.mark.parametrize("spec", ["tiny_spec", "tiny_ant_spec", "tiny_sparse_spec"])
def test_resume_after_sigkill_equals_uninterrupted(tmp_path, spec):
    ref_db, killed_db = tmp_path / "ref" / "r.sqlite", tmp_path / "killed" / "r.sqlite"
    make_spec = {"tiny_spec": tiny_spec, "tiny_ant_spec": tiny_ant_spec, "tiny_sparse_spec": tiny_sparse_spec}[spec]
    ref = _run_script(tmp_path, ref_db, spec)
    assert ref.wait(timeout=300) == 0, ref.stderr.read().decode()[-2000:]
    proc = _run_script(tmp_path, killed_db, spec)
    deadline = time.time() + 300
    while time.time() < deadline:  # kill in the middle of stage 2 (after stage 1 is written)
        if killed_db.exists():
            with sqlite3.connect(killed_db) as con:
                try:
                    if con.execute("SELECT COUNT(*) FROM stages").fetchone()[0] >= 1:
                        break
                except sqlite3.OperationalError:
                    pass
        time.sleep(0.05)
    time.sleep(0.5)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    partial, _ = _dump(killed_db)
    assert 1 <= len(partial) < 3, "the kill must land mid-run"
    resumed = _run_script(tmp_path, killed_db, spec)
    assert resumed.wait(timeout=300) == 0, resumed.stderr.read().decode()[-2000:]
    assert _dump(killed_db) == _dump(ref_db)
    zips = [db.parent / "runs" / make_spec(n_stages=3).key / "stage_2.zip" for db in (ref_db, killed_db)]
    final = [PPO.load(z, device="cpu") for z in zips]
    for p, q in zip(final[0].policy.parameters(), final[1].policy.parameters(), strict=True):
        assert torch.equal(p, q)
    if spec == "tiny_sparse_spec":
        assert final[0].policy.features_extractor.pre.sparse  # the layer is kept by the checkpoint
    if spec == "tiny_ant_spec":
        stats = [_normalization(z) for z in zips]
        assert stats[0] == stats[1] and stats[0]["obs"]["count"] > 0


def _normalization(checkpoint: Path) -> dict:
    import json
    import zipfile

    from growlib.checkpoints import NORMALIZATION

    with zipfile.ZipFile(checkpoint) as z:
        return json.loads(z.read(NORMALIZATION))


def test_ant_normalization_is_saved_carried_through_growth_and_frozen_in_evaluation(tmp_path):
    """Thesis 4.2.2 (rl-zoo's Ant: VecNormalize): the statistics are part of the agent."""
    from growlib.checkpoints import load_normalization
    from growlib.nets import training_env

    spec = tiny_ant_spec(n_stages=2)
    result = train(spec, tmp_path, progress=False, tensorboard=False)
    s0, s1 = result.stages
    after0, after1 = _normalization(tmp_path / s0.checkpoint), _normalization(tmp_path / s1.checkpoint)
    assert len(after0["obs"]["mean"]) == 27 and after0["obs"]["count"] > s0.step_end  # reset obs counted too
    assert after1["obs"]["count"] > after0["obs"]["count"]  # stage 2 continued stage 1's statistics
    venv = training_env("Ant", spec.params, spec.seed, stage=1)
    load_normalization(tmp_path / s0.checkpoint, venv)  # what stage 2 starts from (after growth)
    assert venv.obs_rms.mean.tolist() == after0["obs"]["mean"] and venv.ret_rms.count == after0["ret"]["count"]
    model = PPO.load(tmp_path / s0.checkpoint, device="cpu")
    evaluate = Evaluator("Ant", "heldout", spec.seed, 0, 2, normalize=venv.normalize_obs)
    first = evaluate(model, "final", 0)
    assert venv.obs_rms.mean.tolist() == after0["obs"]["mean"]  # frozen: evaluation never updates it
    again = Evaluator("Ant", "heldout", spec.seed, 0, 2, normalize=venv.normalize_obs)  # the same levels
    assert [e.ret for e in again(model, "final", 0)] == [e.ret for e in first]
    seen = np.stack(evaluate.observations)
    assert np.abs(seen).max() <= 10.0  # what the policy saw: normalized (clipped at 10)
    raw = Evaluator("Ant", "heldout", spec.seed, 0, 2)
    raw(model, "final", 0)
    assert np.allclose(seen[0], venv.normalize_obs(raw.observations[0]))
    assert not np.allclose(seen[0], raw.observations[0])


def test_driver_records_worker_results(tmp_path):
    """A worker trains without a store; the driver records the returned result identically."""
    spec = tiny_spec(n_stages=2)
    worker = train(spec, tmp_path / "runs", progress=False, tensorboard=False)
    driver = Store(tmp_path / "driver.sqlite")
    record(driver, spec, worker)
    local = Store(tmp_path / "local" / "r.sqlite")
    record(local, spec, load_result(spec, tmp_path / "runs"))  # read back from the sidecars
    cols = ["stage", "kind", "timestep", "episode", "return", "length", "status"]
    assert driver.frame("evaluations")[cols].equals(local.frame("evaluations")[cols])
    assert driver.run_status(spec.key) == local.run_status(spec.key) == "finished"
    assert list(driver.stages(spec.key).values()) == list(worker.stages)


def test_store_survives_concurrent_readers(tmp_path):
    store = Store(tmp_path / "r.sqlite")
    errors: list[BaseException] = []
    stop = threading.Event()

    def reader():
        while not stop.is_set():
            try:
                df = store.frame("evaluations")
                # a reader only ever sees complete stages: every stage has its final episodes
                if len(df):
                    finals = df[df.kind == "final"].groupby("stage").size()
                    assert set(finals.index) == set(df.stage.unique())
            except BaseException as e:  # noqa: BLE001 - surfaced below
                errors.append(e)

    threads = [threading.Thread(target=reader) for _ in range(3)]
    for t in threads:
        t.start()
    try:
        spec = tiny_spec(n_stages=2)
        for upto in (1, 2):  # one write per stage, while the readers read
            record(store, spec, train(spec, store.runs_root, upto=upto, progress=False, tensorboard=False))
    finally:
        stop.set()
        for t in threads:
            t.join()
    assert not errors, errors[0]


def test_determinism_same_seed_same_curve(tmp_path):
    spec = tiny_spec(n_stages=1)
    a = train(spec, tmp_path / "a", progress=False, tensorboard=False)
    record(Store(tmp_path / "a.sqlite"), spec, a)
    b = train(spec, tmp_path / "b", progress=False, tensorboard=False)
    record(Store(tmp_path / "b.sqlite"), spec, b)
    ea = Store(tmp_path / "a.sqlite").frame("evaluations").drop(columns="run_key")
    eb = Store(tmp_path / "b.sqlite").frame("evaluations").drop(columns="run_key")
    assert ea.equals(eb) and a.final_return == b.final_return
    assert np.isfinite(a.final_return)


@pytest.mark.parametrize("env_name", [ROOM, "Ant"])
def test_evaluator_acts_like_sb3_predict(env_name):
    """The batched evaluator takes SB3's deterministic predict() actions (discrete: exactly;
    continuous: up to float32 rounding, as a batch of 2 and a batch of 1 sum differently)."""
    from growlib.nets import build_ppo

    params = PPOParams.for_env(env_name, n_steps=32, n_envs=1, batch_size=32)
    model = build_ppo(env_name, Arch.static(2, 16), params, seed=3, width=16)
    evaluate = Evaluator(env_name, "heldout", 0, 0, 2)
    seen: list[tuple[np.ndarray, np.ndarray]] = []
    for env in evaluate.envs:  # record every (obs, action) the evaluator takes
        step = env.step

        def recording_step(a, env=env, step=step):
            seen.append((env._last_obs, np.asarray(a)))
            obs, *rest = step(a)
            env._last_obs = obs
            return (obs, *rest)

        reset = env.reset

        def recording_reset(*args, env=env, reset=reset, **kw):
            obs, info = reset(*args, **kw)
            env._last_obs = obs
            return obs, info

        env.step, env.reset = recording_step, recording_reset
    episodes = evaluate(model, "final", 0)
    assert len(episodes) == 2 and len(seen) == sum(e.length for e in episodes)
    for obs, action in seen[:50]:
        expected, _ = model.predict(obs, deterministic=True)
        np.testing.assert_allclose(action, expected, rtol=1e-5, atol=1e-7)


def test_dormancy_and_flops_are_recorded(tmp_path):
    spec = tiny_spec(n_stages=2, op="deeper")
    store = Store(tmp_path / "r.sqlite")
    result = train(spec, store.runs_root, progress=False, tensorboard=False)
    record(store, spec, result)
    dormant = store.frame("dormant")
    # one row per periodic evaluation x extractor layer x tau; the grown stage has two layers
    periodic = store.frame("evaluations").query("kind == 'periodic'")[["stage", "timestep"]].drop_duplicates()
    from growlib.evaluation import TAUS

    expected = sum(len(TAUS) * (1 if st == 0 else 2) for st in periodic.stage)
    assert len(dormant) == expected
    assert set(dormant.layer) == {0, 1} and dormant.fraction.between(0, 1).all()
    assert (dormant.query("tau == 0.0").fraction.values <= dormant.query("tau == 0.1").fraction.values).all()
    s0, s1 = result.stages
    assert s0.train_flops > 0 and s1.train_flops > s0.train_flops  # one more layer, same steps
    assert store.frame("stages").train_flops.tolist() == [s0.train_flops, s1.train_flops]



def test_many_threads_open_a_fresh_store_at_once(tmp_path):
    # run_matrix opens the store from one thread per approach. On a fresh file the switch to WAL
    # needs an exclusive lock, and two connections that both read first get SQLITE_BUSY with no
    # wait: CI once failed "database is locked" there (reproduced here 1 round in 60 before the fix)
    for i in range(40):
        path, errors = tmp_path / f"fresh{i}.sqlite", []
        gate = threading.Barrier(32)

        def open_it(path=path, errors=errors, gate=gate):
            gate.wait()
            try:
                Store(path)
            except Exception as e:  # noqa: BLE001 - collected and reported below
                errors.append(repr(e))

        threads = [threading.Thread(target=open_it) for _ in range(32)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert not errors, errors
        assert sqlite3.connect(path).execute("PRAGMA journal_mode").fetchone()[0] == "wal"


# The result of one tiny run at the current COMPUTATION_VERSION, per CPU model name (`shipping.machine()["cpu"]`) of
# this project's 2-core x86_64 machines: float arithmetic differs between CPU kinds (growlib.shipping.cpu_kind_of).
# Keyed by the model name, not the kind: the pins are rounded to 4 decimals, and the AMD EPYC one has held on every
# AMD EPYC kind seen, (family 26, model 2) included, where full Room runs differ at 1e-2 (docs/reproducibility.md).
# A commit that changes it must bump growlib.specs.COMPUTATION_VERSION (so cached and shipped runs of the old
# computation are no longer taken for current ones) and then update these pins.
# The two Intel names have passed the same pin (made on the first, 2026-12-16; CI passed on the second, 2026-12-17).
_INTEL = {"version": 2, "final_return": 1005.7917, "param_sum": 1.7746}
PINNED = {
    "Intel(R) Xeon(R) Processor": _INTEL,
    "Intel(R) Xeon(R) Processor @ 2.60GHz": _INTEL,
    "AMD EPYC": {"version": 2, "final_return": 1003.6679, "param_sum": 1.837},
}


def test_a_known_tiny_run_is_unchanged_or_the_version_bumped(tmp_path):
    from growlib.specs import COMPUTATION_VERSION

    cpu = shipping.machine()["cpu"]
    if cpu not in PINNED:
        pytest.skip(f"no pin for this CPU kind {cpu!r}: run this test at a commit whose pins pass and add its result")
    pinned = PINNED[cpu]

    spec = RunSpec.grown("Ant", Arch.static(1, 8), "deeper", 2, 128, PPOParams.for_env(
        "Ant", n_steps=64, n_envs=1, batch_size=32, n_epochs=2), evaluation=EvalSpec(128, 1, 1))
    result = train(spec, tmp_path, progress=False, tensorboard=False)
    model = PPO.load(tmp_path / result.stages[-1].checkpoint, device="cpu")
    got = {"version": COMPUTATION_VERSION, "final_return": round(result.final_return, 4),
           "param_sum": round(sum(p.detach().double().sum().item() for p in model.policy.parameters()), 4)}
    assert got == pinned, (
        f"a tiny run's result is {got}, pinned {pinned} for {cpu!r}: if this commit changes what runs compute, bump "
        "COMPUTATION_VERSION and update PINNED; if it should not, it is a regression")


def test_an_evaluation_horizon_truncates_only_episodes_longer_than_it():
    """A horizon ends Ant's episodes there (truncated: ``healthy_end``, returns the prefix of the uncapped
    episode's) and leaves an env whose own limit is shorter as it is; the worst return follows the horizon."""
    from growlib.nets import build_ppo

    model = build_ppo("Ant", Arch.static(1, 16), PPOParams.for_env("Ant", n_steps=32, n_envs=1, batch_size=32),
                      seed=3, width=16)
    capped = Evaluator("Ant", "heldout", 0, 0, 2, horizon=50)(model, "final", 0)
    assert [e.length for e in capped] == [50, 50] and {e.status for e in capped} == {"healthy_end"}
    longer = Evaluator("Ant", "heldout", 0, 0, 2, horizon=60)(model, "final", 0)
    assert [e.ret for e in capped] != [e.ret for e in longer]  # the cap is where the episode ends
    room = build_ppo(ROOM, Arch.static(1, 16), PPOParams.for_env(ROOM, n_steps=32, n_envs=1, batch_size=32),
                     seed=3, width=16)
    full = Evaluator(ROOM, "heldout", 0, 0, 2)(room, "final", 0)
    same = Evaluator(ROOM, "heldout", 0, 0, 2, horizon=10_000)(room, "final", 0)
    assert full == same
    assert worst_return("Ant", 300) == -1200.0 and worst_return("Ant") == -4000.0
    assert worst_return(ROOM, 300) == worst_return(ROOM)


def test_a_run_key_omits_a_horizon_of_none_and_hashes_a_set_one():
    """Keys of runs without a horizon are those of the code before the field existed (shipped full-scale runs keep
    their keys); a horizon is part of the identity."""
    spec = tiny_spec(1)
    assert '"horizon"' not in spec.to_json()
    assert '"evaluation":{"episodes":2,"every":128,"final_episodes":3}' in spec.to_json()
    capped = RunSpec(spec.arch, spec.stages, spec.params, evaluation=EvalSpec(128, 2, 3, horizon=100))
    assert capped.key != spec.key and '"horizon":100' in capped.to_json()



def test_ant_episodes_record_their_reward_components_and_distance(tmp_path):
    """Ant's evaluation episodes carry forward, healthy and control reward (summing to the return) and the x
    distance travelled, through the sidecars and the store; MiniHack's leave them empty (issue 29)."""
    spec = tiny_ant_spec(n_stages=1)
    result = train(spec, tmp_path / "runs", progress=False, tensorboard=False)
    store = Store(tmp_path / "r.sqlite")
    record(store, spec, load_result(spec, tmp_path / "runs"))  # read back from the sidecars
    episodes = store.episodes(spec.key)
    assert len(episodes) == sum(map(len, result.episodes)) > 0
    for e in episodes:
        assert None not in (e.forward, e.healthy, e.ctrl, e.x_distance), e
        assert e.ret == pytest.approx(e.forward + e.healthy + e.ctrl, abs=1e-9)
        assert e.healthy == pytest.approx(e.length) and e.ctrl < 0
    frame = store.frame("evaluations")
    assert frame["forward"].notna().all() and frame["x_distance"].notna().all()
    room = tiny_spec(n_stages=1, op=None)
    train(room, tmp_path / "runs", progress=False, tensorboard=False)
    record(store, room, load_result(room, tmp_path / "runs"))
    assert all((e.forward, e.healthy, e.ctrl, e.x_distance, e.action_size) == (None,) * 5
               for e in store.episodes(room.key))
