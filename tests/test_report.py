"""growlib.report: the artifact map covers the inventory (and PROTOCOL.md's table), the index
points to the right files, and the comparison judges a synthetic store with known answers."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from growlib import report
from growlib.experiments import EXPERIMENTS, experiment
from growlib.paths import ROOT
from growlib.store import Store, TrialRow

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
    monkeypatch.setattr(report, "figures_dir", lambda scale: tmp_path)
    a = next(a for a in report.ARTIFACTS if a.ids == ("Fig 5.1",))
    for f in a.files("ci"):
        f.write_text("x")
    index = report.index_frame("ci")
    assert list(index.columns) == ["thesis_id", "files", "notebook", "experiment", "scale", "exists"]
    assert list(index["thesis_id"]) == report.inventory()
    row = index.set_index("thesis_id").loc["Fig 5.1"]
    assert row["files"] == "fig_5_1_optimization_deeper-room-random.png;fig_5_1_optimization_deeper-room-random.pdf"
    assert row["exists"] and row["notebook"] == "03_plot_optimization" and row["scale"] == "ci"
    assert index["exists"].sum() == 1
    two = index.set_index("thesis_id").loc["Tab A.3"]
    assert two["experiment"] == "deeper-room-random;deeper-room-monster"
    assert len(index.set_index("thesis_id").loc["Tab A.1", "files"].split(";")) == 8  # (a) and (b), 4 files each
    md = report.index_markdown(index)
    assert all(f"| {i} |" in md for i in report.inventory()) and "| NO |" in md


def _trial(store: Store, approach: str, trial: int, config: str, budget: int, seed_costs: list[float]) -> None:
    store.write_trial(TrialRow("deeper-room-random", approach, trial, config, json.dumps({"batch_size": 32}), budget,
                               0, 0, "random", None, float(np.mean(seed_costs)), json.dumps(seed_costs), 100, 1.0,
                               "ok", json.dumps([])))


def test_comparison_known_answers(tmp_path):
    st = Store(tmp_path / "results.sqlite")
    for i, (c, b, cost) in enumerate([("A", 1, -0.1), ("B", 1, -0.5), ("C", 1, 0.2), ("B", 2, -0.7), ("A", 2, -0.8),
                                      ("C", 2, -0.1)]):
        _trial(st, "grown-d2", i, c, b, [cost - 0.1, cost + 0.1])  # budget-1 vs 2 rho = 0.5
    _trial(st, "static-d2", 0, "E", 1, [0.2, 0.4])
    _trial(st, "static-d1", 0, "F", 1, [-1.0, -1.0])
    table = report.comparison("small", store=st)  # small: 2 seeds
    assert set(table["agrees"].str.split(" ").str[0]) <= {"yes", "no", "n/a", "sign"}
    rows = table.set_index("quantity")
    assert rows.loc["deeper-room-random/static-d1 cost", "agrees"] == "yes"  # CI [-1, -1] holds -1.0
    assert rows.loc["deeper-room-random/grown-d2 cost", "agrees"] == "no"  # CI [-0.9, -0.7] misses -0.52
    assert rows.loc["deeper-room-random/static-d2 cost", "agrees"] == "yes"  # CI [0.2, 0.4] holds +0.22
    assert rows.loc["deeper-room-random/grown-d2 cost", "this_study"] == pytest.approx(-0.8)
    assert rows.loc["deeper-ant/grown-d8 cost", "agrees"] == "n/a"
    assert rows.loc["deeper-room-random: cost(grown-d2) - cost(static-d2)", "agrees"] == "yes"  # separated CIs
    assert rows.loc["deeper-room-random: cost(grown-d2) - cost(static-d2)", "this_study"] == pytest.approx(-1.1)
    assert rows.loc["cost(static-d1) - min(cost of the others)", "agrees"] == "yes"
    gain = rows.loc["deeper-room: max (cost_s - cost_g) / |cost_s|"]
    assert gain["this_study"] == pytest.approx(1.1 / 0.3) and gain["agrees"] == "sign only"
    corr = rows.loc["deeper-room: off-diagonal Spearman (mean; range in CI columns)"]
    assert corr["this_study"] == pytest.approx(0.5) and corr["agrees"] == "no"  # 0.5 is outside 0.58-0.94
    assert rows.loc["wider-room-random: off-diagonal Spearman range", "agrees"] == "n/a"
    assert report.summary_line(table) == ("scale=small: 4 of 22 comparisons agree with the thesis, 1 in sign only, "
                                          "2 disagree, 15 cannot be judged.")


def test_reference_values_are_the_protocols():
    ref = report.THESIS_REFERENCE
    assert ref["ant_cost"] == {"grown-d8": -1875.0, "grown-d4": -1450.0, "static-d2": -1150.0, "static-d4": -1105.0,
                               "static-d8": -1090.0}
    assert ref["room_random_cost"]["static-d1"] == -1.0 and ref["correlation_range"]["deeper-room"] == (0.58, 0.94)
