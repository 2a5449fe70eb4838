"""The pages' generated blocks: what README.md and docs/results.md state of the shipped Room runs, their probes and
notebook 10's contrasts, as the commands print it, kept current by a command rather than pasted by hand.

A block is the lines between ``<!-- generated: NAME -->`` and ``<!-- end: NAME -->`` (Markdown shows neither marker)
of a page that :data:`PAGES` names; :data:`BLOCKS` says what each holds:

- ``room-runs``: the table of the shipped Room runs (``python -m growlib.replicate runs --exp room``);
- ``room-contrasts``: every Room contrast with runs on both sides and the return across growth, from the committed
  report's tables (``python -m growlib.replicate contrasts --exp room``);
- ``room-probes``: the table of the shipped probes (``python -m growlib.probes table --markdown``), in campaign order;
- ``room-probe-summary``: the probes' one-sentence summary.

``python -m growlib.page_blocks write`` rewrites every block from ``results/`` and ``report/tables/`` (each page
atomically; a page that lacks a block's markers is refused, nothing written); ``check`` names every block that is
stale or missing (``tests/test_docs.py``). The prose around a block is the author's: its numbers are checked where
``tests/test_docs.py`` can read them.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable, Sequence
from functools import cached_property
from pathlib import Path

import pandas as pd

from growlib import archive, probes, replicate_analysis
from growlib.paths import ROOT, report_dir
from growlib.replications import runs
from growlib.study import Study

SETTINGS = ["a"]
"""The Room settings the pages state (the campaign's; setting b's depth-4 pair is not run)."""


class Sources:
    """What the blocks are made from, each read once per :func:`write` or :func:`stale` (the probe table feeds two
    blocks; reading it checks every shipped probe)."""

    @cached_property
    def full(self) -> Study:
        return Study.of("full")

    @cached_property
    def probes(self) -> pd.DataFrame:
        return probes.table(self.full, "room")


def room_runs(src: Sources) -> list[str]:
    """The table of the shipped Room runs: :data:`~growlib.replicate_analysis.RUN_LINE_HEADER` and a row per run."""
    each = replicate_analysis.run_table(archive.shipped_evaluations(src.full, "room"),
                                        archive.run_manifests(src.full, exp="room"), "room")
    rows = [replicate_analysis.run_line(r) for r in each[each["setting"].isin(SETTINGS)].itertuples()]
    return [*replicate_analysis.RUN_LINE_HEADER.splitlines(), *rows]


def room_contrasts(src: Sources) -> list[str]:
    """The Room contrasts with runs on both sides and the return across growth, one bullet each."""
    return [f"- {line}" for line in replicate_analysis.contrast_lines("room", report_dir() / "tables", SETTINGS)]


def room_probes(src: Sources) -> list[str]:
    """The table of the shipped probes: :data:`~growlib.probes.PAGE_HEADER` and a row per run, in campaign order."""
    rows = probes.page_rows(src.probes)
    order = [r.label for r in runs(src.full.profile, SETTINGS, "room")]
    return [*probes.PAGE_HEADER.splitlines(), *(rows[label] for label in order if label in rows)]


def room_probe_summary(src: Sources) -> list[str]:
    """The probes' one-sentence summary (:func:`growlib.probes.summary_line`)."""
    return [probes.summary_line(src.probes)]


BLOCKS: dict[str, Callable[[Sources], list[str]]] = {
    "room-runs": room_runs, "room-contrasts": room_contrasts, "room-probes": room_probes,
    "room-probe-summary": room_probe_summary}
"""Each block's name and the lines it holds."""

PAGES: dict[str, tuple[str, ...]] = {"README.md": ("room-contrasts", "room-runs", "room-probe-summary"),
                                     "docs/results.md": ("room-contrasts", "room-probes", "room-probe-summary")}
"""Each page (relative to the repository) and the blocks it must hold."""


def _begin(name: str) -> str:
    return f"<!-- generated: {name} -->"


def _end(name: str) -> str:
    return f"<!-- end: {name} -->"


def _span(lines: list[str], name: str) -> tuple[int, int] | None:
    """The indices of block `name`'s begin and end markers in `lines`; None if it has no (or more than one) block."""
    begins = [i for i, line in enumerate(lines) if line.strip() == _begin(name)]
    ends = [i for i, line in enumerate(lines) if line.strip() == _end(name)]
    if len(begins) != 1 or len(ends) != 1 or ends[0] < begins[0]:
        return None
    return begins[0], ends[0]


def block(text: str, name: str) -> list[str] | None:
    """The lines of block `name` in a page's `text`; None if the page has no well-formed block of that name."""
    lines = text.splitlines()
    span = _span(lines, name)
    return None if span is None else lines[span[0] + 1:span[1]]


def _expected(names: Sequence[str]) -> dict[str, list[str]]:
    src = Sources()
    return {name: BLOCKS[name](src) for name in dict.fromkeys(names)}


def stale(root: Path = ROOT) -> list[str]:
    """``page: block (why)`` for every block of :data:`PAGES` that is missing or differs from what it should hold."""
    expected = _expected([n for names in PAGES.values() for n in names])
    out = []
    for page, names in PAGES.items():
        text = (root / page).read_text()
        for name in names:
            shown = block(text, name)
            if shown is None:
                out.append(f"{page}: {name} (no block: add lines {_begin(name)} and {_end(name)})")
            elif shown != expected[name]:
                out.append(f"{page}: {name} (stale)")
    return out


def rewrite(text: str, blocks: dict[str, list[str]]) -> str:
    """`text` with each named block's lines replaced; raises ValueError naming the first block it lacks."""
    lines = text.splitlines()
    for name, new in blocks.items():
        span = _span(lines, name)
        if span is None:
            raise ValueError(f"no block {name}: add lines {_begin(name)} and {_end(name)} around it")
        lines[span[0] + 1:span[1]] = new
    return "\n".join(lines) + ("\n" if text.endswith("\n") else "")


def write(root: Path = ROOT) -> list[str]:
    """Rewrite every block of :data:`PAGES` (each page atomically, after every page's new text is known: a page
    lacking a block leaves every page as it was); returns the pages whose text changed."""
    expected = _expected([n for names in PAGES.values() for n in names])
    new = {}
    for page, names in PAGES.items():
        text = (root / page).read_text()
        try:
            new[page] = (text, rewrite(text, {n: expected[n] for n in names}))
        except ValueError as e:
            raise ValueError(f"{page}: {e}") from None
    changed = []
    for page, (old, text) in new.items():
        if text != old:
            tmp = (root / page).with_name(f".{Path(page).name}.tmp")
            tmp.write_text(text)
            os.replace(tmp, root / page)
            changed.append(page)
    return changed


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m growlib.page_blocks check|write``: name the stale or missing blocks (exit 1 if any), or rewrite
    them."""
    ap = argparse.ArgumentParser(prog="python -m growlib.page_blocks", description=__doc__.splitlines()[0])
    ap.add_argument("action", choices=["check", "write"])
    args = ap.parse_args(argv)
    try:
        if args.action == "write":
            changed = write()
            print("rewrote " + ", ".join(changed) if changed else "every block is current")
            return 0
        found = stale()
    except (ValueError, FileNotFoundError) as e:
        print(f"{ap.prog}: error: {e}", file=sys.stderr)
        return 2
    for line in found:
        print(line)
    print(f"{len(found)} block(s) to rewrite: `python -m growlib.page_blocks write`" if found else
          "every block is current")
    return 1 if found else 0


if __name__ == "__main__":
    raise SystemExit(main())

