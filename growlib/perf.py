"""Speed knobs and FLOP accounting for PPO on this 2-core CPU machine.

What is here and why (numbers from ``benchmarks/throughput.py`` and its profiles):

- :func:`configure_torch`: torch intra-/inter-op threads. One trial alone uses 2 threads (the
  machine has 2 cores); two HPO trials side by side use 1 each (MACHINE-FACTS: 1.4-1.9x the total
  throughput of one 2-thread trial).
- :func:`adam_kwargs`: SB3's PPO default Adam (``eps=1e-5``), fused (one kernel for all of a
  step's element-wise work). PyTorch picks the per-tensor loop on CPU by default (~8 separate
  element-wise kernels per tensor: 40% of a Room minibatch); the multi-tensor ("foreach") path is
  bit-identical to it, the fused one differs in the last bit (~1e-7 relative per step: the same
  algorithm, another rounding order) and took 0.9 ms instead of 6 ms per Room minibatch. Since
  computation version 2 (``growlib.specs.COMPUTATION_VERSION``) runs use the fused path.
- :func:`fast_numerics`: denormals flushed to zero. Adam's second moments decay into subnormal
  floats, whose ``sqrt`` ran 23x slower than on normal ones (7 ms vs 0.3 ms per 425k elements); a
  subnormal moment (< 1.2e-38) is below anything that can change a parameter at eps 1e-5.
- :func:`count_flops`, :func:`minibatch_flops`, :func:`update_flops`: matmul FLOPs as counted by
  :class:`torch.utils.flop_counter.FlopCounterMode` (Linear / conv / bmm; element-wise ops,
  embedding lookups and the optimizer step count 0), for benchmarks and compute accounting.
- :func:`matmul_flops_per_s`: the float32 matmul FLOP/s of one shape, the compute limit
  against which update FLOP/s are reported.
- :func:`resolve_device`: the run setting ``device`` (``auto`` | ``cpu`` | ``cuda``) as a torch device.
  It is how a run is executed, not what it computes, so it is no part of a run's key.

The embedding-backward speed-up (a weighted ``bincount`` instead of
``embedding_dense_backward``, exact) lives next to the encoder in :mod:`growlib.nets`, and so does the sparse chars
input layer (``chars_input="sparse"``, issue 28: the input layer computed on the screen positions that vary only, its
blank columns' sum cached for inference between optimizer steps); it is part of a run's identity
(:attr:`growlib.specs.RunSpec.chars_input`), since it rounds differently. With it, a full-width Room update is bound by
the element-wise passes over the input layer's 1.7M weights (its gradient, global-norm clipping, Adam), not by
matmuls (``benchmarks/room_speed.py`` prints the clipping and Adam seconds).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import torch
from torch import nn
from torch.utils.flop_counter import FlopCounterMode

from growlib.chars import layout_frozen

if TYPE_CHECKING:  # torch only at import: benchmarks/gpu_check.py runs growlib.nets / morph without SB3
    from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm

SB3_ADAM_EPS = 1e-5
"""SB3's ActorCriticPolicy uses Adam(eps=1e-5) when no optimizer_kwargs are given."""

DEVICES: tuple[str, ...] = ("auto", "cpu", "cuda")
"""The run setting ``device``: where a run's networks live (envs always step on the CPU)."""


def check_device(device: str) -> str:
    """`device` if it is one of :data:`DEVICES` (one clear ValueError otherwise); nothing is resolved."""
    if device not in DEVICES:
        raise ValueError(f"unknown device {device!r}; valid: {', '.join(DEVICES)}")
    return device


def resolve_device(device: str | torch.device = "cpu") -> torch.device:
    """The torch device of the run setting `device`: ``auto`` is CUDA if available, else the CPU.

    ``cuda`` without a usable GPU raises (SB3 would silently fall back to the CPU). A ``torch.device``
    is returned as is (the tests build networks on ``meta``, which stands in for a GPU).
    """
    if isinstance(device, torch.device):
        return device
    if check_device(device) == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device == "cuda" and not torch.cuda.is_available():
        raise RuntimeError("device='cuda' but torch sees no CUDA GPU here (CUDA_VISIBLE_DEVICES, driver?); "
                           "use device='cpu' or 'auto'")
    return torch.device(device)


RUN_THREADS = 1
"""Torch threads of every training run (HPO trials, fixed runs, replication runs), serial or on Dask: a run's
bits depend on the thread count (the order of matmul reductions), so results never depend on how many workers,
cores or ``OMP_NUM_THREADS`` a machine has; parallelism is across runs (processes), not inside one."""


def configure_torch(threads: int, interop_threads: int | None = None) -> None:
    """Set torch's intra-op threads to `threads` and (once per process, if possible) its
    inter-op threads to `interop_threads` (default: `threads`)."""
    if threads < 1:
        raise ValueError(f"threads must be >= 1, got {threads}")
    torch.set_num_threads(threads)
    interop = threads if interop_threads is None else interop_threads
    if torch.get_num_interop_threads() != interop:
        try:  # allowed only before the first inter-op parallel work of the process
            torch.set_num_interop_threads(interop)
        except RuntimeError:
            pass


def adam_kwargs(fused: bool = True) -> dict[str, Any]:
    """``optimizer_kwargs`` for SB3 policies: SB3's default Adam (eps 1e-5), fused (default: the study's,
    since computation version 2) or multi-tensor (``fused=False``: bit-identical to SB3's default)."""
    return {"eps": SB3_ADAM_EPS, "fused": True} if fused else {"eps": SB3_ADAM_EPS, "foreach": True}


def fast_numerics() -> None:
    """Flush denormal floats to zero in this process (see the module docstring); every stage sets it."""
    torch.set_flush_denormal(True)


def count_flops(fn: Callable[..., Any] | nn.Module, inputs: Sequence[Any], backward: bool = False) -> int:
    """Matmul FLOPs of ``fn(*inputs)`` (plus the backward of the sum of its output if
    `backward`), as counted by FlopCounterMode (a Linear(k, n) on m rows: 2*m*k*n forward)."""
    with FlopCounterMode(display=False) as counter:
        out = fn(*inputs)
        if backward:
            (out if isinstance(out, torch.Tensor) else out[0]).sum().backward()
    return int(counter.get_total_flops())


def _obs_batch(model: OnPolicyAlgorithm, batch_size: int) -> torch.Tensor:
    space = model.observation_space
    gen = torch.Generator().manual_seed(0)
    low = torch.as_tensor(space.low, dtype=torch.float32)
    high = torch.as_tensor(space.high, dtype=torch.float32)
    if space.dtype.kind in "ui":  # e.g. MiniHack chars 0..255: integers stored as float32
        u = torch.rand((batch_size, *space.shape), generator=gen)
        return torch.floor(low + u * (high - low + 1)).clamp(max=high)
    return torch.randn((batch_size, *space.shape), generator=gen)


def minibatch_flops(model: OnPolicyAlgorithm, batch_size: int | None = None) -> int:
    """Matmul FLOPs of one PPO minibatch: ``evaluate_actions`` forward + loss backward.

    The loss is a stand-in (``-(values + log_prob + entropy).mean()``) that reaches every
    matmul that PPO's loss reaches. Parameters, gradients, a sparse input layer's live columns
    (:func:`growlib.chars.layout_frozen`) and torch's global RNG are left as they were, so counting does not change
    a training run.
    """
    policy = model.policy
    b = int(batch_size or model.batch_size)
    obs = _obs_batch(model, b).to(policy.device)
    with torch.no_grad():  # the mode, not a sample: no draw from the CPU's or a GPU's global RNG
        actions = policy.get_distribution(obs).mode()
    saved = [None if p.grad is None else p.grad.clone() for p in policy.parameters()]
    was_training = policy.training
    policy.set_training_mode(True)

    def step(o: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        values, log_prob, entropy = policy.evaluate_actions(o, a)
        ent = entropy if entropy is not None else -log_prob
        return -(values.flatten() + log_prob + ent).mean()

    try:
        with layout_frozen(policy):
            flops = count_flops(step, (obs, actions), backward=True)
    finally:
        for p, g in zip(policy.parameters(), saved, strict=True):
            p.grad = g
        policy.set_training_mode(was_training)
    return flops


def update_flops(model: OnPolicyAlgorithm) -> int:
    """Matmul FLOPs of one PPO update (``n_epochs`` passes over ``n_steps * n_envs`` samples in
    minibatches of ``batch_size``; SB3 keeps the last, partial minibatch)."""
    n = model.n_steps * model.n_envs
    full, rest = divmod(n, model.batch_size)
    per_epoch = full * minibatch_flops(model) + (minibatch_flops(model, rest) if rest else 0)
    return int(model.n_epochs * per_epoch)


def rollout_flops_per_step(model: OnPolicyAlgorithm) -> int:
    """Matmul FLOPs of the policy's forward pass for one vector-env step (``n_envs`` rows)."""
    obs = _obs_batch(model, model.n_envs).to(model.policy.device)
    with torch.no_grad():
        return count_flops(lambda o: model.policy(o)[0], (obs,))


def matmul_flops_per_s(m: int, k: int, n: int, threads: int | None = None, seconds: float = 0.3) -> float:
    """Best-of-3 float32 FLOP/s of ``(m, k) @ (k, n)`` (2*m*k*n FLOPs) on `threads` threads."""
    old = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(threads)
    try:
        gen = torch.Generator().manual_seed(0)
        a, b = torch.randn(m, k, generator=gen), torch.randn(k, n, generator=gen)
        out = torch.empty(m, n)
        torch.mm(a, b, out=out)  # warm-up
        t0 = time.perf_counter()
        torch.mm(a, b, out=out)
        reps = max(1, math.ceil(seconds / 3 / max(time.perf_counter() - t0, 1e-7)))
        best = math.inf
        for _ in range(3):
            t0 = time.perf_counter()
            for _ in range(reps):
                torch.mm(a, b, out=out)
            best = min(best, (time.perf_counter() - t0) / reps)
        return 2.0 * m * k * n / best
    finally:
        torch.set_num_threads(old)
