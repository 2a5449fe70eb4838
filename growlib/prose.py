"""How the pages write a number: the one formatting that the README's and docs' tables and the lines printed for
them share (:func:`growlib.replicate_analysis.run_cells`, :func:`growlib.replicate_analysis.contrast_text`,
:func:`growlib.probes.page_rows`), so that ``tests/test_docs.py`` can compare a page with what the shipped runs
say, digit for digit. Standard library only: the campaign's workers import it."""

from __future__ import annotations

import math

MINUS = "\u2212"
"""The pages' minus sign (typographic, not the hyphen)."""
MISSING = "--"
"""What a cell says where there is no number."""


def number(x: float, digits: int, sign: bool = False, thousands: bool = False) -> str:
    """`x` to `digits` decimals with the pages' minus; ``+`` before a positive number where `sign`; thousands
    separated by commas where `thousands`; ``+∞`` / ``−∞`` for an unbounded interval end; :data:`MISSING` for NaN
    (or None)."""
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return MISSING
    if math.isinf(x):
        return ("+" if x > 0 else MINUS) + "\u221e"
    text = f"{x:{'+' if sign else ''}{',' if thousands else ''}.{digits}f}"
    if text.lstrip("+-").strip("0.,") == "":  # a number that rounds to zero has no sign
        text = text.lstrip("+-")
    return text.replace("-", MINUS)


def duration(seconds: float) -> str:
    """A length of time as a progress line says it: ``45 s``, ``12 min`` (below 90 min), ``2.4 h``."""
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


def p_value(p: float) -> str:
    """A test's p as the pages give it: 2 decimals, 3 below 0.1 (where a reader compares it with 0.05), one
    significant digit in scientific notation below 0.001 (``3e-15``)."""
    return f"{p:.0e}".replace("e-0", "e-") if 0 < p < 0.001 else number(p, 3 if p < 0.1 else 2)
