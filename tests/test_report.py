"""growlib.report: the artifact map covers the inventory (and PROTOCOL.md's table), the index
points to the right files, and the comparison judges a synthetic store with known answers."""

from __future__ import annotations

import json
from math import nan
from pathlib import Path

import numpy as np
import pytest

from growlib import comparison, paths, report, thesis
from growlib.experiments import EXPERIMENTS, FAMILIES, experiment
from growlib.paths import ROOT
from growlib.store import Store, TrialRow
from growlib.study import Study

PROTOCOL = Path(__file__).resolve().parents[2] / "shared" / "reference" / "PROTOCOL.md"


def test_parse_inventory_expands_ranges():
    table = """## Experiments, figures and tables to regenerate
| experiment | grown | static | thesis figures / tables |
|---|---|---|---|
| X | a | b | Fig 5.1-5.3, A.1, A.5-A.6; Tab A.1-A.2 |
| Y | a | b | Fig 5.14; Tab A.10 |

## Next section
| not | a | table | Fig 9.9 |
"""
    assert report.parse_inventory(table) == ["Fig 5.1", "Fig 5.2", "Fig 5.3", "Fig 5.14", "Fig A.1", "Fig A.5",
                                             "Fig A.6", "Tab A.1", "Tab A.2", "Tab A.10"]


@pytest.mark.skipif(not PROTOCOL.exists(), reason="PROTOCOL.md is not beside the checkout")
def test_experiment_ids_cover_protocol_table():
    assert report.inventory() == report.parse_inventory(PROTOCOL.read_text())


def test_every_inventory_id_has_an_artifact_and_back():
    inventory = set(report.inventory())
    covered = {i for a in report.ARTIFACTS for i in a.ids}
    assert covered == inventory
    assert len(inventory) == 36 + 13  # Fig 5.1-5.23 and A.1-A.13; Tab A.1-A.13


def test_artifacts_point_at_real_experiments_approaches_and_notebooks():
    stems = [a.stem for a in report.ARTIFACTS]
    assert len(stems) == len(set(stems))
    for a in report.ARTIFACTS:
        for name in a.experiments:
            exp = experiment(name)
            assert set(a.ids) <= set(exp.thesis_ids), (a, name)  # each id sits in its experiment's thesis_ids
            for approach in a.approaches:
                exp.approach(approach)
        if a.kind in ("correlation", "weights"):
            assert experiment(a.experiment).approach(a.approaches[0]).grown
        assert (ROOT / "notebooks" / f"{a.notebook}.py").exists()
    for exp in EXPERIMENTS.values():  # every id of an experiment is regenerated from that experiment
        for thesis_id in exp.thesis_ids:
            assert any(thesis_id in a.ids and exp.name in a.experiments for a in report.ARTIFACTS), thesis_id


def test_captions_read_as_the_thesis_says():
    by_id = {(i, a.part): a for a in report.ARTIFACTS for i in a.ids}
    assert by_id[("Fig 5.3", "")].approaches == ("grown-d2", "static-d1", "static-d2")
    assert by_id[("Fig 5.5", "")].experiment == "deeper-room-monster"
    assert by_id[("Fig A.3", "")] is by_id[("Fig 5.9", "")]
    assert by_id[("Fig A.6", "")].experiment == "deeper-room-monster"
    assert by_id[("Tab A.1", "a")].approaches == ("grown-d4",) and by_id[("Tab A.1", "b")].approaches == ("grown-d2",)
    assert by_id[("Fig 5.15", "")].approaches == ("grown-d4", "static-d4")
    # the optimization process compares the thesis's approaches only, never the matrix's ablations
    assert by_id[("Fig 5.14", "")].approaches == ("grown-d4", "grown-d8", "static-d2", "static-d4", "static-d8")
    assert by_id[("Tab A.3", "")].approaches == ("grown-d2", "grown-d4", "static-d1", "static-d2", "static-d4")


def test_index_frame_and_markdown(tmp_path, monkeypatch):
    monkeypatch.setattr(paths, "figures_dir", lambda scale: tmp_path)
    a = next(a for a in report.ARTIFACTS if a.ids == ("Fig 5.1",))
    for f in a.files(Study.of("ci")):
        f.write_text("x")
    st = Store(tmp_path / "results.sqlite")
    _trial(st, "static-d1", 0, "F", 1, [-1.0], "deeper-room-random")  # Fig 5.7's shared baseline, nothing else
    for approach in ("grown-d2", "grown-d4", "static-d1", "static-d2", "static-d4"):
        _trial(st, approach, 0, "A", 1, [0.0], "deeper-room-random")
    for stem in ("fig_5_7_optimization_wider-room-random",):
        for suffix in (".png", ".pdf"):
            (tmp_path / f"{stem}{suffix}").write_text("x")
    index = report.index_frame(Study.of("ci", st))
    assert list(index.columns) == ["thesis_id", "files", "notebook", "experiment", "scale", "exists", "with_trials"]
    assert list(index["thesis_id"]) == report.inventory()
    row = index.set_index("thesis_id").loc["Fig 5.1"]
    assert row["files"] == "fig_5_1_optimization_deeper-room-random.png;fig_5_1_optimization_deeper-room-random.pdf"
    assert row["exists"] and row["notebook"] == "03_plot_optimization" and row["scale"] == "ci"
    assert index["exists"].sum() == 2 and row["with_trials"] == "5/5"
    assert index.set_index("thesis_id").loc["Fig 5.7", "with_trials"] == "1/5"  # static-d1, shared
    two = index.set_index("thesis_id").loc["Tab A.3"]
    assert two["experiment"] == "deeper-room-random;deeper-room-monster"
    assert len(index.set_index("thesis_id").loc["Tab A.1", "files"].split(";")) == 8  # (a) and (b), 4 files each
    md = report.index_markdown(index)
    assert all(f"| {i} |" in md for i in report.inventory()) and "| NO |" in md
    assert "fig_5_1_optimization_deeper-room-random.pdf) | yes |" in md
    assert "fig_5_7_optimization_wider-room-random.pdf) | partial (1 of 5 approaches have trials) |" in md
    assert report.index_summary(index).endswith("1 drawn from part of their approaches: Fig 5.7")


def _trial(store: Store, approach: str, trial: int, config: str, budget: int, seed_costs: list[float],
           experiment_name: str = "deeper-room-random") -> None:
    store.write_trial(TrialRow(experiment_name, approach, trial, config, json.dumps({"batch_size": 32}), budget,
                               0, 0, "random", None, float(np.mean(seed_costs)), json.dumps(seed_costs), 100, 1.0,
                               "ok", json.dumps([])))


def test_comparison_known_answers(tmp_path):
    st = Store(tmp_path / "results.sqlite")
    for i, (c, b, cost) in enumerate([("A", 1, -0.1), ("B", 1, -0.5), ("C", 1, 0.2), ("B", 2, -0.7), ("A", 2, -0.8),
                                      ("C", 2, -0.1)]):
        _trial(st, "grown-d2", i, c, b, [cost - 0.1, cost + 0.1])  # budget-1 vs 2 rho = 0.5
    _trial(st, "static-d2", 0, "E", 1, [0.2, 0.4])
    _trial(st, "static-d1", 0, "F", 1, [-1.0, -1.0])
    table = comparison.comparison(Study.of("small", st))  # small: 2 seeds
    assert set(table["agrees"].str.split(" ").str[0]) <= {"yes", "no", "n/a", "sign"}
    rows = table.set_index("quantity")
    assert rows.loc["deeper-room-random/static-d1 cost", "agrees"] == "yes"  # CI [-1, -1] holds -1.0
    assert rows.loc["deeper-room-random/grown-d2 cost", "agrees"] == "no"  # CI [-0.9, -0.7] misses -0.52
    assert rows.loc["deeper-room-random/static-d2 cost", "agrees"] == "yes"  # CI [0.2, 0.4] holds +0.22
    assert rows.loc["deeper-room-random/grown-d2 cost", "this_study"] == pytest.approx(-0.8)
    assert rows.loc["deeper-ant/grown-d8 cost", "agrees"] == "n/a"
    assert rows.loc["deeper-room-random: cost(grown-d2) - cost(static-d2)", "agrees"] == "yes"  # separated CIs
    assert rows.loc["deeper-room-random: cost(grown-d2) - cost(static-d2)", "this_study"] == pytest.approx(-1.1)
    assert rows.loc["deeper-room-random: cost(static-d1) - min(cost of the others)", "agrees"] == "yes"
    gain = rows.loc["deeper-room: max (cost_s - cost_g) / |cost_s|"]
    # static-d2 costs +0.3, grown-d2 -0.8: costs of other signs give no meaningful ratio (growlib.stats
    # .no_ratio_reason), so the largest gain is not judged and the absolute difference is named instead
    assert np.isnan(gain["this_study"]) and gain["agrees"] == "n/a"
    corr = rows.loc["deeper-room: off-diagonal Spearman (mean; range in CI columns)"]
    assert corr["this_study"] == pytest.approx(0.5) and corr["agrees"] == "no"  # 0.5 is outside 0.58-0.94
    assert rows.loc["wider-room-random: off-diagonal Spearman range", "agrees"] == "n/a"
    assert comparison.summary_line(table) == ("scale=small: 4 of 40 comparisons agree with the thesis, 0 in sign only, "
                                          "2 disagree, 34 cannot be judged.")


def test_comparison_judges_the_curriculum(tmp_path):
    """Sec 5.2's claims: every grown approach beats the static one of its final depth switching at the same step,
    and static depth 1 switching at 1M is the best approach."""
    st = Store(tmp_path / "results.sqlite")
    for approach, budget, seed_costs in [("grown-d2-mid", 2, [0.1, 0.3]), ("static-d2-mid", 1, [0.5, 0.7]),
                                         ("grown-d4-end", 4, [0.9, 1.1]), ("static-d4-end", 1, [0.4, 0.6]),
                                         ("static-d1-mid", 1, [-0.2, 0.0]), ("static-d1-end", 1, [0.0, 0.2])]:
        _trial(st, approach, 0, "A", budget, seed_costs, "curriculum")  # each on its highest budget
    rows = comparison.comparison(Study.of("small", st)).set_index("quantity")
    d2 = rows.loc["curriculum: cost(grown-d2-mid) - cost(static-d2-mid)"]
    assert d2["this_study"] == pytest.approx(-0.4) and d2["agrees"] == "yes" and d2["thesis"] == "grown < static"
    assert d2["p_improvement"] == 1.0 and d2["verdict"].startswith("grown-d2-mid better on every seed pair")
    d4 = rows.loc["curriculum: cost(grown-d4-end) - cost(static-d4-end)"]
    assert d4["this_study"] == pytest.approx(0.5) and d4["agrees"] == "no"
    assert rows.loc["curriculum: cost(grown-d4-mid) - cost(static-d4-mid)", "agrees"] == "n/a"  # no trials
    best = rows.loc["curriculum: cost(static-d1-mid) - min(cost of the others)"]
    assert best["this_study"] == pytest.approx(-0.2) and best["agrees"] == "yes (CIs overlap)"  # [-.2, 0] vs [0, .2]
    assert best["headline"].startswith("Curriculum")


def _growth_run(st: Store, key: str, returns: list[list[float]]) -> None:
    """A run whose periodic evaluations give, per stage, one mean return per timestep (4096 steps apart)."""
    with st.transaction() as con:
        con.execute("INSERT INTO runs (run_key, spec_json, seed, n_stages, status, created) VALUES (?, '{}', 0, ?, "
                    "'finished', 0)", (key, len(returns)))
        t = 0
        for stage, rets in enumerate(returns):
            for r in rets:
                t += 4096
                con.execute("INSERT INTO evaluations (run_key, stage, kind, timestep, episode, return, length, status)"
                            " VALUES (?, ?, 'periodic', ?, 0, ?, 10, 'timeout')", (key, stage, t, r))


def test_comparison_judges_the_return_across_growth(tmp_path):
    """Net2Deeper "no drop", Net2Wider "a drop", against MiniHack's equivalence margin 0.1 (fixed before the
    numbers): the t 95% CI over seeds of (first after growth - last before) above -0.1 is no drop, below it a
    drop, across it inconclusive; one seed is not judged."""
    st = Store(tmp_path / "results.sqlite")
    changes = {  # per seed: first evaluation after the growth minus the last before
        ("deeper-room-random", "grown-d2"): [0.0, 0.02, -0.02],  # mean 0, t CI +-0.050: no drop
        ("wider-room-random", "grown-w1024"): [-0.5, -0.55, -0.45],  # mean -0.5, t CI +-0.124: a drop
        ("wider-room-monster", "grown-w1024"): [0.5, 0.45, 0.55],  # +0.5: no drop, against the claim
        ("deeper-room-monster", "grown-d2"): [0.0, -0.3, 0.1],  # mean -0.067, t CI +-0.517: inconclusive
        ("deeper-ant", "grown-d8"): [50.0],  # one seed: not judged
    }
    for (exp, approach), per_seed in changes.items():
        keys = [f"{approach}-{exp}-{i}" for i in range(len(per_seed))]
        for key, change in zip(keys, per_seed, strict=True):
            _growth_run(st, key, [[-0.2, 0.0], [change, 0.3]])
        budget = experiment(exp).approach(approach).n_stages  # the incumbent is taken at the top budget
        st.write_trial(TrialRow(exp, approach, 0, "A", json.dumps({"batch_size": 32}), budget, 0, 0, "random", None,
                                0.0, json.dumps([0.0] * len(keys)), 100, 1.0, "ok", json.dumps(keys)))
    rows = comparison.comparison(Study.of("small", st)).set_index("quantity")
    deeper = rows.loc["deeper-room-random/grown-d2: return after growth - before"]
    assert deeper["this_study"] == pytest.approx(0.0, abs=1e-12)
    assert (deeper["ci_lo"], deeper["ci_hi"]) == pytest.approx((-0.0497, 0.0497), abs=1e-4)
    assert deeper["agrees"] == "yes (no drop beyond the margin)" and "margin 0.1" in deeper["criterion"]
    assert deeper["headline"] == "Net2Deeper keeps performance across growth"
    wider = rows.loc["wider-room-random/grown-w1024: return after growth - before"]
    assert wider["this_study"] == pytest.approx(-0.5) and wider["agrees"] == "yes (a drop beyond the margin)"
    monster = rows.loc["wider-room-monster/grown-w1024: return after growth - before", "agrees"]
    assert monster == "no (no drop beyond the margin)"
    assert rows.loc["deeper-room-monster/grown-d2: return after growth - before", "agrees"] == "inconclusive"
    one = rows.loc["deeper-ant/grown-d8: return after growth - before"]
    assert one["this_study"] == pytest.approx(50.0) and (one["agrees"], one["criterion"]) == ("1 seed: no CI", "")
    assert rows.loc["deeper-ant/grown-d4: return after growth - before", "agrees"] == "n/a"


def test_reference_values_are_the_protocols():
    ref = thesis.THESIS_REFERENCE
    assert ref["ant_cost"] == {"grown-d8": -1875.0, "grown-d4": -1450.0, "static-d2": -1150.0, "static-d4": -1105.0,
                               "static-d8": -1090.0}
    assert ref["room_random_cost"]["static-d1"] == -1.0 and ref["correlation_range"]["deeper-room"] == (0.58, 0.94)


# --- pins of what the refactor derived from the matrix (today's values, computed before it) -----------------

TODAY_STEMS = [
    "fig_5_1_optimization_deeper-room-random", "fig_5_2_optimization_deeper-room-monster",
    "fig_5_7_optimization_wider-room-random", "fig_5_8_optimization_wider-room-monster",
    "fig_5_14_optimization_deeper-ant", "fig_5_19_optimization_curriculum",
    "fig_5_3_training_deeper-room-random_grown-d2", "fig_a_1_training_deeper-room-random_grown-d4",
    "fig_5_4_training_deeper-room-monster_grown-d2", "fig_5_5_training_deeper-room-monster_grown-d4",
    "fig_5_9_training_wider-room-random_grown-w1024", "fig_5_10_training_wider-room-random_grown-w4096",
    "fig_5_11_training_wider-room-monster_grown-w1024", "fig_5_12_training_wider-room-monster_grown-w4096",
    "fig_5_15_training_deeper-ant_grown-d4", "fig_5_16_training_deeper-ant_grown-d8",
    "fig_5_20_training_curriculum_grown-d2-mid", "fig_5_21_training_curriculum_grown-d4-mid",
    "fig_5_22_training_curriculum_grown-d4-end", "fig_5_17_action_size_deeper-ant_grown-d8",
    "fig_a_2a_death_share_deeper-room-monster_static-d2", "fig_a_2b_death_share_deeper-room-monster_static-d4",
    "tab_a_1a_correlation_deeper-room-random_grown-d4", "tab_a_1b_correlation_deeper-room-random_grown-d2",
    "tab_a_2a_correlation_deeper-room-monster_grown-d4", "tab_a_2b_correlation_deeper-room-monster_grown-d2",
    "tab_a_4a_correlation_wider-room-random_grown-w4096", "tab_a_4b_correlation_wider-room-random_grown-w1024",
    "tab_a_5a_correlation_wider-room-monster_grown-w4096", "tab_a_5b_correlation_wider-room-monster_grown-w1024",
    "tab_a_7_correlation_deeper-ant_grown-d4", "tab_a_8_correlation_deeper-ant_grown-d8",
    "tab_a_10_correlation_curriculum_grown-d2-mid", "tab_a_11_correlation_curriculum_grown-d4-mid",
    "tab_a_12_correlation_curriculum_grown-d4-end", "tab_a_3_hyperparameters_deeper-room-random+deeper-room-monster",
    "tab_a_6_hyperparameters_wider-room-random+wider-room-monster", "tab_a_9_hyperparameters_deeper-ant",
    "tab_a_13_hyperparameters_curriculum", "fig_5_6_weights_deeper-room-random_grown-d4",
    "fig_a_5_weights_deeper-room-random_grown-d2", "fig_a_6_weights_deeper-room-monster_grown-d2",
    "fig_a_7_weights_deeper-room-monster_grown-d4", "fig_5_13_weights_wider-room-random_grown-w4096",
    "fig_a_8_weights_wider-room-random_grown-w1024", "fig_a_9_weights_wider-room-monster_grown-w1024",
    "fig_a_10_weights_wider-room-monster_grown-w4096", "fig_5_18_weights_deeper-ant_grown-d8",
    "fig_a_11_weights_deeper-ant_grown-d4", "fig_5_23_weights_curriculum_grown-d2-mid",
    "fig_a_12_weights_curriculum_grown-d4-mid", "fig_a_13_weights_curriculum_grown-d4-end",
]
"""Every artifact's file stem, in ARTIFACTS order, as the literals before the refactor gave them."""

_DEEPER = ("grown-d2", "grown-d4", "static-d1", "static-d2", "static-d4")
_WIDER = ("grown-w1024", "grown-w4096", "static-d1", "static-w1024", "static-w4096")
TODAY_THESIS_APPROACHES = {
    "deeper-room-random": _DEEPER, "deeper-room-monster": _DEEPER, "wider-room-random": _WIDER,
    "wider-room-monster": _WIDER, "deeper-ant": ("grown-d4", "grown-d8", "static-d2", "static-d4", "static-d8"),
    "curriculum": ("grown-d2-mid", "grown-d4-mid", "grown-d4-end", "static-d1-mid", "static-d1-end", "static-d2-mid",
                   "static-d4-mid", "static-d4-end"),
}
"""THESIS_APPROACHES as it was typed in before the refactor."""

TODAY_SHOWN = {  # (first thesis id, part): approaches, as the training and death-share literals were
    ("Fig 5.3", ""): ("grown-d2", "static-d1", "static-d2"), ("Fig A.1", ""): ("grown-d4", "static-d1", "static-d4"),
    ("Fig 5.4", ""): ("grown-d2", "static-d1", "static-d2"), ("Fig 5.5", ""): ("grown-d4", "static-d1", "static-d4"),
    ("Fig 5.9", ""): ("grown-w1024", "static-d1", "static-w1024"),
    ("Fig 5.10", ""): ("grown-w4096", "static-d1", "static-w4096"),
    ("Fig 5.11", ""): ("grown-w1024", "static-d1", "static-w1024"),
    ("Fig 5.12", ""): ("grown-w4096", "static-d1", "static-w4096"),
    ("Fig 5.15", ""): ("grown-d4", "static-d4"), ("Fig 5.16", ""): ("grown-d8", "static-d8"),
    ("Fig 5.20", ""): ("grown-d2-mid", "static-d1-mid", "static-d2-mid"),
    ("Fig 5.21", ""): ("grown-d4-mid", "static-d1-mid", "static-d4-mid"),
    ("Fig 5.22", ""): ("grown-d4-end", "static-d1-end", "static-d4-end"),
    ("Fig A.2", "a"): ("static-d2",), ("Fig A.2", "b"): ("static-d4",),
}


def test_derived_approach_lists_are_todays_literals():
    assert [a.stem for a in report.ARTIFACTS] == TODAY_STEMS
    assert report.THESIS_APPROACHES == TODAY_THESIS_APPROACHES
    shown = dict(TODAY_SHOWN)
    for a in report.ARTIFACTS:
        if a.kind in ("optimization", "hyperparameters"):
            assert a.approaches == tuple(dict.fromkeys(n for e in a.experiments for n in TODAY_THESIS_APPROACHES[e]))
        elif a.kind in ("training", "death_share"):
            assert a.approaches == shown.pop((a.ids[0], a.part)), a
        else:
            assert len(a.approaches) == 1
    assert not shown


def test_training_figures_follow_the_thesis_rule():
    # the grown approach, "Baseline 1" (static depth 1 on the same curriculum) and its same-size static
    assert report.training_approaches("curriculum", "grown-d4-end") == ("grown-d4-end", "static-d1-end",
                                                                        "static-d4-end")
    assert report.training_approaches("deeper-ant", "grown-d8") == ("grown-d8", "static-d8")  # Ant has no depth 1
    with pytest.raises(ValueError, match="unknown approach"):
        report.training_approaches("deeper-ant", "grown-d16")


def test_reference_names_exist_in_the_matrix():
    ref = thesis.THESIS_REFERENCE
    for exp, key in (("deeper-ant", "ant_cost"), ("deeper-room-random", "room_random_cost")):
        roles = {experiment(exp).approach(name).role for name in ref[key]}  # raises on a misspelt name
        assert roles == {"grown", "static"}
    assert set(ref["max_gain"]) <= set(FAMILIES)
    assert set(ref["correlation_range"]) <= set(FAMILIES) | set(EXPERIMENTS)
    assert set(thesis.CORRELATION_TABLES) == set(ref["correlation_range"])
    labels = {(i, i + a.part) for a in report.ARTIFACTS if a.kind == "correlation" for i in a.ids}
    for tables in thesis.CORRELATION_TABLES.values():
        assert all(any(t in label for label in labels) for t in tables), tables
    for exp, grown in thesis.GROWN_DOES_NOT_WIN:
        assert experiment(exp).approach(grown).role == "grown" and experiment(exp).family in ref["max_gain"]


_RICH = {  # experiment: {approach: budgets}, every approach the comparison reads
    "deeper-ant": {"grown-d4": 4, "grown-d8": 8, "static-d2": 1, "static-d4": 1, "static-d8": 1},
    "deeper-room-random": {"grown-d2": 2, "grown-d4": 4, "static-d1": 1, "static-d2": 1, "static-d4": 1},
    "deeper-room-monster": {"grown-d2": 2, "grown-d4": 4, "static-d2": 1, "static-d4": 1},
    "wider-room-random": {"grown-w4096": 4},
}


def _rich_store(path: Path) -> Store:
    """Four configurations per budget of every approach of _RICH, five seed costs each, from a formula."""
    st = Store(path)
    for exp, approaches in _RICH.items():
        unit = 1000.0 if exp == "deeper-ant" else 0.1
        for k, (approach, budgets) in enumerate(approaches.items()):
            for t, (c, b) in enumerate((c, b) for b in range(1, budgets + 1) for c in range(4)):
                cost = unit * (((3 * c + 2 * b + k) % 5) - 2 - 0.5 * b - k)
                _trial(st, approach, t, "ABCD"[c], b, [cost + unit * (c + 1) * d / 4 for d in (-2, -1, 0, 1, 3)], exp)
    return st


TODAY_RICH_COMPARISON = [  # (quantity, this_study, ci_lo, ci_hi, agrees) of the code before the refactor
    ("deeper-ant/grown-d8 cost", -6900.0, -7600.0, -6100.0, "no"),
    ("deeper-ant/grown-d4 cost", -2900.0, -3600.0, -2197.5000000000136, "no"),
    ("deeper-ant/static-d2 cost", -4350.0, -5400.0, -3150.0, "no"),
    ("deeper-ant/static-d4 cost", -5450.0, -5800.0, -5050.0, "no"),
    ("deeper-ant/static-d8 cost", -6300.0, -7700.0, -4700.0, "no"),
    ("deeper-room-random/static-d1 cost", -0.43499999999999994, -0.54, -0.31500000000000006, "no"),
    ("deeper-room-random/grown-d4 cost", -0.485, -0.5900000000000001, -0.365, "no"),
    ("deeper-room-random/grown-d2 cost", -0.28500000000000003, -0.39000000000000007, -0.16500000000000004, "no"),
    ("deeper-room-random/static-d2 cost", -0.5450000000000002, -0.5800000000000001, -0.5050000000000001, "no"),
    ("deeper-room-random/static-d4 cost", -0.63, -0.7700000000000001, -0.47000000000000003, "no"),
    ("deeper-ant: cost(grown-d4) - cost(static-d4)", 2550.0, 1800.0, 3450.0, "no"),
    ("deeper-ant: cost(grown-d8) - cost(static-d8)", -600.0, -2300.0, 1000.0, "yes (CI contains 0)"),
    ("deeper-room-random: cost(grown-d2) - cost(static-d2)", 0.26, 0.145, 0.38, "no"),
    ("deeper-room-random: cost(grown-d4) - cost(static-d4)", 0.145, -0.05, 0.33, "no (CI contains 0)"),
    ("deeper-room-monster: cost(grown-d2) - cost(static-d2)", 0.15, -1.1102230246251565e-16, 0.3, "no (CI contains 0)"),
    ("deeper-room-monster: cost(grown-d4) - cost(static-d4)", 0.06, -0.055, 0.185, "yes (CI contains 0)"),
    *((f"{e}: cost(grown-{w}) - cost(static-{w})", nan, nan, nan, "n/a")
      for e in ("wider-room-random", "wider-room-monster") for w in ("w1024", "w4096")),
    *((f"curriculum: cost(grown-{s}) - cost(static-{s})", nan, nan, nan, "n/a")
      for s in ("d2-mid", "d4-mid", "d4-end")),
    ("deeper-room-random: cost(static-d1) - min(cost of the others)", 0.19500000000000006, nan, nan,
     "no (CIs overlap)"),
    ("curriculum: cost(static-d1-mid) - min(cost of the others)", nan, nan, nan, "n/a"),
    ("deeper-ant: max (cost_s - cost_g) / |cost_s|", 0.09523809523809523, nan, nan, "sign only"),
    ("deeper-room: max (cost_s - cost_g) / |cost_s|", -0.11009174311926632, nan, nan, "no"),
    ("deeper-room: off-diagonal Spearman (mean; range in CI columns)", -0.14285714285714288, -0.6000000000000001, 1.0,
     "yes"),
    ("wider-room-random: off-diagonal Spearman (mean; range in CI columns)", -0.06666666666666665,
     -0.6000000000000001, 1.0, "yes"),
    ("mean(Net2Wider Room Random) - mean(Net2Deeper Room)", 0.07619047619047623, nan, nan, "no"),
    *((f"{e}/{a}: return after growth - before", nan, nan, nan, "n/a") for e, a in (  # no evaluations in it
        ("deeper-room-random", "grown-d2"), ("deeper-room-random", "grown-d4"), ("deeper-room-monster", "grown-d2"),
        ("deeper-room-monster", "grown-d4"), ("deeper-ant", "grown-d4"), ("deeper-ant", "grown-d8"),
        ("wider-room-random", "grown-w1024"), ("wider-room-random", "grown-w4096"),
        ("wider-room-monster", "grown-w1024"), ("wider-room-monster", "grown-w4096"))),
]
"""Before the growth rows, the verdicts and the CIs of grown against static, all rows as the code before the
refactor gave them (the new rows' CIs draw from children of the rng: the estimates' CIs are unchanged)."""


def test_comparison_is_todays_on_a_rich_store(tmp_path):
    """Every row, in order, as before the refactor: the CIs pin the order in which estimates draw from the rng."""
    table = comparison.comparison(Study.of("small", _rich_store(tmp_path / "results.sqlite")))
    assert list(table.columns) == ["headline", "quantity", "thesis", "this_study", "ci_lo", "ci_hi", "n_seeds",
                                   "agrees", "criterion", "p_improvement", "rank_test_p", "verdict", "unit",
                                   "thesis_ids", "scale"]
    got = list(table[["quantity", "this_study", "ci_lo", "ci_hi", "agrees"]].itertuples(index=False, name=None))
    assert [(q, a) for q, *_, a in got] == [(q, a) for q, *_, a in TODAY_RICH_COMPARISON]
    for row, pinned in zip(got, TODAY_RICH_COMPARISON, strict=True):
        assert row[1:4] == pytest.approx(pinned[1:4], rel=1e-9, nan_ok=True), row
    assert set(table["n_seeds"]) == {2} and set(table["scale"]) == {"small"}
    assert comparison.summary_line(table) == ("scale=small: 4 of 40 comparisons agree with the thesis, 1 in sign only, "
                                          "17 disagree, 18 cannot be judged.")
    pairs = table.set_index("quantity").loc[[q for q, *_ in TODAY_RICH_COMPARISON[10:14]]]
    assert pairs["verdict"].tolist() == ["static-d4 better", "no clear difference (the 95% CI of P(improvement) "
                                         "contains 0.5)", "static-d2 better", "no clear difference (the 95% CI of "
                                         "P(improvement) contains 0.5)"]
    assert pairs["p_improvement"].tolist() == [0.0, 0.58, 0.0, 0.26]
    assert pairs["rank_test_p"].iloc[0] == pytest.approx(2 / 252)  # 5 against 5, separated: the exact p


def test_comparison_rows_name_their_thesis_ids_and_units(tmp_path):
    """Each row says which thesis figures / tables show its claim and the unit of its estimate."""
    table = comparison.comparison(Study.of("small", _rich_store(tmp_path / "results.sqlite"))).set_index("quantity")
    ids, units = table["thesis_ids"], table["unit"]
    assert ids["deeper-ant/grown-d8 cost"] == "Fig 5.14" and units["deeper-ant/grown-d8 cost"] == \
        comparison.UNITS["cost"]
    pair = "deeper-ant: cost(grown-d8) - cost(static-d8)"
    assert ids[pair] == "Fig 5.16; Fig 5.14" and units[pair] == comparison.UNITS["cost_difference"]
    assert ids["wider-room-random: cost(grown-w1024) - cost(static-w1024)"] == "Fig 5.9; Fig A.3; Fig 5.7"
    assert ids["deeper-ant: max (cost_s - cost_g) / |cost_s|"] == "Fig 5.14"
    assert units["deeper-ant: max (cost_s - cost_g) / |cost_s|"] == comparison.UNITS["fraction"]
    assert ids["deeper-room: off-diagonal Spearman (mean; range in CI columns)"] == "Tab A.1; Tab A.2"
    assert ids["mean(Net2Wider Room Random) - mean(Net2Deeper Room)"] == "Tab A.1; Tab A.2; Tab A.4a"
    growth = "deeper-ant/grown-d4: return after growth - before"
    assert ids[growth] == "Fig 5.15" and units[growth] == comparison.UNITS["return_difference"]
    assert (ids != "").all() and set(units) <= set(comparison.UNITS.values())
