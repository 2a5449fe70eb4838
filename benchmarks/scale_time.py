"""How long `make reproduce` takes at a scale: measure, then extrapolate (prints a table).

For every distinct (environment, network) of the experiment matrix at `--scale`, trains one
seed of one real run of that shape for `--steps` env steps (growlib's trainer, evaluations and
checkpoints included, 1 torch thread as on a Dask worker) and measures env steps/s. Each
approach's HPO spends ``budget_per_seed * seeds`` env steps (a fixed-configuration ablation: one
run per seed), on networks whose size changes from stage to stage; the estimate charges every
stage at the measured rate of its own architecture. The matrix total is divided by the measured
speed-up of `--workers` single-thread workers over one (two 1-thread trials side by side give
1.4-1.9x one on this 2-core machine), plus SMAC's overhead (< 20 s per 50 trials).

Usage: ``python benchmarks/scale_time.py [--scale small] [--steps 8192] [--workers 2]``
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from growlib import experiments as ex  # noqa: E402
from growlib import plans  # noqa: E402
from growlib.perf import configure_torch  # noqa: E402
from growlib.specs import EvalSpec, RunSpec, StageSpec  # noqa: E402
from growlib.study import Study  # noqa: E402
from growlib.train import train  # noqa: E402

CONFIG = {"learning_rate": 3e-4, "ent_coef": 0.01, "n_epochs": 10, "batch_size": 64}  # the SB3 defaults


def shapes(profile: ex.ScaleProfile) -> dict[tuple[str, tuple[int, ...]], list[tuple[str, str, int]]]:
    """(env, extractor sizes) -> [(experiment, approach, env steps of that shape per seed)]."""
    out: dict[tuple[str, tuple[int, ...]], list[tuple[str, str, int]]] = defaultdict(list)
    for e in ex.experiments():
        for a in e.approaches:
            spec = plans.run_spec(a, CONFIG, 0, profile)
            total = sum(s.steps for s in spec.stages)
            runs = 1 if a.fixed_from else profile.budget_per_seed / total  # runs per seed spent on the budget
            for st, arch in zip(spec.stages, spec.archs, strict=True):
                out[(st.env, arch.sizes)].append((e.name, a.name, round(runs * st.steps)))
    return out


def measure(env: str, sizes: tuple[int, ...], steps: int, profile: ex.ScaleProfile, root: Path) -> float:
    """Env steps/s of one real run of this shape (growlib's trainer, 1 thread)."""
    template = plans.run_spec(ex.experiment("deeper-ant" if env == ex.ANT else "deeper-room-random")
                           .approach("static-d2"), CONFIG, 0, profile)
    from growlib.nets import Arch

    spec = RunSpec(Arch(sizes), (StageSpec(env, steps),), template.params, 0,
                   EvalSpec(profile.eval_every, profile.eval_episodes, profile.final_episodes), width=template.width)
    t0 = time.perf_counter()
    result = train(spec, root, progress=False, tensorboard=True)
    return result.env_steps / (time.perf_counter() - t0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scale", default="small")
    parser.add_argument("--steps", type=int, default=8192)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--speedup", type=float, default=1.6, help="throughput of the workers over one")
    args = parser.parse_args()
    profile = Study.of(args.scale).profile
    configure_torch(1)
    per_family: dict[str, float] = defaultdict(float)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for (env, sizes), uses in sorted(shapes(profile).items()):
            rate = measure(env, sizes, max(args.steps, profile.rollout), profile, Path(tmp))
            for exp, _approach, steps in uses:
                seconds = steps * profile.seeds / rate
                per_family[ex.experiment(exp).family] += seconds
            rows.append((env, sizes, rate, sum(u[2] for u in uses) * profile.seeds))
            print(f"{env:20s} {str(sizes):28s} {rate:8.0f} steps/s  {rows[-1][3]:>11,d} env steps in the matrix",
                  flush=True)
    print(f"\nscale={profile.name}: estimated wall time of the HPO matrix on {args.workers} workers "
          f"(x{args.speedup} of one)")
    total = 0.0
    for family, seconds in per_family.items():
        wall = seconds / args.speedup
        total += wall
        print(f"  {family:12s} {wall / 60:7.1f} min")
    print(f"  {'total':12s} {total / 3600:7.2f} h")


if __name__ == "__main__":
    main()
