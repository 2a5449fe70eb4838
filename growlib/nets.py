"""Policy networks: fixed preprocessing, the growable MLP extractor, and SB3 PPO construction.

The network of one agent is ``preprocessing -> GrowableMLP -> SB3 policy / value heads``.
Only the :class:`GrowableMLP` grows (:mod:`growlib.morph`); preprocessing and heads keep their
shapes because the extractor's input and output widths never change under growth.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import nn

from growlib.perf import adam_kwargs, resolve_device

try:  # absent only on a torch-only machine (benchmarks/gpu_check.py), which uses just the pure-torch networks
    # here (Arch, GrowableMLP, CharsEncoder, VectorEncoder) and growlib.morph's morphisms
    import gymnasium as gym
    from stable_baselines3 import PPO
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
    from stable_baselines3.common.utils import set_random_seed
    from stable_baselines3.common.vec_env import VecEnv, VecNormalize

    from growlib.envs import env_spec, is_minihack, make_vec_env
    from growlib.params import PPOParams
except ModuleNotFoundError as missing:
    if (missing.name or "").split(".")[0] not in ("gymnasium", "stable_baselines3"):
        raise
    BaseFeaturesExtractor = nn.Module  # type: ignore[assignment,misc]  # GrowableExtractor cannot be built then

N_CHARS = 256  # chars are uint8: one embedding row per possible value
CHAR_CHANNELS = 2  # the thesis's 1x1 convolution has 2 output channels


@dataclass(frozen=True)
class Arch:
    """Architecture of the growable extractor: one Linear + ReLU per entry of ``sizes``."""

    sizes: tuple[int, ...]
    """Output width of each extractor layer; ``sizes[-1]`` is the features width seen by the heads."""

    def __post_init__(self) -> None:
        if not self.sizes or any(int(s) < 1 for s in self.sizes):
            raise ValueError(f"extractor sizes must be a non-empty tuple of positive ints, got {self.sizes!r}")
        object.__setattr__(self, "sizes", tuple(int(s) for s in self.sizes))

    @classmethod
    def static(cls, depth: int, width: int, out: int | None = None) -> Arch:
        """`depth` layers, hidden layers `width` wide, the last `out` wide (default `width`)."""
        if depth < 1:
            raise ValueError(f"depth must be >= 1, got {depth}")
        return cls((width,) * (depth - 1) + (out if out is not None else width,))

    @property
    def depth(self) -> int:
        """Number of extractor layers."""
        return len(self.sizes)

    @property
    def out(self) -> int:
        """Output width of the extractor."""
        return self.sizes[-1]

    def deeper(self) -> Arch:
        """The architecture after Net2DeeperNet (one more layer of the output width)."""
        return Arch(self.sizes + (self.out,))

    def wider(self, factor: int = 2) -> Arch:
        """The architecture after Net2WiderNet (every hidden layer `factor` times wider)."""
        if self.depth < 2:
            raise ValueError("Net2WiderNet needs an extractor of depth >= 2 (its input and output widths are kept)")
        return Arch(tuple(s * factor for s in self.sizes[:-1]) + (self.out,))


class GrowableMLP(nn.Module):
    """``depth`` x (Linear + ReLU); the module that Net2DeeperNet / Net2WiderNet grow."""

    def __init__(self, in_features: int, sizes: Sequence[int]) -> None:
        super().__init__()
        widths = [in_features, *sizes]
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in zip(widths[:-1], widths[1:], strict=True))
        self.activation = nn.ReLU()

    @property
    def arch(self) -> Arch:
        """The current architecture."""
        return Arch(tuple(layer.out_features for layer in self.layers))

    @property
    def in_features(self) -> int:
        """Input width (kept by every morphism)."""
        return self.layers[0].in_features

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (B, in) -> (B, sizes[-1])
        for layer in self.layers:
            x = self.activation(layer(x))
        return x

    def activations(self, x: torch.Tensor) -> list[torch.Tensor]:
        """The output of every layer (after its activation): ``depth`` tensors of (B, sizes[i])."""
        out = []
        for layer in self.layers:
            x = self.activation(layer(x))
            out.append(x)
        return out


class _CharsLookup(torch.autograd.Function):
    """``F.embedding(idx, weight)`` whose weight gradient is a weighted ``bincount`` per channel.

    Same values as ``embedding_dense_backward`` (a float32 sum over positions in index order;
    ``tests/test_perf.py`` checks equality), ~20x faster on CPU for 256 x 2 weights: it was 21% of a
    Room minibatch in the profile.
    """

    @staticmethod
    def forward(ctx, idx: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
        ctx.save_for_backward(idx)
        ctx.num_weights = weight.shape[0]
        return nn.functional.embedding(idx, weight)

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> tuple[None, torch.Tensor]:
        (idx,) = ctx.saved_tensors
        flat, g = idx.reshape(-1), grad.reshape(-1, grad.shape[-1])  # (N,), (N, C)
        cols = [torch.bincount(flat, weights=g[:, k], minlength=ctx.num_weights) for k in range(g.shape[1])]
        return None, torch.stack(cols, dim=1).to(grad.dtype)


class CharsEncoder(nn.Module):
    """MiniHack preprocessing: one-hot(256) -> 1x1 conv (2 ch) + ReLU -> flatten -> Linear + ReLU.

    One-hot followed by a 1x1 convolution is an embedding lookup plus bias:
    ``conv(onehot(c))[k] = W[k, c] + b[k]``. The lookup is exact and skips the 256-channel tensor.
    """

    def __init__(self, grid: tuple[int, int] = (21, 79), out: int = 512) -> None:
        super().__init__()
        self.grid = grid
        self.embed = nn.Embedding(N_CHARS, CHAR_CHANNELS)  # == conv.weight[:, :, 0, 0].T
        self.embed_bias = nn.Parameter(torch.empty(CHAR_CHANNELS))  # == conv.bias
        self.proj = nn.Linear(CHAR_CHANNELS * grid[0] * grid[1], out)
        # Initialise like the Conv2d(256, 2, 1) it replaces (fan_in = 256): PyTorch's default
        # conv init gives weight and bias U(-1/sqrt(fan_in), 1/sqrt(fan_in)). (kaiming_uniform_ on
        # the (256, 2) embedding table would take fan_in = 2 and draw 11x too wide.)
        bound = 1 / math.sqrt(N_CHARS)
        nn.init.uniform_(self.embed.weight, -bound, bound)
        nn.init.uniform_(self.embed_bias, -bound, bound)

    @property
    def out_features(self) -> int:
        """Output width."""
        return self.proj.out_features

    def forward(self, chars: torch.Tensor) -> torch.Tensor:  # (B, 21, 79) float or int
        h = torch.relu(_CharsLookup.apply(chars.long(), self.embed.weight) + self.embed_bias)  # (B, 21, 79, 2)
        h = h.permute(0, 3, 1, 2).flatten(1)  # (B, 2*21*79): channel-major like the conv's flatten
        return torch.relu(self.proj(h))  # (B, out)

    @classmethod
    def from_conv(cls, conv: nn.Conv2d, proj: nn.Linear, grid: tuple[int, int] = (21, 79)) -> CharsEncoder:
        """The encoder computing exactly ``relu(proj(flatten(relu(conv(onehot(x))))))``."""
        enc = cls(grid, proj.out_features)
        with torch.no_grad():
            enc.embed.weight.copy_(conv.weight[:, :, 0, 0].T)
            enc.embed_bias.copy_(conv.bias)
            enc.proj.load_state_dict(proj.state_dict())
        return enc


class VectorEncoder(nn.Module):
    """Ant preprocessing: one Linear without activation (as in the original code)."""

    def __init__(self, in_features: int, out: int) -> None:
        super().__init__()
        self.proj = nn.Linear(in_features, out)

    @property
    def out_features(self) -> int:
        """Output width."""
        return self.proj.out_features

    def forward(self, obs: torch.Tensor) -> torch.Tensor:  # (B, obs_dim) -> (B, out)
        return self.proj(obs.float())


class GrowableExtractor(BaseFeaturesExtractor):
    """SB3 features extractor = preprocessing + :class:`GrowableMLP` (shared by policy and value)."""

    def __init__(self, observation_space: gym.Space, sizes: Sequence[int], embed_width: int) -> None:
        arch = Arch(tuple(sizes))
        super().__init__(observation_space, features_dim=arch.out)
        shape = observation_space.shape
        if len(shape) == 2:  # MiniHack chars
            self.pre: nn.Module = CharsEncoder(grid=(shape[0], shape[1]), out=embed_width)
        else:
            self.pre = VectorEncoder(int(shape[0]), embed_width)
        self.mlp = GrowableMLP(embed_width, arch.sizes)

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        return self.mlp(self.pre(observations))


def default_width(env_name: str) -> int:
    """The protocol's network width: MiniHack 512, Ant 64 (the original code's)."""
    return 512 if is_minihack(env_name) else 64


@dataclass(frozen=True)
class NetSpec:
    """The whole policy network of one environment family."""

    arch: Arch
    """Growable extractor."""
    embed_width: int
    """Preprocessing output width (MiniHack 512, Ant 64)."""
    heads: tuple[int, ...] = field(default=(512,))
    """Hidden widths of each of the policy and value heads."""

    @classmethod
    def for_env(cls, env_name: str, arch: Arch, width: int | None = None) -> NetSpec:
        """The protocol's network around `arch`: preprocessing output and heads `width` wide
        (default: MiniHack 512, Ant 64; smaller scale profiles shrink it)."""
        width = width if width is not None else default_width(env_name)
        return cls(arch=arch, embed_width=width, heads=(width,))

    def policy_kwargs(self) -> dict[str, Any]:
        """``policy_kwargs`` for SB3 (the architecture is recorded here, so save/load keeps it)."""
        return {
            "features_extractor_class": GrowableExtractor,
            "features_extractor_kwargs": {"sizes": list(self.arch.sizes), "embed_width": self.embed_width},
            "net_arch": {"pi": list(self.heads), "vf": list(self.heads)},
            "share_features_extractor": True,
            # SB3's default Adam (eps 1e-5), multi-tensor on CPU: bit-identical, faster (growlib.perf)
            "optimizer_kwargs": adam_kwargs(),
        }


def training_env(env_name: str, params: PPOParams, seed: int, stage: int = 0) -> VecEnv:
    """The training vector env of one stage: ``params.n_envs`` seeded envs, in ``VecNormalize`` (observations and
    rewards, discounted with PPO's gamma) when ``params.normalize_env``; its statistics start empty."""
    venv = make_vec_env(env_name, params.n_envs, "train", seed, stage=stage)
    return VecNormalize(venv, gamma=params.gamma) if params.normalize_env else venv


def build_ppo(
    env_name: str,
    arch: Arch,
    params: PPOParams | None = None,
    seed: int = 0,
    env: VecEnv | None = None,
    tensorboard_log: str | None = None,
    verbose: int = 0,
    width: int | None = None,
    device: str | torch.device = "cpu",
) -> PPO:
    """A PPO agent for `env_name` with extractor `arch` (protocol defaults for `params`).

    `env` defaults to :func:`training_env` of `seed` (``params.n_envs`` envs). `seed` seeds
    torch / numpy / random (network init, sampling); it is NOT passed to SB3 as ``PPO(seed=)``,
    which would also call ``env.seed()`` and replace the envs' own seed streams
    (:mod:`growlib.envs`). `width` sets the preprocessing / head width (:meth:`NetSpec.for_env`).
    `device` (``auto`` | ``cpu`` | ``cuda``, :func:`growlib.perf.resolve_device`) holds the networks; the
    parameters are initialised on the CPU and then moved, so a seed gives the same initial network everywhere.
    """
    env_spec(env_name)
    params = params or PPOParams.for_env(env_name)
    env = env if env is not None else training_env(env_name, params, seed)
    set_random_seed(seed)
    where = resolve_device(device)
    policy_kwargs = NetSpec.for_env(env_name, arch, width).policy_kwargs()
    if where.type not in ("cpu", "cuda"):  # e.g. `meta` in the device tests: torch has no fused Adam there
        policy_kwargs["optimizer_kwargs"] = adam_kwargs(fused=False)
    return PPO(
        "MlpPolicy",
        env,
        policy_kwargs=policy_kwargs,
        device=where,
        tensorboard_log=tensorboard_log,
        verbose=verbose,
        **params.sb3_kwargs(),
    )


def extractor_mlp(model: PPO) -> GrowableMLP:
    """The growable part of a PPO agent's (shared) features extractor."""
    extractor = model.policy.features_extractor
    if not isinstance(extractor, GrowableExtractor):
        raise TypeError(f"agent's features extractor is {type(extractor).__name__}, not a GrowableExtractor")
    return extractor.mlp
