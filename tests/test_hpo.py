"""Known-answer tests of growlib.hpo on a cheap synthetic target (no RL): schedule, promotion, sampler,
budget stop, SIGKILL resume, Dask independence, baselines and input errors."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from collections import defaultdict
from dataclasses import replace
from pathlib import Path

import pytest

from growlib.cluster import dask_client
from growlib.hpo import run_hpo
from growlib.ids import config_id
from growlib.journal import JOURNAL_NAME
from growlib.params import search_space
from growlib.tuning import HPOSettings, TrialRecord, TrialResult, incumbent_index, rung_sizes

SPACE = search_space()

REPO = Path(__file__).resolve().parent.parent
STEPS = 1000  # env steps per seed of one synthetic trial
N_SEEDS = 2


def base_cost(cfg: dict) -> float:
    """Smooth synthetic cost with its optimum inside the search space."""
    return (
        (math.log10(cfg["learning_rate"]) + 3.0) ** 2
        + (cfg["ent_coef"] - 0.1) ** 2
        + abs(cfg["n_epochs"] - 10) / 20
        + cfg["batch_size"] / 1000
    )


def result(cost: float, status: str = "ok") -> TrialResult:
    return TrialResult(cost, (cost,) * N_SEEDS, STEPS * N_SEEDS, status)


class OrderedTarget:
    """Keeps per-config state like a grown agent's checkpoint: fails unless budgets come 1, 2, ... per config."""

    def __init__(self, slope: float = -0.2) -> None:
        self.last: dict[str, int] = {}
        self.calls: list[tuple[str, int, int]] = []
        self.slope = slope

    def __call__(self, cfg: dict, budget: int, seed: int) -> TrialResult:
        cid = config_id(cfg)
        assert budget == self.last.get(cid, 0) + 1, f"config {cid} at budget {budget} after {self.last.get(cid)}"
        self.last[cid] = budget
        self.calls.append((cid, budget, seed))
        return result(base_cost(cfg) + self.slope * budget)


def trial_key(rec: TrialRecord) -> tuple:
    return (rec.index, rec.config_id, rec.budget, rec.seed, rec.result.cost, rec.result.env_steps)


def settings(**kw) -> HPOSettings:
    kw.setdefault("n_seeds", N_SEEDS)
    return HPOSettings(**kw)


def budget_for(n_trials: int) -> int:
    return STEPS * n_trials  # per seed


# --------------------------------------------------------------------------------------------- schedule


def test_rung_sizes_known_answers():
    assert rung_sizes(4) == (10, 7, 5, 4)
    assert rung_sizes(2) == (10, 7)
    assert rung_sizes(8) == (10, 7, 5, 4, 3, 2, 2, 1)
    assert rung_sizes(3, n0=8, eta=2) == (8, 4, 2)  # exact powers survive float error
    assert rung_sizes(8, n0=4) == (4, 3, 2, 1, 1, 1, 1, 1)  # at least one configuration per rung (small, m = 8)
    assert HPOSettings(n_rungs=4).rungs == (10, 7, 5, 4)
    assert HPOSettings(n_rungs=8).budgets == tuple(range(1, 9))  # linear, not geometric
    assert HPOSettings(facade="blackbox").budgets == (1,)


@pytest.fixture(scope="module")
def mf_run(tmp_path_factory):
    """Three full brackets and a bit of a fourth of the protocol's default schedule [10, 7, 5, 4]."""
    target = OrderedTarget(slope=+0.05)  # cost RISES with budget: the across-budget best sits on budget 1
    seen: list[TrialRecord] = []
    s = settings(n_rungs=4, env_budget_per_seed=budget_for(3 * 26 + 12))
    res = run_hpo(target, SPACE, s, tmp_path_factory.mktemp("mf"), "grown", on_trial=seen.append, progress=True)
    return s, res, target, seen


def test_bracket_budgets_linear_and_in_order(mf_run):
    s, res, target, seen = mf_run
    assert [r.index for r in res.records] == list(range(len(res.records)))
    assert seen == list(res.records)  # on_trial got every trial, in order
    per_bracket = defaultdict(list)
    for r in res.records:
        per_bracket[r.bracket].append(r.budget)
    for b in range(3):  # full brackets: rung i holds rungs[i] trials at budget i+1
        assert per_bracket[b] == [budget for budget, n in zip(s.budgets, s.rungs, strict=True) for _ in range(n)]
    assert per_bracket[3] == [1] * 10 + [2] * 2  # stopped mid-bracket
    # OrderedTarget asserted b-1 before b for every config; each config lives in one bracket only
    brackets_of = defaultdict(set)
    for r in res.records:
        brackets_of[r.config_id].add(r.bracket)
    assert all(len(v) == 1 for v in brackets_of.values())
    assert len(target.calls) == len(res.records)


def test_promotion_keeps_the_best(mf_run):
    s, res, _, _ = mf_run
    for b in range(3):
        for i in range(len(s.rungs) - 1):
            rung = [r for r in res.records if r.bracket == b and r.budget == i + 1]
            nxt = {r.config_id for r in res.records if r.bracket == b and r.budget == i + 2}
            best = {r.config_id for r in sorted(rung, key=lambda r: r.result.cost)[: s.rungs[i + 1]]}
            assert nxt == best


def _fit_budget_at(records: list[TrialRecord], start: int, min_trials: int) -> int | None:
    """Algorithm 2 at trial `start`: None (random) while the lowest budget has at most min_trials results,
    else the highest budget with at least min_trials results."""
    counts: dict[int, int] = defaultdict(int)
    for r in records[:start]:
        counts[r.budget] += 1
    if counts[1] <= min_trials:
        return None
    return max(budget for budget, n in counts.items() if n >= min_trials)


def test_random_then_bo_on_highest_budget_with_min_trials(mf_run):
    """Thesis Algorithm 2: random until the lowest budget's results EXCEED min_trials, then BO on the highest
    budget with at least min_trials results; every configuration of a bracket's first rung is drawn from one
    fit made after the previous bracket's results, and its recorded surrogate budget is that fit's."""
    s, res, _, _ = mf_run
    first = [r for r in res.records if r.bracket == 0 and r.budget == 1]
    assert all(r.origin == "Initial Design: Random" and r.surrogate_budget is None for r in first)
    used = []
    for b in range(1, 4):
        start = min(r.index for r in res.records if r.bracket == b)
        expected = _fit_budget_at(list(res.records), start, s.min_trials)
        new = [r for r in res.records if r.bracket == b and r.budget == 1]
        assert len(new) == s.rungs[0] and {r.surrogate_budget for r in new} == {expected}
        if expected is None:
            assert all(r.origin.startswith("Random") for r in new)
        else:
            assert any(r.origin.startswith("Acquisition Function Maximizer") for r in new)
        used.append(expected)
    # [10,7,5,4], min_trials 10: after 1 bracket budget 1 has 10 results, not more: still random (Algorithm 2,
    # line 3); after 2 brackets (20, 14, 10, 8) budget 3 is the highest with 10; after 3 (30, 21, 15, 12) budget 4
    assert used == [None, 3, 4]


def test_a_new_fit_budget_refits_even_with_as_many_points(tmp_path, monkeypatch):
    """Schedule (4, 3, 2, 1), min_trials 2: after bracket 1 the fit is on budget 3 with 2 points, after bracket 2
    on budget 4 with 2 points: stock SMAC skipped that refit (same number of points) and kept proposing from the
    budget-3 fit. Each BO bracket must train the surrogate on its own budget's data."""
    from smac.model.random_forest.random_forest import RandomForest

    fits: list[int] = []
    real_train = RandomForest.train
    monkeypatch.setattr(RandomForest, "train", lambda self, X, Y: fits.append(X.shape[0]) or real_train(self, X, Y))
    s = settings(schedule=(4, 3, 2, 1), min_trials=2, env_budget_per_seed=budget_for(3 * 10))
    res = run_hpo(OrderedTarget(), SPACE, s, tmp_path, "grown", progress=False)
    budgets = []
    for b in range(1, 3):
        start = min(r.index for r in res.records if r.bracket == b)
        expected = _fit_budget_at(list(res.records), start, s.min_trials)
        assert {r.surrogate_budget for r in res.records if r.bracket == b and r.budget == 1} == {expected}
        budgets.append(expected)
    assert budgets == [3, 4]
    assert fits == [2, 2]  # one fit per BO bracket, though both have 2 points


def test_the_incumbent_rule_skips_crashed_and_lower_budgets_and_keeps_the_earliest_tie():
    budgets, statuses = [2, 1, 2, 2, 2], ["ok", "ok", "crashed", "diverged", "ok"]
    assert incumbent_index(budgets, statuses, [0.5, -9.0, -5.0, 0.2, 0.2], top=2) == 3
    assert incumbent_index(budgets, statuses, [math.nan, -9.0, -5.0, math.inf, 0.7], top=2) == 4
    assert incumbent_index([1], ["crashed"], [1000.0], top=1) is None


def test_incumbent_is_best_on_highest_budget(mf_run):
    s, res, _, _ = mf_run
    top = [r for r in res.records if r.budget == max(s.budgets)]
    best = min(top, key=lambda r: r.result.cost)
    assert res.incumbent == best.config and res.incumbent_cost == best.result.cost
    assert min(r.result.cost for r in res.records) < res.incumbent_cost  # across budgets would differ


def test_smac_output_folder_has_real_times(mf_run, tmp_path):
    _, res, _, _ = mf_run
    assert res.run_dir.parts[-2:] == ("grown", "0")
    rh = json.loads((res.run_dir / "runhistory.json").read_text())
    assert len(rh["data"]) == len(res.records)
    assert all(d["status"] == 1 and 0 < d["starttime"] <= d["endtime"] and d["time"] > 0 for d in rh["data"])
    assert sorted(d["budget"] for d in rh["data"]) == sorted(float(r.budget) for r in res.records)
    for name in ("scenario.json", "configspace.json", "intensifier.json", "optimization.json"):
        assert (res.run_dir / name).exists()


def test_stop_mid_bracket_after_the_trial_nearest_the_budget(tmp_path):
    s = settings(n_rungs=4, env_budget_per_seed=budget_for(12) + STEPS // 2 + 1)  # the 13th lands nearer
    res = run_hpo(OrderedTarget(), SPACE, s, tmp_path, "grown", progress=False)
    assert len(res.records) == 13 and res.budget_exhausted
    assert [r.budget for r in res.records] == [1] * 10 + [2] * 3
    assert res.env_steps_per_seed == 13 * STEPS
    assert res.incumbent is None  # no trial reached budget m
    # just short of the budget by less than half a trial: stop at 12 rather than overshoot
    s = settings(n_rungs=4, env_budget_per_seed=budget_for(12) + STEPS // 2 - 1)
    res = run_hpo(OrderedTarget(), SPACE, s, tmp_path / "short", "grown", progress=False)
    assert len(res.records) == 12 and res.budget_exhausted


def test_crashed_trials_are_told_and_demoted(tmp_path):
    def target(cfg, budget, seed):
        if cfg["ent_coef"] > 0.2:
            return TrialResult(float("nan"), (), STEPS * N_SEEDS, "crashed")
        return result(base_cost(cfg))

    s = settings(schedule=(6, 3), min_trials=4, crash_cost=50.0, env_budget_per_seed=budget_for(9))
    res = run_hpo(target, SPACE, s, tmp_path, "grown", progress=False)
    assert [r.budget for r in res.records] == [1] * 6 + [2] * 3
    promoted = {r.config_id for r in res.records if r.budget == 2}
    crashed = {r.config_id for r in res.records if r.result.status == "crashed"}
    assert crashed and len(crashed) <= 3 and not promoted & crashed  # crash cost ranks them last
    rh = json.loads((res.run_dir / "runhistory.json").read_text())
    assert sorted(d["cost"] for d in rh["data"] if d["status"] != 1) == [50.0] * len(crashed)


# --------------------------------------------------------------------------------------------- resume

SCRIPT = textwrap.dedent(
    """
    import json, math, os, sys, time
    from growlib.hpo import run_hpo
    from growlib.ids import config_id
    from growlib.params import search_space
    from growlib.tuning import HPOSettings, TrialResult
    out, calls, dump = sys.argv[1], sys.argv[2], sys.argv[3]
    def target(cfg, budget, seed):
        with open(calls, "a") as f:
            f.write(json.dumps([config_id(cfg), budget]) + "\\n")
        time.sleep(0.03)
        c = (math.log10(cfg["learning_rate"]) + 3) ** 2 + cfg["ent_coef"] + cfg["batch_size"] / 1000 - 0.1 * budget
        return TrialResult(c, (c, c), 2000)
    s = HPOSettings(schedule=(6, 4, 2), min_trials=5, n_seeds=2, env_budget_per_seed=1000 * 27)
    res = run_hpo(target, search_space(), s, out, "grown", progress=False)
    rows = [[r.index, r.config_id, r.budget, r.seed, r.result.cost, r.replayed] for r in res.records]
    json.dump(rows, open(dump, "w"))
    """
)


def _run_script(tmp: Path, out: Path, tag: str) -> subprocess.Popen:
    script = tmp / "hpo_script.py"
    script.write_text(SCRIPT)
    # each process its own string-hash seed: SMAC's BO must not depend on set order (DeterministicLocalSearch)
    hash_seed = {"ref": "1", "killed": "2", "resumed": "3"}[tag]
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1", "PYTHONHASHSEED": hash_seed}
    args = [sys.executable, str(script), str(out), str(tmp / f"calls_{tag}.jsonl"), str(tmp / f"dump_{tag}.json")]
    return subprocess.Popen(args, env=env, stdin=subprocess.DEVNULL)  # no stdin: an input() would fail loudly


def test_resume_after_sigkill_equals_uninterrupted_run(tmp_path):
    ref = _run_script(tmp_path, tmp_path / "ref", "ref")
    victim = _run_script(tmp_path, tmp_path / "killed", "killed")
    journal = tmp_path / "killed" / "grown" / "0" / JOURNAL_NAME
    deadline = time.time() + 40
    while time.time() < deadline and (not journal.exists() or len(journal.read_text().splitlines()) < 1 + 14):
        time.sleep(0.02)
    victim.send_signal(signal.SIGKILL)
    assert victim.wait() == -signal.SIGKILL
    done_before = [json.loads(line) for line in journal.read_text().splitlines()[1:]]
    assert 14 <= len(done_before) < 27  # killed mid-run, after BO trials (index >= 12) were journaled
    with open(journal, "a") as f:
        f.write('{"index": 99, "config_id": "trunc')  # a write cut by the kill
    assert _run_script(tmp_path, tmp_path / "killed", "resumed").wait() == 0
    assert ref.wait() == 0
    expected = json.loads((tmp_path / "dump_ref.json").read_text())
    resumed = json.loads((tmp_path / "dump_resumed.json").read_text())
    assert len(expected) == 27
    assert [row[:5] for row in resumed] == [row[:5] for row in expected]  # same trials, same results, same order
    assert [row[5] for row in resumed] == [True] * len(done_before) + [False] * (27 - len(done_before))
    recomputed = {tuple(json.loads(line)) for line in (tmp_path / "calls_resumed.jsonl").read_text().splitlines()}
    assert not recomputed & {(e["config_id"], e["budget"]) for e in done_before}  # nothing ran twice
    lines = journal.read_text().splitlines()
    assert len(lines) == 1 + 27 and all(json.loads(line) for line in lines)


def test_resume_with_other_settings_raises(tmp_path):
    s = settings(schedule=(4, 2), min_trials=3, env_budget_per_seed=budget_for(3))
    run_hpo(OrderedTarget(), SPACE, s, tmp_path, "grown", progress=False)
    with pytest.raises(ValueError, match="other settings"):
        run_hpo(OrderedTarget(), SPACE, settings(schedule=(4, 3), min_trials=3), tmp_path, "grown", progress=False)
    # a larger budget is fine: the run continues (replaying its 3 trials, adding 3)
    calls = []

    def target(cfg, budget, seed):  # a real trial function finds the replayed budget-1 checkpoints on disk
        calls.append(budget)
        return result(base_cost(cfg))

    more = run_hpo(target, SPACE, replace(s, env_budget_per_seed=budget_for(6)), tmp_path, "grown")
    assert [r.replayed for r in more.records] == [True] * 3 + [False] * 3 and calls == [1, 2, 2]


# --------------------------------------------------------------------------------------------- Dask


_LOCK = threading.Lock()
_RUNNING = [0, 0]  # trials running now, most at once


def uneven_target(cfg: dict, budget: int, seed: int) -> TrialResult:
    """Module level: Dask pickles it by reference, so in-process workers share _RUNNING with the test."""
    with _LOCK:
        _RUNNING[0] += 1
        _RUNNING[1] = max(_RUNNING[1], _RUNNING[0])
    time.sleep(0.005 * (int(config_id(cfg), 16) % 7))  # uneven: completions come out of order
    with _LOCK:
        _RUNNING[0] -= 1
    return result(base_cost(cfg) - 0.1 * budget)


def test_two_dask_workers_give_the_same_trials_as_one(tmp_path):
    target = uneven_target
    running = _RUNNING
    s = settings(schedule=(6, 4, 2), min_trials=5, env_budget_per_seed=budget_for(12 + 4))
    serial = run_hpo(target, SPACE, s, tmp_path / "one", "grown", progress=False)
    driver = threading.get_ident()
    callers: set[int] = set()
    # processes=False (threads): a LocalCluster of processes costs seconds to start on 2 cores; same code path
    with dask_client(2, processes=False) as client:
        running[1] = 0
        par = run_hpo(
            target,
            SPACE, s,
            tmp_path / "two",
            "grown",
            n_workers=2,
            dask_client=client,
            on_trial=lambda r: callers.add(threading.get_ident()),
            progress=False,
        )
    assert running[1] == 2  # trials really ran side by side
    assert callers == {driver}  # only the driver sees results
    assert [trial_key(r) for r in par.records] == [trial_key(r) for r in serial.records]
    assert len(par.records) == 16 and par.budget_exhausted
    assert any(r.origin.startswith("Acquisition") for r in par.records)  # BO configs too


# --------------------------------------------------------------------------------------------- baselines


@pytest.mark.parametrize("facade", ["blackbox", "hpo"])
def test_static_baselines(tmp_path, facade):
    budgets = []

    def target(cfg, budget, seed):
        budgets.append(budget)
        return result(base_cost(cfg))

    s = settings(facade=facade, max_trials=20, env_budget_per_seed=budget_for(7))  # 5 initial + 2 BO
    res = run_hpo(target, SPACE, s, tmp_path, f"static-{facade}", progress=False)
    assert budgets == [1] * 7 and len(res.records) == 7 and res.budget_exhausted
    assert len({r.config_id for r in res.records}) == 7  # one evaluation per config (deterministic, 1 call)
    origins = [r.origin for r in res.records]
    assert origins[0].startswith("Initial Design") and any(o.startswith("Acquisition") for o in origins)
    best = min(res.records, key=lambda r: r.result.cost)
    assert res.incumbent == best.config
    assert (tmp_path / f"static-{facade}" / "0" / "runhistory.json").exists()


# --------------------------------------------------------------------------------------------- inputs


def test_search_space_is_the_protocol_s():
    """Thesis Table 4.1: ent_coef "uniform float [0, 0.3]", learning_rate "uniform float [0.0001, 0.01]" (not
    log-uniform), n_epochs "uniform int [5, 20]", batch_size categorical {32, 64, 128, 256}."""
    cs = search_space(3)
    assert cs["ent_coef"].lower == 0.0 and cs["ent_coef"].upper == 0.3 and not cs["ent_coef"].log
    assert not cs["learning_rate"].log and (cs["learning_rate"].lower, cs["learning_rate"].upper) == (1e-4, 1e-2)
    lrs = [c["learning_rate"] for c in search_space(0).sample_configuration(400)]
    assert 0.45 < sum(lr > 0.00505 for lr in lrs) / len(lrs) < 0.55  # half above the midpoint: uniform
    assert (cs["n_epochs"].lower, cs["n_epochs"].upper) == (5, 20)
    assert list(cs["batch_size"].choices) == [32, 64, 128, 256]
    assert search_space(3).sample_configuration(4) == search_space(3).sample_configuration(4)
    assert config_id({"a": 1, "b": 0.5}) == config_id({"b": 0.5, "a": 1}) != config_id({"a": 1, "b": 0.25})


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"facade": "smac"}, "unknown facade"),
        ({"env_budget_per_seed": 0}, "env_budget_per_seed must be > 0"),
        ({"n_seeds": -1}, "n_seeds must be > 0"),
        ({"schedule": (3, 5)}, "non-increasing"),
        ({"n_rungs": 0}, "m >= 1"),
        ({"n0": 0}, "n0 >= 1"),
        ({"eta": 1.0}, "eta > 1"),
        ({"max_trials": 5}, "max_trials"),
        ({"crash_cost": float("inf")}, "crash_cost"),
    ],
)
def test_bad_settings_raise_one_line(kw, match):
    with pytest.raises(ValueError, match=match) as err:
        HPOSettings(**kw)
    assert "\n" not in str(err.value)


def test_bad_run_arguments_raise(tmp_path):
    s = settings(schedule=(2, 1), min_trials=2, env_budget_per_seed=budget_for(1))
    with pytest.raises(ValueError, match="approach"):
        run_hpo(OrderedTarget(), SPACE, s, tmp_path, "../escape")
    with pytest.raises(ValueError, match="n_workers"):
        run_hpo(OrderedTarget(), SPACE, s, tmp_path, "grown", n_workers=0)
    with pytest.raises(ValueError, match="status"):
        TrialResult(0.0, (0.0,), 10, "lost")
    foreign = tmp_path / "foreign" / "0"
    foreign.mkdir(parents=True)
    (foreign / "runhistory.json").write_text("{}")
    with pytest.raises(ValueError, match="not a growlib.hpo run"):
        run_hpo(OrderedTarget(), SPACE, s, tmp_path, "foreign", progress=False)


@pytest.mark.timeout(30)
def test_exhausted_search_space_stops_cleanly(tmp_path, monkeypatch):
    import growlib.hpo as hpo

    real = hpo.make_smac

    def few_configs(*args, **kwargs):  # a SMAC whose config selector gives up after 5 asks (mid-rung)
        facade = real(*args, **kwargs)
        ask, asked = facade.ask, [0]

        def ask_five():
            asked[0] += 1
            if asked[0] > 5:
                raise StopIteration
            return ask()

        facade.ask = ask_five
        return facade

    monkeypatch.setattr(hpo, "make_smac", few_configs)
    res = run_hpo(OrderedTarget(), SPACE, settings(schedule=(6, 3), min_trials=4), tmp_path, "grown", progress=False)
    assert len(res.records) == 5 and not res.budget_exhausted


def test_a_static_batch_gives_the_same_trials_serial_on_dask_and_replayed(tmp_path):
    """A static baseline's ask batch is asked whole before it is told: serially, on two workers and when a rerun
    replays the journal, SMAC proposes the same configurations (before, a serial run told the first before it
    asked the second, and its own rerun then found SMAC asking another configuration)."""

    s = settings(facade="blackbox", max_trials=8, static_batch=2, env_budget_per_seed=budget_for(8))
    serial = run_hpo(uneven_target, SPACE, s, tmp_path / "one", "static", progress=False)
    replayed = run_hpo(uneven_target, SPACE, s, tmp_path / "one", "static", progress=False)
    with dask_client(2, processes=False) as client:
        par = run_hpo(uneven_target, SPACE, s, tmp_path / "two", "static", n_workers=2, dask_client=client,
                      progress=False)
    keys = [trial_key(r) for r in serial.records]
    assert len(keys) == 8 and all(r.replayed for r in replayed.records)
    assert [trial_key(r) for r in replayed.records] == keys == [trial_key(r) for r in par.records]
    assert any(r.origin.startswith("Acquisition") for r in serial.records)  # BO proposals, not only the design
