"""PPO throughput against this machine's limits (issue 7).

For Room-Random-10x10 (extractor depth 1 and 4, width 512) and Ant (growlib's network: embed
64, depth 1 and 4 of width 64; and width 512 for comparison with MACHINE-FACTS) it prints

- the env limit: raw steps/s of a DummyVecEnv of the trainer's n_envs with random actions;
- the compute limit: float32 matmul FLOP/s at the update's shapes (batch x width) for the tuned
  batch sizes, and at 1024^3, on 1 and 2 threads;
- PPO rollout steps/s (ratio to the env limit) and update FLOP/s (FlopCounterMode FLOPs of one
  minibatch forward+backward x minibatches, ratio to the matmul limit at (batch, width, width)
  on the trainer's threads);
- end-to-end env steps/s of ``build_ppo(...).learn(...)`` and of plain SB3 PPO built as the
  thesis authors' code did (one-hot 256 + Conv2d(256, 2, 1) + ReLU + flatten + Linear(3318, 512)
  + ReLU as the features extractor, default Adam, DummyVecEnv of 5, same hyperparameters), and
  the speedup.

Steps/s of PPO do not depend on n_steps (rollout cost and update cost are both per sample:
n_epochs x forward+backward), so short rollouts measure the same rate; the first PPO iteration
is a warm-up and is excluded. The plain SB3 original costs ~0.4 s per minibatch, so it runs with
fewer n_steps (and, in --quick, 2 epochs extrapolated to 10; the output says so).

Usage: ``python benchmarks/throughput.py [--quick] [--threads 2]``. The summary table is last.
Timings on a shared 2-core machine are noisy: run it twice and quote ranges.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import torch  # noqa: E402
import torch.nn.functional as F  # noqa: E402
from stable_baselines3 import PPO  # noqa: E402
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor  # noqa: E402
from torch import nn  # noqa: E402

from growlib import perf  # noqa: E402
from growlib.envs import make_vec_env  # noqa: E402
from growlib.nets import Arch, NetSpec, build_ppo  # noqa: E402
from growlib.params import PPOParams  # noqa: E402

ROOM = "Room-Random-10x10"
BATCHES = (32, 64, 128, 256)  # the tuned batch sizes (64 is the default)


@dataclass
class Result:
    """One measured configuration."""

    name: str
    env_limit: float = float("nan")
    rollout: float = float("nan")
    update_flops: float = float("nan")
    update_s: float = float("nan")
    mm_limit: float = float("nan")
    peak: float = float("nan")
    e2e: float = float("nan")
    notes: list[str] = field(default_factory=list)

    @property
    def update_rate(self) -> float:
        return self.update_flops / self.update_s


def env_limit(env_name: str, n_envs: int, steps: int) -> float:
    """Raw env steps/s of the trainer's DummyVecEnv with (pre-sampled) random actions."""
    venv = make_vec_env(env_name, n_envs, "train", seed=123)
    venv.seed(0)
    venv.action_space.seed(0)
    venv.reset()
    n = max(1, steps // n_envs)
    acts = np.stack([np.stack([venv.action_space.sample() for _ in range(n_envs)]) for _ in range(n)])
    t0 = time.perf_counter()
    for a in acts:
        venv.step(a)
    rate = n * n_envs / (time.perf_counter() - t0)
    venv.close()
    return rate


class Timed:
    """Wraps a PPO's collect_rollouts / train to time each iteration (behaviour unchanged)."""

    def __init__(self, model: PPO) -> None:
        self.model, self.roll, self.train, self.starts = model, [], [], []
        collect, train = model.collect_rollouts, model.train

        def timed_collect(*a, **k):
            self.starts.append(time.perf_counter())
            out = collect(*a, **k)
            self.roll.append(time.perf_counter() - self.starts[-1])
            return out

        def timed_train(*a, **k):
            t0 = time.perf_counter()
            out = train(*a, **k)
            self.train.append(time.perf_counter() - t0)
            return out

        model.collect_rollouts, model.train = timed_collect, timed_train

    def learn(self, iterations: int) -> tuple[float, float, float]:
        """Run `iterations` PPO iterations; return (rollout steps/s, update s, end-to-end
        steps/s) over all but the first iteration (warm-up)."""
        per_iter = self.model.n_steps * self.model.n_envs
        self.model.learn(per_iter * iterations)
        end = time.perf_counter()
        k = 1 if iterations > 1 else 0
        n = len(self.roll) - k
        rollout = n * per_iter / sum(self.roll[k:])
        update_s = float(np.mean(self.train[k:]))
        e2e = n * per_iter / (end - self.starts[k])
        return rollout, update_s, e2e


def growlib_model(env_name: str, depth: int, width: int, params: PPOParams) -> PPO:
    """growlib's trainer path; Ant at another width uses the same NetSpec policy kwargs."""
    if width == NetSpec.for_env(env_name, Arch.static(depth, width)).embed_width:
        return build_ppo(env_name, Arch.static(depth, width), params, seed=0)
    spec = NetSpec(arch=Arch.static(depth, width), embed_width=width, heads=(width,))
    env = make_vec_env(env_name, params.n_envs, "train", 0)
    return PPO("MlpPolicy", env, policy_kwargs=spec.policy_kwargs(), seed=0, device="cpu", **params.sb3_kwargs())


class OriginalCharsExtractor(BaseFeaturesExtractor):
    """The thesis authors' preprocessing: one-hot(256) -> Conv2d(256, 2, 1) + ReLU -> flatten ->
    Linear(3318, 512) + ReLU, then `depth` x (Linear(512, 512) + ReLU)."""

    def __init__(self, observation_space, depth: int = 1) -> None:
        super().__init__(observation_space, features_dim=512)
        h, w = observation_space.shape
        self.conv = nn.Conv2d(256, 2, 1)
        self.proj = nn.Linear(2 * h * w, 512)
        self.mlp = nn.Sequential(*[m for _ in range(depth) for m in (nn.Linear(512, 512), nn.ReLU())])

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        x = F.one_hot(obs.long(), 256).permute(0, 3, 1, 2).float()  # (B, 256, 21, 79)
        x = torch.relu(self.conv(x)).flatten(1)
        return self.mlp(torch.relu(self.proj(x)))


def plain_sb3_model(depth: int, params: PPOParams) -> PPO:
    env = make_vec_env(ROOM, 5, "train", 0)
    kw = {
        "features_extractor_class": OriginalCharsExtractor,
        "features_extractor_kwargs": {"depth": depth},
        "net_arch": {"pi": [512], "vf": [512]},
    }
    return PPO("MlpPolicy", env, policy_kwargs=kw, seed=0, device="cpu", **params.sb3_kwargs())


def fmt(x: float, unit: str = "") -> str:
    if not np.isfinite(x):
        return "-"
    for scale, suffix in ((1e9, "G"), (1e6, "M"), (1e3, "k")):
        if abs(x) >= scale:
            return f"{x / scale:.2f}{suffix}{unit}"
    return f"{x:.1f}{unit}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer steps; finishes in under a minute")
    ap.add_argument("--threads", type=int, default=2, help="torch threads of the trainer (default 2)")
    ap.add_argument("--skip-plain", action="store_true", help="do not run the plain SB3 original")
    args = ap.parse_args()
    quick = args.quick
    perf.configure_torch(args.threads)
    t_start = time.perf_counter()

    print(f"# machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cpus, "
          f"python {platform.python_version()}, torch {torch.__version__}")
    print(f"# torch threads {torch.get_num_threads()} (interop {torch.get_num_interop_threads()}), "
          f"OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}, mode {'quick' if quick else 'full'}")

    # --- compute limit: matmul FLOP/s
    secs = 0.05 if quick else 0.3
    print("\n## float32 matmul FLOP/s (m x k @ k x n)")
    shapes = [(b, 512, 512) for b in BATCHES] + [(64, 3318, 512), (256, 3318, 512), (5, 3318, 512)]
    shapes += [(b, 64, 64) for b in BATCHES] + [(1024, 1024, 1024)]
    mm: dict[tuple[int, int, int, int], float] = {}
    print(f"{'shape':>18} {'1 thread':>12} {'2 threads':>12}")
    for s in shapes:
        for th in (1, 2):
            mm[(*s, th)] = perf.matmul_flops_per_s(*s, threads=th, seconds=secs)
        print(f"{'x'.join(map(str, s)):>18} {fmt(mm[(*s, 1)], 'FLOP/s'):>12} {fmt(mm[(*s, 2)], 'FLOP/s'):>12}")
    th = min(args.threads, 2)
    peak = mm[(1024, 1024, 1024, th)]

    # --- env limits
    env_steps = 2000 if quick else 10000
    limits = {name: env_limit(name, 5, env_steps) for name in (ROOM, "Ant")}
    print("\n## env limit (DummyVecEnv x5, random actions)")
    for name, rate in limits.items():
        print(f"{name:>20}: {fmt(rate)} steps/s")

    # --- PPO configurations
    configs = [(ROOM, 1, 512), (ROOM, 4, 512), ("Ant", 1, 64), ("Ant", 4, 64), ("Ant", 1, 512), ("Ant", 4, 512)]
    iters = 2  # the first is a warm-up
    results: list[Result] = []
    print("\n## PPO (growlib build_ppo path), n_epochs 10, batch 64; first iteration excluded")
    for env_name, depth, width in configs:
        n_steps = 128 if quick else 2048
        params = PPOParams.for_env(env_name, n_steps=n_steps)
        model = growlib_model(env_name, depth, width, params)
        r = Result(f"{env_name} d{depth} w{width}", env_limit=limits[env_name], peak=peak)
        r.update_flops = perf.update_flops(model)
        r.mm_limit = mm[(params.batch_size, width, width, th)]
        r.rollout, r.update_s, r.e2e = Timed(model).learn(iters)
        results.append(r)
        print(f"{r.name:>26} n_steps {n_steps}: rollout {fmt(r.rollout)} steps/s = {r.rollout / r.env_limit:.2f} of env; "
              f"update {r.update_s:.2f} s, {fmt(r.update_flops, 'FLOP')} -> {fmt(r.update_rate, 'FLOP/s')} = "
              f"{r.update_rate / r.mm_limit:.2f} of matmul({params.batch_size}x{width}x{width}), "
              f"{r.update_rate / peak:.2f} of 1024^3; end-to-end {fmt(r.e2e)} steps/s", flush=True)

    # --- plain SB3, original configuration (Room)
    plain: dict[int, Result] = {}
    if not args.skip_plain:
        print("\n## plain SB3 PPO, original configuration (one-hot 256 + Conv2d + Linear(3318, 512)), Room")
        for depth in (1, 4) if not quick else (1,):
            epochs = 2 if quick else 10
            params = PPOParams.for_env(ROOM, n_steps=64 if quick else 128, n_epochs=epochs)
            model = plain_sb3_model(depth, params)
            r = Result(f"plain SB3 {ROOM} d{depth}", env_limit=limits[ROOM], peak=peak)
            r.update_flops = perf.update_flops(model) * 10 / epochs
            r.mm_limit = mm[(64, 512, 512, th)]
            roll, upd, _ = Timed(model).learn(2)
            r.rollout, r.update_s = roll, upd * 10 / epochs  # extrapolated to 10 epochs in quick mode
            per_iter = params.n_steps * params.n_envs
            r.e2e = per_iter / (per_iter / roll + r.update_s)
            if epochs != 10:
                r.notes.append(f"update of {epochs} epochs extrapolated to 10")
            plain[depth] = r
            print(f"{r.name:>26} n_steps {params.n_steps}: rollout {fmt(r.rollout)} steps/s; update (10 epochs) "
                  f"{r.update_s:.2f} s -> {fmt(r.update_rate, 'FLOP/s')}; end-to-end {fmt(r.e2e)} steps/s"
                  + (f" ({'; '.join(r.notes)})" if r.notes else ""), flush=True)

    # --- summary (last)
    print(f"\n## summary ({'quick' if quick else 'full'}, {time.perf_counter() - t_start:.0f} s; "
          f"targets: rollout/env >= 0.7, update/matmul >= 0.5 at width 512, end-to-end >= 3x plain SB3)")
    print(f"{'config':>26} {'rollout/env':>11} {'update/mm':>9} {'update/peak':>11} {'e2e steps/s':>11} {'x plain':>8}")
    for r in results:
        speedup = "-"
        if r.name.startswith(ROOM):
            depth = int(r.name.split(" d")[1].split()[0])
            if depth in plain:
                speedup = f"{r.e2e / plain[depth].e2e:.1f}x"
        print(f"{r.name:>26} {r.rollout / r.env_limit:>11.2f} {r.update_rate / r.mm_limit:>9.2f} "
              f"{r.update_rate / r.peak:>11.2f} {r.e2e:>11.0f} {speedup:>8}")
    for r in plain.values():
        print(f"{r.name:>26} {r.rollout / r.env_limit:>11.2f} {r.update_rate / r.mm_limit:>9.2f} "
              f"{r.update_rate / r.peak:>11.2f} {r.e2e:>11.0f} {'1.0x':>8}")


if __name__ == "__main__":
    main()
