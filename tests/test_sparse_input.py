"""The sparse chars input layer (issue 28): the dense layer's parameters, initialisation, function and gradients on
real Room observations (float rounding only), its Adam steps and optimizer state, its place in a run's identity, and
resume."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from stable_baselines3 import PPO
from torch import nn

from growlib.chars import BLANK_CHAR, BlankCollapsingAdam, CharsEncoder
from growlib.envs import collect_observations
from growlib.nets import Arch, GrowableMLP, NetSpec, build_ppo, extractor_mlp, parameter_count
from growlib.params import PPOParams
from growlib.perf import adam_kwargs, minibatch_flops, rollout_flops_per_step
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
    sparse = CharsEncoder(out=width, sparse=True)
    sparse.proj.collapse()  # as its optimizer does (BlankCollapsingAdam)
    return dense, sparse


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


def _dense_gradient(enc: CharsEncoder) -> torch.Tensor:
    """The sparse encoder's weight gradient as the dense layer's (out, C * P): live columns as they are, every
    collapsed column the shared one's (stored sqrt(n) times one column's)."""
    layer = enc.proj
    g = layer.weight.grad.clone()
    g[:, -1] /= layer.grad_scale
    return layer.dense_state(g)


def _assert_gradients_equal(dense: CharsEncoder, grad_d: dict[str, torch.Tensor], sparse: CharsEncoder,
                            grad_s: dict[str, torch.Tensor]) -> None:
    assert set(grad_s) == set(grad_d)
    for name in grad_d:
        got = _dense_gradient(sparse) if name == "proj.weight" else grad_s[name]
        torch.testing.assert_close(got, grad_d[name], **GRAD_TOL, msg=name)


@pytest.mark.parametrize("batch", [1, 5, 64])
def test_forward_and_every_gradient_equal_dense(room_obs, batch):
    dense, sparse = _pair()
    obs = room_obs[:batch]
    g = torch.randn(batch, 64, generator=torch.Generator().manual_seed(batch))
    y_d, grad_d = _grads(dense, obs, g)
    y_s, grad_s = _grads(sparse, obs, g)
    torch.testing.assert_close(y_s, y_d, **FWD_TOL)
    _assert_gradients_equal(dense, grad_d, sparse, grad_s)
    assert grad_d["proj.weight"].abs().max() > 0.1  # a gradient to compare
    assert sparse.proj.n_collapsed == 1659 - 100  # only the room's cells have columns of their own


def test_a_batch_mixing_10x10_and_15x15_is_exact(room_obs, room15_obs):
    """The curriculum's switch: positions that never varied in 10x10 vary in part of the batch."""
    dense, sparse = _pair()
    sparse(room_obs[:5])  # recorded for autograd: the room's cells get columns of their own
    assert sparse.proj.n_collapsed == 1559
    with torch.no_grad():  # inference on 15x15 positions still collapsed: exact, and the layout is unchanged
        torch.testing.assert_close(sparse(room15_obs[:10]), dense(room15_obs[:10]), **FWD_TOL)
        assert sparse.proj.n_collapsed == 1559
    obs = torch.cat([room_obs[:20], room15_obs[:12]])
    g = torch.randn(len(obs), 64, generator=torch.Generator().manual_seed(7))
    y_d, grad_d = _grads(dense, obs, g)
    y_s, grad_s = _grads(sparse, obs, g)
    torch.testing.assert_close(y_s, y_d, **FWD_TOL)
    _assert_gradients_equal(dense, grad_d, sparse, grad_s)
    assert sparse.proj.n_collapsed == 1659 - 225


def _net(enc: CharsEncoder) -> nn.Module:
    torch.manual_seed(1)
    return nn.Sequential(enc, GrowableMLP(enc.out_features, (64,)), nn.Linear(64, 1))


def _optimizer(net: nn.Module, sparse: bool, lr: float = 1e-3) -> torch.optim.Optimizer:
    return (BlankCollapsingAdam if sparse else torch.optim.Adam)(net.parameters(), lr=lr, **adam_kwargs())


def _train_20_steps(enc: CharsEncoder, obs: torch.Tensor, obs15: torch.Tensor
                    ) -> tuple[nn.Module, torch.optim.Optimizer, list[float]]:
    """20 steps of fused Adam (SB3's eps; the sparse layer's optimizer for the sparse encoder) with global-norm
    clipping at 0.5, as PPO takes them, on an encoder + extractor + value head regressing fixed targets. Step 10's
    batch is half 15x15 (new positions, the previous step's graph still alive, as in PPO's loop), and after step 15's
    backward a forward with one more new position comes before its step. Returns the network, its optimizer and the
    losses."""
    net = _net(enc)
    opt = _optimizer(net, enc.sparse)
    target = torch.randn(len(obs), 1, generator=torch.Generator().manual_seed(2))
    losses = []
    for step in range(20):
        batch = slice(16 * step, 16 * step + 16)
        x = torch.cat([obs[batch][:8], obs15[:8]]) if step == 10 else obs[batch]
        loss = ((net(x) - target[batch]) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        nn.utils.clip_grad_norm_(net.parameters(), 0.5)
        if step == 15:  # recorded, never backpropagated: its new position joins with the pending gradient
            odd = obs15[8:10].clone()
            odd[:, 0, 0] = ord("#")  # a corner of the screen no room reaches
            net(odd)
        opt.step()
        losses.append(loss.item())
    return net, opt, losses


def test_20_adam_steps_with_clipping_equal_dense(room_obs, room15_obs):
    dense, sparse = _pair()
    net_d, opt_d, loss_d = _train_20_steps(dense, room_obs, room15_obs)
    net_s, opt_s, loss_s = _train_20_steps(sparse, room_obs, room15_obs)
    np.testing.assert_allclose(loss_s, loss_d, rtol=1e-5)
    p_d, p_s = net_d.state_dict(), net_s.state_dict()
    start = _pair()[0].state_dict()["proj.weight"]
    assert (p_d["0.proj.weight"] - start).abs().max() > 1e-2  # the layer moved: 20 steps of ~1e-3
    for name in p_d:
        torch.testing.assert_close(p_s[name], p_d[name], **STEPS_TOL, msg=name)
    assert sparse.proj.n_collapsed == 1659 - 226  # step 10 made the 15x15 cells live, step 15 the corner
    # the optimizer's state dict is the dense layer's, moments equal within rounding
    s_d, s_s = opt_d.state_dict(), opt_s.state_dict()
    assert s_d["param_groups"] == s_s["param_groups"]
    for i, state in s_d["state"].items():
        for key in ("exp_avg", "exp_avg_sq"):
            scale = state[key].abs().max()
            torch.testing.assert_close(s_s["state"][i][key] / scale, state[key] / scale, rtol=0, atol=1e-5)


def test_loading_collapses_the_columns_whose_moments_agree_and_keeps_everything(room_obs, room15_obs):
    """What a stage's start does (PPO.load: the policy's state dict, then the optimizer's)."""
    net, opt, _ = _train_20_steps(_pair()[1], room_obs, room15_obs)
    trained = net[0].proj
    torch.manual_seed(9)
    fresh = CharsEncoder(out=64, sparse=True)
    net2 = _net(fresh)
    opt2 = _optimizer(net2, True)
    net2.load_state_dict(net.state_dict())
    opt2.load_state_dict(opt.state_dict())
    # live again: every cell of the rooms; collapsed again: columns whose moments equal the shared ones bit for bit
    # (the corner made live at step 15 may be one: blank in every batch since, it was stepped like the shared column)
    cells = set((room15_obs != BLANK_CHAR).flatten(1).any(0).nonzero().squeeze(1).tolist())
    live = fresh.proj.live.tolist()
    assert live == sorted(live) and cells <= set(live) <= set(trained.live.tolist())
    with torch.no_grad():
        torch.testing.assert_close(net2(room_obs[:32]), net(room_obs[:32]), rtol=0, atol=1e-7)
    for (k, a), b in zip(opt.state_dict()["state"].items(), opt2.state_dict()["state"].values(), strict=True):
        for key in a:
            assert torch.equal(a[key], b[key]), (k, key)  # the dense state round-trips bit for bit
    # a policy state dict loaded over a trained layer keeps its layout and takes the new function
    other = CharsEncoder(out=64)
    before = fresh.proj.weight.shape
    fresh.load_state_dict(other.state_dict())
    assert fresh.proj.weight.shape == before
    with torch.no_grad():
        torch.testing.assert_close(fresh(room_obs[:8]), other(room_obs[:8]), **FWD_TOL)


def test_the_sparse_layer_refuses_weight_decay_and_counts_as_dense(room_obs):
    dense, sparse = _pair(width=32)
    with pytest.raises(ValueError, match="weight decay"):
        BlankCollapsingAdam(sparse.parameters(), lr=1e-3, weight_decay=0.1)
    assert parameter_count(sparse) == parameter_count(dense) == sum(p.numel() for p in dense.parameters())
    torch.manual_seed(0)
    uncollapsed = CharsEncoder(out=32, sparse=True)  # trained by an optimizer that does not know it: dense, exact
    opt = torch.optim.Adam(uncollapsed.parameters(), lr=1e-3)
    (uncollapsed(room_obs[:8]) ** 2).sum().backward()
    opt.step()
    assert not uncollapsed.proj.compact and uncollapsed.proj.weight.shape == (32, 3318)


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
    # the sparse agent's optimizer is the layer's, the room's 100 cells stay live through save and load, and counting
    # FLOPs on random chars (every position non-blank) changes no layout
    assert isinstance(models["sparse"].policy.optimizer, BlankCollapsingAdam)
    assert isinstance(loaded["sparse"].policy.optimizer, BlankCollapsingAdam)
    layers = [m.policy.features_extractor.pre.proj for m in (models["sparse"], loaded["sparse"])]
    assert [layer.n_collapsed for layer in layers] == [1559, 1559]
    minibatch_flops(loaded["sparse"])
    rollout_flops_per_step(loaded["sparse"])
    assert layers[1].n_collapsed == 1559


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
    from growlib.experiments import EXPERIMENTS, get_profile
    from growlib.plans import run_spec
    from growlib.replications import runs

    assert {r.spec.chars_input for r in runs(get_profile("full"), exp="room")} == {"sparse"}
    assert {r.spec.chars_input for r in runs(get_profile("ci"), exp="room")} == {"sparse"}
    assert {r.spec.chars_input for r in runs(get_profile("full"), exp="ant")} == {"dense"}
    exp = EXPERIMENTS["deeper-room-random"]
    assert {run_spec(a, {}, 0, get_profile("small")).chars_input for a in exp.approaches} == {"dense"}  # for now


# A tiny sparse Room run resumed after SIGKILL equals an uninterrupted one bit for bit: tests/test_train.py's
# test_resume_after_sigkill_equals_uninterrupted[tiny_sparse_spec].


def test_a_pickled_sparse_layer_and_its_optimizer_train_on_exactly_as_the_original(room_obs, room15_obs):
    """What a mid-stage snapshot keeps (growlib.snapshots pickles the policy with its optimizer): the collapsed
    layout and Adam state as they are, and the optimizer still linked to the layer, so that a position that becomes
    live after loading gets its Adam state (materialize)."""
    import io

    net, opt, _ = _train_20_steps(_pair()[1], room_obs, room15_obs)
    buf = io.BytesIO()
    torch.save({"net": net, "opt": opt}, buf)
    buf.seek(0)
    copy = torch.load(buf, weights_only=False)
    net2, opt2 = copy["net"], copy["opt"]
    assert net2[0].proj._optimizer() is opt2 and net2[0].proj.live.tolist() == net[0].proj.live.tolist()
    new = room15_obs[10:26].clone()
    new[:, 20, 78] = ord("#")  # a position that was never live: materialized after loading
    target = torch.randn(16, 1, generator=torch.Generator().manual_seed(3))
    for n, o in ((net, opt), (net2, opt2)):
        for _ in range(3):
            o.zero_grad()
            ((n(new) - target) ** 2).mean().backward()
            nn.utils.clip_grad_norm_(n.parameters(), 0.5)
            o.step()
    assert net2[0].proj.n_collapsed == net[0].proj.n_collapsed < 1659 - 226
    for (name, a), b in zip(net.state_dict().items(), net2.state_dict().values(), strict=True):
        assert torch.equal(a, b), name
