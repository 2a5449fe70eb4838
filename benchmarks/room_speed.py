"""The Room replication at full width, dense against sparse input layer, side by side (issue 28).

For each of the Room replication's incumbent configurations of setting ``a`` (``REPLICATIONS['room']``: grown-d4
at depth 1 and at depth 4, static-d4, static-d2, static-d1), at full width 512 with 5 envs x 2048 steps and one
torch thread, it builds the agent (``growlib.nets.build_ppo``, the seed of the run's stage 0) twice, with
``chars_input="dense"`` (the layer of computation version 2) and ``"sparse"`` (:class:`growlib.chars.
BlankCollapsedLinear`: per-sample work on the varying screen positions only, the never-varied ones' columns collapsed
into one shared column with one Adam state) in this process, and times one rollout (SB3's ``collect_rollouts``) and one
update (``PPO.train``) of each (``learn`` of one rollout), then one periodic evaluation (``growlib.evaluation.
Evaluator``, 10 episodes, batch 10) of the updated agent; the two agents alternate, ``--repeats`` times (default 2),
and each phase's fastest iteration counts (the machine is shared). Both start from the same network; the largest
parameter difference after the first update is printed (float rounding, which PPO's Adam steps can
turn into differences of ~1e-3 on a parameter whose gradient is near zero: the dense layer on 2 threads differs from
itself on 1 by ~2e-3 after static-d4's first update).

Printed: per configuration and layer the rollout and update seconds (and the update's clipping and Adam steps in it)
and training env steps/s (rollout + update), the evaluation's seconds; the projected core-hours of the Room
replication's runs at full scale (``growlib.replications.runs(Study.of('full').profile, exp='room')``: each
stage's env steps at its configuration's rate -- grown-d2's depths, and the grown-d4 depths 2 and 3, interpolated
linearly in seconds per step between depth 1 and 4 and scaled by epochs -- plus its evaluations), and as the last
line ``speedup X.XXx``: the
geometric mean over the five configurations of sparse over dense training env steps/s.

``--quick``: rollouts of 5 x 256 steps (the same configurations; per-step costs are those of 5 x 2048 since rollout
and update are both per sample), under 10 minutes here.

Usage: ``python benchmarks/room_speed.py [--quick] [--n-steps N] [--repeats R]``. Timings on a shared machine are
noisy; the ratio of two agents side by side in one process is what to compare; the load average is printed.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import platform
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch  # noqa: E402
from stable_baselines3.common.utils import set_random_seed  # noqa: E402

from growlib import perf  # noqa: E402
from growlib.evaluation import Evaluator  # noqa: E402
from growlib.chars import CHARS_INPUTS  # noqa: E402
from growlib.nets import Arch, build_ppo  # noqa: E402
from growlib.params import PPOParams  # noqa: E402
from growlib.replications import REPLICATIONS, runs  # noqa: E402
from growlib.study import Study  # noqa: E402
from growlib.train import stage_seed  # noqa: E402

ROOM = "Room-Random-10x10"
WIDTH = 512
N_ENVS = 5
CONFIGS: tuple[tuple[str, str, int], ...] = (
    ("grown-d4 depth 1", "grown-d4", 1),
    ("grown-d4 depth 4", "grown-d4", 4),
    ("static-d4", "static-d4", 4),
    ("static-d2", "static-d2", 2),
    ("static-d1", "static-d1", 1),
)
"""(label, approach whose incumbent values it trains with, extractor depth)."""


@dataclass(frozen=True)
class Timing:
    """One configuration with one input layer."""

    steps: int
    rollout_s: float
    update_s: float
    """The whole update (``PPO.train``), its clipping and Adam steps included."""
    clip_s: float
    """The update's global-norm clipping (``clip_grad_norm_``)."""
    adam_s: float
    """The update's optimizer steps."""
    eval_s: float
    eval_steps: int

    @property
    def rate(self) -> float:
        """Training env steps/s (rollout + update)."""
        return self.steps / (self.rollout_s + self.update_s)


def params_of(approach: str, n_steps: int) -> PPOParams:
    """The approach's Tab A.3 incumbent values with setting a's fixed ones, rollouts of `n_steps` x 5."""
    rep = REPLICATIONS["room"]
    params = PPOParams.from_config(ROOM, rep.incumbents[approach], n_steps=n_steps, n_envs=N_ENVS)
    return dataclasses.replace(params, **rep.settings["a"].overrides)


def agent(approach: str, depth: int, chars_input: str, n_steps: int) -> tuple[Any, dict[str, float]]:
    """A fresh agent (the run's stage-0 seed) whose rollouts, updates, clipping and Adam steps add their seconds to the
    returned dict."""
    params = params_of(approach, n_steps)
    model = build_ppo(ROOM, Arch.static(depth, WIDTH), params, seed=stage_seed(0, 0), width=WIDTH,
                      chars_input=chars_input)
    times: dict[str, float] = {}

    def timer(inner: Any, key: str) -> Any:
        def timed(*a: Any, **k: Any) -> Any:
            t0 = time.perf_counter()
            out = inner(*a, **k)
            times[key] = times.get(key, 0.0) + time.perf_counter() - t0
            return out

        return timed

    model.collect_rollouts = timer(model.collect_rollouts, "rollout")
    model.train = timer(model.train, "update")
    model.policy.optimizer.step = timer(model.policy.optimizer.step, "adam")
    model.clip = timer(torch.nn.utils.clip_grad_norm_, "clip")
    return model, times


def iteration(model: Any, times: dict[str, float]) -> dict[str, float]:
    """One rollout + one update + one periodic evaluation (10 episodes) of `model`: the seconds of each."""
    times.clear()
    clip = torch.nn.utils.clip_grad_norm_
    torch.nn.utils.clip_grad_norm_ = model.clip  # as SB3's PPO.train calls it
    perf.fast_numerics()
    try:
        model.learn(model.n_steps * N_ENVS, reset_num_timesteps=False)
    finally:
        torch.nn.utils.clip_grad_norm_ = clip
    with Evaluator(ROOM, "eval", 0, 0, 10, None, None) as evaluate:
        t0 = time.perf_counter()
        episodes = evaluate(model, "periodic", model.num_timesteps)
        times["eval"] = time.perf_counter() - t0
    times["eval_steps"] = sum(e.length for e in episodes)
    return dict(times)


def measure(approach: str, depth: int, n_steps: int, repeats: int) -> tuple[dict[str, Timing], float]:
    """Dense and sparse agents of one configuration, iterated alternately `repeats` times: each phase's fastest
    iteration per layer, and the largest parameter difference after the first iteration (same initial network)."""
    agents = {layer: agent(approach, depth, layer, n_steps) for layer in CHARS_INPUTS}
    runs_: dict[str, list[dict[str, float]]] = {layer: [] for layer in CHARS_INPUTS}
    diff = 0.0
    for r in range(repeats):
        for layer, (model, times) in agents.items():
            set_random_seed(stage_seed(0, r + 1))  # both layers' iteration r samples its actions from one stream
            runs_[layer].append(iteration(model, times))
        if r == 0:
            dense, sparse = (m.policy.state_dict() for m, _ in agents.values())  # the dense layer's format, both
            diff = max((dense[name] - sparse[name]).abs().max().item() for name in dense)
    out = {}
    for layer, its in runs_.items():
        best = {k: min(it[k] for it in its) for k in ("rollout", "update", "clip", "adam")}
        fastest_eval = min(its, key=lambda it: it["eval"] / it["eval_steps"])
        out[layer] = Timing(n_steps * N_ENVS, best["rollout"], best["update"], best["clip"], best["adam"],
                            fastest_eval["eval"], int(fastest_eval["eval_steps"]))
    for model, _ in agents.values():
        model.env.close()
    return out, diff


def seconds_per_step(t: dict[tuple[str, int], Timing], approach: str, depth: int, epochs: int) -> float:
    """Training seconds per env step of `approach`'s values at `depth`: measured, or from grown-d4's (batch 32) at
    depths 1 and 4, linear in depth, its update scaled by `epochs` / 8."""
    if (approach, depth) in t:
        m = t[(approach, depth)]
        return (m.rollout_s + m.update_s) / m.steps
    lo, hi = t[("grown-d4", 1)], t[("grown-d4", 4)]
    f = (depth - 1) / 3
    roll = ((1 - f) * lo.rollout_s + f * hi.rollout_s) / lo.steps
    upd = ((1 - f) * lo.update_s + f * hi.update_s) / lo.steps * epochs / 8
    return roll + upd


def projected_core_hours(t: dict[tuple[str, int], Timing]) -> float:
    """Core-hours of every full-scale Room replication run: each stage's env steps at its configuration's training
    rate, plus its periodic (every 25k) and final evaluations at the measured evaluation cost per env step."""
    eval_s = sum(m.eval_s for m in t.values()) / sum(m.eval_steps for m in t.values())  # s per evaluation env step
    per_eval = sum(m.eval_steps for m in t.values()) / len(t)
    total = 0.0
    for run in runs(Study.of("full").profile, exp="room"):
        spec = run.spec
        for k, (stage, arch) in enumerate(zip(spec.stages, spec.archs, strict=True)):
            total += stage.steps * seconds_per_step(t, run.donor or run.approach, arch.depth, spec.params.n_epochs)
            evaluations = stage.steps // spec.evaluation.every + 1 + (k == 0)  # periodic, final, and step 0
            total += evaluations * per_eval * eval_s
    return total / 3600


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="rollouts of 5 x 256 steps (under 10 minutes here)")
    ap.add_argument("--n-steps", type=int, default=None, help="rollout steps per env (default 2048; --quick 256)")
    ap.add_argument("--repeats", type=int, default=2, help="iterations per agent, the fastest counted (default 2)")
    args = ap.parse_args()
    n_steps = args.n_steps or (256 if args.quick else 2048)
    perf.configure_torch(1)
    print(f"[room_speed] {platform.processor() or platform.machine()}, torch {torch.__version__}, 1 thread, "
          f"load {os.getloadavg()[0]:.2f}; {ROOM}, width {WIDTH}, {N_ENVS} envs x {n_steps} steps, setting a")
    timings: dict[str, dict[tuple[str, int], Timing]] = {layer: {} for layer in CHARS_INPUTS}
    ratios = []
    print(f"{'configuration':<18} {'layer':<7} {'rollout s':>9} {'update s':>9} {'(clip':>6} {'adam)':>6} "
          f"{'steps/s':>8} {'eval s':>7}  {'max |dparam|':>12}")
    for label, approach, depth in CONFIGS:
        measured, max_diff = measure(approach, depth, n_steps, args.repeats)
        for layer, t in measured.items():
            timings[layer][(approach, depth)] = t
            diff = f"{max_diff:.1e}" if layer != "dense" else ""
            print(f"{label:<18} {layer:<7} {t.rollout_s:>9.2f} {t.update_s:>9.2f} {t.clip_s:>6.2f} {t.adam_s:>6.2f} "
                  f"{t.rate:>8.0f} {t.eval_s:>7.2f}  {diff:>12}", flush=True)
        ratios.append(timings["sparse"][(approach, depth)].rate / timings["dense"][(approach, depth)].rate)
        print(f"{'':<18} sparse / dense: {ratios[-1]:.2f}x", flush=True)
    n_runs = len(runs(Study.of("full").profile, exp="room"))
    for layer in CHARS_INPUTS:
        print(f"projected core-hours of the Room replication ({n_runs} runs, full scale), {layer}: "
              f"{projected_core_hours(timings[layer]):.0f}")
    print(f"load {os.getloadavg()[0]:.2f}")
    print(f"speedup {math.exp(sum(math.log(r) for r in ratios) / len(ratios)):.2f}x")


if __name__ == "__main__":
    main()
