"""What each built figure and table of the report shows: its thesis ids and its caption.

An artifact of the thesis inventory (:data:`growlib.report.ARTIFACTS`) is captioned by its ids, title and note; any
other figure by the title :func:`growlib.plots.save` stored in it, a table by the caption
:func:`growlib.plots.table_to_files` wrote into its LaTeX file. A replication's figure (:data:`growlib.replications.
REPLICATIONS`) carries the ids of the thesis figure it draws again. :mod:`growlib.site` captions the report with it.
"""

from __future__ import annotations

import re
from pathlib import Path

from PIL import Image

from growlib import report
from growlib.replications import REPLICATIONS

_ARTIFACTS_BY_STEM = {a.stem: a for a in report.ARTIFACTS}


def _replication_ids(stem: str) -> str:
    """The thesis ids a replication figure draws again (the training figure of its grown approach, the action-size
    figure), from the artifacts of its replication's experiment; empty for any other file."""
    for rep in REPLICATIONS.values():
        if not stem.startswith(rep.stem + "_"):
            continue
        rest = stem.removeprefix(rep.stem + "_")
        kind = "action_size" if rest.startswith("action_size") else "training" if rest.startswith("training") else ""
        return " = ".join(dict.fromkeys(
            a.label for a in report.ARTIFACTS if a.kind == kind and a.experiment == rep.experiment
            and (kind == "action_size" or rest.endswith("_" + a.approaches[0]))))
    return ""


def png_title(path: Path) -> str:
    """The title :func:`growlib.plots.save` stored in a PNG (empty if none)."""
    with Image.open(path) as im:
        return str(getattr(im, "text", {}).get("Title", ""))


def _tex_caption(csv: Path) -> str:
    r"""The ``\caption{...}`` that :func:`growlib.plots.table_to_files` wrote beside a CSV (empty if none), LaTeX
    escapes undone."""
    tex = csv.with_suffix(".tex")
    m = re.search(r"\\caption\{(.*?)\}\s*$", tex.read_text(), re.M | re.S) if tex.exists() else None
    return re.sub(r"\\([%&_#$])", r"\1", m.group(1)).replace("\\textasciitilde ", "~") if m else ""


def caption(path: Path) -> tuple[str, str]:
    """(thesis ids, caption) of a built figure or table."""
    a = _ARTIFACTS_BY_STEM.get(path.stem)
    if a is not None:
        what = " ".join(a.title.split("\n", 1)[-1].split())
        return a.label, f"{report.KIND_TITLES[a.kind]}: {what}." + (f" Note: {a.note}." if a.note else "")
    told = png_title(path) if path.suffix == ".png" else _tex_caption(path)
    return _replication_ids(path.stem), told or path.stem.replace("_", " ")
