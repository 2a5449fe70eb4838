"""growlib.probes' parts: drawing from a policy, the uniform policy, the two statistics its table uses and the pages'
summary of it (the
probe of a trained run, shipped by the campaign, is tested in tests/test_replicate.py)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest
import torch

from growlib import probes
from growlib.evaluation import _draw, uniform_actor
from growlib.stats import mcnemar_exact_p, share_wilson_ci


def test_actions_drawn_from_a_categorical_policy_follow_its_probabilities_and_its_generator():
    probs = torch.tensor([[0.7, 0.2, 0.1, 0.0]]).repeat(40_000, 1)
    dist = torch.distributions.Categorical(probs=probs)
    a = _draw(dist, torch.Generator().manual_seed(3))
    assert a.shape == (40_000,)
    freq = np.bincount(a.numpy(), minlength=4) / len(a)
    assert np.abs(freq - [0.7, 0.2, 0.1, 0.0]).max() < 0.01, freq  # sd of a share here <= 0.0023
    assert torch.equal(a, _draw(dist, torch.Generator().manual_seed(3)))  # the generator alone decides
    assert not torch.equal(a, _draw(dist, torch.Generator().manual_seed(4)))


def test_actions_drawn_from_a_gaussian_policy_have_its_mean_and_scale():
    loc, scale = torch.tensor([[1.0, -2.0]]).repeat(40_000, 1), torch.tensor([[0.5, 2.0]]).repeat(40_000, 1)
    a = _draw(torch.distributions.Normal(loc, scale), torch.Generator().manual_seed(0))
    assert np.allclose(a.mean(0).numpy(), [1.0, -2.0], atol=0.04) and np.allclose(a.std(0).numpy(), [0.5, 2.0],
                                                                                     atol=0.04)


def test_drawing_from_another_distribution_is_one_clear_error():
    with pytest.raises(TypeError, match="categorical or Gaussian only"):
        _draw(torch.distributions.Bernoulli(torch.tensor([0.5])), torch.Generator())


def test_the_uniform_policy_is_uniform_over_the_action_space_and_reproducible():
    act = uniform_actor(gym.spaces.Discrete(8, start=1), np.random.default_rng(0))
    a = np.concatenate([act(np.zeros((100, 3))) for _ in range(400)])
    assert a.min() == 1 and a.max() == 8
    assert np.abs(np.bincount(a, minlength=9)[1:] / len(a) - 1 / 8).max() < 0.01
    again = uniform_actor(gym.spaces.Discrete(8, start=1), np.random.default_rng(0))
    assert np.array_equal(a[:100], again(np.zeros((100, 3))))
    box = gym.spaces.Box(low=-1.0, high=np.array([1.0, 3.0], dtype=np.float32), dtype=np.float32)
    b = uniform_actor(box, np.random.default_rng(0))(np.zeros((5000, 3)))
    assert b.shape == (5000, 2) and b.dtype == np.float32 and (b >= -1).all() and (b[:, 1] <= 3).all()
    assert b[:, 1].max() > 2.9 and b[:, 0].max() <= 1.0
    with pytest.raises(TypeError, match="discrete or box only"):
        uniform_actor(gym.spaces.MultiBinary(3), np.random.default_rng(0))


def test_wilson_interval_on_known_answers():
    k, n, z = 66, 100, 1.959963984540054
    p = k / n
    centre = (p + z**2 / (2 * n)) / (1 + z**2 / n)
    half = z * np.sqrt(p * (1 - p) / n + z**2 / (4 * n**2)) / (1 + z**2 / n)
    est = share_wilson_ci([True] * k + [False] * (n - k))
    assert est.point == 0.66 and est.lo == pytest.approx(centre - half, abs=1e-12) and est.hi == pytest.approx(
        centre + half, abs=1e-12)
    none = share_wilson_ci([False] * 10)
    assert none.point == 0.0 and none.lo == 0.0 and none.hi == pytest.approx(z**2 / (10 + z**2), abs=1e-12)
    with pytest.raises(ValueError, match="empty"):
        share_wilson_ci([])


def test_exact_mcnemar_test_on_known_answers():
    # 3 levels solved by x alone, none by y alone: two-sided binomial p = 2 * 0.5**3
    assert mcnemar_exact_p([1, 1, 1, 0, 1], [0, 0, 0, 0, 1]) == pytest.approx(0.25)
    # 8 against 2 discordant: 2 * P(X <= 2 | n=10, 1/2) = 2 * 56 / 1024
    x = [1] * 8 + [0] * 2 + [1] * 5
    y = [0] * 8 + [1] * 2 + [1] * 5
    assert mcnemar_exact_p(x, y) == pytest.approx(112 / 1024)
    assert mcnemar_exact_p(x, y) == mcnemar_exact_p(y, x)
    assert mcnemar_exact_p([1, 0], [1, 0]) == 1.0  # nothing discordant
    with pytest.raises(ValueError, match="paired"):
        mcnemar_exact_p([1, 0], [1])


def _probe_rows(label: str, shares: dict[str, float], p: dict[str, float], entropy: float) -> list[dict]:
    return [{"label": label, "mode": mode, "levels": 100, "solved_share": shares[mode], "solved_wilson_lo": 0.5,
             "solved_wilson_hi": 0.7, "mcnemar_p_vs_uniform": p.get(mode, np.nan),
             "policy_entropy": np.nan if mode == "uniform" else entropy, "uniform_entropy": 2.079442}
            for mode in ("deterministic", "stochastic", "uniform")]


def test_the_probes_summary_counts_each_policy_against_the_uniform_policy():
    """Three runs on the same levels: one whose argmax solves fewer (p < 0.05), one more, one fewer but at p = 0.2
    (not distinguishable); the entropy range is that of the one that solves fewer."""
    t = pd.DataFrame(
        _probe_rows("a/x/seed0", {"deterministic": 0.05, "stochastic": 0.7, "uniform": 0.6},
                    {"deterministic": 1e-12, "stochastic": 0.01}, 1.9)
        + _probe_rows("a/x/seed1", {"deterministic": 0.9, "stochastic": 0.95, "uniform": 0.6},
                      {"deterministic": 1e-6, "stochastic": 1e-9}, 1.2)
        + _probe_rows("a/y/seed0", {"deterministic": 0.5, "stochastic": 0.55, "uniform": 0.6},
                      {"deterministic": 0.2, "stochastic": 0.6}, 2.0))
    vs = probes.versus_uniform(t).set_index(["label", "mode"])["versus_uniform"]
    assert vs.to_dict() == {("a/x/seed0", "deterministic"): "fewer", ("a/x/seed0", "stochastic"): "more",
                            ("a/x/seed1", "deterministic"): "more", ("a/x/seed1", "stochastic"): "more",
                            ("a/y/seed0", "deterministic"): "not distinguishable",
                            ("a/y/seed0", "stochastic"): "not distinguishable"}
    line = probes.summary_line(t)
    assert line.startswith("Of the 3 final policies probed on 100 held-out levels each, by their argmax 1 solve "
                           "fewer levels than the uniform random policy on the same levels (it solves 60% "
                           "[Wilson 95%: 50.0, 70.0] of them), 1 more and 1 are not distinguishable from it; "
                           "sampled from, 0 fewer, 2 more and 1 not distinguishable"), line
    assert line.endswith("The 1 whose argmax solves fewer act from distributions of entropy 1.90-1.90 nats "
                         "(uniform: 2.08)."), line
    assert "entropy" not in probes.summary_line(t[t["label"] != "a/x/seed0"])
