"""The sparse chars input layer (issue 28): the dense layer's parameters, initialisation, function and gradients on
real Room observations (float rounding only), its inference cache, its place in a run's identity, and resume."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from stable_baselines3 import PPO
from torch import nn

from growlib.envs import collect_observations
from growlib.nets import BLANK_CHAR, Arch, CharsEncoder, GrowableMLP, NetSpec, build_ppo, extractor_mlp
from growlib.params import PPOParams
from growlib.perf import adam_kwargs
from growlib.specs import EvalSpec, RunSpec

ROOM, ROOM15 = "Room-Random-10x10", "Room-Random-15x15"
FWD_TOL = {"rtol": 1e-5, "atol": 1e-6}
"""Forward: the encoder's outputs are ~1e-2; the two layers sum the same products in another order."""
GRAD_TOL = {"rtol": 1e-5, "atol": 1e-5}
"""Gradients (up to ~40 on the embedding, whose gradient sums over 1,659 positions x 64 samples): relative 1e-5."""
STEPS_TOL = {"rtol": 1e-4, "atol": 2e-6}
"""Parameters after 20 Adam steps with clipping (updates ~1e-3 each): rounding differences stay below 2e-6."""


@pytest.fixture(scope="module")
def room_obs() -> torch.Tensor:
    """(320, 21, 79) float Room Random 10x10 observations of random play (every episode has the room's 100 cells)."""
    return torch.as_tensor(collect_observations(ROOM, 320, "train", seed=0)).float()


@pytest.fixture(scope="module")
def room15_obs() -> torch.Tensor:
    """(32, 21, 79) float Room Random 15x15 observations (225 cells)."""
    return torch.as_tensor(collect_observations(ROOM15, 32, "train", seed=1)).float()


def _pair(width: int = 64, seed: int = 0) -> tuple[CharsEncoder, CharsEncoder]:
    """A dense and a sparse encoder built from the same seed (so equal, as two runs of one seed are)."""
    torch.manual_seed(seed)
    dense = CharsEncoder(out=width)
    torch.manual_seed(seed)
    return dense, CharsEncoder(out=width, sparse=True)


def _grads(enc: nn.Module, obs: torch.Tensor, g: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    enc.zero_grad(set_to_none=True)
    y = enc(obs)
    (y * g).sum().backward()
    return y.detach(), {n: p.grad.clone() for n, p in enc.named_parameters()}


def test_observations_vary_only_on_the_room(room_obs, room15_obs):
    """What the layer exploits, checked on the data (the layer itself never assumes it)."""
    assert int((room_obs != BLANK_CHAR).flatten(1).any(0).sum()) == 100
    assert int((room15_obs != BLANK_CHAR).flatten(1).any(0).sum()) == 225


def test_same_parameters_and_initialisation_as_dense():
    dense, sparse = _pair(width=32)
    a, b = dense.state_dict(), sparse.state_dict()
    assert list(a) == list(b) == ["embed_bias", "embed.weight", "proj.weight", "proj.bias"]
    for name in a:
        assert a[name].shape == b[name].shape and a[name].dtype == b[name].dtype and torch.equal(a[name], b[name])


@pytest.mark.parametrize("batch", [1, 5, 64])
def test_forward_and_every_gradient_equal_dense(room_obs, batch):
    dense, sparse = _pair()
    obs = room_obs[:batch]
    g = torch.randn(batch, 64, generator=torch.Generator().manual_seed(batch))
    y_d, grad_d = _grads(dense, obs, g)
    y_s, grad_s = _grads(sparse, obs, g)
    torch.testing.assert_close(y_s, y_d, **FWD_TOL)
    assert set(grad_s) == set(grad_d)
    for name in grad_d:
        torch.testing.assert_close(grad_s[name], grad_d[name], **GRAD_TOL, msg=name)
    assert grad_d["proj.weight"].abs().max() > 0.1  # a gradient to compare


def test_a_batch_mixing_10x10_and_15x15_is_exact(room_obs, room15_obs):
    """The curriculum's switch: positions that never varied in 10x10 vary in part of the batch."""
    dense, sparse = _pair()
    obs = torch.cat([room_obs[:20], room15_obs[:12]])
    g = torch.randn(len(obs), 64, generator=torch.Generator().manual_seed(7))
    y_d, grad_d = _grads(dense, obs, g)
    y_s, grad_s = _grads(sparse, obs, g)
    torch.testing.assert_close(y_s, y_d, **FWD_TOL)
    for name in grad_d:
        torch.testing.assert_close(grad_s[name], grad_d[name], **GRAD_TOL, msg=name)
    with torch.no_grad():  # and the inference path, after 10x10-only batches filled the cache
        sparse(room_obs[:5])
        torch.testing.assert_close(sparse(obs[15:25]), dense(obs[15:25]), **FWD_TOL)


def _train_20_steps(enc: CharsEncoder, obs: torch.Tensor) -> tuple[list[torch.Tensor], list[float]]:
    """20 steps of fused Adam (SB3's eps) with global-norm clipping at 0.5, as PPO takes them, on an encoder +
    extractor + value head regressing fixed targets; returns the parameters and the losses."""
    torch.manual_seed(1)
    net = nn.Sequential(enc, GrowableMLP(enc.out_features, (64,)), nn.Linear(64, 1))
    opt = torch.optim.Adam(net.parameters(), lr=1e-3, **adam_kwargs())
    target = torch.randn(len(obs), 1, generator=torch.Generator().manual_seed(2))
    losses = []
    for step in range(20):
        batch = slice(16 * step, 16 * step + 16)
        loss = ((net(obs[batch]) - target[batch]) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        nn.utils.clip_grad_norm_(net.parameters(), 0.5)
        opt.step()
        losses.append(loss.item())
    return [p.detach().clone() for p in net.parameters()], losses


def test_20_adam_steps_with_clipping_equal_dense(room_obs):
    dense, sparse = _pair()
    p_d, loss_d = _train_20_steps(dense, room_obs)
    p_s, loss_s = _train_20_steps(sparse, room_obs)
    np.testing.assert_allclose(loss_s, loss_d, rtol=1e-5)
    start = _pair()[0].state_dict()["proj.weight"]
    assert (p_d[2] - start).abs().max() > 1e-2  # the layer moved: 20 steps of ~1e-3
    for a, b in zip(p_d, p_s, strict=True):
        torch.testing.assert_close(b, a, **STEPS_TOL)


def test_inference_cache_is_exact_and_dropped_when_the_weights_change(room_obs):
    dense, sparse = _pair()
    obs = room_obs[:5]
    opt = torch.optim.Adam(sparse.parameters(), lr=1e-2, **adam_kwargs())  # fused: bumps no version counter
    with torch.no_grad():
        first = sparse(obs)
        memo = sparse._cache
        again = sparse(obs)
        assert sparse._cache is memo and torch.equal(again, first)  # served from the cache
        sparse.clear_cache()
        assert torch.equal(sparse(obs), first)  # the cache is a memo: bit for bit the uncached value
        torch.testing.assert_close(first, dense(obs), **FWD_TOL)
    (sparse(room_obs[5:40]) ** 2).sum().backward()
    with torch.no_grad():
        sparse(obs)  # the cache holds the weights before the step
    opt.step()
    with torch.no_grad():
        stepped = sparse(obs)
        sparse.clear_cache()
        assert torch.equal(stepped, sparse(obs)) and not torch.equal(stepped, first)
        dense.load_state_dict(sparse.state_dict())
        torch.testing.assert_close(stepped, dense(obs), **FWD_TOL)
        other = CharsEncoder(out=64)
        sparse.load_state_dict(other.state_dict())  # with a cache in place
        torch.testing.assert_close(sparse(obs), other(obs), **FWD_TOL)
        sparse.proj.weight.mul_(2)  # an in-place write
        doubled = sparse(obs)
        sparse.clear_cache()
        assert torch.equal(doubled, sparse(obs))
        sparse.proj.weight = nn.Parameter(other.proj.weight.clone())  # a replaced parameter
        torch.testing.assert_close(sparse(obs), other(obs), **FWD_TOL)


def _tiny_params() -> PPOParams:
    return PPOParams.for_env(ROOM, n_steps=32, n_envs=2, batch_size=32, n_epochs=2)


def test_ppo_agents_have_one_state_dict_format_and_save_load_keeps_the_layer(tmp_path):
    models = {c: build_ppo(ROOM, Arch.static(2, 32), _tiny_params(), seed=3, width=32, chars_input=c)
              for c in ("dense", "sparse")}
    start = {c: m.policy.state_dict() for c, m in models.items()}
    assert list(start["dense"]) == list(start["sparse"])
    for name, t in start["dense"].items():
        assert torch.equal(t, start["sparse"][name]), name  # the same initial network
    for c, m in models.items():
        m.learn(64)
        m.save(tmp_path / c)
    assert "chars_input" not in models["dense"].policy_kwargs["features_extractor_kwargs"]  # checkpoints as before
    loaded = {c: PPO.load(tmp_path / f"{c}.zip", device="cpu") for c in models}
    assert loaded["sparse"].policy.features_extractor.pre.sparse
    assert not loaded["dense"].policy.features_extractor.pre.sparse
    opt = {c: m.policy.optimizer.state_dict() for c, m in loaded.items()}
    for i, state in opt["dense"]["state"].items():
        assert {k: v.shape for k, v in state.items()} == {k: v.shape for k, v in opt["sparse"]["state"][i].items()}
    # (no closeness check of PPO's parameters here: Adam turns rounding-level differences of near-zero gradients
    # into steps of the learning rate, as the dense layer on 2 threads does against 1; test_20_adam_steps_... pins it)
    assert [w.shape for w in (layer.weight for layer in extractor_mlp(loaded["sparse"]).layers)] == [(32, 32)] * 2


def test_the_input_layer_is_in_a_minihack_run_key_only_when_sparse_and_never_on_ant():
    spec = RunSpec.grown(ROOM, Arch.static(1, 32), "deeper", 2, 256, _tiny_params(), evaluation=EvalSpec(128, 2, 3))
    assert "chars_input" not in spec.to_json()  # dense: the key of before the field
    sparse = dataclasses.replace(spec, chars_input="sparse")
    assert sparse.key != spec.key and '"chars_input":"sparse"' in sparse.to_json()
    with pytest.raises(ValueError, match="chars_input"):
        dataclasses.replace(spec, chars_input="convolution")
    ant = RunSpec.grown("Ant", Arch.static(1, 16), "deeper", 2, 256, PPOParams.for_env("Ant", n_steps=64, n_envs=2))
    with pytest.raises(ValueError, match="MiniHack"):
        dataclasses.replace(ant, chars_input="sparse")
    with pytest.raises(ValueError, match="MiniHack"):
        NetSpec.for_env("Ant", Arch.static(1, 16), chars_input="sparse")


def test_the_room_replication_is_sparse_and_the_ant_replication_and_hpo_dense():
    from growlib.experiments import EXPERIMENTS, get_profile, run_spec
    from growlib.replicate import runs

    assert {r.spec.chars_input for r in runs("full", exp="room")} == {"sparse"}
    assert {r.spec.chars_input for r in runs("ci", exp="room")} == {"sparse"}
    assert {r.spec.chars_input for r in runs("full", exp="ant")} == {"dense"}
    exp = EXPERIMENTS["deeper-room-random"]
    assert {run_spec(a, {}, 0, get_profile("small")).chars_input for a in exp.approaches} == {"dense"}  # for now


# A tiny sparse Room run resumed after SIGKILL equals an uninterrupted one bit for bit: tests/test_train.py's
# test_resume_after_sigkill_equals_uninterrupted[tiny_sparse_spec].
