"""Shipped results: folders under ``results/`` (tracked by git) that a reader has without rerunning anything.

A shipped folder is written whole or not at all (built beside its place and renamed), and carries a
``MANIFEST.json``: what produced it (the code commit, the machine, dates) and a sha256 per file, which readers
check before they use a file.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import shutil
import subprocess
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

MANIFEST = "MANIFEST.json"
"""The manifest's file name inside a shipped folder."""


def now() -> str:
    """The UTC time, ISO 8601 to the second."""
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


def commit() -> str:
    """The code's git commit, ``+dirty`` when tracked files have changes (``unknown`` without git)."""
    here = Path(__file__).parent
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True,
                              check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=here,
                               capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("+dirty" if dirty else "")


def machine() -> dict[str, Any]:
    """This machine: cores, CPU model, Python version."""
    model = platform.processor() or "unknown"
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
        model = next((ln.split(":", 1)[1].strip() for ln in lines if ln.startswith("model name")), model)
    except OSError:
        pass
    return {"cores": os.cpu_count(), "cpu": model, "python": platform.python_version()}


def same_cpu(cpu: str) -> bool:
    """Whether `cpu` (a MANIFEST's ``machine.cpu``) is this machine's CPU kind, the only one that reproduces a
    result bit for bit (:func:`verify_line`)."""
    return cpu == machine()["cpu"]


OTHER_CPU = "OTHER-CPU"
"""How a verify line starts for a retrained result that differs from one shipped from another CPU kind."""


def verify_line(what: str, difference: str | None, shipped_cpu: str, ok: str) -> str:
    """The verify line of `what`, retrained here and compared with what a machine whose CPU is `shipped_cpu`
    shipped: ``OK {ok}`` when it matches bit for bit (`difference` None); else ``MISMATCH`` naming the
    `difference` on the same CPU kind, and :data:`OTHER_CPU` on another kind, which is not a failure. PPO's float
    arithmetic differs between CPU kinds and the difference grows within one stage (measured: the pinned tiny Ant
    run of ``tests/test_train.py`` ends at 1005.7917 on ``Intel(R) Xeon(R) Processor`` and 1003.6679 on
    ``AMD EPYC``), so only the CPU kind that made a result can check it bit for bit."""
    if difference is None:
        return f"OK {what}: {ok}"
    if same_cpu(shipped_cpu):
        return f"MISMATCH {what}: {difference}"
    return (f"{OTHER_CPU} {what}: {difference}; shipped from a {shipped_cpu!r} CPU, this one is "
            f"{machine()['cpu']!r}, whose float arithmetic may differ: not a failure, only the CPU kind that made it "
            "checks it bit for bit")


def verified(lines: list[str]) -> bool:
    """Whether verify `lines` hold no failure: each is ``OK`` or an :data:`OTHER_CPU` difference."""
    return all(line.startswith(("OK", OTHER_CPU)) for line in lines)


def sha256(path: Path) -> str:
    """Hex sha256 of a file."""
    return hashlib.sha256(path.read_bytes()).hexdigest()


def write_folder(out: Path, fill: Callable[[Path], dict[str, Any]]) -> Path:
    """Build the shipped folder `out`: ``fill(tmp)`` writes its files into a temporary sibling and returns the
    manifest's fields; the manifest (with a sha256 per file, subfolders included) is added and the folder
    renamed into place."""
    tmp = out.with_name(out.name + ".tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    meta = fill(tmp)
    meta["files"] = {p.relative_to(tmp).as_posix(): sha256(p) for p in sorted(tmp.rglob("*")) if p.is_file()}
    (tmp / MANIFEST).write_text(json.dumps(meta, indent=1, sort_keys=True))
    if out.exists():
        shutil.rmtree(out)
    tmp.rename(out)
    return out


class ManifestError(ValueError):
    """A shipped folder's MANIFEST that cannot be read: its one-line message names the file and what to do."""


def read_manifest(folder: Path, check: bool = True) -> dict[str, Any]:
    """A shipped folder's manifest (``path`` added); with `check`, raise if a file is missing or altered. A manifest
    that is not a JSON object with a ``files`` table raises :class:`ManifestError`, naming it."""
    path = folder / MANIFEST
    fix = f"restore it (git checkout -- {path}) or ship the folder again"
    try:
        meta = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ManifestError(f"{path} is not valid JSON ({e.msg} at line {e.lineno} column {e.colno}; truncated?): "
                            f"{fix}") from None
    except UnicodeDecodeError as e:
        raise ManifestError(f"{path} is not UTF-8 text ({e.reason}): {fix}") from None
    if not isinstance(meta, dict) or not isinstance(meta.get("files"), dict):
        what = "has no \"files\" table" if isinstance(meta, dict) else f"is a JSON {type(meta).__name__}, not an object"
        raise ManifestError(f"{path} {what} (the sha256 of each shipped file): {fix}")
    if check:
        for name, digest in meta["files"].items():
            if not (folder / name).is_file() or sha256(folder / name) != digest:
                raise ValueError(f"{folder / name} is missing or does not match its {MANIFEST} checksum")
    return {**meta, "path": str(folder)}
