"""Every path of the study, anchored at the repository root; outputs are keyed by scale."""

from __future__ import annotations

import os
from pathlib import Path

ROOT: Path = Path(os.environ.get("GROWLIB_ROOT", Path(__file__).resolve().parent.parent))
"""Repository root (override with GROWLIB_ROOT, e.g. a shared cluster folder)."""

SCALES: tuple[str, ...] = ("ci", "small", "full")
"""Valid scale profiles, smallest first."""


def check_scale(scale: str) -> str:
    """Return `scale` if valid, else raise one clear error listing the valid ones."""
    if scale not in SCALES:
        raise ValueError(f"unknown scale {scale!r}; valid scales: {', '.join(SCALES)}")
    return scale


def data_dir(scale: str) -> Path:
    """Run outputs of one scale: data/<scale>/ (git-ignored)."""
    return ROOT / "data" / check_scale(scale)


def figures_dir(scale: str) -> Path:
    """Figures and tables of the runs of one scale: figures/ at full scale, data/<scale>/figures otherwise."""
    out = ROOT / "figures" if check_scale(scale) == "full" else data_dir(scale) / "figures"
    out.mkdir(parents=True, exist_ok=True)
    return out


def db_path(scale: str) -> Path:
    """The SQLite results store of one scale."""
    return data_dir(scale) / "results.sqlite"


def runs_dir(scale: str) -> Path:
    """Per-run folders (checkpoints, TensorBoard logs), named by run hash."""
    return data_dir(scale) / "runs"


def smac_dir(scale: str) -> Path:
    """SMAC's own output folders (DeepCAVE reads them)."""
    return data_dir(scale) / "smac"


def shipped_dir() -> Path:
    """The shipped results (results/, tracked): one MANIFEST.json per shipped folder."""
    return ROOT / "results"


def report_dir() -> Path:
    """The committed report built from the shipped results (report/, tracked; :mod:`growlib.site`)."""
    return ROOT / "report"
