"""MiniHack's chars input layer: one-hot(256) -> 1x1 conv (2 channels) + ReLU -> flatten -> Linear + ReLU.

:class:`CharsEncoder` computes the thesis's layer exactly. With ``sparse=True`` its ``Linear(2 * 1,659, out)`` is a
:class:`BlankCollapsedLinear`, which does per-sample work only at the screen positions that vary (issue 28): on Room
10x10 every observation has the same 100 non-blank positions of 1,659, every other one is ``' '``, whose embedding
``c = relu(E[' '] + b)`` is one 2-vector for all of them. For a position ``p`` that has only ever been blank, every
step's gradient of its weight column is the same ``G = (sum_b g_b) c^T``, so PPO's Adam gives all such columns the same
moments and the same updates: their weights are ``W0[:, p] + delta`` (``W0`` the initial weights, ``delta`` one shared
(out, 2) update) and their sum is ``sum_p W0[:, p] + n * delta``. The layer keeps those columns collapsed into
``delta``, which carries one Adam state; a position that starts to vary (the curriculum's switch to 15x15, anything
else) is found in the data and becomes a column of its own with exactly the shared state (:meth:`BlankCollapsedLinear.
materialize`). The global-norm clipping of PPO sees the collapsed columns with their multiplicity: ``delta``'s gradient
is stored as ``sqrt(n) G`` (whose squared norm is the ``n`` columns'), and :class:`BlankCollapsingAdam`, the optimizer a
sparse policy is built with, divides the clipped gradient by ``sqrt(n)`` before torch's (fused) Adam step.

Nothing of this shows outside: the parameters, their names, initialisation and the checkpoint format (policy
``state_dict`` and the optimizer's, dense ``(out, 2 * 1,659)`` tensors) are those of the dense layer; only float
rounding differs (``tests/test_sparse_input.py``).
"""

from __future__ import annotations

import contextlib
import math
import weakref
from collections.abc import Iterator
from typing import Any

import torch
from torch import nn

N_CHARS = 256  # chars are uint8: one embedding row per possible value
CHAR_CHANNELS = 2  # the thesis's 1x1 convolution has 2 output channels
BLANK_CHAR = ord(" ")  # the char of every screen position outside the map (and of blank map cells)
CHARS_INPUTS: tuple[str, ...] = ("dense", "sparse")
"""How :class:`CharsEncoder` computes its input layer: ``dense`` (every screen position, the code of computation
version 2) or ``sparse`` (:class:`BlankCollapsedLinear`: the same parameters and function, rounded differently). Part
of a MiniHack run's identity (:class:`growlib.specs.RunSpec`)."""


def check_chars_input(chars_input: str) -> str:
    """`chars_input` if it is one of :data:`CHARS_INPUTS` (one clear ValueError otherwise)."""
    if chars_input not in CHARS_INPUTS:
        raise ValueError(f"unknown chars_input {chars_input!r}; valid: {', '.join(CHARS_INPUTS)}")
    return chars_input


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


class _Multiplicity(torch.autograd.Function):
    """``n * delta`` forward, gradient ``sqrt(n) * grad`` backward: the gradient of one of the ``n`` identical collapsed
    columns (``grad`` of the sum is each column's), scaled so that its squared norm is the ``n`` columns'."""

    @staticmethod
    def forward(ctx, delta: torch.Tensor, n: int) -> torch.Tensor:
        ctx.root = math.sqrt(n)
        return delta * n

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> tuple[torch.Tensor, None]:
        return grad * ctx.root, None


_LAYERS: weakref.WeakValueDictionary[int, BlankCollapsedLinear] = weakref.WeakValueDictionary()
"""The layer of every collapsed weight by the weight's ``id``, for :class:`BlankCollapsingAdam` (which is handed
parameters only); see :func:`_layer_of`."""


def _layer_of(p: torch.Tensor) -> BlankCollapsedLinear | None:
    """The :class:`BlankCollapsedLinear` whose weight `p` is, if any."""
    layer = _LAYERS.get(id(p))
    return layer if layer is not None and layer.weight is p else None


class BlankCollapsedLinear(nn.Linear):
    """``Linear(CHAR_CHANNELS * n_positions, out)`` on a chars embedding, the never-varied positions collapsed.

    Built as the ``nn.Linear`` it is (the same initialisation draw for draw, and SB3's orthogonal initialisation of
    every ``nn.Linear`` reaches it), it computes densely until :meth:`collapse`, which :class:`BlankCollapsingAdam`
    calls for the weights it is given (so an optimizer that does not know the layer trains it densely). Collapsed,
    ``weight`` is ``(out, k + 1, C)``: the columns of the ``k`` live positions (:attr:`live`, in the order they became
    live) and, last, the shared update ``delta`` of the collapsed ones, whose weights are ``initial[:, p] + delta``.
    :meth:`dense_weight` is the dense layer's ``(out, C * P)`` weight (channel-major columns ``ch * P + p``), which
    ``state_dict`` writes and ``load_state_dict`` reads, in either layout.
    """

    def __init__(self, n_positions: int, out: int) -> None:
        super().__init__(CHAR_CHANNELS * n_positions, out)
        self.n_positions = n_positions
        self.compact = False
        """Whether the weight is collapsed (else it is nn.Linear's)."""
        self.frozen = False
        """Whether new positions are used for the call only, even in a recorded forward (:func:`layout_frozen`)."""
        for name in ("initial", "initial_sum"):  # allocated by `collapse`
            self.register_buffer(name, torch.empty(0), persistent=False)
        self.register_buffer("live", torch.empty(0, dtype=torch.long), persistent=False)
        self.register_buffer("collapsed", torch.ones(n_positions, dtype=torch.bool), persistent=False)
        self._optimizer: weakref.ref[torch.optim.Optimizer] | None = None
        _LAYERS[id(self.weight)] = self

    def collapse(self) -> nn.Parameter:
        """Collapse every position's column (none is live yet; the function is unchanged) and return the weight, a new
        parameter; a no-op on a collapsed layer."""
        if not self.compact:
            w = self.weight.detach()
            self.initial = torch.empty(self.out_features, self.n_positions, CHAR_CHANNELS, dtype=w.dtype,
                                       device=w.device)
            self.initial_sum = torch.empty(self.out_features, CHAR_CHANNELS, dtype=w.dtype, device=w.device)
            self.compact = True
            self._set_dense(w, self.live)
        return self.weight

    # --- the two layouts -----------------------------------------------------------------------------------------
    @property
    def n_collapsed(self) -> int:
        """Positions whose columns are collapsed into ``delta``."""
        return self.n_positions - int(self.live.numel())

    @property
    def grad_scale(self) -> float:
        """``sqrt(n_collapsed)`` (1 when nothing is collapsed): ``delta``'s stored gradient over one column's."""
        return math.sqrt(self.n_collapsed) if self.n_collapsed else 1.0

    def _positions(self, t: torch.Tensor, rest: torch.Tensor) -> torch.Tensor:
        """(out, P, C): the compact `t` (``weight``'s shape) per position: live columns from `t`, every other one
        `rest` + `t`'s last column."""
        full = rest + t[:, -1:]
        full[:, self.live] = t[:, :-1]
        return full

    def dense_weight(self) -> torch.Tensor:
        """The dense layer's (out, C * P) weight, channel-major like the flattened embedding of the dense encoder."""
        w = self.weight.detach()
        if not self.compact:
            return w.clone()
        return self._positions(w, self.initial).transpose(1, 2).reshape(self.out_features, self.in_features)

    def dense_state(self, t: torch.Tensor) -> torch.Tensor:
        """An optimizer state tensor of ``weight``'s shape (Adam's moments) as the dense layer's (out, C * P)."""
        full = self._positions(t, torch.zeros_like(self.initial))
        return full.transpose(1, 2).reshape(self.out_features, self.in_features)

    def compact_state(self, dense: torch.Tensor) -> torch.Tensor:
        """The inverse of :meth:`dense_state` for a dense state whose collapsed columns are all equal."""
        per_position = dense.reshape(self.out_features, CHAR_CHANNELS, self.n_positions).transpose(1, 2)
        shared = per_position[:, self.collapsed][:, :1] if self.n_collapsed else torch.zeros_like(per_position[:, :1])
        return torch.cat([per_position[:, self.live], shared], 1).contiguous()

    def _set_dense(self, dense: torch.Tensor, live: torch.Tensor) -> None:
        """Lay out the dense (out, C * P) weight `dense` with `live` positions live and ``delta`` zero (the
        collapsed columns' ``initial`` becomes their dense weights)."""
        per_position = dense.reshape(self.out_features, CHAR_CHANNELS, self.n_positions).transpose(1, 2)
        with torch.no_grad():
            self.initial.copy_(per_position)
            self.live = live.to(self.initial.device)
            self.collapsed.fill_(True)
            self.collapsed[self.live] = False
            self.initial_sum.copy_(self.initial[:, self.collapsed].sum(1))
            w = torch.cat([self.initial[:, self.live], torch.zeros_like(self.initial[:, :1])], 1)
        self._install(w, None)

    def _install(self, data: torch.Tensor, expand: Any) -> None:
        """Make `data` the weight. Of another shape, it is a new parameter (an autograd graph still holding the old
        one keeps its shapes) that takes the old one's place in the attached optimizer, whose state and the gradient
        are mapped by `expand` (None: dropped)."""
        old = self.weight
        if data.shape == old.shape:
            old.data = data.contiguous()
            return
        new = nn.Parameter(data.contiguous(), requires_grad=old.requires_grad)
        if old.grad is not None and expand is not None:
            new.grad = expand(old.grad, True)
        self.weight = new
        _LAYERS[id(new)] = self
        opt = self._optimizer() if self._optimizer is not None else None
        if opt is None or not any(p is old for group in opt.param_groups for p in group["params"]):
            return  # e.g. a copy of the layer, whose optimizer is another layer's
        for group in opt.param_groups:
            group["params"] = [new if p is old else p for p in group["params"]]
        state = opt.state.pop(old, {})
        if state and expand is not None:  # Adam's moments (3-d); `step` is shared
            opt.state[new] = {k: expand(v, False) if torch.is_tensor(v) and v.dim() == 3 else v
                              for k, v in state.items()}

    def relayout(self, live: torch.Tensor) -> None:
        """Make exactly the positions `live` (sorted) live, keeping the function; the attached optimizer's state of
        the weight is dropped (:meth:`BlankCollapsingAdam.load_state_dict` loads it next)."""
        self.collapse()
        self._set_dense(self.dense_weight(), live)

    def materialize(self, positions: torch.Tensor) -> None:
        """Give the collapsed `positions` (long, sorted) columns of their own, ``initial + delta``, with the shared
        column's Adam state and gradient: exact, since every collapsed column has had the same gradients."""
        k, root_before = int(positions.numel()), self.grad_scale
        w = self.weight.detach()
        with torch.no_grad():
            data = torch.cat([w[:, :-1], self.initial[:, positions] + w[:, -1:], w[:, -1:]], 1)
            self.live = torch.cat([self.live, positions])
            self.collapsed[positions] = False
            self.initial_sum.copy_(self.initial[:, self.collapsed].sum(1))
        root_after = self.grad_scale

        def expand(t: torch.Tensor, is_grad: bool) -> torch.Tensor:
            """The shared column's state copied to the new columns; a stored gradient is sqrt(n) times one column's."""
            one = t[:, -1:] / root_before if is_grad else t[:, -1:]
            return torch.cat([t[:, :-1], one.expand(-1, k, -1), one * root_after if is_grad else one], 1)

        self._install(data, expand)

    # --- the function ---------------------------------------------------------------------------------------------
    def forward(self, x: torch.Tensor, embed: nn.Embedding, embed_bias: torch.Tensor) -> torch.Tensor:
        """``W h + bias`` (B, out) of the chars `x` (B, P) long, embedded by ``relu(embed(x) + embed_bias)``.

        A collapsed position that is not blank in `x` is materialized first when gradients are being recorded (a
        training batch); without autograd (rollouts, evaluation) or in a :func:`layout_frozen` block it is used from
        ``initial + delta`` for this call only, so the layout changes only where a training step will see the
        position."""
        if not self.compact:
            h = torch.relu(_CharsLookup.apply(x, embed.weight) + embed_bias)  # (B, P, C)
            return super().forward(h.transpose(1, 2).flatten(1))  # channel-major, as the dense encoder
        c = torch.relu(embed.weight[BLANK_CHAR] + embed_bias)  # (C,): every blank position's embedding
        new = ((x != BLANK_CHAR).any(0) & self.collapsed).nonzero().squeeze(1)
        if new.numel() and torch.is_grad_enabled() and not self.frozen:
            self.materialize(new)
            new = new[:0]
        live, w, n = self.live, self.weight, self.n_collapsed
        k = int(live.numel())
        w_live = w[:, :k].reshape(self.out_features, k * CHAR_CHANNELS)  # a view: the live columns are contiguous
        delta = w[:, k]
        blank_sum = self.initial_sum + _Multiplicity.apply(delta, n) if n else self.initial_sum
        if new.numel():  # inference (or a frozen layout): the new positions' columns for this call
            live = torch.cat([live, new])
            extra = self.initial[:, new] + delta.detach().unsqueeze(1)
            w_live = torch.cat([w_live, extra.reshape(self.out_features, -1)], 1)
            blank_sum = blank_sum - self.initial[:, new].sum(1) - delta * new.numel()
        h = torch.relu(_CharsLookup.apply(x.index_select(1, live), embed.weight) + embed_bias)  # (B, k, C)
        return torch.addmm(torch.mv(blank_sum, c) + self.bias, h.flatten(1), w_live.T)

    # --- the dense layer's state_dict -----------------------------------------------------------------------------
    def _save_to_state_dict(self, destination: dict[str, Any], prefix: str, keep_vars: bool) -> None:
        if not self.compact:
            return super()._save_to_state_dict(destination, prefix, keep_vars)
        destination[prefix + "weight"] = self.dense_weight()
        destination[prefix + "bias"] = self.bias if keep_vars else self.bias.detach()

    def _load_from_state_dict(self, state_dict: dict[str, Any], prefix: str, local_metadata: Any, strict: bool,
                              missing_keys: list[str], unexpected_keys: list[str], error_msgs: list[str]) -> None:
        if not self.compact:
            return super()._load_from_state_dict(state_dict, prefix, local_metadata, strict, missing_keys,
                                                 unexpected_keys, error_msgs)
        for name, shape in (("weight", (self.out_features, self.in_features)), ("bias", (self.out_features,))):
            key = prefix + name
            if key not in state_dict:
                missing_keys.append(key)
            elif tuple(state_dict[key].shape) != shape:
                error_msgs.append(f"size mismatch for {key}: copying a param with shape "
                                  f"{tuple(state_dict[key].shape)}, the dense layer's is {shape}")
        if any(k in missing_keys for k in (prefix + "weight", prefix + "bias")) or error_msgs:
            return
        with torch.no_grad():
            self.bias.copy_(state_dict[prefix + "bias"])
        self._set_dense(state_dict[prefix + "weight"].to(self.initial), self.live)  # the layout is kept

    def _apply(self, fn: Any, recurse: bool = True) -> BlankCollapsedLinear:
        out = super()._apply(fn, recurse)
        _LAYERS[id(self.weight)] = self  # in case the conversion replaced the parameter
        return out

    # --- pickling (a mid-stage snapshot, growlib.snapshots: the layout and Adam state exactly as they are) -------
    def __getstate__(self) -> dict[str, Any]:
        opt = self._optimizer() if self._optimizer is not None else None
        return {**self.__dict__, "_optimizer": opt}  # the optimizer itself: a weak reference does not pickle

    def __setstate__(self, state: dict[str, Any]) -> None:
        opt = state.pop("_optimizer")
        super().__setstate__(state)
        self._optimizer = weakref.ref(opt) if opt is not None else None
        _LAYERS[id(self.weight)] = self

    def extra_repr(self) -> str:
        if not self.compact:
            return super().extra_repr() + ", not collapsed"
        return (f"in_features={self.in_features}, out_features={self.out_features}, live={int(self.live.numel())}, "
                f"collapsed={self.n_collapsed}")


@contextlib.contextmanager
def layout_frozen(module: nn.Module) -> Iterator[None]:
    """Within the block, no :class:`BlankCollapsedLinear` of `module` materializes a position (a forward that records
    gradients uses new positions for the call only, as inference does): for computations that must leave a training
    run as it was, such as counting FLOPs on random chars (:func:`growlib.perf.minibatch_flops`)."""
    layers = [m for m in module.modules() if isinstance(m, BlankCollapsedLinear)]
    before = [layer.frozen for layer in layers]
    for layer in layers:
        layer.frozen = True
    try:
        yield
    finally:
        for layer, was in zip(layers, before, strict=True):
            layer.frozen = was


class BlankCollapsingAdam(torch.optim.Adam):
    """torch's Adam for a policy with a :class:`BlankCollapsedLinear`: before each step the collapsed columns' stored
    gradient ``sqrt(n) G`` (already clipped with the others) becomes ``G``, each column's; the state dict is the dense
    layer's, and loading one collapses the columns whose Adam moments are equal (those that were collapsed)."""

    def __init__(self, params: Any, **kwargs: Any) -> None:
        groups = list(params)
        if groups and not isinstance(groups[0], dict):
            groups = [{"params": groups}]
        groups = [{**g, "params": list(g["params"])} for g in groups]
        for g in groups:
            if g.get("weight_decay", kwargs.get("weight_decay", 0)) and any(_layer_of(p) for p in g["params"]):
                raise ValueError("BlankCollapsingAdam: weight decay would not act on the collapsed columns alike; use "
                                 "weight_decay=0 (PPO's)")
        layers = [layer for g in groups for layer in map(_layer_of, g["params"]) if layer is not None]
        for g in groups:  # the layers' weights, collapsed (new parameters)
            g["params"] = [layer.collapse() if (layer := _layer_of(p)) is not None else p for p in g["params"]]
        super().__init__(groups, **kwargs)
        for layer in layers:
            layer._optimizer = weakref.ref(self)

    def _collapsed(self) -> list[tuple[int, nn.Parameter, BlankCollapsedLinear]]:
        """(index in the state dict, parameter, layer) of every collapsed weight this optimizer steps."""
        params = [p for group in self.param_groups for p in group["params"]]
        layers = [_layer_of(p) for p in params]
        return [(i, p, layer) for i, (p, layer) in enumerate(zip(params, layers, strict=True)) if layer is not None]

    @torch.no_grad()
    def step(self, closure: Any = None) -> Any:
        for _, p, layer in self._collapsed():
            if p.grad is not None:
                p.grad[:, -1].div_(layer.grad_scale)
        return super().step(closure)

    def state_dict(self) -> dict[str, Any]:
        sd = super().state_dict()
        state = dict(sd["state"])
        for i, _, layer in self._collapsed():
            if i in state:
                state[i] = {k: layer.dense_state(v) if torch.is_tensor(v) and v.dim() == 3 else v
                            for k, v in state[i].items()}
        return {**sd, "state": state}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        state = dict(state_dict["state"])
        for i, _, layer in self._collapsed():
            if i not in state:
                continue
            moments = [v for v in state[i].values() if torch.is_tensor(v) and v.dim() == 2]
            layer.relayout(_differing_positions(layer, moments))
            state[i] = {k: layer.compact_state(v.to(layer.initial)) if torch.is_tensor(v) and v.dim() == 2 else v
                        for k, v in state[i].items()}
        super().load_state_dict({**state_dict, "state": state})


def _differing_positions(layer: BlankCollapsedLinear, moments: list[torch.Tensor]) -> torch.Tensor:
    """(k,) long, sorted: the positions whose dense Adam moments differ from the most common ones (the collapsed
    positions share theirs bit for bit)."""
    per_position = torch.cat([m.reshape(layer.out_features, CHAR_CHANNELS, layer.n_positions) for m in moments], 1)
    rows = per_position.permute(2, 0, 1).reshape(layer.n_positions, -1)
    _, inverse, counts = torch.unique(rows, dim=0, return_inverse=True, return_counts=True)
    return (inverse != counts.argmax()).nonzero().squeeze(1).to(layer.initial.device)


class CharsEncoder(nn.Module):
    """MiniHack preprocessing: one-hot(256) -> 1x1 conv (2 ch) + ReLU -> flatten -> Linear + ReLU.

    One-hot followed by a 1x1 convolution is an embedding lookup plus bias:
    ``conv(onehot(c))[k] = W[k, c] + b[k]``. The lookup is exact and skips the 256-channel tensor. ``sparse`` makes
    ``proj`` a :class:`BlankCollapsedLinear` (train it with :class:`BlankCollapsingAdam`); parameters, their names and
    initialisation are those of the dense encoder.
    """

    def __init__(self, grid: tuple[int, int] = (21, 79), out: int = 512, sparse: bool = False) -> None:
        super().__init__()
        self.grid = grid
        self.sparse = sparse
        self.embed = nn.Embedding(N_CHARS, CHAR_CHANNELS)  # == conv.weight[:, :, 0, 0].T
        self.embed_bias = nn.Parameter(torch.empty(CHAR_CHANNELS))  # == conv.bias
        positions = grid[0] * grid[1]
        self.proj: nn.Module = (BlankCollapsedLinear(positions, out) if sparse
                                else nn.Linear(CHAR_CHANNELS * positions, out))
        # Initialise like the Conv2d(256, 2, 1) it replaces (fan_in = 256): PyTorch's default
        # conv init gives weight and bias U(-1/sqrt(fan_in), 1/sqrt(fan_in)). (kaiming_uniform_ on
        # the (256, 2) embedding table would take fan_in = 2 and draw 11x too wide.)
        bound = 1 / math.sqrt(N_CHARS)
        nn.init.uniform_(self.embed.weight, -bound, bound)
        nn.init.uniform_(self.embed_bias, -bound, bound)

    @property
    def out_features(self) -> int:
        """Output width."""
        return int(self.proj.out_features)

    def forward(self, chars: torch.Tensor) -> torch.Tensor:  # (B, 21, 79) float or int
        if self.sparse:
            return torch.relu(self.proj(chars.long().flatten(1), self.embed, self.embed_bias))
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

