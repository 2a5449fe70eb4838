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
    """This machine: cores, CPU model name, CPU kind (:func:`cpu_kind_of`), Python version."""
    model, cpuinfo = platform.processor() or "unknown", ""
    try:
        cpuinfo = Path("/proc/cpuinfo").read_text()
    except OSError:
        pass
    model = _cpuinfo_field(cpuinfo, "model name") or model
    return {"cores": os.cpu_count(), "cpu": model, "cpu_kind": cpu_kind_of(model, cpuinfo),
            "python": platform.python_version()}


def _cpuinfo_field(cpuinfo: str, name: str) -> str | None:
    """The first value of field `name` in the text of ``/proc/cpuinfo`` (None without it)."""
    for line in cpuinfo.splitlines():
        key, sep, value = line.partition(":")
        if sep and key.strip() == name:
            return value.strip()
    return None


def cpu_kind_of(model: str, cpuinfo: str) -> str:
    """The CPU kind of a machine whose CPU model name is `model` and whose ``/proc/cpuinfo`` reads `cpuinfo`: the
    model name with the x86 family and model numbers, which name its microarchitecture. A model name alone does not:
    virtual machines report ``AMD EPYC`` for several generations, and their float arithmetic differs (measured:
    Room run ``a/grown-d4/seed0``, shipped on 2026-12-18 from an ``AMD EPYC``, retrains at 0b86ab3 and at 65e1223
    alike to a different return at its third periodic evaluation on an ``AMD EPYC (family 26, model 2)``, where
    ``a/static-d1/seed0``, shipped on 2026-12-22 from an ``AMD EPYC``, retrains bit for bit)."""
    family, number = _cpuinfo_field(cpuinfo, "cpu family"), _cpuinfo_field(cpuinfo, "model")
    return model if family is None or number is None else f"{model} (family {family}, model {number})"


def cpu_kind(record: dict[str, Any]) -> str:
    """The CPU kind a machine record (:func:`machine`, as a MANIFEST keeps it) names; a record from before the
    kind was recorded names its model name only, which this says, so it is never taken for this machine's kind."""
    return record.get("cpu_kind") or f"{record.get('cpu', 'unknown')} (family and model not recorded)"


def same_cpu(kind: str) -> bool:
    """Whether CPU `kind` (:func:`cpu_kind` of a MANIFEST's machine) is this machine's, the only kind that
    reproduces a result bit for bit (:func:`verify_line`)."""
    return kind == cpu_kind(machine())


def cpu_rank(record: dict[str, Any]) -> int:
    """How near the CPU of machine record `record` is to this machine's, for choosing what to retrain: 0 this kind
    (checked bit for bit), 1 this model name with no kind recorded (it may be this kind: a result that matches is
    ``OK``, one that differs is :data:`OTHER_CPU`), 2 another CPU."""
    here = machine()
    if same_cpu(cpu_kind(record)):
        return 0
    return 1 if not record.get("cpu_kind") and record.get("cpu") == here["cpu"] else 2


OTHER_CPU = "OTHER-CPU"
"""How a verify line starts for a retrained result that differs from one shipped from another CPU kind."""


def verify_line(what: str, difference: str | None, shipped_kind: str, ok: str) -> str:
    """The verify line of `what`, retrained here and compared with what a machine of CPU kind `shipped_kind`
    (:func:`cpu_kind`) shipped: ``OK {ok}`` when it matches bit for bit (`difference` None); else ``MISMATCH``
    naming the `difference` on the same CPU kind, and :data:`OTHER_CPU` on another kind (or one not recorded),
    which is not a failure. PPO's float arithmetic differs between CPU kinds and the difference grows within one
    stage (measured: the pinned tiny Ant run of ``tests/test_train.py`` ends at 1005.7917 on ``Intel(R) Xeon(R)
    Processor`` and 1003.6679 on ``AMD EPYC``; :func:`cpu_kind_of` for two ``AMD EPYC`` kinds), so only the CPU
    kind that made a result can check it bit for bit."""
    if difference is None:
        return f"OK {what}: {ok}"
    if same_cpu(shipped_kind):
        return f"MISMATCH {what}: {difference}"
    return (f"{OTHER_CPU} {what}: {difference}; shipped from a {shipped_kind!r} CPU, this one is "
            f"{cpu_kind(machine())!r}, whose float arithmetic may differ: not a failure, only the CPU kind that made "
            "it checks it bit for bit")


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
