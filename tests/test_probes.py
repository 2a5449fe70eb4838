"""growlib.probes' parts: drawing from a policy, the uniform policy, and the two statistics its table uses (the
probe of a trained run, shipped by the campaign, is tested in tests/test_replicate.py)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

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
