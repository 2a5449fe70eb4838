"""GPU check (issue 19): growlib's networks on a CUDA device, against the same on the CPU.

1. **Morphisms on the device** (the pass / fail part). On the Room network (``CharsEncoder`` -> ``GrowableMLP``)
   fed real Room observations recorded here (``benchmarks/data/room_obs.npz``, so the GPU machine needs no NLE):
   Net2DeeperNet is bit-identical (max |diff| == 0), Net2WiderNet at noise 0 is within 1e-5, and the grown
   networks stay on the device. Also checked: the embedding lookup's custom backward (a weighted ``bincount``)
   on the device agrees with the CPU's. Reported, not checked: device vs CPU outputs of one network.
2. **A full-width PPO update**: the Room policy at width 512 (heads as SB3's ``MlpPolicy`` builds them: one
   512-wide Tanh layer each) with extractor depth 1 and 4; PPO's clipped loss, backward, gradient clipping and
   Adam (growlib's kwargs) over minibatches of 64 of the recorded observations. Printed: samples/s and env
   steps/s of PPO updates with 10 epochs, on the device and on the CPU (all threads and 1 thread, as a Dask
   worker runs), the ratio, and whether two runs on the device give identical parameters.
3. **One tiny HPO** (scale ci, ``deeper-room-random/grown-d2``, one PPO seed), if stable-baselines3,
   gymnasium, SMAC and NLE import: trained once on the device and once on the CPU, in separate temporary
   folders (their run keys are equal: the device is not part of a run's identity). Trial costs are printed
   side by side with their differences; a live PPO agent is grown on the device as well (deeper: outputs
   identical; wider at noise 0: within 1e-5; Adam state on the device). Without those packages: skipped.

Parts 1 and 2 need only torch and numpy (and ``growlib.nets`` / ``growlib.morph``, which import without SB3).

Usage::

    python benchmarks/gpu_check.py                          # on a machine with CUDA (default --device cuda)
    python benchmarks/gpu_check.py --device cpu --quick     # the CPU smoke test of tests/test_device.py
    python benchmarks/gpu_check.py --record                 # re-record the observations (needs NLE)

Exit status: 1 if a check fails (morphism, device placement, embedding backward), 2 on bad arguments, else 0.
"""

from __future__ import annotations

import argparse
import copy
import math
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import torch  # noqa: E402
from torch import nn  # noqa: E402

from growlib.morph import net2deeper, net2wider  # noqa: E402
from growlib.chars import CharsEncoder  # noqa: E402
from growlib.nets import Arch, GrowableMLP  # noqa: E402
from growlib.perf import adam_kwargs  # noqa: E402

DATA = Path(__file__).resolve().parent / "data" / "room_obs.npz"
ROOM = "Room-Random-10x10"
N_OBS = 512  # recorded observations: the rollout of part 2 (8 minibatches of 64)
N_ACTIONS = 8  # MiniHack's compass actions
WIDER_TOL = 1e-5  # Net2WiderNet at noise 0: float32 re-association of the split units' sums
GRAD_RTOL = 1e-4  # embedding gradient, device vs CPU, relative to its largest entry (float32 sums of ~1e5 terms)


class Report:
    """Checks (pass / fail) and notes, printed as they come and summarised at the end."""

    def __init__(self) -> None:
        self.failed: list[str] = []
        self.passed = 0

    def check(self, ok: bool, what: str) -> None:
        print(f"  [{'ok' if ok else 'FAIL'}] {what}")
        if ok:
            self.passed += 1
        else:
            self.failed.append(what)

    @staticmethod
    def note(what: str) -> None:
        print(f"  {what}")


def record(path: Path = DATA, n: int = N_OBS) -> None:
    """Record `n` Room observations (random actions, held-out seed stream 0) to `path` (needs NLE)."""
    from growlib.envs import collect_observations

    chars = collect_observations(ROOM, n, "heldout", seed=0)  # (n, 21, 79) uint8
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, chars=chars, env=np.array(ROOM))
    print(f"recorded {chars.shape} {chars.dtype} observations of {ROOM} to {path}")


def load_observations(path: Path = DATA) -> torch.Tensor:
    """The recorded observations (N, 21, 79) as float32, as SB3 hands them to the policy."""
    with np.load(path) as d:
        return torch.as_tensor(d["chars"]).float()


def room_network(width: int, depth: int, grid: tuple[int, int], seed: int = 0) -> tuple[CharsEncoder, GrowableMLP]:
    """The Room network's preprocessing and extractor (width `width`, `depth` layers), on the CPU."""
    torch.manual_seed(seed)
    return CharsEncoder(grid, width), GrowableMLP(width, Arch.static(depth, width).sizes)


def _on(module: nn.Module, device: torch.device) -> bool:
    return all(p.device.type == device.type for p in module.parameters())


def _max_diff(a: torch.Tensor, b: torch.Tensor) -> float:
    return (a.float().cpu() - b.float().cpu()).abs().max().item()


# --- part 1 -------------------------------------------------------------------------------------------------------


def check_morphisms(obs: torch.Tensor, device: torch.device, width: int, depths: list[int], rep: Report) -> None:
    """Net2DeeperNet / Net2WiderNet (noise 0) on the device, fed the Room network's features of `obs`."""
    x = obs.to(device)  # observations move once, as SB3 moves each vector step's
    for depth in depths:
        enc_cpu, mlp_cpu = room_network(width, depth, tuple(obs.shape[1:]))  # type: ignore[arg-type]
        enc, mlp = copy.deepcopy(enc_cpu).to(device), copy.deepcopy(mlp_cpu).to(device)
        with torch.no_grad():
            y_cpu = mlp_cpu(enc_cpu(obs))
            feats = enc(x)
            y0 = mlp(feats)
            deeper = net2deeper(mlp)
            d_deeper = (deeper(feats) - y0).abs().max().item()
        rep.check(_on(deeper, device) and d_deeper == 0.0,
                  f"Net2DeeperNet width {width} depth {depth} -> {depth + 1} on {device}: max |diff| {d_deeper:.3g} "
                  "(must be 0)")
        rep.note(f"    same network on {device} vs cpu: max |output diff| {_max_diff(y0, y_cpu):.3g}")
        if depth < 2:
            continue
        with torch.no_grad():
            wider, maps = net2wider(mlp, 2, 0.0, torch.Generator().manual_seed(0))
            d_wider = (wider(feats) - y0).abs().max().item()
        placed = _on(wider, device) and all(m.index.device.type == device.type for m in maps)
        rep.check(placed and d_wider <= WIDER_TOL,
                  f"Net2WiderNet  width {width} depth {depth} (x2, noise 0) on {device}: max |diff| {d_wider:.3g} "
                  f"(<= {WIDER_TOL:g})")


def check_embedding_backward(obs: torch.Tensor, device: torch.device, width: int, rep: Report) -> None:
    """The lookup's custom backward (weighted bincount) on the device against the CPU's and torch's own."""
    enc_cpu, _ = room_network(width, 1, tuple(obs.shape[1:]))  # type: ignore[arg-type]
    weight = torch.randn(obs.shape[0], width, generator=torch.Generator().manual_seed(1))
    grads = {}
    for where in (torch.device("cpu"), device):
        enc = copy.deepcopy(enc_cpu).to(where)
        (enc(obs.to(where)) * weight.to(where)).sum().backward()
        grads[where.type] = enc.embed.weight.grad.cpu()
    ref = grads["cpu"]
    scale = ref.abs().max().item()
    diff = _max_diff(grads[device.type], ref)
    rep.check(diff <= GRAD_RTOL * scale, f"embedding backward on {device} vs cpu: max |diff| {diff:.3g} "
              f"(<= {GRAD_RTOL:g} x max |grad| {scale:.3g})")
    # torch's own embedding backward on the device, for comparison (the custom one is exact on the CPU)
    enc = copy.deepcopy(enc_cpu).to(device)
    emb = nn.functional.embedding(obs.to(device).long(), enc.embed.weight)  # (N, 21, 79, 2)
    h = torch.relu(emb + enc.embed_bias).permute(0, 3, 1, 2).flatten(1)
    (torch.relu(enc.proj(h)) * weight.to(device)).sum().backward()
    rep.note(f"    torch's embedding backward on {device} vs the custom one: max |diff| "
             f"{_max_diff(enc.embed.weight.grad, grads[device.type]):.3g} ({obs.numel()} positions)")


# --- part 2 -------------------------------------------------------------------------------------------------------


class RoomPolicy(nn.Module):
    """The Room actor-critic as growlib builds it with SB3: shared extractor, one Tanh layer per head."""

    def __init__(self, width: int, depth: int, grid: tuple[int, int]) -> None:
        super().__init__()
        self.pre, self.mlp = room_network(width, depth, grid)
        self.pi = nn.Sequential(nn.Linear(width, width), nn.Tanh(), nn.Linear(width, N_ACTIONS))
        self.vf = nn.Sequential(nn.Linear(width, width), nn.Tanh(), nn.Linear(width, 1))

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:  # (B, 21, 79) -> (B, 8), (B,)
        h = self.mlp(self.pre(obs))
        return self.pi(h), self.vf(h).squeeze(-1)


def ppo_epochs(policy: RoomPolicy, obs: torch.Tensor, epochs: int, batch: int = 64, seed: int = 0) -> None:
    """`epochs` PPO epochs over `obs` (one rollout) in minibatches of `batch`: SB3's clipped loss (clip 0.2,
    vf_coef 0.5, ent_coef 0.01), backward, grad-norm clip 0.5, Adam. Targets are fixed draws of `seed`."""
    device = next(policy.parameters()).device
    gen = torch.Generator().manual_seed(seed)
    n = obs.shape[0]
    actions = torch.randint(0, N_ACTIONS, (n,), generator=gen).to(device)
    adv = torch.randn(n, generator=gen).to(device)
    returns = torch.randn(n, generator=gen).to(device)
    x = obs.to(device)
    with torch.no_grad():
        old_logp = torch.distributions.Categorical(logits=policy(x)[0]).log_prob(actions)
    opt = torch.optim.Adam(policy.parameters(), lr=3e-4, **adam_kwargs())
    for _ in range(epochs):
        for idx in torch.randperm(n, generator=gen).to(device).split(batch):
            logits, values = policy(x[idx])
            dist = torch.distributions.Categorical(logits=logits)
            ratio = torch.exp(dist.log_prob(actions[idx]) - old_logp[idx])
            a = (adv[idx] - adv[idx].mean()) / (adv[idx].std() + 1e-8)
            loss = -torch.min(a * ratio, a * ratio.clamp(0.8, 1.2)).mean()
            loss = loss + 0.5 * nn.functional.mse_loss(values, returns[idx]) - 0.01 * dist.entropy().mean()
            opt.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(policy.parameters(), 0.5)
            opt.step()


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def update_rate(width: int, depth: int, obs: torch.Tensor, device: torch.device, epochs: int,
                threads: int | None = None, repeats: int = 3) -> float:
    """Samples/s of PPO minibatch updates on `device`: one warm-up epoch, then the best of `repeats` timings of
    `epochs` epochs."""
    old = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(threads)
    try:
        policy = RoomPolicy(width, depth, tuple(obs.shape[1:])).to(device)  # type: ignore[arg-type]
        ppo_epochs(policy, obs, 1)
        best = math.inf
        for i in range(repeats):
            _sync(device)
            t0 = time.perf_counter()
            ppo_epochs(policy, obs, epochs, seed=1 + i)
            _sync(device)
            best = min(best, time.perf_counter() - t0)
        return obs.shape[0] * epochs / best
    finally:
        torch.set_num_threads(old)


def _params_after(width: int, depth: int, obs: torch.Tensor, device: torch.device) -> list[torch.Tensor]:
    policy = RoomPolicy(width, depth, tuple(obs.shape[1:])).to(device)  # type: ignore[arg-type]
    ppo_epochs(policy, obs, 1)
    return [p.detach().cpu() for p in policy.parameters()]


def measure_updates(obs: torch.Tensor, device: torch.device, width: int, depths: list[int], epochs: int,
                    quick: bool, rep: Report) -> list[dict[str, float | int]]:
    """Part 2: update throughput on `device` and the CPU, and the device's repeatability."""
    rows = []
    cpu = torch.device("cpu")
    for depth in depths:
        row: dict[str, float | int] = {"width": width, "depth": depth,
                                       "device": update_rate(width, depth, obs, device, epochs)}
        row["cpu"] = update_rate(width, depth, obs, cpu, epochs)
        if not quick:
            row["cpu_1thread"] = update_rate(width, depth, obs, cpu, epochs, threads=1)
        rows.append(row)
        once, again, on_cpu = (_params_after(width, depth, obs, d) for d in (device, device, cpu))
        same = all(torch.equal(a, b) for a, b in zip(once, again, strict=True))
        drift = max(_max_diff(a, b) for a, b in zip(once, on_cpu, strict=True))
        rep.note(f"d{depth} x {width}: two 1-epoch updates on {device} {'identical' if same else 'DIFFER'}; "
                 f"{device} vs cpu parameters after it: max |diff| {drift:.3g}")
    return rows


# --- part 3 -------------------------------------------------------------------------------------------------------


def hpo_prerequisites() -> str | None:
    """None if part 3 can run here, else what is missing."""
    import warnings

    missing = []
    for name in ("stable_baselines3", "gymnasium", "smac", "nle", "minihack"):
        try:
            with warnings.catch_warnings():  # minihack imports the deprecated pkg_resources
                warnings.simplefilter("ignore")
                __import__(name)
        except Exception as e:  # noqa: BLE001 - an import of a broken install fails in many ways
            missing.append(f"{name} ({type(e).__name__})")
    return ", ".join(missing) or None


def check_live_growth(obs: torch.Tensor, device: torch.device, rep: Report) -> None:
    """grow_agent on a trained PPO agent on the device: outputs kept, Adam state on the device."""
    from growlib.envs import make_vec_env
    from growlib.morph import grow_agent, policy_outputs
    from growlib.nets import build_ppo
    from growlib.params import PPOParams
    params = PPOParams.for_env(ROOM, n_steps=64, n_envs=2, batch_size=64, n_epochs=2)
    model = build_ppo(ROOM, Arch.static(2, 64), params, seed=0, env=make_vec_env(ROOM, 2, "train", 0), width=64,
                      device=device)
    model.learn(128)
    seen = obs[:64].numpy()
    for op in ("deeper", "wider"):
        d0, v0 = policy_outputs(model, seen)
        grow_agent(model, op, 2, 0.0, torch.Generator().manual_seed(0))  # type: ignore[arg-type]
        d1, v1 = policy_outputs(model, seen)
        diff = max(_max_diff(d0.logits, d1.logits), _max_diff(v0, v1))
        state = [t for s in model.policy.optimizer.state.values() for k, t in s.items() if k != "step"]
        placed = len(state) > 0 and all(t.device.type == device.type for t in [*model.policy.parameters(), *state])
        tol = 0.0 if op == "deeper" else WIDER_TOL
        rep.check(placed and diff <= tol, f"grow_agent {op} on {device}: max |logit / value diff| {diff:.3g} "
                  f"(<= {tol:g}), parameters and {len(state)} Adam moments on {device}")
        model.learn(128, reset_num_timesteps=False)


def compare_hpo(device: torch.device, rep: Report) -> None:
    """Part 3: one ci HPO on `device` and on the CPU; trial costs side by side."""
    from growlib import experiments as ex
    from growlib import plans, trials
    from growlib.hpo import run_hpo
    from growlib.params import search_space
    from growlib.study import Study

    exp = ex.experiment("deeper-room-random")
    approach, profile = exp.approach("grown-d2"), Study.of("ci").profile
    out = {}
    with tempfile.TemporaryDirectory(prefix="gpu_check_") as tmp:
        for name in dict.fromkeys((device.type, "cpu")):  # the CPU run once when --device cpu
            root = Path(tmp) / name
            fn = trials.TrialFunction(approach, profile, str(root / "runs"), device=name)
            t0 = time.perf_counter()
            res = run_hpo(fn, search_space(), plans.hpo_settings(approach, profile), root / "smac", approach.name,
                          progress=False)
            out[name] = (res, time.perf_counter() - t0)
            rep.note(f"{exp.name}/{approach.name} at ci on {name}: {len(res.records)} trials, "
                     f"{out[name][1]:.1f} s, incumbent cost {res.incumbent_cost}")
        if device.type == "cpu":
            rep.note("(--device cpu: one CPU run, nothing to compare it with)")
            return
        dev, cpu = out[device.type][0].records, out["cpu"][0].records
        print(f"  {'trial':>5} {'budget':>6} {'config (dev / cpu)':>22} {'cost ' + device.type:>12} "
              f"{'cost cpu':>12} {'diff':>10}")
        diffs = []
        for a, b in zip(dev, cpu, strict=False):
            same = a.config_id == b.config_id
            diff = a.result.cost - b.result.cost
            diffs.append(abs(diff) if same else math.nan)
            print(f"  {a.index:>5} {a.budget:>6} {a.config_id[:8] + (' = ' if same else ' != ') + b.config_id[:8]:>22} "
                  f"{a.result.cost:>12.4f} {b.result.cost:>12.4f} {diff:>10.3g}")
        matched = [d for d in diffs if not math.isnan(d)]
        rep.note(f"trials: {len(dev)} on {device.type}, {len(cpu)} on cpu; same configuration in "
                 f"{len(matched)} of {min(len(dev), len(cpu))}; max |cost diff| on those "
                 f"{max(matched) if matched else math.nan:.3g} (GPU and CPU float sums differ: differences are "
                 "expected and reported, not failed)")


# --- main ---------------------------------------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--device", default="cuda", help="cuda (default) | cpu | auto, or a torch device like cuda:1")
    ap.add_argument("--quick", action="store_true", help="small sizes (width 64, 1 timed epoch): the CPU test")
    ap.add_argument("--skip-hpo", action="store_true", help="skip part 3 even if its packages import")
    ap.add_argument("--record", action="store_true", help=f"re-record {DATA.name} (needs NLE) and exit")
    args = ap.parse_args(argv)
    if args.record:
        record()
        return 0
    if args.device == "auto":
        device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    else:
        device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        print(f"--device {args.device}: torch {torch.__version__} sees no CUDA GPU here; use --device cpu",
              file=sys.stderr)
        return 2
    width, epochs = (64, 1) if args.quick else (512, 3)
    obs = load_observations()
    if args.quick:
        obs = obs[:256]
    where = torch.cuda.get_device_name(device) if device.type == "cuda" else "CPU"
    print(f"gpu_check: torch {torch.__version__}, device {device} ({where}), cpu threads {torch.get_num_threads()}, "
          f"{obs.shape[0]} recorded {ROOM} observations, width {width}{' (quick)' if args.quick else ''}")
    if device.type == "cuda":  # TF32 matmuls would round Net2DeeperNet's identity layer (default: off)
        print(f"  TF32 matmul {torch.backends.cuda.matmul.allow_tf32}, float32 matmul precision "
              f"{torch.get_float32_matmul_precision()}")
    rep = Report()
    t0 = time.perf_counter()

    print("\n1. morphisms on the device (Room network, recorded observations)")
    check_morphisms(obs, device, width, [1, 2, 3, 4], rep)
    check_embedding_backward(obs, device, width, rep)

    print(f"\n2. PPO update, Room width {width}, minibatches of 64 over {obs.shape[0]} observations")
    rows = measure_updates(obs, device, width, [1, 4], epochs, args.quick, rep)
    cpu1 = "" if args.quick else f" {'cpu 1 thread':>13}"
    print(f"  {'net':>8} {'samples/s ' + device.type:>18} {'samples/s cpu':>14}{cpu1} {'ratio':>7} "
          f"{'env steps/s (10 epochs) ' + device.type:>30}")
    for r in rows:
        one = f" {r['cpu_1thread']:>13.0f}" if "cpu_1thread" in r else ""
        print(f"  {'d' + str(r['depth']) + ' x ' + str(r['width']):>8} {r['device']:>18.0f} {r['cpu']:>14.0f}{one} "
              f"{r['device'] / r['cpu']:>6.2f}x {r['device'] / 10:>30.0f}")

    print("\n3. tiny HPO on the device vs the CPU")
    missing = None if not args.skip_hpo else "--skip-hpo"
    missing = missing or hpo_prerequisites()
    if missing:
        print(f"  skipped: {missing}")
    else:
        check_live_growth(obs, device, rep)
        compare_hpo(device, rep)

    status = "FAILED: " + "; ".join(rep.failed) if rep.failed else "all checks passed"
    print(f"\nsummary: {rep.passed} checks passed, {len(rep.failed)} failed on {device} "
          f"({time.perf_counter() - t0:.0f} s); part 3 {'skipped' if missing else 'ran'}. {status}")
    return 1 if rep.failed else 0


if __name__ == "__main__":
    sys.exit(main())
