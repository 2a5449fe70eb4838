"""Beyond-the-thesis frames (dormancy, FLOPs, grown vs static statistics) on a real tiny HPO."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from growlib import ablations as ab
from growlib import experiments as ex
from growlib import paths, runner
from growlib.study import Study


@pytest.fixture(scope="module")
def tiny_study(tmp_path_factory):
    root = tmp_path_factory.mktemp("study")
    mp = pytest.MonkeyPatch()
    mp.setattr(paths, "ROOT", root)
    exp, study = ex.experiment("deeper-room-random"), Study.of("ci")
    for name in ("grown-d2", "static-d2"):
        runner.run_approach(exp, exp.approach(name), study, progress=False)
    yield exp.name
    mp.undo()


def test_cumulative_flops_is_linear_within_stages():
    stages = pd.DataFrame({"stage": [0, 1], "step_start": [0, 100], "step_end": [100, 200],
                           "train_flops": [10.0, 30.0]})
    got = ab.cumulative_flops(stages, pd.Series([0, 50, 100, 150, 200]))
    np.testing.assert_allclose(got, [0, 5, 10, 25, 40])


def test_dormancy_and_flops_curves(tiny_study):
    dorm = ab.dormancy_curves(Study.of("ci"), tiny_study, ["grown-d2", "static-d2"])
    assert set(dorm) == {"grown-d2", "static-d2"}
    for df in dorm.values():
        assert list(df.columns) == ["timestep", "mean", "lo", "hi", "n_seeds"]
        assert df["mean"].between(0, 1).all() and (df["lo"] <= df["mean"]).all()
    flops = ab.flops_curves(Study.of("ci"), tiny_study, ["grown-d2", "static-d2"])
    for df in flops.values():
        assert df["flops"].is_monotonic_increasing and df["flops"].iloc[0] == 0


def test_compute_table_and_saving(tiny_study):
    table = ab.compute_table(Study.of("ci"), tiny_study, ["grown-d2", "static-d2"])
    assert list(table.approach) == ["grown-d2", "static-d2"]
    assert (table.hpo_flops >= table.run_flops).all() and (table.run_flops > 0).all()
    # both train the same steps (2M-equivalent); the incumbents' configurations differ (epochs, batch), so the
    # sign of the saving is theirs: only the definition is pinned here (same-config savings: the ablations)
    s = ab.saving(table, "grown-d2", "static-d2")
    assert s < 1 and s == pytest.approx(1 - table.run_flops[0] / table.run_flops[1])


def test_grown_vs_static_statistics(tiny_study):
    pairs = [(tiny_study, "grown-d2", "static-d2"), (tiny_study, "grown-d4", "static-d4")]
    df = ab.grown_vs_static(Study.of("ci"), pairs)
    assert len(df) == 1  # the second pair has no trials here
    row = df.iloc[0]
    assert row.iqm_grown_lo <= row.iqm_grown <= row.iqm_grown_hi and 0 <= row.p_improvement <= 1
    returns = ab.final_returns(Study.of("ci"), tiny_study, "grown-d2")
    assert returns.shape == (Study.of("ci").profile.seeds, Study.of("ci").profile.final_episodes)


def test_answers_cover_the_three_questions():
    versus = pd.DataFrame([
        {"experiment": "deeper-room-random", "grown": "grown-d4", "other": o, "p_improvement": p,
         "p_improvement_lo": lo, "p_improvement_hi": hi, "rank_test_p": rank_p, "seeds": seeds}
        for o, p, lo, hi, rank_p, seeds in (("static-d4", 0.9, 0.7, 1.0, 0.008, 5),
                                            ("mf-static-d4", 0.5, 0.2, 0.8, 0.9, 5),
                                            ("grown-d4-fixed", 0.0, 0.0, 0.0, 1 / 3, 2))
    ])
    compute = pd.DataFrame([{"experiment": "deeper-room-random", "approach": a, "run_flops": r, "hpo_flops": h}
                            for a, r, h in (("grown-d4", 9.0, 50.0), ("grown-d4-fixed", 6.0, 6.0),
                                            ("static-d4", 10.0, 100.0))])
    got = ab.answers(Study.of("ci", _empty_store()), versus, compute)
    assert got.answer.tolist() == ["grown beats static", "no clear difference (the 95% CI of P(improvement) "
                                   "contains 0.5)", "the schedule hurts on every seed pair, but not significant "
                                   "(2 seeds: rank test p = 0.33)", "40% of the training FLOPs",
                                   "50% of the HPO's training FLOPs"]


def _empty_store():
    import tempfile

    from growlib.store import Store

    return Store(tempfile.mkdtemp() + "/empty.sqlite")


TODAY_PAIRS = [  # equal_size_pairs() before the refactor (its static names were built by "grown-" -> "static-")
    ("deeper-room-random", "grown-d2", "static-d2"), ("deeper-room-random", "grown-d4", "static-d4"),
    ("deeper-room-monster", "grown-d2", "static-d2"), ("deeper-room-monster", "grown-d4", "static-d4"),
    ("wider-room-random", "grown-w1024", "static-w1024"), ("wider-room-random", "grown-w4096", "static-w4096"),
    ("wider-room-monster", "grown-w1024", "static-w1024"), ("wider-room-monster", "grown-w4096", "static-w4096"),
    ("deeper-ant", "grown-d4", "static-d4"), ("deeper-ant", "grown-d8", "static-d8"),
    ("curriculum", "grown-d2-mid", "static-d2-mid"), ("curriculum", "grown-d4-mid", "static-d4-mid"),
    ("curriculum", "grown-d4-end", "static-d4-end"),
    ("deeper-room-random", "grown-d4", "mf-static-d4"), ("deeper-room-random", "grown-d4", "grown-d4-fixed"),
    ("deeper-ant", "grown-d4", "mf-static-d4"), ("deeper-ant", "grown-d4", "grown-d4-fixed"),
    ("deeper-ant", "grown-d8", "mf-static-d8"), ("deeper-ant", "grown-d8", "grown-d8-fixed"),
]


def test_sets_and_pairs_derived_from_the_matrix_are_todays():
    assert ab.ABLATION_SETS == (("deeper-room-random", 4), ("deeper-ant", 4), ("deeper-ant", 8))
    assert ab.ablation_set(4) == ["grown-d4", "mf-static-d4", "grown-d4-fixed", "static-d4"]
    assert ab.ablation_set(8) == ab.ablation_set(8, "deeper-ant") == ["grown-d8", "mf-static-d8", "grown-d8-fixed",
                                                                       "static-d8"]
    assert ab.ablation_set(4, "deeper-ant") == ab.ablation_set(4, "deeper-room-random")
    assert ab.equal_size_pairs() == TODAY_PAIRS
    for exp, depth in ab.ABLATION_SETS:  # the roles say which is which
        grown, mf, fixed, static = (ex.experiment(exp).approach(n) for n in ab.ablation_set(depth, exp))
        assert (grown.role, mf.role, fixed.role, static.role) == ("grown", "mf-static", "grown-fixed", "static")
        assert fixed.fixed_from == static.name and grown.final_arch == mf.arch == static.arch
    with pytest.raises(ValueError, match="no ablation set"):
        ab.ablation_set(2)
    with pytest.raises(ValueError, match="no ablation set"):
        ab.ablation_set(8, "deeper-room-random")


def test_dormancy_row_of_a_pair(tiny_study):
    got = ab._dormancy_rows(Study.of("ci"), tiny_study, 2, "grown-d2", "static-d2", np.random.default_rng(0))
    dorm = ab.dormancy_curves(Study.of("ci"), tiny_study, ["grown-d2", "static-d2"], rng=np.random.default_rng(0))
    g, s = dorm["grown-d2"].iloc[-1], dorm["static-d2"].iloc[-1]
    assert len(got) == 1 and got[0]["answer"].endswith("(1 seed: no CI)")  # ci: one seed
    assert got[0]["measure"] == f"grown-d2 [static-d2: {s['mean']:.3f} ({s.lo:.3f}, {s.hi:.3f})]"
    assert (got[0]["value"], got[0]["lo"], got[0]["hi"]) == (g["mean"], g.lo, g.hi)
    assert ab._dormancy_rows(Study.of("ci"), tiny_study, 4, "grown-d4", "static-d4", None) == []  # no trials


def test_only_ablation_sets_with_data_are_drawn(tiny_study, monkeypatch):
    """A partial matrix draws no ablation figure from nothing: the tiny study tuned grown-d2/static-d2 only, which
    is in no ablation set; a store where deeper-ant's grown-d8 was tuned has that set alone."""
    assert ab.available_sets(Study.of("ci")) == []
    monkeypatch.setattr(ab, "tuned", lambda study: {("deeper-ant", "grown-d8"), ("deeper-ant", "static-d4")})
    assert ab.available_sets(Study.of("ci")) == [("deeper-ant", 8)]
