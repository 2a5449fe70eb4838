"""Policy networks: fixed preprocessing, the growable MLP extractor, and SB3 PPO construction.

The network of one agent is ``preprocessing -> GrowableMLP -> SB3 policy / value heads``.
Only the :class:`GrowableMLP` grows (:mod:`growlib.morph`); preprocessing and heads keep their
shapes because the extractor's input and output widths never change under growth.
"""

from __future__ import annotations

import math
import numbers
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import nn
from torch.optim.optimizer import register_optimizer_step_post_hook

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

N_CHARS = 256  # chars are uint8: one embedding row per possible value
CHAR_CHANNELS = 2  # the thesis's 1x1 convolution has 2 output channels
BLANK_CHAR = ord(" ")  # the char of every screen position outside the map (and of blank map cells)
CHARS_INPUTS: tuple[str, ...] = ("dense", "sparse")
"""How :class:`CharsEncoder` computes its input layer: ``dense`` (every screen position, the code of computation
version 2) or ``sparse`` (only the positions where a sample of the batch is not blank; the same parameters and
function, rounded differently). Part of a MiniHack run's identity (:class:`growlib.specs.RunSpec`)."""


def check_chars_input(chars_input: str) -> str:
    """`chars_input` if it is one of :data:`CHARS_INPUTS` (one clear ValueError otherwise)."""
    if chars_input not in CHARS_INPUTS:
        raise ValueError(f"unknown chars_input {chars_input!r}; valid: {', '.join(CHARS_INPUTS)}")
    return chars_input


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


_optimizer_steps = 0
"""Optimizer steps taken in this process (any torch optimizer): a sparse encoder's inference cache is valid only
for the step count it was computed at, since fused Adam updates parameters without bumping their version."""


def _count_optimizer_step(optimizer: torch.optim.Optimizer, args: Any, kwargs: Any) -> None:
    global _optimizer_steps
    _optimizer_steps += 1


register_optimizer_step_post_hook(_count_optimizer_step)


class _SparseProj(torch.autograd.Function):
    """``proj`` of the flattened chars embedding, computed from the varying positions only.

    With ``V`` the positions where some sample is not blank and ``c`` the embedding of a blank position (the same
    2-vector for every blank position of every sample), the dense ``W h + bias`` is exactly
    ``W[:, :, V] h[:, :, V] + (sum_{p not in V} W[:, :, p]) c + bias``. The backward gives the dense layer's
    gradients: every blank column's weight gradient is the rank-1 ``(sum_b g_b) c^T`` (the dense one's
    ``sum_b g_b c^T``, summed in another order), ``c``'s is ``W_blank^T sum_b g_b``, and the whole weight gradient is
    written in one pass.
    """

    @staticmethod
    def forward(ctx, h_v: torch.Tensor, c: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor,
                cols: torch.Tensor, blank: torch.Tensor) -> torch.Tensor:
        # h_v (B, C*k) embeddings of the k varying positions, channel-major; c (C,); weight (out, C*P)
        # channel-major; cols (C*k,) long: h_v's columns of the weight; blank (P,) float 0/1: the other positions
        w_v, w_blank = weight.index_select(1, cols), _blank_columns(weight, blank)  # (out, C*k), (out, C)
        ctx.save_for_backward(h_v, c, w_v, w_blank, cols)
        ctx.n_pos = blank.shape[0]
        return torch.addmm(torch.mv(w_blank, c) + bias, h_v, w_v.T)  # (B, out)

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> tuple[torch.Tensor | None, ...]:  # grad (B, out)
        h_v, c, w_v, w_blank, cols = ctx.saved_tensors
        g_sum = grad.sum(0)  # (out,)
        grad_h = grad @ w_v if ctx.needs_input_grad[0] else None
        grad_c = w_blank.T @ g_sum if ctx.needs_input_grad[1] else None
        grad_w = None
        if ctx.needs_input_grad[2]:
            out = grad.shape[1]
            grad_w = torch.empty(out, CHAR_CHANNELS, ctx.n_pos, dtype=grad.dtype, device=grad.device)
            grad_w.copy_(torch.outer(g_sum, c).unsqueeze(2).expand_as(grad_w))  # every blank column: (sum g) c^T
            grad_w = grad_w.view(out, -1).index_copy_(1, cols, grad.T @ h_v)  # the varying columns: g^T h_v
        return grad_h, grad_c, grad_w, g_sum if ctx.needs_input_grad[3] else None, None, None


def _blank_columns(weight: torch.Tensor, blank: torch.Tensor) -> torch.Tensor:
    """(out, C): the sum of `weight`'s (out, C*P) columns over the positions where `blank` (P,) is 1, per channel."""
    return weight.view(weight.shape[0] * CHAR_CHANNELS, blank.shape[0]).mv(blank).view(-1, CHAR_CHANNELS)


def _varying_columns(vary: torch.Tensor) -> torch.Tensor:
    """(C*k,) long: the weight columns (channel-major, ``ch * P + p``) of the k positions where `vary` (P,) is True."""
    index = vary.nonzero().squeeze(1)
    return torch.cat([index + ch * vary.shape[0] for ch in range(CHAR_CHANNELS)])


class CharsEncoder(nn.Module):
    """MiniHack preprocessing: one-hot(256) -> 1x1 conv (2 ch) + ReLU -> flatten -> Linear + ReLU.

    One-hot followed by a 1x1 convolution is an embedding lookup plus bias:
    ``conv(onehot(c))[k] = W[k, c] + b[k]``. The lookup is exact and skips the 256-channel tensor.

    ``sparse`` computes the same function from the positions where some sample of the batch is not blank
    (:class:`_SparseProj`; found from each batch, so a position that starts to vary, e.g. at the curriculum's
    switch to 15x15, is handled exactly). Without autograd (rollouts, evaluation) the blank columns' sum is
    cached per set of varying positions, valid while the parameters are unchanged: the cache is dropped at any
    optimizer step of the process, any in-place write that bumps the weight's version (``load_state_dict``,
    ``copy_``) and any replacement of the weight; writes through ``.data`` bypass all of these (call
    :meth:`clear_cache`). Parameters, their names and initialisation are those of the dense encoder.
    """

    def __init__(self, grid: tuple[int, int] = (21, 79), out: int = 512, sparse: bool = False) -> None:
        super().__init__()
        self.grid = grid
        self.sparse = sparse
        self._cache: tuple[Any, ...] | None = None  # (weight, data_ptr, version, optimizer steps, {mask: weights})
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
        if self.sparse:
            return self._sparse_forward(chars)
        h = torch.relu(_CharsLookup.apply(chars.long(), self.embed.weight) + self.embed_bias)  # (B, 21, 79, 2)
        h = h.permute(0, 3, 1, 2).flatten(1)  # (B, 2*21*79): channel-major like the conv's flatten
        return torch.relu(self.proj(h))  # (B, out)

    def _sparse_forward(self, chars: torch.Tensor) -> torch.Tensor:  # (B, 21, 79) -> (B, out)
        x = chars.long().flatten(1)  # (B, P)
        vary = (x != BLANK_CHAR).any(0)  # (P,): positions where some sample is not blank
        index = vary.nonzero().squeeze(1)  # (k,)
        h_v = torch.relu(_CharsLookup.apply(x.index_select(1, index), self.embed.weight) + self.embed_bias)
        h_v = h_v.transpose(1, 2).flatten(1)  # (B, C*k): channel-major like the dense flatten
        c = torch.relu(self.embed.weight[BLANK_CHAR] + self.embed_bias)  # (C,): every blank position's embedding
        weight, bias = self.proj.weight, self.proj.bias
        if torch.is_grad_enabled() and (weight.requires_grad or bias.requires_grad or c.requires_grad
                                        or h_v.requires_grad):
            self._cache = None  # training: the weights are about to change
            blank = (~vary).to(weight.dtype)  # (P,)
            return torch.relu(_SparseProj.apply(h_v, c, weight, bias, _varying_columns(vary), blank))
        w_v, w_blank = self._weights_cached(vary)
        return torch.relu(torch.addmm(torch.mv(w_blank, c) + bias, h_v, w_v.T))  # as _SparseProj.forward

    def _weights_cached(self, vary: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(out, C*k) varying and (out, C) summed blank columns of the weight, as :class:`_SparseProj` computes
        them, memoised per varying set `vary` (P,) while the weight is unchanged."""
        weight = self.proj.weight
        key = (weight.data_ptr(), weight._version, _optimizer_steps)
        if self._cache is None or self._cache[0] is not weight or self._cache[1:4] != key:
            self._cache = (weight, *key, {})  # holding the weight keeps its data_ptr from being reused
        memo: dict[bytes, tuple[torch.Tensor, torch.Tensor]] = self._cache[4]
        mask = vary.cpu().numpy().tobytes()
        if mask not in memo:
            if len(memo) >= 8:  # bounded: rollouts and evaluations see a few varying sets between two updates
                memo.clear()
            w = weight.detach()
            memo[mask] = (w.index_select(1, _varying_columns(vary)), _blank_columns(w, (~vary).to(w.dtype)))
        return memo[mask]

    def clear_cache(self) -> None:
        """Drop the sparse inference cache (needed only after writing the weights through ``.data``)."""
        self._cache = None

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
        if self.chars_input != "dense":
            fe_kwargs["chars_input"] = self.chars_input
        return {
            "features_extractor_class": GrowableExtractor,
            "features_extractor_kwargs": fe_kwargs,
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
