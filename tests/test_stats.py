"""Known-answer tests of growlib.stats (and growlib.verdicts, growlib.fewseeds): IQM, bootstrap CIs, probability of
improvement, and the tidy tables behind the figures (training curve, incumbent trajectory, budget correlation)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import scipy.stats
from hypothesis import given, settings
from hypothesis import strategies as st
from rliable import metrics as rly_metrics

from growlib import curves, fewseeds, stats, verdicts


def gen(seed: int = 0) -> np.random.Generator:
    return np.random.default_rng(seed)


# --- IQM -----------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("x", "expected"),
    [
        ([1, 2, 3, 4, 100, 200, 300, 400], (3 + 4 + 100 + 200) / 4),  # n=8: 2 cut at each end
        ([400, 3, 100, 1, 300, 4, 2, 200], (3 + 4 + 100 + 200) / 4),  # order does not matter
        (list(range(1, 11)), (3 + 4 + 5 + 6 + 7 + 8) / 6),  # n=10: floor(2.5)=2 cut, 6 kept
        ([5, 1, 3, 1000, -1000], 3.0),  # n=5: 1 cut at each end
        ([1, 2, 9], 4.0),  # n<4: nothing cut, plain mean
        ([7.0], 7.0),
        ([0, 0, 0, 1, 1, 1, 1, 9], (0 + 1 + 1 + 1) / 4),  # ties: which 0 / 1 is cut is irrelevant
    ],
)
def test_iqm_known_values(x: list[float], expected: float) -> None:
    assert stats.iqm(x) == pytest.approx(expected)


def test_iqm_axis_and_rliable_agreement() -> None:
    m = np.array([[1, 2, 3, 4, 100, 200, 300, 400], [1, 1, 1, 1, 1, 1, 1, 1]], dtype=float)
    np.testing.assert_allclose(stats.iqm(m, axis=1), [76.75, 1.0])
    scores = gen().normal(size=(5, 7))
    assert stats.iqm(scores) == pytest.approx(rly_metrics.aggregate_iqm(scores))  # axis=None pools


def test_iqm_rejects_empty_and_nan() -> None:
    with pytest.raises(ValueError):
        stats.iqm([])
    with pytest.raises(ValueError):
        stats.iqm([1.0, np.nan])


# --- bootstrap CIs -------------------------------------------------------------------------------


def test_bootstrap_constant_input_zero_width() -> None:
    est = stats.bootstrap_ci(np.full(10, 3.5), rng=gen())
    assert est == (3.5, 3.5, 3.5)
    assert stats.bootstrap_ci([2.0], stats.iqm, n_resamples=50, rng=gen()) == (2.0, 2.0, 2.0)


def test_bootstrap_deterministic_and_contains_point() -> None:
    x = gen(1).exponential(size=30)
    a = stats.bootstrap_ci(x, n_resamples=500, rng=gen(7))
    b = stats.bootstrap_ci(x, n_resamples=500, rng=gen(7))
    c = stats.bootstrap_ci(x, n_resamples=500, rng=gen(8))
    assert a == b and a != c
    assert a.lo < a.point < a.hi
    assert a.point == pytest.approx(x.mean())


def test_bootstrap_matches_normal_theory() -> None:
    # mean of 400 N(0, 1) draws: the 95% CI half-width is about 1.96 / sqrt(400) = 0.098
    x = gen(2).normal(size=400)
    est = stats.bootstrap_ci(x, n_resamples=4000, rng=gen(3))
    half = 1.96 * x.std(ddof=1) / 20
    assert est.lo == pytest.approx(x.mean() - half, abs=0.015)
    assert est.hi == pytest.approx(x.mean() + half, abs=0.015)
    wider = stats.bootstrap_ci(x, n_resamples=4000, confidence=0.99, rng=gen(3))
    assert wider.lo < est.lo and wider.hi > est.hi


def test_bootstrap_statistic_without_axis_keyword() -> None:
    x = gen(4).normal(size=20)
    vectorised = stats.bootstrap_ci(x, stats.iqm, n_resamples=300, rng=gen(5))
    row_by_row = stats.bootstrap_ci(x, lambda v: stats.iqm(v), n_resamples=300, rng=gen(5))
    assert vectorised == pytest.approx(row_by_row)


def test_stratified_bootstrap_iqm() -> None:
    assert stats.stratified_bootstrap_ci(np.ones((5, 3)), n_resamples=100, rng=gen()) == (1.0, 1.0, 1.0)
    scores = gen(6).normal(size=(5, 10))
    a = stats.stratified_bootstrap_ci(scores, n_resamples=300, rng=gen(9))
    assert a == stats.stratified_bootstrap_ci(scores, n_resamples=300, rng=gen(9))
    assert a.point == pytest.approx(rly_metrics.aggregate_iqm(scores))
    assert a.lo < a.point < a.hi


def test_stratified_resample_stays_within_task() -> None:
    # every cell is unique (task j holds 10*j + run): a within-task resample keeps each column's values in
    # that column and draws rows independently per task (a joint row resample would keep rows aligned)
    scores = np.arange(8.0)[:, None] + 10.0 * np.arange(4.0)[None, :]
    out = stats._stratified_resample(scores, gen())
    assert out.shape == scores.shape
    for j in range(4):
        assert set(out[:, j]) <= set(scores[:, j])
    rows = out - 10.0 * np.arange(4.0)[None, :]  # the run index each cell was drawn from
    assert (rows != rows[:, :1]).any()  # not the same run for every task: not a joint resample


# --- probability of improvement ------------------------------------------------------------------


def test_probability_of_improvement_extremes() -> None:
    x, y = np.arange(5.0) + 100, np.arange(5.0)
    assert stats.probability_of_improvement(x, y, n_resamples=200, rng=gen()) == (1.0, 1.0, 1.0)
    assert stats.probability_of_improvement(y, x, n_resamples=200, rng=gen()) == (0.0, 0.0, 0.0)
    same = stats.probability_of_improvement(x, x, n_resamples=200, rng=gen())
    assert same.point == 0.5 and same.lo < 0.5 < same.hi


def test_probability_of_improvement_hand_computed() -> None:
    x, y = np.array([2.0, 4.0]), np.array([1.0, 3.0, 3.0])
    # x=2: beats 1 -> 1; x=4: beats 1, 3, 3 -> 3; total 4 / 6
    assert stats.probability_of_improvement(x, y, n_resamples=10, rng=gen()).point == pytest.approx(4 / 6)
    x2 = np.array([3.0, 4.0])  # x=3: beats 1, ties 3, 3 -> 2; x=4: 3 -> total 5 / 6
    assert stats.probability_of_improvement(x2, y, n_resamples=10, rng=gen()).point == pytest.approx(5 / 6)


@settings(max_examples=30, deadline=None)
@given(
    st.lists(st.integers(-3, 3), min_size=2, max_size=6),
    st.lists(st.integers(-3, 3), min_size=2, max_size=6),
)
def test_probability_of_improvement_equals_rliable(x: list[int], y: list[int]) -> None:
    xa, ya = np.array(x, float)[:, None], np.array(y, float)[:, None]
    expected = rly_metrics.probability_of_improvement(xa, ya)
    assert stats.probability_of_improvement(xa, ya, n_resamples=5, rng=gen()).point == pytest.approx(expected)


# --- training curve ------------------------------------------------------------------------------


def _evals(returns: dict[tuple[int, int], list[float]]) -> pd.DataFrame:
    rows = [(s, t, e, r) for (s, t), rs in returns.items() for e, r in enumerate(rs)]
    return pd.DataFrame(rows, columns=["seed", "timestep", "episode", "return"])


def test_training_curve_known_values() -> None:
    evals = _evals(
        {
            (0, 0): [1, 2, 3, 4, 100, 200, 300, 400],  # IQM 76.75
            (1, 0): [0, 0, 0, 0, 0, 0, 0, 0],  # IQM 0
            (0, 25_000): [1, 1, 1, 1, 1, 1, 1, 1],
            (1, 25_000): [1, 1, 1, 1, 1, 1, 1, 1],
        }
    )
    curve = curves.training_curve(evals, n_resamples=200, rng=gen())
    assert list(curve.columns) == ["timestep", "mean", "lo", "hi", "n_seeds"]
    assert curve["timestep"].tolist() == [0, 25_000]
    assert curve["mean"].tolist() == pytest.approx([76.75 / 2, 1.0])
    assert curve["n_seeds"].tolist() == [2, 2]
    assert (curve.loc[1, "lo"], curve.loc[1, "hi"]) == (1.0, 1.0)  # identical seeds: zero width
    assert 0.0 <= curve.loc[0, "lo"] <= curve.loc[0, "mean"] <= curve.loc[0, "hi"] <= 76.75
    again = curves.training_curve(evals.sample(frac=1.0, random_state=0), n_resamples=200, rng=gen())
    pd.testing.assert_frame_equal(curve, again)  # row order of the input does not matter


def test_training_curve_missing_column() -> None:
    with pytest.raises(ValueError, match="return"):
        curves.training_curve(pd.DataFrame({"seed": [0], "timestep": [0], "episode": [0]}), rng=gen())


# --- incumbent trajectory ------------------------------------------------------------------------


def test_incumbent_trajectory_hand_made_history() -> None:
    trials = pd.DataFrame(
        [
            # config, budget, cost, env_steps: in finishing order
            ("a", 1, -0.2, 100),
            ("b", 1, -0.5, 100),
            ("b", 2, -0.4, 100),  # first highest-budget result
            ("c", 1, -0.9, 100),  # low budget: never the incumbent
            ("a", 2, -0.1, 100),  # worse: incumbent stays b
            ("c", 2, -0.4, 100),  # tie: the earlier config (b) stays
            ("c", 2, np.inf, 100),  # crashed trial: consumes steps only
            ("d", 2, -0.7, 50),
        ],
        columns=["config_id", "budget", "cost", "env_steps"],
    )
    traj = curves.incumbent_trajectory(trials)
    assert traj["env_interactions"].tolist() == [100, 200, 300, 400, 500, 600, 700, 750]
    np.testing.assert_array_equal(traj["incumbent_cost"], [np.nan, np.nan, -0.4, -0.4, -0.4, -0.4, -0.4, -0.7])
    ids = traj["incumbent_config_id"]
    assert ids.isna().tolist() == [True, True] + [False] * 6
    assert ids.iloc[2:].tolist() == ["b", "b", "b", "b", "b", "d"]
    # an explicit highest budget: the trajectory of budget 1
    low = curves.incumbent_trajectory(trials, highest_budget=1)
    np.testing.assert_array_equal(low["incumbent_cost"], [-0.2, -0.5, -0.5, -0.9, -0.9, -0.9, -0.9, -0.9])


def test_incumbent_trajectory_monotone_and_empty() -> None:
    r = gen(10)
    trials = pd.DataFrame(
        {"config_id": np.arange(40), "budget": r.integers(1, 4, 40), "cost": r.normal(size=40), "env_steps": 10}
    )
    inc = curves.incumbent_trajectory(trials)["incumbent_cost"].dropna().to_numpy()
    assert np.all(np.diff(inc) <= 0)
    assert inc[-1] == trials.loc[trials["budget"] == 3, "cost"].min()
    assert curves.incumbent_trajectory(trials.iloc[:0]).empty


# --- budget correlation --------------------------------------------------------------------------


def _history(costs: dict[int, dict[str, float]]) -> pd.DataFrame:
    rows = [(c, b, v) for b, per_config in costs.items() for c, v in per_config.items()]
    return pd.DataFrame(rows, columns=["config_id", "budget", "cost"])


def test_budget_correlation_known_answers() -> None:
    b1 = {"a": 1.0, "b": 2.0, "c": 3.0, "d": 4.0, "e": 5.0}
    trials = _history(
        {
            1: b1,
            2: {k: v**3 for k, v in b1.items()},  # monotone transform: rho = 1
            3: {k: -v for k, v in b1.items()},  # reversed: rho = -1
            4: {"a": 1.0, "b": 3.0, "c": 2.0, "d": 5.0, "e": 4.0},  # hand-computed below
            5: {"a": 0.0, "b": 0.0, "x": 1.0},  # only 2 configs shared with the others: NaN
        }
    )
    m = stats.budget_correlation(trials)
    assert list(m.index) == [1, 2, 3, 4, 5] and list(m.columns) == [1, 2, 3, 4, 5]
    np.testing.assert_array_equal(np.diag(m), 1.0)
    np.testing.assert_array_equal(m.to_numpy(), m.to_numpy().T)
    assert m.loc[1, 2] == pytest.approx(1.0)
    assert m.loc[1, 3] == pytest.approx(-1.0)
    # ranks 1..5 vs (1, 3, 2, 5, 4): sum d^2 = 0 + 1 + 1 + 1 + 1 = 4 -> 1 - 6 * 4 / (5 * 24) = 0.8
    assert m.loc[1, 4] == pytest.approx(0.8)
    assert m.loc[3, 4] == pytest.approx(-0.8)
    assert np.isnan(m.loc[1, 5]) and np.isnan(m.loc[5, 4])


def test_budget_correlation_common_configs_mean_and_crashes() -> None:
    # budget 2 lacks "e"; "a" is evaluated twice on budget 2 (mean 1.5); "f" crashed on budget 2
    trials = _history({1: {"a": 1.0, "b": 2.0, "c": 3.0, "d": 4.0, "e": 0.0, "f": 9.0}})
    more = pd.DataFrame(
        [("a", 2, 1.0), ("a", 2, 2.0), ("b", 2, 1.6), ("c", 2, 3.0), ("d", 2, 2.5), ("f", 2, np.inf)],
        columns=["config_id", "budget", "cost"],
    )
    m = stats.budget_correlation(pd.concat([trials, more], ignore_index=True))
    expected = scipy.stats.spearmanr([1.0, 2.0, 3.0, 4.0], [1.5, 1.6, 3.0, 2.5]).statistic
    assert m.loc[1, 2] == pytest.approx(expected) == pytest.approx(0.8)


# --- share by status and action size -------------------------------------------------------------


def test_share_by_status() -> None:
    rows = []
    for approach, deaths in [("static 2", [2, 4]), ("static 4", [0, 0])]:  # deaths of 4 episodes per seed
        for seed, d in enumerate(deaths):
            for episode in range(4):
                rows.append((approach, seed, 0, episode, "death" if episode < d else "goal"))
    df = pd.DataFrame(rows, columns=["approach", "seed", "timestep", "episode", "status"])
    out = curves.share_by_status(df, n_resamples=200, rng=gen())
    assert list(out.columns) == ["approach", "timestep", "mean", "lo", "hi", "n_seeds"]
    assert out["mean"].tolist() == pytest.approx([0.75, 0.0])  # (0.5 + 1.0) / 2 and 0
    assert out.loc[0, "lo"] >= 0.5 and out.loc[0, "hi"] <= 1.0
    assert (out.loc[1, "lo"], out.loc[1, "hi"]) == (0.0, 0.0)
    assert curves.share_by_status(df, status="goal", n_resamples=10, rng=gen())["mean"].tolist() == [0.25, 1.0]


def test_action_size_vs_return() -> None:
    evals = _evals({(s, t): [float(t)] * 4 for s in range(3) for t in (0, 10)})
    evals["action_size"] = evals["timestep"] / 10 + evals["seed"]  # per-seed means 0,1,2 and 1,2,3
    out = curves.action_size_vs_return(evals, n_resamples=100, rng=gen())
    assert out["timestep"].tolist() == [0, 10]
    assert out["return_mean"].tolist() == [0.0, 10.0]
    assert out["action_size_mean"].tolist() == pytest.approx([1.0, 2.0])
    assert out["n_seeds"].tolist() == [3, 3]


def test_dormant_fraction_known_answers():
    from growlib.stats import dormant_fraction

    acts = np.array([[0.0, 1.0, 2.0, 0.05], [0.0, 3.0, 2.0, 0.15]])  # unit means 0, 2, 2, 0.1; layer mean 1.025
    assert dormant_fraction(acts, 0.0) == 0.25  # the dead unit
    assert dormant_fraction(acts, 0.1) == 0.5  # 0.1 / 1.025 <= 0.1 too
    assert dormant_fraction(np.zeros((3, 4)), 0.0) == 1.0
    assert dormant_fraction(-acts, 0.0) == 0.25  # |h|: the sign does not matter
    with pytest.raises(ValueError, match="samples, units"):
        dormant_fraction(np.zeros(3), 0.1)


def test_rank_test_p_known_answers() -> None:
    # exact two-sided Mann-Whitney p of a complete separation: 2 / C(n_x + n_y, n_x)
    assert stats.rank_test_p([3.0, 4.0], [1.0, 2.0]) == pytest.approx(1 / 3)
    assert stats.rank_test_p(np.arange(5.0) + 10, np.arange(5.0)) == pytest.approx(2 / 252)
    assert stats.rank_test_p([1.0, 2.0, 3.0], [1.5, 2.5]) > 0.5
    assert stats.rank_test_p([1.0], [0.0, 2.0]) == 1.0  # one run: nothing to test


def test_difference_ci_known_answers():
    est = stats.difference_ci([1.0, 1.0], [0.0, 0.0], 50, rng=np.random.default_rng(0))
    assert (est.point, est.lo, est.hi) == (1.0, 1.0, 1.0)
    est = stats.difference_ci([0.0, 2.0], [1.0], 2000, rng=np.random.default_rng(0))
    assert est.point == 0.0 and est.lo == -1.0 and est.hi == 1.0  # resampled means of x: 0, 1 or 2
    with pytest.raises(ValueError, match="difference_ci needs two non-empty samples"):
        stats.difference_ci([], [1.0], rng=np.random.default_rng(0))


def test_growth_change_is_first_after_minus_last_before_per_run():
    rows = [("a", 0, 0, [0.0, 0.0]), ("a", 0, 100, [1.0, 1.0]), ("a", 1, 200, [0.5, 0.5]), ("a", 1, 300, [2.0, 2.0]),
            ("a", 2, 400, [1.0, 3.0]), ("b", 0, 0, [5.0]), ("c", 0, 100, [1.0]), ("c", 2, 300, [4.0])]
    evals = pd.DataFrame([(k, st, t, r) for k, st, t, rets in rows for r in rets],
                         columns=["run_key", "stage", "timestep", "return"])
    change = stats.growth_change(evals)
    # a: stage 1 starts 0.5 after 1.0 (-0.5), stage 2 starts 2.0 after 2.0 (0); b never grew; c: no stage 1
    assert change.to_dict() == {"a": -0.25}


# --- few seeds (issue 29): the mean with t, Hodges-Lehmann with its exact interval, the exact rank test ---------


def test_iqm_description_names_what_it_is_at_n() -> None:
    assert fewseeds.iqm_description(3) == "mean of all 3"
    assert fewseeds.iqm_description(5) == "mean of the middle 3 of 5"
    assert fewseeds.iqm_description(8) == "mean of the middle 4 of 8"
    assert stats.iqm([1.0, 2.0, 9.0]) == np.mean([1.0, 2.0, 9.0])  # of 3 values the plain mean


def test_mean_t_ci_known_answers() -> None:
    est = stats.mean_t_ci([1.0, 2.0, 3.0])  # mean 2, sd 1, t(0.975, 2) = 4.302652729911275
    assert est.point == 2.0 and (est.lo, est.hi) == pytest.approx((2 - 4.302652729911275 / np.sqrt(3),
                                                                    2 + 4.302652729911275 / np.sqrt(3)))
    assert tuple(stats.mean_t_ci([4.0, 4.0])) == (4.0, 4.0, 4.0)
    est = stats.mean_t_ci([-0.191] * 3)  # equal values whose float sd is not 0: a zero-width interval all the same
    assert est.lo == est.point == est.hi, est
    one = stats.mean_t_ci([7.0])
    assert one.point == 7.0 and np.isnan(one.lo) and np.isnan(one.hi)


def test_u_null_counts_are_the_exact_mann_whitney_distribution() -> None:
    # 2 vs 2: the 6 orders give U = 0, 1, 2, 2, 3, 4
    assert fewseeds.u_null_counts(2, 2).tolist() == [1, 1, 2, 1, 1]
    assert fewseeds.u_null_counts(3, 3).tolist() == [1, 1, 2, 3, 3, 3, 3, 2, 1, 1]
    five = fewseeds.u_null_counts(5, 5)
    assert five.sum() == 252 and five[:5].tolist() == [1, 1, 2, 3, 5] and five.tolist() == five[::-1].tolist()
    assert fewseeds.u_null_counts(3, 0).tolist() == [1]


def test_hodges_lehmann_known_answers() -> None:
    # x = 10..14, y = 0..4: differences 6..14 with multiplicities 1, 2, 3, 4, 5, 4, 3, 2, 1; at 95% k = 3
    # (P(U <= 2) = 4/252 <= 0.025 < P(U <= 3) = 7/252): [D_(3), D_(23)] = [7, 13], coverage 1 - 8/252
    est = fewseeds.hodges_lehmann(np.arange(5.0) + 10, np.arange(5.0))
    assert tuple(est) == pytest.approx((10.0, 7.0, 13.0, 1 - 8 / 252))
    # 3 vs 3: P(U = 0) = 1/20 > 0.025, so no finite 95% interval; at 90% the [min, max] of the differences
    big = fewseeds.hodges_lehmann([1594.0, 1692.4, 2459.2], [806.2, 947.1, 1021.4])
    assert big.point == pytest.approx(787.8) and (big.lo, big.hi, big.coverage) == (-np.inf, np.inf, 1.0)
    ninety = fewseeds.hodges_lehmann([1594.0, 1692.4, 2459.2], [806.2, 947.1, 1021.4], confidence=0.90)
    assert tuple(ninety) == pytest.approx((787.8, 1594.0 - 1021.4, 2459.2 - 806.2, 0.9))
    with pytest.raises(ValueError, match="two non-empty samples"):
        fewseeds.hodges_lehmann([], [1.0])


def test_hodges_lehmann_interval_is_the_shifts_the_exact_rank_test_keeps() -> None:
    """Shifts just inside the exact 95% interval are not rejected by the exact test at 5%; just outside, they are."""
    rng = gen(3)
    x, y = rng.normal(1.0, 1.0, 5), rng.normal(0.0, 1.0, 5)
    est = fewseeds.hodges_lehmann(x, y)
    eps = 1e-9
    p = {shift: stats.rank_test_p(x - shift, y, exact=True) for shift in (est.lo - eps, est.lo + eps, est.hi - eps,
                                                                     est.hi + eps)}
    assert p[est.lo + eps] >= 0.05 and p[est.hi - eps] >= 0.05 and p[est.lo - eps] < 0.05 and p[est.hi + eps] < 0.05


def test_rank_test_p_exact_known_answers() -> None:
    assert stats.rank_test_p([4.0, 5.0, 6.0], [1.0, 2.0, 3.0], exact=True) == pytest.approx(2 / 20)  # 3 vs 3: the least
    assert stats.rank_test_p(np.arange(5.0) + 10, np.arange(5.0), exact=True) == pytest.approx(2 / 252)
    assert stats.rank_test_p([1.0, 2.0, 3.0], [4.0, 5.0, 6.0, 7.0, 8.0], exact=True) == pytest.approx(2 / 56)
    # ties: x = {0, 1}, y = {1, 2}; over the 6 splits of {0, 1, 1, 2} U_x is 0.5, 0.5, 2, 2, 3.5, 3.5: P(|U - 2| >=
    # 1.5) = 4/6
    assert stats.rank_test_p([0.0, 1.0], [1.0, 2.0], exact=True) == pytest.approx(2 / 3)
    assert stats.rank_test_p([1.0], [0.0, 2.0], exact=True) == 1.0


def test_rank_test_p_methods_differ_only_on_ties_or_many_runs() -> None:
    # untied, under 8 runs a side: scipy's "auto" is the exact distribution, so the two agree
    for x, y in [([3.0, 4.0, 5.0], [0.0, 1.0, 2.0]), (np.arange(5.0) + 10, np.arange(5.0)), ([1.0, 3.0], [2.0, 4.0])]:
        assert stats.rank_test_p(x, y) == stats.rank_test_p(x, y, exact=True)
    # ties: "auto" takes the normal approximation with tie correction, exact=True the permutation distribution
    assert stats.rank_test_p([0.0, 1.0], [1.0, 2.0]) == pytest.approx(0.4142, abs=1e-4)
    assert stats.rank_test_p([0.0, 1.0], [1.0, 2.0], exact=True) == pytest.approx(2 / 3)
    # 8 vs 8: "auto" is asymptotic, exact=True the exact distribution of U
    x, y = np.arange(8.0) + 4, np.arange(8.0)
    assert stats.rank_test_p(x, y) == pytest.approx(0.01331, abs=1e-5)
    assert stats.rank_test_p(x, y, exact=True) == pytest.approx(0.009946, abs=1e-6)


def test_share_of_pairs_is_a_point_value() -> None:
    assert stats.share_of_pairs([3.0, 1.0], [2.0]) == 0.5
    assert stats.share_of_pairs([1.0, 2.0], [2.0]) == 0.25  # the tie counts half
    assert stats.share_of_pairs(np.arange(5.0) + 10, np.arange(5.0)) == 1.0


def test_studentized_difference_ci() -> None:
    assert tuple(fewseeds.studentized_difference_ci([1.0, 1.0], [0.0, 0.0], 50, rng=gen())) == (1.0, 1.0, 1.0)
    # x = [0, 2], y constant: a quarter of the replicates draw x* = [0, 0] (se* = 0, d* < d: t* = -inf), a quarter
    # [2, 2] (+inf): more than 2.5% on each side, so the interval is unbounded on both
    est = fewseeds.studentized_difference_ci([0.0, 2.0], [0.0, 0.0], 2000, rng=gen())
    assert est.point == 1.0 and (est.lo, est.hi) == (-np.inf, np.inf)
    # equal values whose float variance is not 0 (3 x -0.191: 1.2e-33) count as equal: a constant x* with y* = [0, 0]
    # or [1, 1] is +-inf, not a t* of 1e16 that made a finite bound of 6.5e15 (Room's static-d1 vs grown-d4, 3 vs 2)
    assert np.var([-0.191] * 3, ddof=1) > 0
    est = fewseeds.studentized_difference_ci([-0.191] * 3, [0.0, 1.0], 2000, rng=gen())
    assert (est.lo, est.hi) == (-np.inf, np.inf), est
    assert tuple(fewseeds.studentized_difference_ci([-0.191] * 3, [0.1] * 2, 50, rng=gen())) == (-0.291,) * 3
    x, y = np.array([5.0, 7.0, 6.0, 9.0, 8.0]), np.array([1.0, 3.0, 2.0, 2.5, 4.0])
    a = fewseeds.studentized_difference_ci(x, y, 4000, rng=gen(1))
    assert a == fewseeds.studentized_difference_ci(x, y, 4000, rng=gen(1)) and a.lo < a.point == 4.5 < a.hi
    with pytest.raises(ValueError, match="2 values per side"):
        fewseeds.studentized_difference_ci([1.0], [0.0, 1.0], rng=gen())


def test_studentized_difference_ci_covers_at_five_seeds() -> None:
    """Normal data, 5 vs 5, true difference 1: the 95% interval covers it in about 95% of 300 draws (a binomial
    of 300 at 0.95 lies in [0.91, 0.98] with probability > 0.99)."""
    rng = gen(7)
    hits = [(lambda e: e.lo <= 1.0 <= e.hi)(fewseeds.studentized_difference_ci(rng.normal(1, 1, 5), rng.normal(0, 2, 5),
                                                                            999, rng=rng)) for _ in range(300)]
    assert 0.91 <= np.mean(hits) <= 0.98, np.mean(hits)


def test_permutation_rank_p_is_the_exact_rank_test() -> None:
    """The fast exact test of kept_with_more_seeds gives rank_test_p(exact=True)'s value (scipy's), ties or not."""
    rng = gen(5)
    cases = [([4.0, 5.0, 6.0], [1.0, 2.0, 3.0]), ([0.0, 1.0], [1.0, 2.0]), ([1.0], [0.0, 2.0])]
    cases += [(rng.integers(0, 4, nx).astype(float), rng.integers(0, 4, ny).astype(float)) for nx, ny in
              rng.integers(2, 8, (40, 2))]  # ties within and across the samples
    cases += [(rng.normal(0.5, 1.0, nx), rng.normal(0.0, 1.0, ny)) for nx, ny in rng.integers(2, 8, (40, 2))]
    for x, y in cases:
        assert fewseeds.permutation_rank_p(x, y) == pytest.approx(stats.rank_test_p(x, y, exact=True), abs=1e-12)
    assert fewseeds.permutation_rank_p([4.0, 5.0, 6.0], [1.0, 2.0, 3.0]) == pytest.approx(2 / 20)


def test_predictive_draws_are_the_t_predictive_distribution() -> None:
    x = np.array([1.0, 2.0, 4.0, 7.0, 11.0])
    d = fewseeds.predictive_draws(x, (20000,), gen(2))
    z = (d - x.mean()) / (x.std(ddof=1) * np.sqrt(1 + 1 / 5))
    assert scipy.stats.kstest(z, scipy.stats.t(4).cdf).pvalue > 0.001
    assert scipy.stats.kstest(z, scipy.stats.norm.cdf).pvalue < 0.001  # the t's tails, not a normal's
    with pytest.raises(ValueError, match="2 values"):
        fewseeds.predictive_draws([1.0], (3,), gen())
    # a constant sample predicts its own value exactly (tied with it in a rank test), drawing as much from the stream
    rng, same = gen(3), gen(3)
    assert (fewseeds.predictive_draws([-0.191] * 3, (4, 2), rng) == -0.191).all()
    same.standard_t(2, size=(4, 2))  # what a non-constant sample draws
    assert rng.standard_t(2) == same.standard_t(2)


def test_sample_var_is_zero_for_equal_values_and_numpys_elsewhere() -> None:
    assert np.var([-0.191] * 3, ddof=1) > 0 and stats.sample_var([-0.191] * 3) == 0.0
    x = np.random.default_rng(0).normal(size=(3, 5))
    np.testing.assert_array_equal(stats.sample_var(np.vstack([x, [0.1] * 5])), [*x.var(axis=1, ddof=1), 0.0])
    assert np.sqrt(stats.sample_var(x[0])) == x[0].std(ddof=1)


def test_kept_with_more_seeds() -> None:
    far_x, far_y = np.arange(5.0) + 100, np.arange(5.0)
    assert fewseeds.kept_with_more_seeds(far_x, far_y, 1.0, gen()) == 1.0  # no plausible seed closes a gap of 96
    # 3 vs 3, a clean sweep (p = 0.10, inconclusive): two more seeds per arm make most draws a 5 vs 5 difference
    sweep = fewseeds.kept_with_more_seeds([4.0, 5.0, 6.0], [1.0, 2.0, 3.0], 0.5, gen())
    assert sweep < 0.5
    # 5 vs 5 at p = 0.032 (two pairs of 25 lost): a difference, but one that two more seeds undo in ~13% of draws
    x, y = np.array([3.5, 3.8, 6.0, 7.0, 8.0]), np.array([0.0, 1.0, 2.0, 3.0, 4.0])
    assert stats.rank_test_p(x, y, exact=True) == pytest.approx(8 / 252)
    edge = fewseeds.kept_with_more_seeds(x, y, 0.5, gen())
    assert 0.6 < edge < 0.93 and not fewseeds.is_finding("x", edge)
    assert edge == fewseeds.kept_with_more_seeds(x, y, 0.5, gen())  # seeded: the table is reproducible
    assert np.isnan(fewseeds.kept_with_more_seeds([1.0], [0.0, 2.0], 0.5, gen()))
    assert fewseeds.is_finding("x", 0.96) and fewseeds.is_finding("equivalent", 1.0)
    assert not fewseeds.is_finding("inconclusive", 1.0)


def test_verdict_kind_is_the_kind_of_difference_verdict() -> None:
    shift = fewseeds.hodges_lehmann(np.arange(5.0) + 10, np.arange(5.0))
    assert fewseeds.verdict_kind(0.01, shift, 1.0) == "x"
    assert fewseeds.difference_verdict(0.01, shift, 5, 1.0, "grown", "static") == "grown"
    flat = fewseeds.ShiftEstimate(-0.1, -0.4, 0.3, 0.968)
    assert fewseeds.verdict_kind(0.6, flat, 0.5) == "equivalent"
    assert fewseeds.difference_verdict(0.6, flat, 5, 0.5, "grown", "static") == "equivalent within +-0.5"
    assert fewseeds.verdict_kind(0.6, flat, 0.2) == "inconclusive"
    assert fewseeds.verdict_kind(0.01, fewseeds.ShiftEstimate(-3.0, -5.0, -1.0, 0.968), 0.2) == "y"


def test_relative_change_takes_no_ratio_near_zero_or_across_signs() -> None:
    assert verdicts.relative_change(2.0, 1.0, 0.1) == 100.0
    assert verdicts.relative_change(-1500.0, -1000.0, 100.0) == -50.0
    assert np.isnan(verdicts.relative_change(0.5, 1e-16, 0.1))  # Monster static-d4's ~1e-16
    assert np.isnan(verdicts.relative_change(-0.8, 0.3, 0.1))  # other signs
    assert verdicts.no_ratio_reason(0.5, 1e-16, 0.1) == "no ratio: the denominator 1e-16 is within the margin 0.1 of 0"
    assert verdicts.no_ratio_reason(-0.8, 0.3, 0.1) == "no ratio: -0.8 and 0.3 have other signs"
    assert verdicts.no_ratio_reason(2.0, 1.0, 0.1) == ""


def test_difference_verdict_three_outcomes() -> None:
    shift = fewseeds.ShiftEstimate
    assert fewseeds.difference_verdict(0.008, shift(10.0, 7.0, 13.0, 0.97), 5, 100.0, "x", "y") == "x"
    assert fewseeds.difference_verdict(0.008, shift(-10.0, -13.0, -7.0, 0.97), 5, 100.0, "x", "y") == "y"
    assert fewseeds.difference_verdict(0.55, shift(5.0, -25.0, 35.0, 0.97), 5, 100.0, "x", "y") == \
        "equivalent within +-100"
    said = fewseeds.difference_verdict(0.1, shift(787.8, -np.inf, np.inf, 1.0), 3, 100.0, "x", "y")
    assert said.startswith("inconclusive: neither a difference (rank test p = 0.10)"), said
    assert fewseeds.difference_verdict(1.0, shift(5.0, -np.inf, np.inf, 1.0), 1, 100.0, "x", "y") == verdicts.ONE_SEED


def test_margin_judgement_three_outcomes() -> None:
    assert verdicts.margin_judgement(stats.Estimate(10.0, -40.0, 60.0), 100.0) == "no drop beyond the margin"
    assert verdicts.margin_judgement(stats.Estimate(-310.0, -335.0, -285.0), 100.0) == "a drop beyond the margin"
    assert verdicts.margin_judgement(stats.Estimate(10.0, -244.0, 264.0), 100.0) == "inconclusive"
    assert verdicts.margin_judgement(stats.Estimate(10.0, np.nan, np.nan), 100.0) == "inconclusive"
