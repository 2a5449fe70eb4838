"""The cost of one growth against the cost of one training rung (issue 3).

One growth is ``growlib.morph.grow_agent``: the morphism (Net2DeeperNet / Net2WiderNet), the new
optimizer and the carried Adam state. One rung is the protocol's env steps per fidelity step
(500k; Ant growing to depth 8: 250k), at the PPO throughput of ``learn()`` measured here on a
short run of the same agent (protocol hyperparameters except a short rollout; PPO's steps/s do
not depend on n_steps, since both rollout and update costs are per sample; the first iteration
is a warm-up and is not timed). Printed per case: growth time, short-run time and throughput,
the extrapolated rung time, and the ratios growth / rung and growth / short run.

Usage: ``python benchmarks/growth_cost.py [--n-steps 128] [--iters 2] [--threads 1]``.
Timings on a shared 2-core machine are noisy: run it twice and quote ranges.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch  # noqa: E402

from growlib.morph import grow_agent  # noqa: E402
from growlib.nets import Arch, build_ppo  # noqa: E402
from growlib.params import PPOParams  # noqa: E402


@dataclass(frozen=True)
class Case:
    """One growth of one agent."""

    env: str
    """Environment name."""
    sizes: tuple[int, ...]
    """Extractor before growth."""
    op: str
    """``deeper`` or ``wider``."""
    rung_steps: int = 500_000
    """The protocol's env steps per fidelity step for this experiment."""

    @property
    def label(self) -> str:
        after = Arch(self.sizes).deeper() if self.op == "deeper" else Arch(self.sizes).wider()
        return f"{self.env} {self.op} {_arch(self.sizes)} -> {_arch(after.sizes)}"


def _arch(sizes: tuple[int, ...]) -> str:
    return f"{len(sizes)}x{'/'.join(str(s) for s in sorted(set(sizes), reverse=True))}"


CASES = (
    Case("Room-Random-10x10", (512,), "deeper"),
    Case("Room-Random-10x10", (512,) * 3, "deeper"),
    Case("Room-Random-10x10", (512, 512), "wider"),
    Case("Ant", (64,), "deeper"),
    Case("Ant", (64,) * 7, "deeper", rung_steps=250_000),
)


def measure(case: Case, n_steps: int, iters: int) -> dict[str, float]:
    """Short-run throughput of `case`'s agent, then the wall time of one growth."""
    params = PPOParams.for_env(case.env, n_steps=n_steps)
    model = build_ppo(case.env, Arch(case.sizes), params, seed=0)
    per_iter = n_steps * params.n_envs
    model.learn(per_iter)  # warm-up; also gives every parameter its Adam state
    start = time.perf_counter()
    model.learn(iters * per_iter, reset_num_timesteps=False)
    short = time.perf_counter() - start
    start = time.perf_counter()
    grow_agent(model, case.op, generator=torch.Generator().manual_seed(0))  # type: ignore[arg-type]
    grow = time.perf_counter() - start
    rate = iters * per_iter / short
    return {"grow_s": grow, "short_s": short, "short_steps": iters * per_iter, "steps_per_s": rate,
            "rung_s": case.rung_steps / rate}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-steps", type=int, default=128, help="rollout length per env of the short run")
    parser.add_argument("--iters", type=int, default=2, help="timed PPO iterations of the short run")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (the machine has 2 cores)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"torch threads {args.threads}; short run: {args.iters} iterations of n_steps={args.n_steps} x 5 envs")
    print(f"{'case':<44} {'growth s':>9} {'short s':>8} {'steps/s':>8} {'rung s':>9} "
          f"{'grow/rung':>10} {'grow/short':>11}")  # fmt: skip
    for case in CASES:
        r = measure(case, args.n_steps, args.iters)
        print(f"{case.label:<44} {r['grow_s']:9.4f} {r['short_s']:8.1f} {r['steps_per_s']:8.0f} "
              f"{r['rung_s']:9.0f} {r['grow_s'] / r['rung_s']:10.2e} {r['grow_s'] / r['short_s']:11.2e}")  # fmt: skip
    print("rung = the protocol's env steps per fidelity step (500k; Ant 7x64 -> 8x64: 250k) at the short run's rate")


if __name__ == "__main__":
    main()
