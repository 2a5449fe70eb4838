"""growlib.results on a tiny synthetic store with known answers (no RL, except one tiny saved agent)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from growlib import checkpoints, results
from growlib.store import EpisodeRecord, StageRecord, Store, TrialRow
from growlib.study import Study
from growlib.tuning import counts

EXP = "deeper-room-random"
SCALE = "small"  # 2 seeds per configuration (the profile's), so per-seed interactions are env_steps / 2
CONFIGS = {c: {"batch_size": b, "ent_coef": e, "learning_rate": lr, "n_epochs": n}
           for c, b, e, lr, n in [("A", 32, 0.01, 1e-3, 5), ("B", 64, 0.02, 2e-3, 6), ("C", 128, 0.03, 3e-3, 7),
                                  ("D", 256, 0.04, 4e-3, 8), ("E", 64, 0.05, 5e-3, 9), ("F", 32, 0.06, 6e-3, 10)]}


def _trial(store: Store, approach: str, trial: int, config: str, budget: int, seed_costs: list[float]) -> None:
    keys = [f"{config.lower()}{approach[-1]}{s}" for s in range(2)]
    store.write_trial(TrialRow(EXP, approach, trial, config, json.dumps(CONFIGS[config]), budget, 0, 0, "random",
                               None, float(np.mean(seed_costs)), json.dumps(seed_costs), 200, 1.0, "ok",
                               json.dumps(keys)))


def _run(store: Store, key: str, seed: int, returns: dict[int, list[float]], statuses: str = "timeout") -> None:
    store.register_run(key, {"seed": seed}, seed, 2)
    for k in range(2):
        rec = StageRecord(key, k, "Room-Random-10x10", "deeper" if k else None, (8,) * (k + 1), 100, 512 * k,
                          512 * (k + 1), 1.0, 512.0, "ok", 0.0, f"{key}/stage_{k}.zip", "sha")
        eps = [EpisodeRecord("periodic", t, i, r, 10, statuses, None)
               for t, rs in returns.items() if 512 * k <= t < 512 * (k + 1) for i, r in enumerate(rs)]
        eps.append(EpisodeRecord("final", 512 * (k + 1), 0, 100.0, 10, "success", None))
        store.write_stage(rec, eps)
    store.set_run_status(key, "finished")


@pytest.fixture
def store(tmp_path: Path) -> Store:
    """grown-d2: A, B, C on budget 1 then all three on budget 2 (A wins); static-d2: D, E (E wins);
    static-d1: F. Only the incumbents' runs carry evaluation episodes."""
    st = Store(tmp_path / "results.sqlite")
    for i, (c, b, cost) in enumerate([("A", 1, -0.1), ("B", 1, -0.5), ("C", 1, 0.2), ("B", 2, -0.7), ("A", 2, -0.8),
                                      ("C", 2, -0.1)]):
        _trial(st, "grown-d2", i, c, b, [cost - 0.1, cost + 0.1])
    _trial(st, "static-d2", 0, "D", 1, [0.4, 0.6])
    _trial(st, "static-d2", 1, "E", 1, [0.2, 0.4])
    _trial(st, "static-d1", 0, "F", 1, [-1.0, -1.0])
    _run(st, "a20", 0, {0: [0, 1, 2, 3], 512: [1, 1, 1, 1]})
    _run(st, "a21", 1, {0: [2, 2, 2, 2], 512: [3, 3, 3, 3]}, statuses="death")
    return st


@pytest.fixture
def study(store: Store) -> Study:
    """The study at SCALE reading the synthetic store."""
    return Study.of(SCALE, store)


def test_trials_and_incumbents(study):
    df = results.trials(study, EXP)
    assert len(df) == 9 and df["config"].iloc[0] == CONFIGS["A"]
    inc = results.incumbents(study, EXP).set_index("approach")
    assert inc.loc["grown-d2", "config_id"] == "A" and inc.loc["grown-d2", "budget"] == 2
    assert inc.loc["grown-d2", "cost"] == pytest.approx(-0.8)
    assert inc.loc["grown-d2", "env_steps_per_seed"] == 600  # 6 trials x 200 steps / 2 seeds
    assert inc.loc["static-d2", "config_id"] == "E"
    assert results.incumbent_trial(study, EXP, "grown-d2")["run_keys"] == ["a20", "a21"]
    # the wider experiment's depth-1 baseline is the deeper experiment's HPO, shared under its own name
    assert results.tuned(study) == {(EXP, "grown-d2"), (EXP, "static-d2"), (EXP, "static-d1"),
                                                 ("wider-room-random", "static-d1")}
    shared = results.trials(study, "wider-room-random")
    mine = df[df["approach"] == "static-d1"]
    assert set(shared["approach"]) == {"static-d1"} and (shared["experiment"] == "wider-room-random").all()
    assert shared["config_id"].tolist() == mine["config_id"].tolist()
    assert results.incumbents(study, "wider-room-random")["config_id"].tolist() == \
        results.incumbents(study, EXP).set_index("approach").loc[["static-d1"], "config_id"].tolist()
    with pytest.raises(LookupError):
        results.incumbent_trial(study, EXP, "static-d4")


def test_optimization_trajectories_per_seed_on_highest_budget(study):
    traj = results.optimization_trajectories(study, EXP)
    assert list(traj) == ["grown-d2", "static-d1", "static-d2"]  # the experiment's order, untuned ones left out
    g = traj["grown-d2"]
    np.testing.assert_array_equal(g["env_interactions"], [100, 200, 300, 400, 500, 600])
    np.testing.assert_allclose(g["incumbent_cost"], [np.nan, np.nan, np.nan, -0.7, -0.8, -0.8])
    np.testing.assert_allclose(traj["static-d2"]["incumbent_cost"], [0.5, 0.3])


def test_incumbent_evaluations_and_training_curve(study):
    evals = results.incumbent_evaluations(study, EXP, ["grown-d2", "static-d4"])
    assert set(evals["kind"]) == {"periodic"} and set(evals["approach"]) == {"grown-d2"}
    assert len(evals) == 16 and list(evals.columns[:3]) == ["approach", "run_key", "seed"]
    both = results.incumbent_evaluations(study, EXP, ["grown-d2"], kind=None)
    assert len(both) == 16 + 4  # one final episode per stage and seed
    curves = results.training_curves(study, EXP, ["grown-d2", "static-d2"])
    assert list(curves) == ["grown-d2"]  # static-d2's incumbent has no recorded runs
    c = curves["grown-d2"]
    # seed 0: IQM(0, 1, 2, 3) = 1.5, IQM(1, 1, 1, 1) = 1; seed 1: 2 and 3 -> means 1.75 and 2
    np.testing.assert_allclose(c["mean"], [1.75, 2.0])
    np.testing.assert_allclose(c[["lo", "hi"]].to_numpy(), [[1.5, 2.0], [1.0, 3.0]])


def test_budget_correlation_known_rho(study):
    m = results.budget_correlation(study, EXP, "grown-d2")
    # ranks on budget 1: B A C, on budget 2: A B C -> rho = 1 - 6 * 2 / (3 * 8) = 0.5
    assert list(m.index) == ["Depth 1", "Depth 2"] and list(m.columns) == ["Depth 1", "Depth 2"]
    np.testing.assert_allclose(m.to_numpy(), [[1.0, 0.5], [0.5, 1.0]])
    n = results.budget_common_counts(study, EXP, "grown-d2")
    assert n.to_numpy().tolist() == [[3, 3], [3, 3]] and list(n.index) == list(m.index)
    # no drawn value where there is no data: a budget fewer than 3 configurations reached has no diagonal 1 either
    empty = results.budget_correlation(study, EXP, "grown-d4")
    assert empty.shape == (4, 4) and np.isnan(empty.to_numpy()).all()
    assert (results.budget_common_counts(study, EXP, "grown-d4").to_numpy() == 0).all()


def test_budget_labels():
    from growlib.experiments import experiment

    assert results.budget_labels(experiment("wider-room-random").approach("grown-w4096"), Study.of("small")) == [
        "Width 128", "Width 256", "Width 512", "Width 1024"]  # hidden width at small scale (width / 4)
    assert results.budget_labels(experiment("curriculum").approach("grown-d2-mid"), Study.of("ci")) == [
        "Budget 1 (Room)", "Budget 2 (Room 15x15)"]
    assert results.budget_labels(experiment("deeper-ant").approach("grown-d8"), Study.of("full"))[-1] == "Depth 8"


def test_timelines():
    growth, switch = results.timelines("curriculum", ["grown-d4-mid", "static-d4-mid"], Study.of("ci"))
    assert growth == {"grown-d4-mid": (512, 1024, 1536), "static-d4-mid": ()} and switch == (1024,)
    growth, switch = results.timelines("deeper-ant", ["grown-d4", "static-d4"], Study.of("full"))
    assert growth["grown-d4"] == (501_760, 1_003_520, 1_505_280) and switch == ()  # 49 whole rollouts of 10240


def test_incumbent_hyperparameters(study):
    table = results.incumbent_hyperparameters(study, [EXP])
    assert list(table["Experiment"]) == ["grown-d2", "static-d1", "static-d2"]
    assert list(table.columns) == ["Environment", "Experiment", "Batch Size", "Entropy", "Learning Rate", "Epochs",
                                   "Cost", "Budget", "Trials"]
    first = table.iloc[0]
    assert (first["Environment"], first["Batch Size"], first["Epochs"], first["Budget"], first["Trials"]) == (
        "Room", 32, 5, 2, 6)
    assert first["Learning Rate"] == pytest.approx(1e-3) and table.iloc[2]["Entropy"] == pytest.approx(0.05)
    only = results.incumbent_hyperparameters(study, [EXP], ["static-d2", "grown-d2"])
    assert list(only["Experiment"]) == ["grown-d2", "static-d2"]  # the experiment's order


def test_incumbent_checkpoint_and_seed_costs(store, study):
    assert results.incumbent_checkpoint(study, EXP, "grown-d2", seed=1) == (
        store.runs_root / "a21" / "stage_1.zip")
    with pytest.raises(LookupError):
        results.incumbent_checkpoint(study, EXP, "grown-d2", seed=3)
    est = results.seed_cost_estimate(study, EXP, "grown-d2")
    assert est.point == pytest.approx(-0.8) and est.lo == pytest.approx(-0.9) and est.hi == pytest.approx(-0.7)


def test_extractor_weights_of_a_saved_agent(tmp_path):
    from growlib.nets import Arch, build_ppo, extractor_mlp
    from growlib.params import PPOParams
    room = "Room-Random-10x10"
    model = build_ppo(room, Arch((8, 4)), PPOParams.for_env(room, n_envs=1, n_steps=16, batch_size=16), width=16)
    model.save(tmp_path / "agent.zip")
    weights = checkpoints.extractor_weights(tmp_path / "agent.zip")
    assert [w.shape for w in weights] == [(8, 16), (4, 8)]
    for w, layer in zip(weights, extractor_mlp(model).layers, strict=True):
        np.testing.assert_array_equal(w, layer.weight.detach().numpy())
    assert isinstance(pd.DataFrame(weights[0]), pd.DataFrame)


def test_one_incumbent_rule_a_crashed_trial_counts_nowhere(tmp_path):
    """A crashed trial (status 'crashed', its stored cost a finite number: here the lowest of all, as a worst
    case) is neither the incumbent, nor on the optimization trajectory, nor a point of the budget correlations:
    every caller uses growlib.tuning.counts (issue 32: one incumbent rule)."""
    st = Store(tmp_path / "results.sqlite")
    rows = [  # (trial, config, budget, cost, status): grown-d2 of deeper-room-random, budgets 1 and 2
        (0, "A", 1, 0.1, "ok"), (1, "B", 1, 0.3, "ok"), (2, "C", 1, 0.5, "ok"), (3, "D", 1, 0.7, "ok"),
        (4, "A", 2, 0.2, "ok"), (5, "B", 2, 0.4, "ok"), (6, "C", 2, 0.6, "ok"), (7, "D", 2, -9.0, "crashed"),
    ]
    for trial, config, budget, cost, status in rows:
        st.write_trial(TrialRow("deeper-room-random", "grown-d2", trial, config, json.dumps({"batch_size": 32}),
                                budget, 0, 0, "random", None, cost, json.dumps([cost, cost]), 100, 1.0, status,
                                json.dumps([])))
    assert not counts("crashed", -9.0) and counts("ok", 0.2) and not counts("ok", float("nan"))
    best = results.incumbent_trial(Study.of("small", st), "deeper-room-random", "grown-d2")
    assert best["config_id"] == "A" and best["cost"] == pytest.approx(0.2)
    traj = results.optimization_trajectories(Study.of("small", st), "deeper-room-random", ["grown-d2"])["grown-d2"]
    assert traj["incumbent_cost"].iloc[-1] == pytest.approx(0.2)  # not the crashed -9.0
    corr = results.budget_correlation(Study.of("small", st), "deeper-room-random", "grown-d2")
    # A, B, C rank alike on both budgets (rho 1); with the crashed D (0.7 vs -9.0) counted it would be -0.2
    assert corr.iloc[0, 1] == pytest.approx(1.0)
