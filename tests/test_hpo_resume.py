"""Resuming an HPO from its journal (issue 33): a rerun of a finished HPO computes nothing, serially and on Dask;
a journal holding configurations this machine's SMAC would not propose (another CPU kind's) is replayed as
recorded, and the HPO goes on from it; the shipped journals replay here without training."""

from __future__ import annotations

import json
import shutil
import threading
from pathlib import Path

import pytest

from growlib import archive, plans
from growlib.cluster import dask_client
from growlib.experiments import experiment, get_profile
from growlib.hpo import run_hpo
from growlib.ids import config_id, plain_config
from growlib.journal import JOURNAL_NAME
from growlib.params import search_space
from growlib.study import Study
from growlib.tuning import HPOSettings, TrialResult

SPACE = search_space()
STEPS, N_SEEDS = 1000, 2
_CALLS: list[tuple[str, int]] = []
_CALLS_LOCK = threading.Lock()


def cost_of(cfg: dict, budget: int) -> float:
    return abs(cfg["learning_rate"] - 3e-4) * 1e3 + cfg["ent_coef"] + cfg["batch_size"] / 1000 - 0.1 * budget


def counted(cfg: dict, budget: int, seed: int) -> TrialResult:
    """Module level: Dask pickles it by reference, so in-process workers append to this module's _CALLS."""
    with _CALLS_LOCK:
        _CALLS.append((config_id(cfg), budget))
    c = cost_of(cfg, budget)
    return TrialResult(c, (c,) * N_SEEDS, STEPS * N_SEEDS)


def mf_settings(n_trials: int) -> HPOSettings:
    """Schedule (4, 2), min_trials 3: bracket 0 is SMAC's random design, bracket 1 its BO proposals."""
    return HPOSettings(schedule=(4, 2), min_trials=3, n_seeds=N_SEEDS, env_budget_per_seed=STEPS * n_trials)


def static_settings(n_trials: int) -> HPOSettings:
    return HPOSettings(facade="blackbox", max_trials=8, n_seeds=N_SEEDS, env_budget_per_seed=STEPS * n_trials)


def journal_rows(out: Path, approach: str) -> list[dict]:
    return [json.loads(line) for line in (out / approach / "0" / JOURNAL_NAME).read_text().splitlines()[1:]]


@pytest.mark.parametrize("n_workers", [1, 2])
def test_a_rerun_of_a_finished_multi_fidelity_hpo_computes_nothing(tmp_path, n_workers, capsys):
    """Before issue 33 the rerun asked and ran one more trial after the journal's last (the look-ahead counted
    only computed trials, the budget check came after) and threw it away. Its own journal replays silently."""
    s = mf_settings(9)  # stops in bracket 1, after its rung of 4 and one promotion
    first = run_hpo(counted, SPACE, s, tmp_path, "grown", progress=False)
    assert len(first.records) == 9 and first.budget_exhausted
    before = (tmp_path / "grown" / "0" / JOURNAL_NAME).read_bytes()
    _CALLS.clear()
    if n_workers == 1:
        again = run_hpo(counted, SPACE, s, tmp_path, "grown", progress=False)
    else:
        with dask_client(2, processes=False) as client:
            again = run_hpo(counted, SPACE, s, tmp_path, "grown", n_workers=2, dask_client=client, progress=False)
    assert _CALLS == []
    assert "proposes other configurations" not in capsys.readouterr().out
    assert [r.replayed for r in again.records] == [True] * 9
    assert [r.config_id for r in again.records] == [r.config_id for r in first.records]
    assert (tmp_path / "grown" / "0" / JOURNAL_NAME).read_bytes() == before


def _other_config(taken: set[str], seed: int) -> dict:
    """A configuration of the space that none of `taken` is (what another machine's SMAC might have proposed)."""
    space = search_space()
    space.seed(seed)
    for c in space.sample_configuration(50):
        cfg = plain_config(c)
        if config_id(cfg) not in taken:
            return cfg
    raise AssertionError("no other configuration")


def _edit_journal(out: Path, approach: str, index: int) -> tuple[str, dict]:
    """Replace the configuration of journal trial `index` (and of every trial of the same configuration: its
    promotions) by another one, keeping the results: a journal as another CPU kind could have written it."""
    path = out / approach / "0" / JOURNAL_NAME
    lines = path.read_text().splitlines()
    rows = [json.loads(line) for line in lines[1:]]
    old = rows[index]["config_id"]
    new = _other_config({r["config_id"] for r in rows}, seed=index + 17)
    for r in rows:
        if r["config_id"] == old:
            r["config"], r["config_id"] = new, config_id(new)
    path.write_text("\n".join([lines[0], *(json.dumps(r) for r in rows)]) + "\n")
    return old, new


def test_a_journal_of_configurations_this_smac_would_not_propose_is_replayed_and_goes_on(tmp_path, capsys):
    """Multi-fidelity: a BO proposal of bracket 1 (and its promotion) edited to another configuration; the resumed
    HPO (with a larger budget: unfinished) replays it as recorded, says so in one line, and finishes. Before
    issue 33 it stopped with 'SMAC is not deterministic here'."""
    first = run_hpo(counted, SPACE, mf_settings(12), tmp_path, "grown", progress=False)
    assert len(first.records) == 12
    bo = [r for r in first.records if r.bracket == 1 and r.budget == 1]
    assert bo and all(r.origin.startswith("Acquisition") for r in bo)  # the edited trial is a model-based one
    old, new = _edit_journal(tmp_path, "grown", bo[1].index)
    edited = journal_rows(tmp_path, "grown")
    capsys.readouterr()
    _CALLS.clear()
    res = run_hpo(counted, SPACE, mf_settings(18), tmp_path, "grown", progress=False)
    lines = [x for x in capsys.readouterr().out.splitlines() if "proposes other configurations" in x]
    assert len(lines) == 1 and "told the journal's 12 trials as recorded" in lines[0], lines
    assert len(res.records) == 18 and res.budget_exhausted
    assert [r.replayed for r in res.records] == [True] * 12 + [False] * 6
    assert [(r.config_id, r.budget, r.result.cost) for r in res.records[:12]] == \
        [(e["config_id"], e["budget"], e["result"]["cost"]) for e in edited]
    assert config_id(new) in {r.config_id for r in res.records} and old not in {r.config_id for r in res.records}
    assert len(_CALLS) == 6 and all(b == 1 for _, b in _CALLS[:4])  # only bracket 2 was computed, from its start
    assert not {c for c, _ in _CALLS} & {e["config_id"] for e in edited}  # nothing recorded ran again
    assert len(journal_rows(tmp_path, "grown")) == 18


def test_a_static_journal_of_other_proposals_is_replayed_and_goes_on(tmp_path, capsys):
    first = run_hpo(counted, SPACE, static_settings(5), tmp_path, "static", progress=False)
    assert len(first.records) == 5 and first.records[3].origin.startswith("Acquisition")
    _edit_journal(tmp_path, "static", 3)
    edited = journal_rows(tmp_path, "static")
    _CALLS.clear()
    res = run_hpo(counted, SPACE, static_settings(8), tmp_path, "static", progress=False)
    assert "proposes other configurations" in capsys.readouterr().out
    assert [r.config_id for r in res.records[:5]] == [e["config_id"] for e in edited]
    assert len(res.records) == 8 and len(_CALLS) == 3
    assert len({r.config_id for r in res.records}) == 8  # the replaced proposal is not proposed twice


def _must_not_train(cfg: dict, budget: int, seed: int) -> TrialResult:
    raise AssertionError(f"trained {config_id(cfg)} at budget {budget}")


@pytest.mark.parametrize("exp,approach", [("deeper-ant", "static-d8"), ("deeper-room-random", "static-d2")])
def test_a_shipped_small_journal_replays_here_without_training(tmp_path, exp, approach):
    """The shipped small journals come from Intel VMs; on another CPU kind (this AMD EPYC one: static-d8's and
    static-d2's trial 2 or 3 are not what SMAC proposes here) they replay as recorded, nothing trains."""
    m = next(m for m in archive.shipped(Study.of("small"), check=False)
             if (m["experiment"], m["approach"]) == (exp, approach))
    shutil.copytree(Path(m["path"]) / "smac", tmp_path / exp / approach)
    a = experiment(exp).approach(approach)
    s = plans.hpo_settings(a, get_profile("small"))
    res = run_hpo(_must_not_train, SPACE, s, tmp_path / exp, approach, progress=False)
    assert len(res.records) == m["trials"] and all(r.replayed for r in res.records)
    assert res.incumbent_cost == pytest.approx(m["incumbent_cost"])
