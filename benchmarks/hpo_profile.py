"""The HPO's real trial loop, profiled: env steps/s for the machine and where the workers' time goes (issue 13).

``benchmarks/throughput.py`` measures one hand-picked PPO configuration; whether the study finishes is
decided by the HPO's trial loop. This script runs a FIXED, SEEDED slice of the matrix (default scale
``small``) the way the HPO's Dask workers do: ``trials.TrialFunction(approach, profile, runs_root,
threads=1)`` called as ``fn(config, budget, 0)``, on `--workers` worker processes (spawned, one torch
thread each, ``OMP_NUM_THREADS=1``) that take trials from one shared queue, in a scratch ``GROWLIB_ROOT``
(a temporary folder per revision, deleted afterwards).

The slice: per family one grown approach (deeper-room-random/grown-d4, wider-room-random/grown-w4096,
deeper-ant/grown-d8, curriculum/grown-d4-mid), `--trials` configurations each (default 1) at budget 1; in
full mode (the default) also each one's continuation at budget 2 (queued when its budget-1 trial finishes,
as a successive-halving rung is: the trial function continues the run from its checkpoint) and one static
baseline trial (deeper-ant/static-d4, all its stages; queued first: it is the longest), every trial with the
scale's PPO seeds (small: 2). ``--quick``: budget 1 only, no static trial, and ONE PPO seed per trial (the
scale's profile with ``seeds=1``; seeds of a trial run one after the other, so per-step costs are those of
a 2-seed trial; ``--seeds 2`` restores it): about 2.5 minutes per revision here. Configurations are
``params.search_space(--seed).sample_configuration(n)`` (``ids.plain_config``), drawn ONCE in this process
and handed identically to every revision measured; nothing is clipped (the revisions' spaces share bounds).

Printed per revision: training env steps/s for the machine (``TrialResult.env_steps`` summed over the
trials / wall time; evaluation steps are not counted; the wall time runs from the moment every worker has
imported growlib to the last trial's result: start-up is excluded, as Dask workers are long-lived) and the
share of worker time (W x wall) spent in

- ``build + env``: ``build_ppo`` and the training env (``training_env``, else ``make_vec_env``), as
  ``growlib.train`` calls them, and ``evaluation.Evaluator.__init__`` (the evaluation envs);
- ``rollout``: SB3's ``collect_rollouts``; ``update``: ``PPO.train``;
- ``evaluation``: ``evaluation.Evaluator.__call__`` and the periodic evaluation's dormancy measurement
  (``evaluation.StageCallback.evaluate_now``, ``evaluation.dormancy``) -- they run inside SB3's callback during
  ``collect_rollouts`` and are subtracted from it;
- ``checkpoint I/O``: ``BaseAlgorithm.save`` / ``PPO.load``, the checkpoint checksum (``checkpoints.sha256``),
  the VecNormalize statistics in the checkpoint and the stage sidecars (where a revision has them);
- ``other``: the rest of a trial (SB3's learn setup, growth, FLOP counting, callbacks, config checks);
- ``idle workers``: W x wall minus the time workers spent inside trials (mostly the queue's tail: with a
  few trials of unequal length, a worker waits for the last one; a real rung has the same barrier).

Every timer is exclusive (self time): a timer running inside another stops the outer one, so nested
calls are never counted twice and the shares sum to 100%.

``--baseline REV`` runs the same slice with revision REV too (a ``git worktree`` under /tmp, removed at
the end; its workers import growlib from there), after the current tree -- never at the same time --,
prints both breakdowns side by side and, as the last line, ``speedup X.XXx`` = current env steps/s over
the baseline's.

``--chars-input dense,sparse`` runs the current tree once per MiniHack input layer (``growlib.chars.CHARS_INPUTS``;
default ``dense``, the HPO matrix's: each trial's run specs get ``chars_input`` set, Ant's stay as they are), labelled
``current <layer>``; the last line's speedup is then the last layer's env steps/s over the baseline's (without a
baseline: over the first layer's).

Usage: ``python benchmarks/hpo_profile.py [--quick] [--baseline 9548595] [--chars-input dense,sparse] [--trials N]
[--workers W] [--seeds S] [--scale small] [--families deeper-ant,curriculum] [--seed 0]``; full mode takes roughly 8-10
minutes per revision here (estimated from the quick run's trial rates).
Timings on a shared 2-core machine are noisy: the load average is printed with each revision.
"""

from __future__ import annotations

# Only the standard library at module level: a spawned worker re-imports this file as __mp_main__,
# before it puts its revision's root first on sys.path, so nothing here may import growlib (or torch).
import argparse
import dataclasses
import functools
import multiprocessing as mp
import os
import platform
import queue
import shutil
import subprocess
import sys
import tempfile
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]

SHARES: tuple[tuple[str, str], ...] = (
    ("build", "build + env"),
    ("rollout", "rollout"),
    ("update", "update"),
    ("eval", "evaluation"),
    ("checkpoint", "checkpoint I/O"),
    ("other", "other"),
    ("idle", "idle workers"),
)
"""(key, printed name) of every share of worker time, in print order."""
TIMED = tuple(k for k, _ in SHARES if k != "idle")

GROWN: tuple[tuple[str, str, str], ...] = (
    ("deeper-room", "deeper-room-random", "grown-d4"),
    ("wider-room", "wider-room-random", "grown-w4096"),
    ("deeper-ant", "deeper-ant", "grown-d8"),
    ("curriculum", "curriculum", "grown-d4-mid"),
)
"""(family, experiment, approach) of the slice's grown approaches, one per family."""
STATIC: tuple[str, str, str] = ("deeper-ant", "deeper-ant", "static-d4")
"""The slice's static baseline (full mode)."""
POOL = 16
"""Configurations drawn at least: the grown trials take the first, the static baseline the last (so a smaller
slice's configurations are a larger one's)."""


@dataclass(frozen=True)
class Trial:
    """One trial of the slice."""

    index: int
    family: str
    experiment: str
    approach: str
    config: dict[str, Any]
    budget: int
    after: int | None = None
    """Index of the trial that must finish first (the same configuration's budget b-1), or None."""

    @property
    def name(self) -> str:
        return f"{self.experiment}/{self.approach}"


@dataclass
class Measured:
    """One revision's run of the slice."""

    label: str
    workers: int
    wall: float = 0.0
    env_steps: int = 0
    busy: float = 0.0
    times: dict[str, float] = field(default_factory=lambda: dict.fromkeys(TIMED, 0.0))
    trials: list[tuple[Trial, int, float, str]] = field(default_factory=list)
    """(trial, env steps, seconds, status) in finishing order."""
    load: tuple[float, float] = (float("nan"), float("nan"))
    """1-minute load average before and after."""

    @property
    def rate(self) -> float:
        """Training env steps per second for the machine."""
        return self.env_steps / self.wall

    def seconds(self, key: str) -> float:
        return self.workers * self.wall - self.busy if key == "idle" else self.times[key]

    def share(self, key: str) -> float:
        return self.seconds(key) / (self.workers * self.wall)


def plan(families: list[str], trials: int, quick: bool, seed: int) -> list[Trial]:
    """The slice: configurations drawn once from the current tree's search space with `seed`."""
    _, _, search_space, plain_config = _api()
    grown = [g for g in GROWN if g[0] in families]
    static = [] if quick or STATIC[0] not in families else [STATIC]
    n = trials * len(grown) + len(static)
    # one draw of at least POOL configurations (see POOL)
    configs = [plain_config(c) for c in search_space(seed).sample_configuration(max(n, POOL))]
    out: list[Trial] = []
    for fam, exp, app in static:  # first: the longest trial, as the HPO starts static baselines with the rest
        out.append(Trial(len(out), fam, exp, app, configs.pop(), 1))
    firsts = []
    for _ in range(trials):
        for fam, exp, app in grown:
            firsts.append(Trial(len(out), fam, exp, app, configs.pop(0), 1))
            out.append(firsts[-1])
    if not quick:
        for t in firsts:
            out.append(Trial(len(out), t.family, t.experiment, t.approach, t.config, 2, after=t.index))
    return out


# --------------------------------------------------------------------------- inside a worker process


class SelfTimer:
    """Exclusive (self) time per category: entering a timed call pauses the one it runs inside."""

    def __init__(self) -> None:
        self.times = dict.fromkeys(TIMED, 0.0)
        self.stack: list[str] = []
        self.mark = 0.0

    def reset(self) -> None:
        self.times = dict.fromkeys(TIMED, 0.0)

    def enter(self, key: str) -> None:
        now = time.perf_counter()
        if self.stack:
            self.times[self.stack[-1]] += now - self.mark
        self.stack.append(key)
        self.mark = now

    def exit(self) -> None:
        now = time.perf_counter()
        self.times[self.stack.pop()] += now - self.mark
        self.mark = now

    def wrap(self, fn: Callable[..., Any], key: str) -> Callable[..., Any]:
        @functools.wraps(fn)
        def timed(*args: Any, **kwargs: Any) -> Any:
            self.enter(key)
            try:
                return fn(*args, **kwargs)
            finally:
                self.exit()

        return timed


def install_timers(timer: SelfTimer) -> list[str]:
    """Wrap the trial loop's phases (of the growlib imported in this process); returns what was wrapped."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.base_class import BaseAlgorithm
    from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm

    from growlib import train

    wrapped = []

    def patch(owner: Any, name: str, key: str, label: str) -> None:
        if name in vars(owner):  # only what this revision has
            setattr(owner, name, timer.wrap(getattr(owner, name), key))
            wrapped.append(f"{label}.{name}")

    patch(OnPolicyAlgorithm, "collect_rollouts", "rollout", "OnPolicyAlgorithm")
    patch(PPO, "train", "update", "PPO")
    patch(BaseAlgorithm, "save", "checkpoint", "BaseAlgorithm")
    load = vars(BaseAlgorithm)["load"].__func__  # a classmethod: wrap its function, re-bind
    BaseAlgorithm.load = classmethod(timer.wrap(load, "checkpoint"))  # type: ignore[method-assign,assignment]
    wrapped.append("BaseAlgorithm.load")
    # growlib.train's own names: its functions look them up there at call time
    for name in ("build_ppo", "training_env", "make_vec_env"):
        patch(train, name, "build", "train")
    try:
        from growlib import checkpoints, evaluation
    except ImportError:  # a revision from before issue 16's split of growlib.train
        checkpoints = evaluation = train
    patch(evaluation.Evaluator, "__init__", "build", "Evaluator")
    patch(evaluation.Evaluator, "__call__", "eval", "Evaluator")
    callback = getattr(evaluation, "StageCallback", None) or train._StageCallback
    patch(callback, "evaluate_now", "eval", callback.__name__)
    patch(evaluation, "dormancy", "eval", "evaluation")
    for name in ("sha256", "save_normalization", "load_normalization", "write_sidecar", "read_sidecars",
                 "_sha256", "_save_normalization", "_load_normalization", "_write_sidecar", "_read_sidecars"):
        patch(checkpoints, name, "checkpoint", "checkpoints")
    return wrapped


def _import_growlib(root: str, scratch: str | None) -> Any:
    """Import growlib from `root` (first on sys.path), outputs under `scratch`; refuse any other copy."""
    os.environ.update(OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    if scratch is not None:
        os.environ["GROWLIB_ROOT"] = scratch
    sys.path.insert(0, root)
    import growlib

    where = Path(growlib.__file__).resolve()
    if not where.is_relative_to(Path(root).resolve()):
        raise RuntimeError(f"growlib was imported from {where}, not from {root}")
    return growlib


def _api() -> tuple[Any, Any, Any, Any]:
    """This revision's (profile of a scale, TrialFunction, search space, plain_config): the layout of issue 32 (the
    trial function in growlib.trials), of issue 16 (in growlib.runner; growlib.params, growlib.ids), or the one
    before it (all in experiments / hpo)."""
    from growlib import experiments

    try:
        from growlib import ids, params
    except ImportError:
        from growlib import hpo

        return experiments.scale_profile, experiments.TrialFunction, hpo.search_space, hpo.plain_config
    try:
        from growlib.trials import TrialFunction  # issue 32's layout
    except ImportError:  # issue 16's: beside the driver
        from growlib.runner import TrialFunction
    return experiments.get_profile, TrialFunction, params.search_space, ids.plain_config


def _resolve(experiments: Any, name: str) -> Any:
    exp_name, app_name = name.split("/")
    try:
        return experiments.experiment(exp_name).approach(app_name)
    except (ValueError, KeyError, AttributeError) as e:
        raise LookupError(f"{name} does not exist at this revision: {e}") from None


def preflight(root: str, names: list[str], configs: list[dict[str, Any]]) -> list[str]:
    """Problems of running the slice at the revision in `root` (missing approaches, illegal configurations)."""
    try:
        _import_growlib(root, None)
        from ConfigSpace import Configuration

        from growlib import experiments

        search_space = _api()[2]
    except Exception as e:  # noqa: BLE001 - reported to the parent
        return [f"cannot import growlib: {type(e).__name__}: {e}"]
    problems = []
    for name in names:
        try:
            _resolve(experiments, name)
        except LookupError as e:
            problems.append(str(e))
    for config in configs:
        try:
            Configuration(search_space(), values=config)
        except Exception as e:  # noqa: BLE001
            problems.append(f"configuration {config} is outside its search space: {e}")
    return problems


def _set_chars_input(chars_input: str) -> None:
    """Make this process's trial function train its MiniHack runs with the input layer `chars_input`."""
    from growlib.envs import is_minihack

    module = sys.modules[_api()[1].__module__]  # where this revision's TrialFunction looks run_spec up
    make = module.run_spec

    def run_spec(*args: Any, **kwargs: Any) -> Any:
        spec = make(*args, **kwargs)
        return dataclasses.replace(spec, chars_input=chars_input) if is_minihack(spec.stages[0].env) else spec

    module.run_spec = run_spec


def worker(wid: int, root: str, scratch: str, scale: str, seeds: int | None, names: list[str], tasks: Any,
           results: Any, chars_input: str | None = None) -> None:
    """One HPO worker: takes (index, approach, config, budget) from `tasks` until None; `chars_input` (None: the
    revision's own) is the MiniHack input layer of its runs."""
    try:
        _import_growlib(root, scratch)
        from growlib import experiments, paths

        if chars_input is not None:
            _set_chars_input(chars_input)

        timer = SelfTimer()
        wrapped = install_timers(timer)
        get_profile, trial_function, _, _ = _api()
        profile = get_profile(scale)
        if seeds is not None:
            profile = dataclasses.replace(profile, seeds=seeds)
        runs_root = str(paths.runs_dir(scale))
        fns = {n: trial_function(_resolve(experiments, n), profile, runs_root, threads=1) for n in names}
    except Exception as e:  # noqa: BLE001 - reported to the parent
        results.put(("error", wid, f"{type(e).__name__}: {e}"))
        return
    results.put(("ready", wid, wrapped))
    while (task := tasks.get()) is not None:
        index, name, config, budget = task
        timer.reset()
        t0 = time.perf_counter()
        try:
            timer.enter("other")
            try:
                res = fns[name](config, budget, 0)
            finally:
                timer.exit()
        except BaseException:  # noqa: BLE001
            results.put(("failed", wid, index, traceback.format_exc()))
            return
        results.put(("done", wid, index, int(res.env_steps), res.status, time.perf_counter() - t0, timer.times))


# --------------------------------------------------------------------------------- in the parent


def _check_revisions(ctx: Any, revisions: list[tuple[str, Path]], slice_: list[Trial]) -> None:
    names = sorted({t.name for t in slice_})
    configs = [t.config for t in slice_]
    from concurrent.futures import ProcessPoolExecutor

    for label, root in revisions:
        with ProcessPoolExecutor(1, mp_context=ctx) as pool:
            problems = pool.submit(preflight, str(root), names, configs).result()
        if problems:
            raise SystemExit(f"{label} ({root}) cannot run the slice:\n  " + "\n  ".join(problems))


def run_slice(ctx: Any, label: str, root: Path, slice_: list[Trial], workers: int, scale: str,
              seeds: int | None, chars_input: str | None = None) -> Measured:
    """Run the slice at the revision in `root` on `workers` spawned processes, in a scratch GROWLIB_ROOT (MiniHack
    runs with the input layer `chars_input`; None: the revision's own)."""
    out = Measured(label, workers)
    scratch = tempfile.mkdtemp(prefix=f"hpo_profile-{label.split()[0]}-")
    tasks, results = ctx.Queue(), ctx.Queue()
    names = sorted({t.name for t in slice_})
    procs = [ctx.Process(target=worker, args=(w, str(root), scratch, scale, seeds, names, tasks, results, chars_input),
                         daemon=True) for w in range(workers)]
    out.load = (os.getloadavg()[0], float("nan"))

    def receive() -> tuple[Any, ...]:
        while True:
            try:
                return results.get(timeout=5)
            except queue.Empty:
                dead = [p for p in procs if p.exitcode is not None]
                if dead:
                    raise RuntimeError(f"{label}: worker process {dead[0].pid} exited ({dead[0].exitcode})") from None

    try:
        for p in procs:
            p.start()
        for _ in procs:
            msg = receive()
            if msg[0] == "error":
                raise SystemExit(f"{label}: worker {msg[1]} could not start: {msg[2]}")
            wrapped = msg[2]
        print(f"# {label}: {workers} workers ready (growlib from {root}); timed: {', '.join(wrapped)}", flush=True)
        by_index = {t.index: t for t in slice_}
        waiting = {t.index: t for t in slice_ if t.after is not None}
        t0 = time.perf_counter()

        def send(t: Trial) -> None:
            tasks.put((t.index, t.name, t.config, t.budget))

        for t in slice_:
            if t.after is None:
                send(t)
        for _ in slice_:
            msg = receive()
            if msg[0] == "failed":
                t = by_index[msg[2]]
                raise RuntimeError(f"{label}: trial {t.name} budget {t.budget} failed on worker {msg[1]}:\n{msg[3]}")
            _, wid, index, steps, status, secs, times = msg
            t = by_index[index]
            out.trials.append((t, steps, secs, status))
            out.env_steps += steps
            out.busy += secs
            for k, v in times.items():
                out.times[k] += v
            print(f"[{label}] {t.family:<11} {t.name:<30} budget {t.budget}  {steps:>7,} env steps  {secs:6.1f} s"
                  f"  ({status}, worker {wid}, {steps / secs:.0f} steps/s)", flush=True)
            for u in [u for u in waiting.values() if u.after == index]:
                send(waiting.pop(u.index))
        out.wall = time.perf_counter() - t0
    finally:
        for _ in procs:
            tasks.put(None)
        for p in procs:
            p.join(timeout=30)
            if p.is_alive():
                p.terminate()
                p.join()
        shutil.rmtree(scratch, ignore_errors=True)
    out.load = (out.load[0], os.getloadavg()[0])
    return out


def _worktree(rev: str) -> tuple[str, Path]:
    """A detached worktree of `rev` under /tmp (replacing a stale one); returns (full sha, path)."""
    git = ["git", "-C", str(REPO)]
    sha = subprocess.run([*git, "rev-parse", "--verify", f"{rev}^{{commit}}"], check=True, capture_output=True,
                         text=True).stdout.strip()
    path = Path(tempfile.gettempdir()) / f"growlib-base-{sha[:7]}"
    if path.exists():
        subprocess.run([*git, "worktree", "remove", "--force", str(path)], capture_output=True)
        shutil.rmtree(path, ignore_errors=True)
        subprocess.run([*git, "worktree", "prune"], check=True, capture_output=True)
    subprocess.run([*git, "worktree", "add", "--detach", str(path), sha], check=True, capture_output=True)
    return sha, path


def _remove_worktree(path: Path) -> None:
    subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(path)], capture_output=True)
    shutil.rmtree(path, ignore_errors=True)
    subprocess.run(["git", "-C", str(REPO), "worktree", "prune"], capture_output=True)


def report(runs: list[Measured]) -> None:
    """The breakdown table, one column per revision."""
    width = 24
    print("\n## HPO trial loop: training env steps/s for the machine and shares of worker time (W x wall)")
    print(f"{'':<16}" + "".join(f"{m.label:>{width}}" for m in runs))
    rows = [
        ("env steps/s", lambda m: f"{m.rate:,.1f}"),
        ("train env steps", lambda m: f"{m.env_steps:,}"),
        ("trials", lambda m: f"{len(m.trials)}"),
        ("wall", lambda m: f"{m.wall:.1f} s"),
        ("worker time", lambda m: f"{m.workers} x {m.wall:.1f} s"),
        ("load avg", lambda m: f"{m.load[0]:.2f} -> {m.load[1]:.2f}"),
    ]
    for name, cell in rows:
        print(f"{name:<16}" + "".join(f"{cell(m):>{width}}" for m in runs))
    for key, name in SHARES:
        print(f"{name:<16}" + "".join(f"{f'{100 * m.share(key):.1f}% ({m.seconds(key):.1f} s)':>{width}}"
                                       for m in runs))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="budget 1 only, no static trial, 1 PPO seed per trial")
    ap.add_argument("--baseline", metavar="REV", help="also run the slice at git revision REV (a worktree)")
    ap.add_argument("--trials", type=int, default=1, help="configurations per family (default 1)")
    ap.add_argument("--seeds", type=int, default=None,
                    help="PPO seeds per trial (default: 1 in --quick, else the scale's: small 2)")
    ap.add_argument("--workers", type=int, default=2, help="worker processes, one torch thread each (default 2)")
    ap.add_argument("--scale", default="small", help="scale profile of the trials (default small; ci for tests)")
    ap.add_argument("--families", default=",".join(g[0] for g in GROWN), help="comma-separated families")
    ap.add_argument("--seed", type=int, default=0, help="seed of the search space's sampler (default 0)")
    ap.add_argument("--chars-input", default="dense",
                    help="comma-separated MiniHack input layers of the current tree, run one after the other "
                         "(default dense)")
    args = ap.parse_args()
    layers = [c for c in args.chars_input.split(",") if c]
    if not layers or any(c not in ("dense", "sparse") for c in layers):
        ap.error(f"--chars-input takes dense and / or sparse, got {args.chars_input!r}")
    families = [f for f in args.families.split(",") if f]
    unknown = sorted(set(families) - {g[0] for g in GROWN})
    if unknown or not families:
        ap.error(f"unknown families {unknown}; valid: {', '.join(g[0] for g in GROWN)}")
    trials = args.trials
    seeds = args.seeds if args.seeds is not None else 1 if args.quick else None
    if trials < 1 or args.workers < 1 or (seeds is not None and seeds < 1):
        ap.error("--trials, --workers and --seeds must be >= 1")
    t_start = time.perf_counter()

    sys.path.insert(0, str(REPO))
    try:
        scale_seeds = _api()[0](args.scale).seeds
    except ValueError as e:
        ap.error(str(e))
    slice_ = plan(families, trials, args.quick, args.seed)
    ctx = mp.get_context("spawn")
    revisions: list[tuple[str, Path, str | None]] = (
        [("current", REPO, None)] if layers == ["dense"] else [(f"current {c}", REPO, c) for c in layers])
    base_path = None
    try:
        if args.baseline:
            sha, base_path = _worktree(args.baseline)
            revisions.append((f"baseline {args.baseline}", base_path, None))
        print(f"# machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cpus, python "
              f"{platform.python_version()}; mode {'quick' if args.quick else 'full'}, scale {args.scale}, "
              f"{args.workers} workers x 1 thread, {seeds or scale_seeds} PPO seeds per trial, sampler seed {args.seed}"
              + (f"; baseline {args.baseline} = {sha[:12]}" if args.baseline else ""))
        print(f"# slice: {len(slice_)} trials")
        for t in slice_:
            after = f" (after trial {t.after})" if t.after is not None else ""
            print(f"#   {t.index}: {t.name} budget {t.budget}{after} {t.config}")
        _check_revisions(ctx, [(label, root) for label, root, _ in revisions], slice_)
        runs = []
        for label, root, layer in revisions:  # one after the other: the machine's cores are the resource measured
            runs.append(run_slice(ctx, label, root, slice_, args.workers, args.scale, seeds, layer))
    finally:
        if base_path is not None:
            _remove_worktree(base_path)
    reference = runs[-1] if args.baseline else runs[0]  # the baseline's, or the first layer's
    current = runs[-2] if args.baseline else runs[-1]  # the last layer's
    if len(runs) > 1:
        steps = [{t.index: s for t, s, _, _ in m.trials} for m in (current, reference)]
        differ = [i for i in steps[0] if steps[0][i] != steps[1].get(i)]
        if differ:
            print(f"# note: trials {differ} train different env steps at the two revisions "
                  "(their protocols differ); rates are per env step")
    report(runs)
    print(f"\n# total wall of this invocation: {time.perf_counter() - t_start:.0f} s")
    if len(runs) > 1:
        for m in runs:
            if m is not reference:
                print(f"# {m.label} over {reference.label}: {m.rate / reference.rate:.2f}x")
        print(f"speedup {current.rate / reference.rate:.2f}x")


if __name__ == "__main__":
    main()
