"""One process at a time runs an HPO: a lock file beside its SMAC run folder, held by ``flock``.

The kernel releases an ``flock`` when its holder ends, however it ends (SIGKILL included), so a killed holder never
blocks anyone; the file names its holder (pid, host, since when), which a waiting process says in one line.
"""

from __future__ import annotations

import fcntl
import json
import os
import socket
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any


def lock_path(out_dir: str | Path, approach: str, seed: int) -> Path:
    """The lock file of the HPO whose run folder is ``<out_dir>/<approach>/<seed>/``: beside it, not inside (SMAC's
    folder is shipped and read by DeepCAVE)."""
    return Path(out_dir) / f".{approach}.{seed}.lock"


_HELD: dict[Path, int] = {}
"""Lock files this process holds, with how many nested :func:`hpo_lock` calls hold each."""
_HELD_GUARD = threading.Lock()


def _holder(fd: int) -> dict[str, Any]:
    """Who wrote the lock file open at `fd` (``{}``: nobody yet, or released cleanly)."""
    os.lseek(fd, 0, os.SEEK_SET)
    raw = os.read(fd, 4096)
    try:
        return dict(json.loads(raw)) if raw.strip() else {}
    except ValueError:
        return {}


def _who(h: dict[str, Any]) -> str:
    since = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(h["since"])) if "since" in h else "?"
    return f"pid {h.get('pid', '?')} on host {h.get('host', '?')} (since {since})"


@contextmanager
def hpo_lock(path: str | Path, what: str, timeout_s: float | None = None, poll_s: float = 0.5) -> Iterator[None]:
    """Hold the lock file `path` of the HPO `what` for the block: one process at a time runs an HPO.

    Another process's holding it is said in one line naming the holder (pid, host), then waited for; after
    `timeout_s` seconds (None: wait as long as it takes; 0: do not wait) a ``RuntimeError`` naming the holder is
    raised instead. The lock is an ``flock`` that the kernel releases when its holder ends, however it ends
    (SIGKILL included), so a killed holder never blocks anyone: the next one takes the lock at once and says whose
    it was. Nested calls of one process for the same file hold it once."""
    path = Path(path).resolve()
    with _HELD_GUARD:
        if path in _HELD:
            _HELD[path] += 1
            nested = True
        else:
            nested = False
    if nested:
        try:
            yield
        finally:
            with _HELD_GUARD:
                _HELD[path] -= 1
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        start, said = time.monotonic(), False
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                h = _holder(fd)
                if timeout_s is not None and time.monotonic() - start >= timeout_s:
                    raise RuntimeError(f"{what} is being run by {_who(h)} (lock {path}); wait for it to finish, "
                                       "or stop that process") from None
                if not said and h:
                    print(f"[hpo] {what} is being run by {_who(h)}: waiting for it (lock {path})", flush=True)
                    said = True
                time.sleep(poll_s)
        old = _holder(fd)
        if old:  # its holder ended without releasing it: killed
            print(f"[hpo] {what}: the lock's last holder, {_who(old)}, ended without releasing it; going on from "
                  "its journal", flush=True)
        os.ftruncate(fd, 0)
        os.lseek(fd, 0, os.SEEK_SET)
        os.write(fd, json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "since": time.time(),
                                 "what": what}).encode())
        os.fsync(fd)
        with _HELD_GUARD:
            _HELD[path] = 1
        try:
            yield
        finally:
            with _HELD_GUARD:
                del _HELD[path]
            os.ftruncate(fd, 0)  # released cleanly: nobody's
    finally:
        os.close(fd)  # closing releases the flock
