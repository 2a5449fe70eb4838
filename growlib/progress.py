"""What a long HPO matrix is doing, in plain lines on stdout (papermill streams a notebook's stdout to the
terminal with ``--stdout-file /dev/stdout``; tqdm bars inside a kernel never reach it).

One line before anything runs (what will run, its env steps, the expected wall time from measured rates),
at most one line every few seconds while trials finish (env steps done of the total, trials, rate, ETA),
and one line per finished HPO. Thread-safe: every approach's HPO may run in its own driver thread.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import IO

from growlib import prose

MEASURED_STEPS_PER_S: dict[str, float] = {"ci": 340.0, "small": 546.0, "full": 546.0}
"""Machine-wide training env steps/s of the HPO on this 2-core machine with 2 workers, measured
2026-12-16 at computation version 2: ci 145,408 env steps in ~7 min of notebook 02 on a fresh clone;
small ``benchmarks/hpo_profile.py --quick`` (546.5 env steps/s; full scale: no measurement, small's
rate). Used for the first estimate only, when this scale's store has no finished stage yet."""
MEASURED_SOURCE = "measured here on 2026-12-16, 2 workers"
"""Where :data:`MEASURED_STEPS_PER_S` comes from, as the first estimate's line names it."""


@dataclass
class MatrixProgress:
    """Progress of a set of HPOs (and fixed-configuration runs), each with its total env steps."""

    scale: str
    """The scale being run."""
    totals: dict[str, int]
    """Env steps (all seeds) each job will spend, by ``experiment/approach`` (HPOs that finished before
    are left out: their replayed trials count as trials, not as env steps done)."""
    n_workers: int = 1
    """Parallel workers (for the first estimate from a per-worker rate)."""
    every_s: float = 5.0
    """At most one progress line this often."""
    out: IO[str] = field(default_factory=lambda: sys.stdout)
    """Where the lines go."""
    done: dict[str, int] = field(default_factory=dict)
    trials: int = 0
    _live_steps: int = 0  # computed in this call (not replayed from a journal): the rate's numerator
    _start: float = field(default_factory=time.monotonic)
    _last: float = 0.0
    _lock: threading.Lock = field(default_factory=threading.Lock)

    @property
    def total(self) -> int:
        """Env steps of the whole matrix (all seeds)."""
        return sum(self.totals.values())

    def _say(self, line: str) -> None:
        print(line, file=self.out, flush=True)

    def announce(self, what: str, rate: float | None, rate_source: str, shipped: str) -> None:
        """The line before anything runs: `what` (e.g. "4 experiments, 12 HPOs"), the env steps, the
        expected wall time at `rate` env steps/s for the machine (None: no estimate), and what finished
        before (shipped or cached)."""
        eta = f"expected {prose.duration(self.total / rate)} here at {rate:,.0f} env steps/s ({rate_source})" \
            if rate else "no rate measured yet"
        self._say(f"[hpo] scale={self.scale}: {what}, {self.total:,} env steps; {eta}; {shipped}")

    def trial(self, job: str, env_steps: int, replayed: bool) -> None:
        """One finished trial of `job` (replayed ones come from the journal: no time was spent on them)."""
        with self._lock:
            if job in self.totals:  # not a finished HPO being replayed
                self.done[job] = self.done.get(job, 0) + env_steps
            self.trials += 1
            if not replayed:
                self._live_steps += env_steps
            now = time.monotonic()
            if now - self._last < self.every_s:
                return
            self._last = now
            done = min(sum(self.done.values()), self.total)
            elapsed = now - self._start
            rate = self._live_steps / elapsed if elapsed > 0 and self._live_steps else 0.0
            eta = f"ETA {prose.duration((self.total - done) / rate)}" if rate else "ETA -"
            self._say(f"[hpo] {done:,} / {self.total:,} env steps ({100 * done / max(1, self.total):.0f}%), "
                      f"{self.trials} trials, {rate:,.0f} env steps/s, {eta}")

    def finished(self, job: str, trials: int, incumbent_cost: float | None, steps_per_seed: float) -> None:
        """One line per finished HPO."""
        cost = "no incumbent" if incumbent_cost is None else f"incumbent cost {incumbent_cost:.4g}"
        with self._lock:
            self._say(f"[hpo] done {job}: {trials} trials, {cost}, {steps_per_seed:,.0f} env steps per seed, "
                      f"{prose.duration(time.monotonic() - self._start)} since the start")


def store_rate(stage_rates: Sequence[tuple[float, float]], n_workers: int) -> float | None:
    """Machine-wide env steps/s from finished stages (env steps, wall seconds) of this scale's store:
    the per-worker rate times the workers that can run at once (at most one per core)."""
    steps = sum(s for s, _ in stage_rates)
    wall = sum(w for _, w in stage_rates)
    if steps <= 0 or wall <= 0:
        return None
    return steps / wall * max(1, min(n_workers, os.cpu_count() or 1))
