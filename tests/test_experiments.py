"""The experiment matrix and scale profiles; one real tiny HPO (Room 10x10, scale=ci) end to end."""

from __future__ import annotations

import json
import math

import pytest

from growlib import experiments as ex
from growlib import paths, plans, runner, trials
from growlib.cluster import dask_client
from growlib.nets import Arch
from growlib.params import PPOParams
from growlib.store import Store
from growlib.study import Study
from growlib.tuning import rung_sizes

FULL = ex.get_profile("full")


def test_full_scale_is_the_thesis_protocol():
    assert (FULL.seeds, FULL.n0, FULL.eta, FULL.min_trials) == (5, 10, 1.3, 10)
    assert FULL.budget_per_seed == 100_000_000 and FULL.eval_every == 25_000
    assert (FULL.eval_episodes, FULL.final_episodes, FULL.n_steps, FULL.n_envs) == (10, 10, 2048, 5)
    assert [rung_sizes(m, FULL.n0, FULL.eta) for m in (2, 4, 8)] == [(10, 7), (10, 7, 5, 4), (10, 7, 5, 4, 3, 2, 2, 1)]
    room = ex.experiment("deeper-room-random")
    g4 = room.approach("grown-d4")
    assert g4.multi_fidelity and g4.op == "deeper" and g4.arch == Arch((512,)) and g4.stage_steps == (500_000,) * 4
    s4 = room.approach("static-d4")
    assert not s4.multi_fidelity and s4.arch == Arch((512,) * 4) and s4.stage_steps == (2_000_000,)
    assert s4.facade == "blackbox"
    assert plans.static_trials(s4, FULL) == 50  # 50 static trials of 2M (4.2.2)
    ant = ex.experiment("deeper-ant")
    assert ant.approach("grown-d8").stage_steps == (250_000,) * 8
    assert ant.approach("static-d8").arch == Arch((64,) * 8)
    wide = ex.experiment("wider-room-monster")
    assert wide.env == "Room-Monster-10x10"
    assert plans.run_spec(wide.approach("grown-w4096"), {}, 0, FULL).archs[-1] == Arch((4096, 512))
    assert wide.approach("static-w4096").arch == Arch((4096, 512))


def test_every_grown_approach_trains_the_baselines_2m():
    """4.2.2: every grown agent trains 2M steps in all, as its baselines do; depth 2 grows "At 1,000,000
    timesteps" (Fig 5.3's text): stage steps are 2M / m, so grown-d2 and grown-w1024 have 2 x 1M."""
    for e in ex.experiments():
        for a in e.approaches:
            assert sum(a.stage_steps) == 2_000_000, (e.name, a.name)
            if a.multi_fidelity:
                assert a.stage_steps == (2_000_000 // a.n_stages,) * a.n_stages, (e.name, a.name)
    for name in ("deeper-room-random", "deeper-room-monster"):
        assert ex.experiment(name).approach("grown-d2").stage_steps == (1_000_000, 1_000_000)
    for name in ("wider-room-random", "wider-room-monster"):
        assert ex.experiment(name).approach("grown-w1024").stage_steps == (1_000_000, 1_000_000)
    g2 = plans.run_spec(ex.experiment("deeper-room-random").approach("grown-d2"), {}, 0, FULL)
    assert [s.steps for s in g2.stages] == [1_003_520, 1_003_520]  # 98 rollouts of 10,240 each


@pytest.mark.parametrize("scale", ["ci", "small", "full"])
def test_baselines_train_at_least_as_long_and_switch_with_their_grown_counterparts(scale):
    """4.2.2: baselines get "equal to or greater" interactions than the grown agent; the curriculum's baselines
    switch to 15x15 on the step where the grown agent does (PROTOCOL.md: "baselines switch at the same
    timestep"). Whole rollouts made a full static trial 1,996,800 steps against 2,007,040 for 4 grown stages."""
    profile = ex.get_profile(scale)
    for e in ex.experiments():
        grown = [a for a in e.approaches if a.grown]
        for static in (a for a in e.approaches if not a.multi_fidelity):
            total = plans.run_spec(static, {}, 0, profile).total_steps
            for g in grown:
                assert total >= plans.run_spec(g, {}, 0, profile).total_steps, (scale, e.name, static.name, g.name)
    cur = ex.experiment("curriculum")
    line = {a.name: plans.timeline(a, profile)["switch"] for a in cur.approaches}
    assert line["static-d1-mid"] == line["static-d2-mid"] == line["static-d4-mid"] == line["grown-d2-mid"]
    assert line["grown-d4-mid"] == line["grown-d2-mid"]
    assert line["static-d1-end"] == line["static-d4-end"] == line["grown-d4-end"]
    assert all(len(v) == 1 for v in line.values())


@pytest.mark.parametrize("scale, trials, design", [("full", 50, 12), ("small", 4, 1), ("ci", 2, 1)])
def test_static_baselines_tell_smac_their_real_trial_count(scale, trials, design):
    """Static baselines get budget / 2M trials (50 at full, 4.2.2); SMAC's default initial design is its
    max_ratio (25%) share of that: 12 at full. Told 10,000 trials, SMAC made it 8 per hyperparameter = 32 of 50."""
    from smac import BlackBoxFacade, Scenario

    from growlib.params import search_space

    profile = ex.get_profile(scale)
    for e in ex.experiments():
        for a in e.approaches:
            settings = plans.hpo_settings(a, profile)
            if a.multi_fidelity:
                assert settings.retrain_after == settings.rungs[0]  # one surrogate fit per bracket
                continue
            assert settings.max_trials == trials, (e.name, a.name)
            scenario = Scenario(search_space(0), n_trials=settings.max_trials, deterministic=True)
            assert len(BlackBoxFacade.get_initial_design(scenario).select_configurations()) == design


def test_wider_experiments_share_the_depth_1_baseline():
    """Tab A.6's "Baseline 1" repeats Tab A.3's depth-1 row; Fig 5.9-5.12: "Baselines include constant depths one
    and two". The wider experiments' smallest baseline is static depth 1 x 512, the deeper experiment's HPO."""
    for wider, deeper in (("wider-room-random", "deeper-room-random"), ("wider-room-monster", "deeper-room-monster")):
        w, d = ex.experiment(wider), ex.experiment(deeper)
        base = w.approach("static-d1")
        assert base.arch == Arch((512,)) and base.hpo_of == deeper
        assert ex.tuned_in(w, base) == (d, d.approach("static-d1"))
        assert plans.run_spec(base, {}, 0, FULL).key == plans.run_spec(d.approach("static-d1"), {}, 0, FULL).key
        assert "static-w512" not in {a.name for a in w.approaches}


def test_curriculum_switches_where_the_protocol_says():
    cur = ex.experiment("curriculum")
    line = {a.name: plans.timeline(a, FULL) for a in cur.approaches}
    assert FULL.rollout == 10_240  # SB3 trains whole rollouts; stage ends are rounded up to them
    r = lambda steps: -(-steps // FULL.rollout) * FULL.rollout  # noqa: E731 - ceil to whole rollouts
    assert line["grown-d2-mid"] == {"growth": (r(1_000_000),), "switch": (r(1_000_000),)}
    assert line["grown-d4-mid"] == {"growth": (r(500_000), r(1_000_000), r(1_500_000)), "switch": (r(1_000_000),)}
    assert line["grown-d4-end"]["switch"] == (r(1_500_000),)
    assert line["static-d4-mid"] == {"growth": (), "switch": (r(1_000_000),)}
    assert line["static-d4-end"] == {"growth": (), "switch": (r(1_500_000),)}
    spec = plans.run_spec(cur.approach("static-d4-end"), {}, 0, FULL)
    assert [s.env for s in spec.stages] == ["Room-Random-10x10", "Room-Random-15x15"]


@pytest.mark.parametrize("scale", ["ci", "small"])
def test_smaller_scales_shrink_every_axis(scale):
    s = ex.get_profile(scale)
    for field in ("seeds", "n0", "min_trials", "budget_per_seed", "eval_every", "eval_episodes", "final_episodes",
                  "bootstrap", "n_steps"):
        assert getattr(s, field) < getattr(FULL, field), field
    assert s.step_divisor > 1 and s.width_divisor > 1
    assert FULL.eval_horizon is None and s.eval_horizon is not None and s.eval_horizon < 1000  # Ant's episodes
    for e in ex.experiments():
        for a in e.approaches:
            spec = plans.run_spec(a, {"batch_size": 256}, 0, s)
            assert all(st.steps % s.rollout == 0 for st in spec.stages)
            assert spec.params.batch_size <= s.rollout
            if a.multi_fidelity:  # the grown approach and the static baseline compare at equal budgets
                assert plans.hpo_settings(a, s).env_budget_per_seed == s.budget_per_seed
    assert plans.run_spec(ex.experiment("deeper-ant").approach("static-d2"), {}, 0, s).arch == Arch((64, 64))


def test_every_family_compares_grown_with_static():
    for family in ex.FAMILIES:
        for e in ex.experiments(family):
            assert any(a.grown for a in e.approaches) and any(not a.grown for a in e.approaches), e.name


def test_bad_names_raise_one_clear_error():
    with pytest.raises(ValueError, match="unknown experiment 'deeper-room'.*valid: deeper-room-random"):
        ex.experiment("deeper-room")
    with pytest.raises(ValueError, match="unknown approach 'grown-d3'.*grown-d2, grown-d4"):
        ex.experiment("deeper-room-random").approach("grown-d3")
    with pytest.raises(ValueError, match="unknown scale 'medium'"):
        ex.get_profile("medium")
    with pytest.raises(ValueError, match="unknown family"):
        ex.experiments("deepest")


def test_tuned_config_reaches_ppo():
    cfg = {"learning_rate": 0.005, "ent_coef": 0.1, "n_epochs": 7, "batch_size": 128}
    p = PPOParams.from_config("Ant", cfg, n_steps=FULL.n_steps, n_envs=FULL.n_envs)
    assert (p.learning_rate, p.ent_coef, p.n_epochs, p.batch_size) == (0.005, 0.1, 7, 128)
    assert p.normalize_advantage and p.normalize_env and p.vf_coef == 0.5 and p.n_envs == 5


def test_real_tiny_hpo_end_to_end(tmp_path, monkeypatch):
    """Room 10x10 at scale=ci: a grown approach's SH bracket trains, grows, resumes from checkpoints
    and lands in the store and SMAC's folder; a rerun replays without training."""
    monkeypatch.setattr(paths, "ROOT", tmp_path)
    exp = ex.experiment("deeper-room-random")
    approach = exp.approach("grown-d2")
    result = runner.run_approach(exp, approach, Study.of("ci"), progress=False)
    ci = ex.get_profile("ci")
    schedule = plans.rung_schedule(approach, ci)
    budgets = [r.budget for r in result.records]
    assert 2 in budgets and budgets == ([1] * schedule[0] + [2] * schedule[1])[: len(budgets)]  # the budget ends it
    assert result.budget_exhausted and result.incumbent is not None
    store = Store(paths.db_path("ci"))
    trials = store.frame("trials")
    assert len(trials) == len(result.records)
    # a promoted (budget-2) trial continued its own budget-1 runs: stage 1 starts where stage 0 ended
    promoted = trials[trials.budget == 2].iloc[0]
    for key in json.loads(promoted.run_keys):
        stages = store.stages(key)
        assert stages[1].step_start == stages[0].step_end and stages[1].arch == (32, 32)
    assert promoted.env_steps == ci.stage_steps(approach.stage_steps)[1] * ci.seeds  # only the new stage is spent
    assert math.isclose(result.incumbent_cost, trials[trials.budget == 2].cost.min())
    assert (result.run_dir / "runhistory.json").is_file()
    again = runner.run_approach(exp, approach, Study.of("ci"), progress=False)
    assert [r.replayed for r in again.records] == [True] * len(result.records)
    assert again.incumbent_cost == result.incumbent_cost and len(store.frame("trials")) == len(trials)


def test_ablations_separate_growth_from_the_schedule():
    for name, depths in (("deeper-room-random", (4,)), ("deeper-ant", (4, 8))):
        exp = ex.experiment(name)
        for d in depths:
            mf, fixed, static = (exp.approach(f"mf-static-d{d}"), exp.approach(f"grown-d{d}-fixed"),
                                 exp.approach(f"static-d{d}"))
            grown = exp.approach(f"grown-d{d}")
            # multi-fidelity without growth: the grown schedule, the static final-size network
            assert mf.multi_fidelity and not mf.grown and mf.arch == static.arch
            assert mf.stage_steps == grown.stage_steps
            # growth without multi-fidelity: the grown schedule, the static incumbent, no HPO
            assert fixed.op == "deeper" and fixed.arch == grown.arch and fixed.fixed_from == static.name
            assert fixed.stage_steps == grown.stage_steps


def test_fixed_configuration_ablation_trains_every_stage(tmp_path, monkeypatch):
    monkeypatch.setattr(paths, "ROOT", tmp_path)
    exp = ex.experiment("deeper-room-random")
    config = {"learning_rate": 0.001, "ent_coef": 0.01, "n_epochs": 5, "batch_size": 64}
    result = runner.run_fixed(exp, exp.approach("grown-d4-fixed"), Study.of("ci"), config, progress=False)
    trials = Store(paths.db_path("ci")).frame("trials")
    assert trials.budget.tolist() == [1, 2, 3, 4] and set(trials.config_id) == {result.records[0].config_id}
    assert trials.origin.str.startswith("fixed: incumbent of static-d4").all()
    assert result.incumbent == config and result.incumbent_cost == trials.cost.iloc[-1]


def test_a_crashed_trial_is_recorded_with_the_crash_cost_smac_saw(tmp_path, monkeypatch):
    from growlib.tuning import TrialRecord, TrialResult

    monkeypatch.setattr(runner, "record", lambda *a, **k: None)  # no run folders: only the trial row matters
    monkeypatch.setattr(runner, "load_result", lambda *a, **k: None)
    exp = ex.experiment("deeper-room-random")
    fn = trials.TrialFunction(exp.approach("grown-d2"), ex.get_profile("ci"), str(tmp_path / "runs"))
    result = TrialResult(math.nan, (math.nan,), 0, "crashed")
    rec = TrialRecord(0, {"learning_rate": 1e-3}, "c0", 1, 0, result, 0.0, 1.0, 0, "Initial Design", None)
    store = Store(tmp_path / "s.sqlite")
    runner._record_trial(store, exp, fn, rec)
    row = store.frame("trials").iloc[0]
    assert row.status == "crashed"
    assert row.cost == plans.hpo_settings(fn.approach, fn.profile).crash_cost


def test_run_matrix_can_run_only_some_approaches(monkeypatch):
    # a fixed-configuration ablation pulls in the baseline whose incumbent it trains with; the
    # other approaches of the experiments are left alone
    calls = []
    monkeypatch.setattr(runner, "run_approach", lambda e, a, *args, **kw: calls.append((e.name, a.name)) or
                        type("R", (), {"incumbent": {"lr": 1e-3}})())
    monkeypatch.setattr(runner, "run_fixed", lambda e, a, scale, config, progress, *args, **kw:
                        calls.append((e.name, a.name, config)))
    runner.run_matrix(["deeper-room-random", "deeper-ant"], Study.of("ci"), approaches=["grown-d8", "grown-d4-fixed"])
    assert calls == [("deeper-room-random", "static-d4"), ("deeper-ant", "grown-d8"), ("deeper-ant", "static-d4"),
                     ("deeper-room-random", "grown-d4-fixed", {"lr": 1e-3}),
                     ("deeper-ant", "grown-d4-fixed", {"lr": 1e-3})]
    with pytest.raises(ValueError, match=r"approaches \['grown-d16'\]"):
        runner.run_matrix(["deeper-ant"], Study.of("ci"), approaches=["grown-d16"])


def test_a_trial_on_dask_runs_its_seeds_as_tasks_and_returns_the_serial_result(tmp_path):
    """On a Dask worker a trial's PPO seeds are tasks of their own (a one-configuration rung uses every
    worker); the trial's result is the serial one, bit for bit, with the default thread setting (this process
    may have more torch threads than a worker: the trial function sets RUN_THREADS either way)."""
    from dataclasses import replace

    profile = replace(ex.get_profile("ci"), seeds=2)
    approach = ex.experiment("deeper-ant").approach("static-d2")
    config = {"learning_rate": 0.001, "ent_coef": 0.01, "n_epochs": 5, "batch_size": 64}
    import torch

    torch.set_num_threads(2)  # as a notebook kernel with OMP_NUM_THREADS=2 has
    serial = trials.TrialFunction(approach, profile, str(tmp_path / "serial"))(config, 1, 0)
    with dask_client(2) as client:
        fn = trials.TrialFunction(approach, profile, str(tmp_path / "dask"))
        parallel = client.submit(fn, config, 1, 0, pure=False).result()
        tasks = client.run_on_scheduler(lambda dask_scheduler: [k for k in dask_scheduler.task_prefixes])
    assert parallel == serial
    assert "train_seed" in tasks  # each seed ran as its own task (dask drops the leading underscore)
