"""Net2DeeperNet / Net2WiderNet: known answers (exact function preservation), purity, errors, and
growing live PPO agents (outputs, timestep counter, Adam state, save/load)."""

from __future__ import annotations

import hashlib
import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from stable_baselines3 import PPO
from torch import nn

from growlib.envs import collect_observations, make_vec_env
from growlib.morph import (
    action_kl,
    grow_agent,
    morphism_deviations,
    net2deeper,
    net2wider,
    output_deviation,
    policy_outputs,
    widen_maps,
)
from growlib.nets import Arch, GrowableMLP, build_ppo, extractor_mlp
from growlib.params import PPOParams

ROOM = "Room-Random-10x10"
SMALL = {"n_envs": 2, "n_steps": 64, "batch_size": 64, "n_epochs": 2}  # 128 steps per update
ROLLOUT = 128
F32 = {"rtol": 1e-5, "atol": 1e-6}  # float32: widening re-associates sums of replicated units
HYP = settings(max_examples=30, deadline=None)


def _mlp(in_features: int, depth: int, width: int, seed: int) -> GrowableMLP:
    torch.manual_seed(seed)
    return GrowableMLP(in_features, Arch.static(depth, width).sizes)


def _inputs(in_features: int, seed: int, n: int = 64) -> torch.Tensor:
    return torch.randn(n, in_features, generator=torch.Generator().manual_seed(seed + 1))


def _state(module: nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in module.state_dict().items()}


# --- pure morphisms --------------------------------------------------------------------------

sizes = {
    "in_features": st.integers(1, 32),
    "width": st.integers(1, 48),
    "seed": st.integers(0, 2**16),
}


@HYP
@given(depth=st.integers(1, 4), **sizes)
def test_net2deeper_is_bit_identical(depth, in_features, width, seed):
    mlp = _mlp(in_features, depth, width, seed)
    x = _inputs(in_features, seed)
    grown = net2deeper(mlp)
    assert grown.arch == mlp.arch.deeper()
    with torch.no_grad():
        assert (grown(x) - mlp(x)).abs().max().item() == 0.0


@HYP
@given(depth=st.integers(2, 4), factor=st.integers(2, 3), **sizes)
def test_net2wider_without_noise_is_exact(depth, factor, in_features, width, seed):
    mlp = _mlp(in_features, depth, width, seed)
    x = _inputs(in_features, seed)
    grown, maps = net2wider(mlp, factor, noise=0.0, generator=torch.Generator().manual_seed(seed))
    assert grown.arch == mlp.arch.wider(factor) and grown.in_features == in_features
    assert len(maps) == depth - 1
    with torch.no_grad():
        torch.testing.assert_close(grown(x), mlp(x), **F32)


@HYP
@given(
    depth=st.integers(2, 4),
    factor=st.integers(2, 3),
    noise=st.sampled_from([0.01, 0.1]),
    width=st.integers(16, 48),
    seed=st.integers(0, 2**16),
)
def test_net2wider_noise_moves_output_a_little(depth, factor, noise, width, seed):
    mlp = _mlp(8, depth, width, seed)
    x = _inputs(8, seed)
    grown, _ = net2wider(mlp, factor, noise=noise, generator=torch.Generator().manual_seed(seed))
    dev = output_deviation(mlp, grown, x)
    assert dev["max_abs"] > 0 and math.isfinite(dev["max_abs"])
    assert dev["rel_mean"] < 50 * noise  # small against the output scale, grows with the noise


@HYP
@given(depth=st.integers(2, 3), factor=st.integers(2, 3), width=st.integers(1, 32), seed=st.integers(0, 2**16))
def test_widen_maps(depth, factor, width, seed):
    maps = widen_maps(Arch.static(depth, width), factor, torch.Generator().manual_seed(seed))
    for m in maps:
        assert m.index.shape == (factor * width,)
        assert torch.equal(m.index[:width], torch.arange(width))
        assert m.counts.sum().item() == factor * width and (m.counts >= 1).all()
        torch.testing.assert_close(m.scale, 1 / m.counts[m.index])


def test_same_generator_seed_same_widening():
    mlp = _mlp(8, 3, 16, 0)
    a, _ = net2wider(mlp, 2, 0.1, torch.Generator().manual_seed(5))
    b, _ = net2wider(mlp, 2, 0.1, torch.Generator().manual_seed(5))
    c, _ = net2wider(mlp, 2, 0.1, torch.Generator().manual_seed(6))
    sa, sb, sc = _state(a), _state(b), _state(c)
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert not all(torch.equal(sa[k], sc[k]) for k in sa)


def test_morphisms_are_pure():
    mlp = _mlp(8, 2, 16, 0)
    before = _state(mlp)
    deeper = net2deeper(mlp)
    wider, _ = net2wider(mlp, 2, 0.1)
    after = _state(mlp)
    assert all(torch.equal(before[k], after[k]) for k in before)
    with torch.no_grad():  # the grown modules share no storage with their input
        for grown in (deeper, wider):
            for p in grown.parameters():
                p.add_(1.0)
    assert all(torch.equal(before[k], v) for k, v in _state(mlp).items())
    assert mlp.arch == Arch((16, 16))


def test_wider_keeps_the_activation():
    mlp = _mlp(8, 3, 16, 0)
    mlp.activation = nn.Tanh()
    grown, _ = net2wider(mlp, 2, noise=0.0)
    assert isinstance(grown.activation, nn.Tanh)
    x = _inputs(8, 0)
    with torch.no_grad():
        torch.testing.assert_close(grown(x), mlp(x), **F32)


def test_morphism_errors():
    with pytest.raises(ValueError, match="depth >= 2"):
        net2wider(_mlp(8, 1, 16, 0))
    tanh = _mlp(8, 2, 16, 0)
    tanh.activation = nn.Tanh()
    with pytest.raises(ValueError, match="idempotent"):
        net2deeper(tanh)
    seq = nn.Sequential(nn.Linear(8, 16), nn.ReLU())
    with pytest.raises(TypeError, match="GrowableMLP"):
        net2deeper(seq)  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="GrowableMLP"):
        net2wider(seq)  # type: ignore[arg-type]
    for factor in (1, 0, 2.5):
        with pytest.raises(ValueError, match="factor"):
            net2wider(_mlp(8, 2, 16, 0), factor)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="noise"):
        net2wider(_mlp(8, 2, 16, 0), 2, noise=-0.1)


def test_net2wider_float64_is_exact_to_float64():
    """The replica counts take the weights' dtype: a float64 network widened without noise keeps
    its outputs to float64 precision (float32 counts left ~3e-8 relative)."""
    mlp = _mlp(8, 4, 16, 0).double()
    x = _inputs(8, 0).double()
    grown, maps = net2wider(mlp, 3, noise=0.0, generator=torch.Generator().manual_seed(0))
    assert all(m.counts.dtype == torch.float64 and m.scale.dtype == torch.float64 for m in maps)
    assert all(p.dtype == torch.float64 for p in grown.parameters())
    with torch.no_grad():
        torch.testing.assert_close(grown(x), mlp(x), rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("noise", [0.0, 0.1])
def test_net2wider_stays_on_the_weights_device(noise):
    """Meta tensors stand in for a GPU here (no GPU on the test machine): mixing in any CPU tensor
    raises, as it would on CUDA. The unit draws stay on the generator's (CPU) device."""
    mlp = _mlp(8, 3, 16, 0).to("meta")
    grown, maps = net2wider(mlp, 2, noise, torch.Generator().manual_seed(0))
    assert all(p.device.type == "meta" for p in grown.parameters())
    assert all(m.index.device.type == "meta" and m.counts.device.type == "meta" for m in maps)


@pytest.mark.parametrize(
    "noise, factor, digest",
    [(0.0, 2, "f64a56d50337e6a7"), (0.1, 2, "889e38aabe36a5f4"), (0.01, 3, "3c600f0b39ce8f25")],
)
def test_float32_widening_is_unchanged(noise, factor, digest):
    """Bit for bit what net2wider gave float32 networks before the counts followed the weights'
    dtype: sha256[:16] of the grown state, the unit maps and their scales."""
    torch.manual_seed(0)
    mlp = GrowableMLP(8, Arch((16, 12, 10)).sizes)
    grown, maps = net2wider(mlp, factor, noise, torch.Generator().manual_seed(1))
    h = hashlib.sha256()
    for k, v in grown.state_dict().items():
        h.update(k.encode())
        h.update(v.numpy().tobytes())
    for m in maps:
        h.update(m.index.numpy().tobytes())
        h.update(m.scale.numpy().tobytes())
    assert h.hexdigest()[:16] == digest


BAD_FACTORS = [1, 0, -2, 2.5, 2.0, True, "2", None]
BAD_NOISES = [float("nan"), float("inf"), -float("inf"), -0.1, True, "0.1", None]


def _one_line(err: pytest.ExceptionInfo, *parts: str) -> None:
    msg = str(err.value)
    assert "\n" not in msg and all(p in msg for p in parts), msg


@pytest.mark.parametrize("factor", BAD_FACTORS)
def test_bad_factor_is_rejected(factor):
    for call in (
        lambda: net2wider(_mlp(8, 2, 16, 0), factor),
        lambda: widen_maps(Arch((16, 16)), factor, torch.Generator()),
        lambda: morphism_deviations(torch.ones(2, 4), widths=(4,), depths=(2,), factor=factor),
    ):
        with pytest.raises(ValueError) as err:
            call()
        _one_line(err, "factor", repr(factor), ">= 2")


@pytest.mark.parametrize("noise", BAD_NOISES)
def test_bad_noise_is_rejected(noise):
    """NaN in particular: it compares False with 0 and used to act as noise=0."""
    for call in (
        lambda: net2wider(_mlp(8, 2, 16, 0), 2, noise),
        lambda: morphism_deviations(torch.ones(2, 4), widths=(4,), depths=(2,), noises=(0.0, noise)),
    ):
        with pytest.raises(ValueError) as err:
            call()
        _one_line(err, "noise", repr(noise), "finite", ">= 0")


def test_morphism_deviations_rejects_bad_sizes():
    x = torch.ones(2, 4)
    with pytest.raises(ValueError) as err:
        morphism_deviations(x, widths=(4, 0))
    _one_line(err, "widths", "[0]", ">= 1")
    with pytest.raises(ValueError) as err:
        morphism_deviations(x, depths=(2.5,))  # type: ignore[arg-type]
    _one_line(err, "depths", "2.5", ">= 1")
    with pytest.raises(ValueError) as err:
        morphism_deviations(torch.ones(4))
    _one_line(err, "x", "(4,)", "2-D")


def test_good_arguments_of_other_types_are_accepted():
    mlp = _mlp(8, 2, 16, 0)
    a, _ = net2wider(mlp, np.int64(2), np.float32(0.0), torch.Generator().manual_seed(0))
    b, _ = net2wider(mlp, 2, 0, torch.Generator().manual_seed(0))
    sa, sb = _state(a), _state(b)
    assert all(torch.equal(sa[k], sb[k]) for k in sa)


def test_morphism_deviations_table():
    x = torch.relu(_inputs(16, 0, n=32))
    rows = morphism_deviations(x, widths=(8,), depths=(1, 2), noises=(0.0, 0.1))
    assert [(r["op"], r["depth"], r["noise"]) for r in rows] == [
        ("deeper", 1, 0.0),
        ("deeper", 2, 0.0),
        ("wider", 2, 0.0),
        ("wider", 2, 0.1),
    ]
    assert rows[0]["max_abs"] == rows[1]["max_abs"] == 0.0
    assert rows[2]["max_abs"] < 1e-5 < rows[3]["max_abs"]


# --- live agents ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """Briefly trained agents, saved once (with their Adam state); each test loads a fresh copy."""
    out = {}
    for name, arch in ((ROOM, Arch.static(1, 64)), (ROOM, Arch.static(2, 64)), ("Ant", Arch.static(2, 64))):
        model = build_ppo(name, arch, PPOParams.for_env(name, **SMALL), seed=0)
        model.learn(2 * ROLLOUT)
        path = tmp_path_factory.mktemp("agents") / f"{name}-{arch.depth}.zip"
        model.save(path)
        out[(name, arch.depth)] = path
    return out


def _load(trained, name: str, depth: int) -> PPO:
    return PPO.load(trained[(name, depth)], env=make_vec_env(name, SMALL["n_envs"], "train", 0), device="cpu")


@pytest.fixture(scope="module")
def observations():
    return {name: collect_observations(name, 64) for name in (ROOM, "Ant")}


def _flat(dist: torch.distributions.Distribution) -> torch.Tensor:
    if isinstance(dist, torch.distributions.Categorical):
        return dist.probs
    return torch.cat([dist.mean, dist.stddev], dim=-1)


def _opt_state(model: PPO) -> dict[int, dict[str, torch.Tensor]]:
    return {id(p): {k: v.clone() for k, v in s.items()} for p, s in model.policy.optimizer.state.items()}


@pytest.mark.parametrize("name, depth", [(ROOM, 1), ("Ant", 2)])
def test_grow_deeper_live_agent(trained, observations, name, depth):
    model = _load(trained, name, depth)
    obs = observations[name]
    dist0, v0 = policy_outputs(model, obs)
    steps = model.num_timesteps
    old_opt = model.policy.optimizer
    mlp = extractor_mlp(model)
    old_mlp_state = {n: {k: v.clone() for k, v in old_opt.state[p].items()} for n, p in mlp.named_parameters()}
    others = {id(p): p for n, p in model.policy.named_parameters() if ".mlp." not in n}
    report = grow_agent(model, "deeper")
    assert report.before.depth == depth and report.after == report.before.deeper()
    assert extractor_mlp(model).arch.depth == depth + 1
    assert report.params_after == report.params_before + 64 * 64 + 64
    dist1, v1 = policy_outputs(model, obs)
    assert torch.equal(_flat(dist0), _flat(dist1)) and torch.equal(v0, v1)  # exactly, on real observations
    assert action_kl(dist0, dist1).max().item() == 0.0
    assert model.num_timesteps == steps

    opt = model.policy.optimizer
    ids = [id(p) for g in opt.param_groups for p in g["params"]]
    assert len(ids) == len(set(ids)) and set(ids) == {id(p) for p in model.policy.parameters()}
    for p in others.values():  # preprocessing and heads: same tensors, same Adam state tensors
        assert opt.state[p] is old_opt.state[p]
    grown = extractor_mlp(model)
    for n, p in grown.named_parameters():
        if n.startswith(f"layers.{depth}."):  # the new identity layer starts fresh
            assert p not in opt.state
        else:
            for k, v in old_mlp_state[n].items():
                assert torch.equal(opt.state[p][k], v)
    new_w = grown.layers[depth].weight.detach().clone()
    assert torch.equal(new_w, torch.eye(64))

    model.learn(ROLLOUT, reset_num_timesteps=False)
    assert model.num_timesteps == steps + ROLLOUT
    assert not torch.equal(grown.layers[depth].weight.detach(), new_w)  # the new layer is trained
    assert grown.layers[depth].weight in opt.state


@pytest.mark.parametrize("name", [ROOM, "Ant"])
def test_grow_wider_live_agent(trained, observations, name):
    model = _load(trained, name, 2)
    obs = observations[name]
    dist0, v0 = policy_outputs(model, obs)
    steps = model.num_timesteps
    mlp = extractor_mlp(model)
    old_opt = model.policy.optimizer
    old = {n: {k: v.clone() for k, v in old_opt.state[p].items()} for n, p in mlp.named_parameters()}
    report = grow_agent(model, "wider", factor=2, noise=0.0, generator=torch.Generator().manual_seed(7))
    assert report.after == Arch((128, 64))
    dist1, v1 = policy_outputs(model, obs)
    torch.testing.assert_close(_flat(dist1), _flat(dist0), **F32)
    torch.testing.assert_close(v1, v0, **F32)
    assert action_kl(dist0, dist1).abs().max().item() < 1e-6
    assert model.num_timesteps == steps

    # The documented rule for the Adam moments (module docstring of growlib.morph).
    (m,) = widen_maps(Arch((64, 64)), 2, torch.Generator().manual_seed(7))  # same draw as grow_agent's
    c = m.counts[m.index]  # (128,) replica count of each new unit's source
    opt = model.policy.optimizer
    grown = extractor_mlp(model)
    s0w, s0b = opt.state[grown.layers[0].weight], opt.state[grown.layers[0].bias]
    s1w, s1b = opt.state[grown.layers[1].weight], opt.state[grown.layers[1].bias]
    # layer 0: rows (units) split -> exp_avg / c, exp_avg_sq / c^2
    torch.testing.assert_close(s0w["exp_avg"], old["layers.0.weight"]["exp_avg"][m.index] / c[:, None])
    torch.testing.assert_close(s0w["exp_avg_sq"], old["layers.0.weight"]["exp_avg_sq"][m.index] / c[:, None] ** 2)
    torch.testing.assert_close(s0b["exp_avg"], old["layers.0.bias"]["exp_avg"][m.index] / c)
    torch.testing.assert_close(s0b["exp_avg_sq"], old["layers.0.bias"]["exp_avg_sq"][m.index] / c**2)
    # layer 1: columns (inputs) split -> moments copied; its bias is untouched
    assert torch.equal(s1w["exp_avg"], old["layers.1.weight"]["exp_avg"][:, m.index])
    assert torch.equal(s1w["exp_avg_sq"], old["layers.1.weight"]["exp_avg_sq"][:, m.index])
    assert torch.equal(s1b["exp_avg"], old["layers.1.bias"]["exp_avg"])
    for s in (s0w, s0b, s1w, s1b):
        assert torch.equal(s["step"], old["layers.0.weight"]["step"])
    ids = [id(p) for g in opt.param_groups for p in g["params"]]
    assert len(ids) == len(set(ids)) and set(ids) == {id(p) for p in model.policy.parameters()}

    before = _state(grown)
    model.learn(ROLLOUT, reset_num_timesteps=False)
    assert model.num_timesteps == steps + ROLLOUT
    after = _state(grown)
    assert all(not torch.equal(before[k], after[k]) for k in before)  # every grown tensor stepped


def test_grow_wider_with_noise_live(trained, observations):
    model = _load(trained, ROOM, 2)
    obs = observations[ROOM]
    dist0, v0 = policy_outputs(model, obs)
    grow_agent(model, "wider", noise=0.1, generator=torch.Generator().manual_seed(0))
    dist1, v1 = policy_outputs(model, obs)
    kl = action_kl(dist0, dist1)
    assert kl.max().item() > 0 and torch.isfinite(kl).all()
    assert (v1 - v0).abs().max().item() > 0


def test_grow_agent_rejects_bad_op(trained):
    model = _load(trained, ROOM, 1)
    with pytest.raises(ValueError, match="deeper, wider"):
        grow_agent(model, "shallower")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="depth >= 2"):
        grow_agent(model, "wider")
    assert extractor_mlp(model).arch.depth == 1  # a failed growth leaves the agent alone


def test_grow_agent_rejects_bad_factor_and_noise(trained):
    model = _load(trained, ROOM, 2)
    before = _state(model.policy)
    opt = model.policy.optimizer
    for kwargs, arg in (({"factor": 1}, "factor"), ({"factor": 2.5}, "factor"), ({"noise": float("nan")}, "noise")):
        for op in ("wider", "deeper"):
            with pytest.raises(ValueError, match=arg):
                grow_agent(model, op, **kwargs)
    assert model.policy.optimizer is opt and extractor_mlp(model).arch == Arch((64, 64))
    assert all(torch.equal(before[k], v) for k, v in _state(model.policy).items())


def test_save_load_keeps_grown_architecture(trained, observations, tmp_path):
    model = _load(trained, ROOM, 1)
    grow_agent(model, "deeper")
    grow_agent(model, "deeper")
    assert extractor_mlp(model).arch.depth == 3
    obs = observations[ROOM]
    dist0, v0 = policy_outputs(model, obs)
    n_state = len(model.policy.optimizer.state)
    model.save(tmp_path / "grown.zip")
    loaded = PPO.load(tmp_path / "grown.zip", env=make_vec_env(ROOM, SMALL["n_envs"], "train", 0), device="cpu")
    assert extractor_mlp(loaded).arch == Arch((64, 64, 64))
    assert loaded.num_timesteps == model.num_timesteps
    dist1, v1 = policy_outputs(loaded, obs)
    assert torch.equal(_flat(dist0), _flat(dist1)) and torch.equal(v0, v1)
    assert len(loaded.policy.optimizer.state) == n_state  # Adam state came back too
    loaded.learn(ROLLOUT, reset_num_timesteps=False)
    assert np.isfinite(policy_outputs(loaded, obs)[1].numpy()).all()
