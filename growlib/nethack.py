"""NetHack made reproducible under NLE 1.3.0: its seeding and its clock, as gymnasium wrappers.

Seeding: NLE ignores ``reset(seed=...)``, so :class:`NetHackSeeding` seeds NetHack's core, disp and lgen RNGs (and
the env's ``np_random``) from the seed of ``reset(seed=s)``, and every later ``reset()`` from a generator seeded
by ``s``.

Clock: NetHack reads the wall clock. A full moon (+1 Luck), a new moon, Friday the 13th (-1
Luck), night (22:00-05:59) and midnight (00:xx) change how the game plays, so a seeded Monster
room played other moves at 00:30 than at noon, and on Dec 24 than on Dec 17 (tests/test_env_contract.py).
:class:`NetHackClock` pins the local time NetHack sees to a plain Wednesday daytime
(:data:`NETHACK_CLOCK`) for the length of every reset and step (NLE 1.3.0 has no option for it).
"""

from __future__ import annotations

import calendar
import os
import struct
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.utils import RecordConstructorArgs

NETHACK_CLOCK = (2000, 1, 12, 8)
"""(year, month, day, hour) of the local time NetHack sees: a Wednesday of the first quarter
moon (NetHack's phase 2), so no full / new moon and no Friday the 13th, and 08:00-19:59, so
neither night nor midnight."""
_CLOCK_SPAN = 12 * 3600  # each transition of the zone restarts NetHack's clock at NETHACK_CLOCK
_CLOCK_TRANSITIONS = 250  # 125 days from the day before the zone file was written (at most 256: one type each)
_UNSET_TZ = ":/etc/localtime"  # glibc's zone when TZ is unset
_clock_zone: tuple[int, str] | None = None  # (end of its coverage, TZ value) of this process's zone


def _clock_tzif(start: int) -> bytes:
    """A TZif (RFC 8536, version 2) zone whose local time runs from :data:`NETHACK_CLOCK` for
    12 hours and then starts over, every 12 hours from `start` (a UTC epoch second) on: one
    local time type (offset) per transition, ``offset = clock - transition``."""
    clock = calendar.timegm((*NETHACK_CLOCK, 0, 0))  # NETHACK_CLOCK as if it were UTC
    trans = [start + k * _CLOCK_SPAN for k in range(_CLOCK_TRANSITIONS)]
    abbr = b"NLE\0"

    def header(timecnt: int, typecnt: int) -> bytes:  # isutcnt, isstdcnt, leapcnt, timecnt, typecnt, charcnt
        return b"TZif2" + bytes(15) + struct.pack(">6l", 0, 0, 0, timecnt, typecnt, len(abbr))

    v1 = header(0, 1) + struct.pack(">lBB", 0, 0, 0) + abbr  # readers of version 2 skip it
    v2 = (header(len(trans), len(trans)) + struct.pack(f">{len(trans)}q", *trans) + bytes(range(len(trans)))
          + b"".join(struct.pack(">lBB", clock - t, 0, 0) for t in trans) + abbr)
    return v1 + v2 + b"\n\n"  # empty footer: no rule after the last transition


def _clock_tz(now: float, check: bool = False) -> str:
    """The TZ value of the pinned clock: a zone file under the temporary folder, written once
    per process and again after 124 days, or when `check` finds it gone (a cleaner of the
    temporary folder would silently leave NetHack on UTC)."""
    global _clock_zone
    if _clock_zone is None or now > _clock_zone[0] or (check and not Path(_clock_zone[1][1:]).exists()):
        start = int(now // 86400) * 86400 - 86400
        path = Path(tempfile.gettempdir()) / f"growlib-nethack-clock-{start}.tzif"
        if not path.exists():  # several workers may write it at once: write aside, then rename
            tmp = path.with_suffix(f".{os.getpid()}")
            tmp.write_bytes(_clock_tzif(start))
            os.replace(tmp, path)
        _clock_zone = (start + (_CLOCK_TRANSITIONS - 2) * _CLOCK_SPAN, f":{path}")
    return _clock_zone[1]


def _pin_clock(check: bool = False) -> str | None:
    """Point TZ at the pinned clock's zone; returns the process's own TZ (None: unset)."""
    old = os.environ.get("TZ")
    os.environ["TZ"] = _clock_tz(time.time(), check)
    return old


def _unpin_clock(old: str | None) -> None:
    """Give the process its own TZ back (see :func:`nethack_clock`). An unset TZ comes back as
    ``:/etc/localtime``, which is what glibc reads for an unset one: replacing a variable swaps one
    pointer, while removing one shifts the environment under any thread reading it."""
    os.environ["TZ"] = _UNSET_TZ if old is None else old
    if time.localtime().tm_year == NETHACK_CLOCK[0]:
        # NetHack's localtime() loaded the pinned zone into the C library's one time-zone state,
        # which every later local time (Python's, the logs') reads: load the process's own again
        time.tzset()


@contextmanager
def nethack_clock() -> Iterator[None]:
    """Within it, the C library's ``localtime()`` is :data:`NETHACK_CLOCK` (TZ points at a zone
    that keeps it there); the process's own TZ and local time are restored on leaving. NetHack
    runs only inside NLE's reset and step, so pinning those pins every time it reads the clock."""
    old = _pin_clock(check=True)
    try:
        yield
    finally:
        _unpin_clock(old)


class NetHackClock(gym.Wrapper, RecordConstructorArgs):
    """Plays NetHack at :data:`NETHACK_CLOCK`'s local time, whatever the wall clock says (see
    the module docstring: moon phase, Friday the 13th, night and midnight change the game)."""

    def __init__(self, env: gym.Env) -> None:
        RecordConstructorArgs.__init__(self)
        gym.Wrapper.__init__(self, env)

    def reset(self, **kwargs: Any):
        with nethack_clock():
            return self.env.reset(**kwargs)

    def step(self, action: Any):  # the hot path: no context manager
        old = _pin_clock()
        try:
            return self.env.step(action)
        finally:
            _unpin_clock(old)


class NetHackSeeding(gym.Wrapper, RecordConstructorArgs):
    """gymnasium's seeding contract for an NLE env, which ignores ``reset(seed=...)``.

    ``reset(seed=s)`` seeds NetHack's core, disp and level-generator RNGs (no anti-TAS
    reseeding) with three draws of ``default_rng(s)``, and the env's ``np_random`` with `s`;
    every later ``reset()`` takes the next three draws (NLE re-randomises after each reset).
    Before any seed is given, NLE picks its own random seeds.
    """

    def __init__(self, env: gym.Env) -> None:
        RecordConstructorArgs.__init__(self)
        gym.Wrapper.__init__(self, env)
        self._rng: np.random.Generator | None = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        if self._rng is not None:
            core, disp, lgen = self._rng.integers(0, 2**62, size=3)
            self.env.unwrapped.seed(int(core), int(disp), reseed=False, lgen=int(lgen))
        if options is not None:
            # NLE 1.3.0 hands `options` to NetHack, which reads options["wizkit_items"] unguarded
            # (a plain ``options={}`` raised KeyError); None there means "no wizard kit".
            options = {"wizkit_items": None, **options}
        return self.env.reset(seed=seed, options=options)  # NLE seeds np_random with `seed`
