"""Networks: the preprocessing equals the thesis's one-hot + 1x1 conv, architectures grow as
documented, PPO builds with the protocol's defaults and learns."""

from __future__ import annotations

import inspect
from dataclasses import replace

import pytest
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecNormalize
from torch import nn
from torch.nn import functional as F

from growlib.chars import N_CHARS, CharsEncoder
from growlib.envs import make_env, make_vec_env
from growlib.nets import (
    Arch,
    GrowableExtractor,
    GrowableMLP,
    NetSpec,
    PPOParams,
    build_ppo,
    extractor_mlp,
)

ROOM = "Room-Random-10x10"
SMALL = {"n_envs": 2, "n_steps": 128, "batch_size": 128, "n_epochs": 2}  # a few fast updates


def _reference_preprocessing(chars: torch.Tensor, conv: nn.Conv2d, proj: nn.Linear) -> torch.Tensor:
    """The thesis's preprocessing, literally: one-hot(256) -> Conv2d(256, 2, 1) + ReLU -> flatten
    -> Linear(3318, 512) + ReLU."""
    onehot = F.one_hot(chars.long(), N_CHARS).permute(0, 3, 1, 2).float()  # (B, 256, 21, 79)
    return torch.relu(proj(torch.relu(conv(onehot)).flatten(1)))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_chars_encoder_equals_onehot_conv(seed):
    gen = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    conv, proj = nn.Conv2d(N_CHARS, 2, 1), nn.Linear(2 * 21 * 79, 512)
    chars = torch.randint(0, 256, (4, 21, 79), generator=gen, dtype=torch.uint8)
    enc = CharsEncoder.from_conv(conv, proj)
    with torch.no_grad():
        ref = _reference_preprocessing(chars, conv, proj)
        assert_kw = {"rtol": 1.3e-6, "atol": 1e-5}  # float32; the conv sums 256 terms of which one is non-zero
        torch.testing.assert_close(enc(chars.float()), ref, **assert_kw)  # SB3 passes floats
        torch.testing.assert_close(enc(chars), ref, **assert_kw)
    assert ref.shape == (4, 512) and enc.out_features == 512


def test_chars_encoder_init_matches_conv_init():
    """Embedding table and bias start in U(-1/16, 1/16), the default init of Conv2d(256, 2, 1)."""
    torch.manual_seed(0)
    enc = CharsEncoder()
    bound = 1 / 16
    assert enc.embed.weight.abs().max() <= bound and enc.embed_bias.abs().max() <= bound
    assert enc.embed.weight.abs().max() > 0.9 * bound  # and not a much narrower range


def test_arch_shapes():
    a = Arch.static(1, 512)
    assert a.sizes == (512,) and a.depth == 1 and a.out == 512
    assert a.deeper().sizes == (512, 512)
    assert Arch.static(3, 64).deeper().sizes == (64,) * 4
    assert Arch.static(2, 512).wider().sizes == (1024, 512)
    assert Arch.static(4, 512).wider(3).sizes == (1536, 1536, 1536, 512)
    assert Arch.static(3, 64, out=32).sizes == (64, 64, 32)
    with pytest.raises(ValueError, match="Arch.sizes"):
        Arch((10.0, 5))  # a float width is refused, not rounded (issue 33)


def test_arch_errors():
    with pytest.raises(ValueError, match="depth >= 2"):
        Arch.static(1, 512).wider()
    with pytest.raises(ValueError, match="depth must be >= 1"):
        Arch.static(0, 512)
    with pytest.raises(ValueError, match="non-empty"):
        Arch(())
    with pytest.raises(ValueError, match="positive"):
        Arch((64, 0))


def test_growable_mlp_shapes():
    mlp = GrowableMLP(512, (64, 64, 32))
    assert mlp.arch == Arch((64, 64, 32)) and mlp.in_features == 512
    y = mlp(torch.randn(5, 512))
    assert y.shape == (5, 32) and (y >= 0).all()


@pytest.mark.parametrize("name, embed", [(ROOM, 512), ("Ant", 64)])
def test_extractor_on_real_observations(name, embed):
    env = make_env(name)
    obs, _ = env.reset()
    ext = GrowableExtractor(env.observation_space, (embed, embed), embed_width=embed)
    feats = ext(torch.as_tensor(obs).float().unsqueeze(0))
    assert feats.shape == (1, embed) and ext.features_dim == embed
    assert isinstance(ext.pre, CharsEncoder if name == ROOM else nn.Module)


def test_protocol_defaults():
    """Thesis 4.2.2: "the default values provided by Stable-Baselines3 for MiniHack and well-performing defaults
    reported by Raffin, 2020 for Ant" (rl-baselines3-zoo: SB3 defaults with VecNormalize)."""
    sb3 = inspect.signature(PPO.__init__).parameters
    room = PPOParams.for_env(ROOM)
    for name in ("n_steps", "gamma", "gae_lambda", "clip_range", "max_grad_norm", "vf_coef", "normalize_advantage"):
        assert getattr(room, name) == sb3[name].default, name  # SB3's own defaults, MiniHack
    assert room.normalize_advantage is True and room.normalize_env is False
    assert (room.n_steps, room.gamma, room.gae_lambda, room.clip_range, room.max_grad_norm, room.n_envs) == (
        2048,
        0.99,
        0.95,
        0.2,
        0.5,
        5,
    )
    ant = PPOParams.for_env("Ant")
    assert (ant.normalize_advantage, ant.vf_coef, ant.normalize_env) == (True, 0.5, True)
    assert PPOParams.for_env("Ant", learning_rate=1e-3).normalize_env  # overrides keep env defaults
    assert "n_envs" not in room.sb3_kwargs() and "normalize_env" not in ant.sb3_kwargs()
    assert isinstance(build_ppo("Ant", Arch.static(1, 8), replace(ant, n_steps=64, n_envs=1)).env, VecNormalize)
    spec = NetSpec.for_env(ROOM, Arch.static(2, 512))
    kw = spec.policy_kwargs()
    assert kw["net_arch"] == {"pi": [512], "vf": [512]} and spec.embed_width == 512
    assert kw["features_extractor_kwargs"] == {"sizes": [512, 512], "embed_width": 512}
    assert kw["share_features_extractor"] is True
    assert NetSpec.for_env("Ant", Arch.static(1, 64)).embed_width == 64


def _params(model: PPO) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in model.policy.state_dict().items()}


@pytest.mark.parametrize("name, arch", [(ROOM, Arch.static(1, 64)), ("Ant", Arch.static(2, 64))])
def test_build_ppo_learns(name, arch):
    """A short learn() runs, counts its timesteps, and moves every trainable tensor."""
    model = build_ppo(name, arch, PPOParams.for_env(name, **SMALL), seed=0)
    assert model.n_envs == 2
    assert extractor_mlp(model).arch == arch
    if name == ROOM:
        assert model.policy.action_net.in_features == 512 and model.policy.value_net.in_features == 512
        assert model.normalize_advantage is True and model.vf_coef == 0.5
    before = _params(model)
    model.learn(2048)
    assert model.num_timesteps == 2048
    after = _params(model)
    changed = [k for k in before if not torch.equal(before[k], after[k])]
    assert "features_extractor.mlp.layers.0.weight" in changed
    assert "action_net.weight" in changed and "value_net.weight" in changed
    assert len(changed) == len(before), f"unchanged: {set(before) - set(changed)}"


def test_build_ppo_same_seed_same_init():
    a = build_ppo("Ant", Arch.static(1, 64), PPOParams.for_env("Ant", **SMALL), seed=3)
    b = build_ppo("Ant", Arch.static(1, 64), PPOParams.for_env("Ant", **SMALL), seed=3)
    c = build_ppo("Ant", Arch.static(1, 64), PPOParams.for_env("Ant", **SMALL), seed=4)
    pa, pb, pc = _params(a), _params(b), _params(c)
    assert all(torch.equal(pa[k], pb[k]) for k in pa)
    assert not torch.equal(pa["action_net.weight"], pc["action_net.weight"])


def test_build_ppo_rejects_bad_env_and_extractor_mlp_needs_growable():
    with pytest.raises(ValueError, match="valid names"):
        build_ppo("Room-Random-11x11", Arch.static(1, 64))
    plain = PPO("MlpPolicy", make_vec_env("Ant", 1), device="cpu")
    with pytest.raises(TypeError, match="GrowableExtractor"):
        extractor_mlp(plain)
