"""Function-preserving growth: Net2DeeperNet and Net2WiderNet on a :class:`GrowableMLP`, and
growing a live SB3 PPO agent in place between ``learn()`` calls.

Both morphisms are pure: they return a new module and never touch the one they are given.

Net2DeeperNet appends ``Linear(W = I, b = 0) + ReLU``. Its input is the output of a ReLU
(non-negative), so ``relu(I @ x + 0) == x`` exactly: outputs are bit-identical.

Net2WiderNet multiplies the width of every hidden layer by ``factor`` while the input and output
widths stay. For a layer of width m it samples ``(factor - 1) * m`` source units with replacement
(mapping ``g``: new unit j -> old unit ``g[j]``, the first m map to themselves), copies their
incoming weights and biases, and divides each outgoing weight by the replica count ``c[g[j]]``
(held in the weights' dtype and device). Without noise that is exactly function-preserving up to
the summation order of the weights' dtype (~1e-7 relative in float32, ~1e-16 in float64). With
``noise > 0``, Gaussian noise of standard deviation ``noise * std(W)`` is added to the incoming
weights of every unit that has replicas (its original included), so that replicas receive
different gradients; the caller reports the resulting output deviation.

Adam state under Net2WiderNet: at the moment of growth, the gradient of the grown network w.r.t.
a copied outgoing weight equals the old gradient of its source weight, while the gradient
w.r.t. a copied incoming weight (or bias) of a unit split c ways is the old one divided by c.
The moments are carried accordingly (``exp_avg / c``, ``exp_avg_sq / c**2`` on split rows, plain
copies on split columns), with the step counter kept: the grown agent continues with the Adam
state it would have had, had it been trained at the larger width all along from an equivalent
point. Adam's update ``m / sqrt(v)`` is invariant to that scaling, so every replica first moves
like its source. Net2DeeperNet's new layer starts with fresh Adam state; all old state is kept.
"""

from __future__ import annotations

import copy
import math
import numbers
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import torch
from torch import nn

from growlib.nets import Arch, GrowableExtractor, GrowableMLP, extractor_mlp, parameter_count

if TYPE_CHECKING:  # the morphisms need torch only (benchmarks/gpu_check.py runs them without SB3)
    from stable_baselines3 import PPO

Op = Literal["deeper", "wider"]
GROWTH_OPS: tuple[str, ...] = ("deeper", "wider")
DEFAULT_NOISE = 0.1  # the protocol's symmetry-breaking noise for Net2WiderNet
IDEMPOTENT = (nn.ReLU, nn.Identity)  # f(f(x)) == f(x): Net2DeeperNet is exact only for these


@dataclass(frozen=True)
class WidenMap:
    """How one hidden layer was widened."""

    index: torch.Tensor
    """(new_width,) long: source unit of every new unit (``index[:old_width] == arange``)."""
    counts: torch.Tensor
    """(old_width,) float (the weights' dtype): replica count of every old unit (>= 1)."""

    @property
    def scale(self) -> torch.Tensor:
        """(new_width,) float: 1 / replica count of each new unit's source."""
        return 1.0 / self.counts[self.index]


def _check_factor(factor: int) -> int:
    if isinstance(factor, bool) or not isinstance(factor, numbers.Integral) or factor < 2:
        raise ValueError(f"Net2WiderNet factor must be an integer >= 2, got {factor!r}")
    return int(factor)


def _check_noise(noise: float) -> float:
    # NaN compares False with everything: without the isfinite check it would act as noise=0
    if isinstance(noise, bool) or not isinstance(noise, numbers.Real) or not math.isfinite(noise) or noise < 0:
        raise ValueError(f"noise must be a finite number >= 0, got {noise!r}")
    return float(noise)


def _check_growable(mlp: nn.Module) -> GrowableMLP:
    if not isinstance(mlp, GrowableMLP):
        raise TypeError(f"can only grow a GrowableMLP, got {type(mlp).__name__}")
    return mlp


def net2deeper(mlp: GrowableMLP) -> GrowableMLP:
    """A copy of `mlp` with an identity ``Linear + ReLU`` appended (exactly function-preserving)."""
    _check_growable(mlp)
    if not isinstance(mlp.activation, IDEMPOTENT):
        raise ValueError(
            f"Net2DeeperNet is function-preserving only for idempotent activations (ReLU), "
            f"got {type(mlp.activation).__name__}"
        )
    grown = copy.deepcopy(mlp)
    out = mlp.arch.out
    ref = mlp.layers[-1].weight
    layer = nn.Linear(out, out).to(dtype=ref.dtype, device=ref.device)
    with torch.no_grad():
        layer.weight.copy_(torch.eye(out, dtype=ref.dtype))
        layer.bias.zero_()
    grown.layers.append(layer)
    return grown


def widen_maps(
    arch: Arch,
    factor: int,
    generator: torch.Generator,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str | None = None,
) -> list[WidenMap]:
    """Sample the unit mapping of every hidden layer of `arch` (all layers but the last).

    The draws come from `generator` (on its own device, so they do not depend on `device`); the
    maps are returned on `device` with counts of `dtype`, the dtype of the weights they scale.
    """
    factor = _check_factor(factor)
    arch.wider(factor)  # raises for depth 1
    maps = []
    for m in arch.sizes[:-1]:
        extra = torch.randint(0, m, ((factor - 1) * m,), generator=generator)
        index = torch.cat([torch.arange(m), extra])
        counts = torch.bincount(index, minlength=m).to(dtype)  # integers: exact in any float dtype
        maps.append(WidenMap(index.to(device), counts.to(device)))
    return maps


def _remap(t: torch.Tensor, rows: WidenMap | None, cols: WidenMap | None, row_scale, col_scale) -> torch.Tensor:
    """Gather `t` (a weight (out, in) or bias (out,)) by the row / column maps and scale them."""
    if rows is not None:
        t = t[rows.index] * row_scale(rows).reshape(-1, *([1] * (t.dim() - 1))).to(t.dtype)
    if cols is not None and t.dim() == 2:
        t = t[:, cols.index] * col_scale(cols).reshape(1, -1).to(t.dtype)
    return t


def _layer_maps(maps: list[WidenMap], i: int) -> tuple[WidenMap | None, WidenMap | None]:
    """(row map, column map) of extractor layer i: rows widen if it is hidden, columns if i > 0."""
    rows = maps[i] if i < len(maps) else None
    cols = maps[i - 1] if i > 0 else None
    return rows, cols


def net2wider(
    mlp: GrowableMLP,
    factor: int = 2,
    noise: float = DEFAULT_NOISE,
    generator: torch.Generator | None = None,
) -> tuple[GrowableMLP, list[WidenMap]]:
    """A copy of `mlp` with every hidden layer `factor` times wider, and the unit maps used.

    `generator` draws the unit samples and the noise (default: a generator seeded with 0).
    """
    _check_growable(mlp)
    factor, noise = _check_factor(factor), _check_noise(noise)
    gen = generator if generator is not None else torch.Generator().manual_seed(0)
    ref = mlp.layers[0].weight
    maps = widen_maps(mlp.arch, factor, gen, dtype=ref.dtype, device=ref.device)
    grown = GrowableMLP(mlp.in_features, mlp.arch.wider(factor).sizes).to(dtype=ref.dtype, device=ref.device)
    grown.activation = copy.deepcopy(mlp.activation)  # replication preserves any elementwise activation
    one = lambda m: torch.ones_like(m.scale)  # noqa: E731 - copy without scaling
    for i, (old, new) in enumerate(zip(mlp.layers, grown.layers, strict=True)):
        rows, cols = _layer_maps(maps, i)
        with torch.no_grad():
            w = _remap(old.weight.detach(), rows, cols, one, lambda m: m.scale)
            if rows is not None and noise > 0:
                split = (rows.counts[rows.index] > 1).to(w.dtype).unsqueeze(1)  # rows with replicas
                eps = torch.randn(w.shape, generator=gen, dtype=w.dtype).to(w.device)  # drawn on gen's device
                w = w + noise * old.weight.detach().std() * eps * split
            new.weight.copy_(w)
            new.bias.copy_(_remap(old.bias.detach(), rows, None, one, one))
    return grown, maps


def _moment_scales(power: int):
    """Row / column scales of Adam moments under Net2WiderNet (see the module docstring)."""
    return (lambda m: m.scale**power), (lambda m: torch.ones_like(m.scale))


@dataclass(frozen=True)
class GrowthReport:
    """What one growth of a live agent did."""

    op: str
    """``deeper`` or ``wider``."""
    before: Arch
    """Extractor architecture before."""
    after: Arch
    """Extractor architecture after."""
    params_before: int
    """Parameter count of the whole policy before."""
    params_after: int
    """Parameter count of the whole policy after."""


def _grown_optimizer(policy: Any, old_opt: torch.optim.Optimizer, mlp: GrowableMLP, grown: GrowableMLP,
                     old_state: dict[str, dict[str, torch.Tensor]], maps: Any) -> torch.optim.Optimizer:
    """A fresh optimizer over the grown policy's parameters (same class, kwargs and current lr) that keeps every
    old parameter's Adam state: heads and preprocessing as they were, old extractor layers copied (deeper) or
    carried to the split units (wider, `maps`)."""
    lr = old_opt.param_groups[0]["lr"]
    new_opt = policy.optimizer_class(policy.parameters(), lr=lr, **policy.optimizer_kwargs)
    grown_names = dict(grown.named_parameters())
    mlp_ids = {id(p) for p in mlp.parameters()}
    for p in old_opt.param_groups[0]["params"]:
        if id(p) not in mlp_ids and p in old_opt.state:
            new_opt.state[p] = old_opt.state[p]  # heads, preprocessing: same tensors, same state
    for name, state in old_state.items():
        if not state:
            continue
        target = grown_names[name]
        if maps is None:  # deeper: old layers copied verbatim
            new_opt.state[target] = {k: v.clone() for k, v in state.items()}
            continue
        i = int(name.split(".")[1])  # "layers.<i>.weight|bias"
        rows, cols = _layer_maps(maps, i)
        carried = {"step": state["step"].clone()}
        for key, power in (("exp_avg", 1), ("exp_avg_sq", 2)):
            row_scale, col_scale = _moment_scales(power)
            carried[key] = _remap(state[key], rows, cols, row_scale, col_scale).contiguous()
        new_opt.state[target] = carried
    return new_opt


def grow_agent(
    model: PPO,
    op: Op,
    factor: int = 2,
    noise: float = DEFAULT_NOISE,
    generator: torch.Generator | None = None,
) -> GrowthReport:
    """Grow `model`'s extractor in place by `op`, between ``learn()`` calls.

    New parameters join the optimizer; the Adam state of old ones is kept (wider: carried to
    the split units); ``num_timesteps`` and the learning-rate schedule are untouched; the
    recorded ``policy_kwargs`` are updated so that SB3's save/load rebuilds the grown shape.
    """
    if op not in GROWTH_OPS:
        raise ValueError(f"unknown growth op {op!r}; valid: {', '.join(GROWTH_OPS)}")
    factor, noise = _check_factor(factor), _check_noise(noise)  # before anything changes
    policy = model.policy
    mlp = extractor_mlp(model)
    before = mlp.arch
    n_before = parameter_count(policy)
    old_opt = policy.optimizer
    old_state = {name: old_opt.state.get(p, {}) for name, p in mlp.named_parameters()}

    if op == "deeper":
        grown, maps = net2deeper(mlp), None
    else:
        grown, maps = net2wider(mlp, factor, noise, generator)
    grown = grown.to(next(mlp.parameters()).device)
    extractor: GrowableExtractor = policy.features_extractor  # type: ignore[assignment]
    extractor.mlp = grown

    policy.optimizer = _grown_optimizer(policy, old_opt, mlp, grown, old_state, maps)

    # Record the architecture where SB3's save() reads it.
    sizes = list(grown.arch.sizes)
    policy.features_extractor_kwargs = {**policy.features_extractor_kwargs, "sizes": sizes}
    fe_kwargs = {**model.policy_kwargs.get("features_extractor_kwargs", {}), "sizes": sizes}
    model.policy_kwargs = {**model.policy_kwargs, "features_extractor_kwargs": fe_kwargs}
    n_after = parameter_count(policy)
    return GrowthReport(op, before, grown.arch, n_before, n_after)


# --- checking a growth ---------------------------------------------------------------------------


def output_deviation(before: nn.Module, after: nn.Module, x: torch.Tensor) -> dict[str, float]:
    """How far `after` moved from `before` on inputs `x` (B, in): the max and mean absolute
    output difference, and the mean one relative to the mean absolute output of `before`."""
    with torch.no_grad():
        y0, y1 = before(x), after(x)
    diff = (y1 - y0).abs()
    scale = y0.abs().mean().item()
    return {
        "max_abs": diff.max().item(),
        "mean_abs": diff.mean().item(),
        "rel_mean": diff.mean().item() / scale if scale > 0 else float("nan"),
    }


def morphism_deviations(
    x: torch.Tensor,
    widths: Sequence[int] = (64, 512),
    depths: Sequence[int] = (1, 2, 3, 4),
    noises: Sequence[float] = (0.0, 0.01, 0.1),
    factor: int = 2,
    seed: int = 0,
) -> list[dict[str, float | int | str]]:
    """Output deviation of Net2DeeperNet (noise-free by construction: one row per size) and
    Net2WiderNet (one row per noise level; depth >= 2 only) on freshly initialised
    extractors of every (width, depth), fed the features `x` (B, in).

    Returns one dict per row: op, width, depth, noise and the keys of :func:`output_deviation`.
    """
    if x.dim() != 2:
        raise ValueError(f"x must be a 2-D batch of features (B, in), got shape {tuple(x.shape)}")
    for arg, values in (("widths", widths), ("depths", depths)):
        bad = [v for v in values if isinstance(v, bool) or not isinstance(v, numbers.Integral) or v < 1]
        if bad:
            raise ValueError(f"{arg} must be integers >= 1, got {bad}")
    _check_factor(factor)
    for noise in noises:
        _check_noise(noise)
    rows: list[dict[str, float | int | str]] = []
    for width in widths:
        for depth in depths:
            torch.manual_seed(seed)
            mlp = GrowableMLP(x.shape[1], Arch.static(depth, width).sizes)
            size = {"width": width, "depth": depth}
            rows.append({"op": "deeper", **size, "noise": 0.0, **output_deviation(mlp, net2deeper(mlp), x)})
            if depth < 2:
                continue
            for noise in noises:
                grown, _ = net2wider(mlp, factor, noise, torch.Generator().manual_seed(seed))
                rows.append({"op": "wider", **size, "noise": noise, **output_deviation(mlp, grown, x)})
    return rows


def policy_outputs(model: PPO, obs: np.ndarray) -> tuple[torch.distributions.Distribution, torch.Tensor]:
    """The action distribution (a torch ``Categorical`` or ``Normal``) and the value (B,) of
    `model` on a batch of raw observations `obs` (B, *obs_shape)."""
    with torch.no_grad():
        obs_t, _ = model.policy.obs_to_tensor(obs)
        dist = model.policy.get_distribution(obs_t).distribution
        value = model.policy.predict_values(obs_t).flatten()
    return dist, value


def action_kl(before: torch.distributions.Distribution, after: torch.distributions.Distribution) -> torch.Tensor:
    """KL(before || after) per observation (B,); summed over action dimensions for a ``Normal``."""
    kl = torch.distributions.kl_divergence(before, after)
    return kl.sum(-1) if isinstance(before, torch.distributions.Normal) else kl
