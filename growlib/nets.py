"""Policy networks: fixed preprocessing, the growable MLP extractor, and SB3 PPO construction.

The network of one agent is ``preprocessing -> GrowableMLP -> SB3 policy / value heads``.
Only the :class:`GrowableMLP` grows (:mod:`growlib.morph`); preprocessing and heads keep their
shapes because the extractor's input and output widths never change under growth.
"""

from __future__ import annotations

import numbers
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import nn

from growlib.chars import BlankCollapsedLinear, BlankCollapsingAdam, CharsEncoder, check_chars_input
from growlib.perf import adam_kwargs, resolve_device

try:  # absent only on a torch-only machine (benchmarks/gpu_check.py), which uses just the pure-torch networks
    # here (Arch, GrowableMLP, CharsEncoder, VectorEncoder) and growlib.morph's morphisms
    import gymnasium as gym
    from stable_baselines3 import PPO
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
    from stable_baselines3.common.utils import set_random_seed
    from stable_baselines3.common.vec_env import VecEnv, VecNormalize

    from growlib.envs import check_seed, env_spec, is_minihack, make_vec_env
    from growlib.params import PPOParams
except ModuleNotFoundError as missing:
    if (missing.name or "").split(".")[0] not in ("gymnasium", "stable_baselines3"):
        raise
    BaseFeaturesExtractor = nn.Module  # type: ignore[assignment,misc]  # GrowableExtractor cannot be built then

TRAIN_BYTES_PER_PARAM = 16
"""Bytes per parameter that training holds at least: float32 weights, gradients and Adam's two moments."""


def memory_bytes() -> int:
    """This machine's physical memory in bytes: what a network to be trained here must fit in."""
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def check_fits(what: str, n_params: int) -> None:
    """One clear error naming `what` when training `n_params` parameters cannot fit in this machine's memory
    (:data:`TRAIN_BYTES_PER_PARAM` each, a lower bound: rollouts and activations come on top)."""
    need, have = n_params * TRAIN_BYTES_PER_PARAM, memory_bytes()
    if need > have:
        raise ValueError(f"{what} cannot fit: training its {n_params:,} parameters needs at least {need / 2**30:,.2f} "
                         f"GiB (float32 weights, gradients, Adam's two moments), this machine has {have / 2**30:,.2f} "
                         "GiB: use smaller widths")


@dataclass(frozen=True)
class Arch:
    """Architecture of the growable extractor: one Linear + ReLU per entry of ``sizes``."""

    sizes: tuple[int, ...]
    """Output width of each extractor layer; ``sizes[-1]`` is the features width seen by the heads."""

    def __post_init__(self) -> None:
        sizes = self.sizes
        if isinstance(sizes, (str, bytes)) or not isinstance(sizes, Sequence) or not sizes or any(
                not isinstance(s, numbers.Integral) or isinstance(s, bool) or s < 1 for s in sizes):
            raise ValueError(f"Arch.sizes must be a non-empty tuple of positive ints (no float, string or bool), "
                             f"got {sizes!r}")
        object.__setattr__(self, "sizes", tuple(int(s) for s in sizes))
        # each layer has at least one input: the parameters of the extractor alone, whatever feeds it
        widths = (1, *self.sizes)
        check_fits(f"Arch.sizes {self.sizes}", sum(a * b + b for a, b in zip(widths[:-1], widths[1:], strict=True)))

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

    def __init__(self, observation_space: gym.Space, sizes: Sequence[int], embed_width: int,
                 chars_input: str = "dense") -> None:
        arch = Arch(tuple(sizes))
        super().__init__(observation_space, features_dim=arch.out)
        shape = observation_space.shape
        if len(shape) == 2:  # MiniHack chars
            sparse = check_chars_input(chars_input) == "sparse"
            self.pre: nn.Module = CharsEncoder(grid=(shape[0], shape[1]), out=embed_width, sparse=sparse)
        else:
            if chars_input != "dense":
                raise ValueError(f"chars_input {chars_input!r} needs a chars observation, got shape {shape}")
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
    chars_input: str = "dense"
    """MiniHack's input layer (:data:`CHARS_INPUTS`); an env without chars takes only ``dense``."""

    def __post_init__(self) -> None:
        check_chars_input(self.chars_input)

    @classmethod
    def for_env(cls, env_name: str, arch: Arch, width: int | None = None, chars_input: str = "dense") -> NetSpec:
        """The protocol's network around `arch`: preprocessing output and heads `width` wide
        (default: MiniHack 512, Ant 64; smaller scale profiles shrink it), MiniHack's input layer `chars_input`."""
        if check_chars_input(chars_input) != "dense" and not is_minihack(env_name):
            raise ValueError(f"chars_input {chars_input!r} is for MiniHack; {env_name} has no chars input")
        width = width if width is not None else default_width(env_name)
        return cls(arch=arch, embed_width=width, heads=(width,), chars_input=chars_input)

    def policy_kwargs(self) -> dict[str, Any]:
        """``policy_kwargs`` for SB3 (the architecture is recorded here, so save/load keeps it; a dense input layer
        is not written, so its checkpoints are those of before the field)."""
        fe_kwargs: dict[str, Any] = {"sizes": list(self.arch.sizes), "embed_width": self.embed_width}
        kwargs: dict[str, Any] = {
            "features_extractor_class": GrowableExtractor,
            "features_extractor_kwargs": fe_kwargs,
            "net_arch": {"pi": list(self.heads), "vf": list(self.heads)},
            "share_features_extractor": True,
            # SB3's default Adam (eps 1e-5), multi-tensor on CPU: bit-identical, faster (growlib.perf)
            "optimizer_kwargs": adam_kwargs(),
        }
        if self.chars_input != "dense":
            fe_kwargs["chars_input"] = self.chars_input
            kwargs["optimizer_class"] = BlankCollapsingAdam  # torch's Adam on the collapsed blank columns
        return kwargs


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
    chars_input: str = "dense",
) -> PPO:
    """A PPO agent for `env_name` with extractor `arch` (protocol defaults for `params`).

    `env` defaults to :func:`training_env` of `seed` (``params.n_envs`` envs). `seed` seeds
    torch / numpy / random (network init, sampling); it is NOT passed to SB3 as ``PPO(seed=)``,
    which would also call ``env.seed()`` and replace the envs' own seed streams
    (:mod:`growlib.envs`). `width` sets the preprocessing / head width (:meth:`NetSpec.for_env`).
    `device` (``auto`` | ``cpu`` | ``cuda``, :func:`growlib.perf.resolve_device`) holds the networks; the
    parameters are initialised on the CPU and then moved, so a seed gives the same initial network everywhere.
    `chars_input` is MiniHack's input layer (:data:`CHARS_INPUTS`; the same initial network either way).
    """
    env_spec(env_name)
    check_seed("build_ppo", seed)
    params = params or PPOParams.for_env(env_name)
    env = env if env is not None else training_env(env_name, params, seed)
    set_random_seed(seed)
    where = resolve_device(device)
    policy_kwargs = NetSpec.for_env(env_name, arch, width, chars_input).policy_kwargs()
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


def parameter_count(module: nn.Module) -> int:
    """Parameters of `module` as the thesis's network has them: a sparse chars input layer
    (:class:`growlib.chars.BlankCollapsedLinear`) counts as the dense layer it computes."""
    total = 0
    for m in module.modules():
        if isinstance(m, BlankCollapsedLinear):
            total += m.in_features * m.out_features + m.out_features
        else:
            total += sum(p.numel() for p in m.parameters(recurse=False))
    return total
