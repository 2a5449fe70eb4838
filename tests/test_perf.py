"""Known answers for growlib.perf and equivalence proofs for the speed changes in growlib.nets."""

from __future__ import annotations

import torch
from torch import nn

from growlib import perf
from growlib.chars import CharsEncoder
from growlib.nets import Arch, NetSpec, build_ppo
from growlib.params import PPOParams


def test_configure_torch_sets_threads() -> None:
    old = torch.get_num_threads()
    try:
        perf.configure_torch(1)
        assert torch.get_num_threads() == 1
        perf.configure_torch(2)
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(old)


def test_count_flops_linear_is_2mkn() -> None:
    m, k, n = 7, 13, 5
    lin = nn.Linear(k, n)
    x = torch.randn(m, k)
    assert perf.count_flops(lin, (x,)) == 2 * m * k * n
    # backward: weight gradient (2mkn) and, as x requires grad, input gradient (2mkn)
    assert perf.count_flops(lin, (x.requires_grad_(),), backward=True) == 6 * m * k * n


def test_matmul_flops_per_s_counts_2mkn_per_product(monkeypatch) -> None:
    """FLOP/s = 2*m*k*n / the best time of one product: with a fake clock that advances 1 s per product, a
    (4, 8) @ (8, 2) product must give exactly 2*4*8*2 = 128 FLOP/s."""
    clock = iter(range(10_000))
    monkeypatch.setattr(perf.time, "perf_counter", lambda: float(next(clock)))
    assert perf.matmul_flops_per_s(4, 8, 2, threads=1, seconds=0.0) == 2 * 4 * 8 * 2


def _adam_run(**kw) -> list[torch.Tensor]:
    gen = torch.Generator().manual_seed(1)
    params = [nn.Parameter(torch.randn(s, generator=gen)) for s in ((64, 33), (64,), (8, 64), (1,))]
    opt = torch.optim.Adam(params, lr=3e-3, **kw)
    for _ in range(25):
        for p in params:
            p.grad = torch.randn(p.shape, generator=gen)
        opt.step()
    return [p.detach() for p in params]


def test_foreach_adam_is_bit_identical_to_default() -> None:
    ref = _adam_run(eps=perf.SB3_ADAM_EPS)
    fast = _adam_run(**perf.adam_kwargs(fused=False))
    assert all(torch.equal(a, b) for a, b in zip(ref, fast, strict=True))


def test_fused_adam_is_sb3s_adam_up_to_rounding() -> None:
    """The study's Adam (fused) is SB3's default Adam (eps 1e-5) but for the last bits: 25 steps stay within
    float32 rounding of the per-tensor loop, and it is really the fused kernel."""
    assert perf.adam_kwargs() == {"eps": perf.SB3_ADAM_EPS, "fused": True}
    ref = _adam_run(eps=perf.SB3_ADAM_EPS)
    fused = _adam_run(**perf.adam_kwargs())
    for a, b in zip(ref, fused, strict=True):
        torch.testing.assert_close(b, a, rtol=1e-5, atol=1e-6)
    assert any(not torch.equal(a, b) for a, b in zip(ref, fused, strict=True))  # not the same kernel


def test_fast_numerics_flushes_denormals() -> None:
    torch.set_flush_denormal(False)
    tiny = torch.tensor([1e-40])  # subnormal in float32
    assert (tiny * 1.0).item() != 0.0
    perf.fast_numerics()  # left on, as in every training process
    assert (tiny * 1.0).item() == 0.0


def _room_chars(batch: int, gen: torch.Generator) -> torch.Tensor:
    # like a MiniHack map: mostly blanks (32), a 10x10 room of '.', '#'-like walls, '@' and '>'
    chars = torch.full((batch, 21, 79), 32)
    chars[:, 6:18, 33:45] = 45
    chars[:, 7:17, 34:44] = 46
    chars[:, 10, 40], chars[:, 12, 36] = 64, 62
    noise = torch.rand(chars.shape, generator=gen) < 0.01
    return torch.where(noise, torch.randint(0, 256, chars.shape, generator=gen), chars)


def test_chars_lookup_matches_embedding_exactly() -> None:
    gen = torch.Generator().manual_seed(0)
    torch.manual_seed(0)
    enc = CharsEncoder(out=16)
    chars = _room_chars(64, gen).float()
    out = enc(chars)
    grad_out = torch.randn(out.shape, generator=gen)
    out.backward(grad_out)
    fast = [p.grad.clone() for p in enc.parameters()]
    enc.zero_grad()
    # reference: the plain nn.Embedding path
    h = torch.relu(enc.embed(chars.long()) + enc.embed_bias).permute(0, 3, 1, 2).flatten(1)
    ref_out = torch.relu(enc.proj(h))
    ref_out.backward(grad_out)
    assert torch.equal(out, ref_out)
    assert all(torch.equal(a, p.grad) for a, p in zip(fast, enc.parameters(), strict=True))


def test_update_flops_ant_known_answer() -> None:
    model = build_ppo("Ant", Arch.static(1, 64), PPOParams.for_env("Ant", n_steps=64, n_envs=1, batch_size=32))
    obs, act, w = 27, model.action_space.shape[0], 64
    fwd = 2 * (obs * w + w * w + 2 * w * w + w * act + w * 1)  # embed, extractor, pi/vf heads, outputs
    bwd = 2 * fwd - 2 * obs * w  # no input gradient for the observation
    rng = torch.get_rng_state()
    assert perf.minibatch_flops(model) == 32 * (fwd + bwd)
    assert perf.update_flops(model) == model.n_epochs * 2 * 32 * (fwd + bwd)
    assert torch.equal(rng, torch.get_rng_state())  # counting does not disturb training's RNG
    assert all(p.grad is None for p in model.policy.parameters())


def test_fast_path_learns_bit_identically(monkeypatch) -> None:
    """build_ppo (with foreach Adam) + bincount embedding backward == SB3 defaults + nn.Embedding."""
    params = PPOParams.for_env("Room-Random-10x10", n_steps=32, n_envs=2, batch_size=16, n_epochs=2)
    import growlib.nets as nets

    monkeypatch.setattr(nets, "adam_kwargs", lambda: perf.adam_kwargs(fused=False))  # bit-identical Adam
    fast = build_ppo("Room-Random-10x10", Arch.static(1, 32), params, seed=3)
    fast.learn(64)
    monkeypatch.undo()

    def reference_forward(self: CharsEncoder, chars: torch.Tensor) -> torch.Tensor:
        h = torch.relu(self.embed(chars.long()) + self.embed_bias)
        return torch.relu(self.proj(h.permute(0, 3, 1, 2).flatten(1)))

    kwargs = NetSpec.for_env("Room-Random-10x10", Arch.static(1, 32)).policy_kwargs()
    kwargs.pop("optimizer_kwargs")
    monkeypatch.setattr(NetSpec, "policy_kwargs", lambda self: kwargs)
    monkeypatch.setattr(CharsEncoder, "forward", reference_forward)
    ref = build_ppo("Room-Random-10x10", Arch.static(1, 32), params, seed=3)
    assert ref.policy.optimizer.defaults["foreach"] is None
    ref.learn(64)
    for (name, a), b in zip(fast.policy.state_dict().items(), ref.policy.state_dict().values(), strict=True):
        assert torch.equal(a, b), name
