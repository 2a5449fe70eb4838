"""The study's command-line arguments, checked before any work starts: ``make``'s SCALE, FAMILY, APPROACHES, EXP,
RUNS and NB.

Make calls ``python -m growlib.args`` first (Makefile, "arguments"): a bad value is refused with one line naming the
argument, the valid values and the nearest of them ("did you mean"), exit status 2, and nothing is started or left
behind (no kernel, no half-written notebook). Each check returns the line (None: valid), so tests and other
entry points use the same words.
"""

from __future__ import annotations

import difflib
import sys
from collections.abc import Iterable, Sequence

from growlib import paths


def _refusal(name: str, value: str, valid: Iterable[str]) -> str:
    """One line: `value` of argument `name` is not one of `valid`, with the closest valid value if one is close."""
    valid = list(valid)
    near = difflib.get_close_matches(value, valid, n=1, cutoff=0.6)
    hint = f" (did you mean {near[0]}?)" if near else ""
    shown = ", ".join(valid) if len(valid) <= 12 else ", ".join(valid[:12]) + f", ... ({len(valid)} in all)"
    return f"{name}={value!r} is not valid{hint}; valid: {shown}"


def _each(name: str, values: str, valid: Sequence[str]) -> str | None:
    """The refusal of the first comma-separated item of `values` not in `valid` (None: all valid)."""
    for item in (v.strip() for v in values.split(",")):
        if item and item not in valid:
            return _refusal(name, item, valid)
    return None


def check_scale(scale: str) -> str | None:
    """SCALE: one of :data:`growlib.paths.SCALES`."""
    return None if scale in paths.SCALES else _refusal("SCALE", scale, paths.SCALES)


def check_family(family: str) -> str | None:
    """FAMILY: empty (every family) or one of :data:`growlib.experiments.FAMILIES`."""
    from growlib.experiments import FAMILIES

    return None if not family or family in FAMILIES else _refusal("FAMILY", family, FAMILIES)


def check_approaches(approaches: str, family: str = "") -> str | None:
    """APPROACHES: comma-separated approach names of the matrix (of FAMILY's experiments where it is given)."""
    from growlib.experiments import FAMILIES, experiments

    matrix = experiments(family if family in FAMILIES else None)
    valid = sorted({a.name for e in matrix for a in e.approaches})
    return _each("APPROACHES" + (f" (FAMILY={family})" if family else ""), approaches, valid)


def check_exp(exp: str) -> str | None:
    """EXP: a replication of :data:`growlib.replications.REPLICATIONS`."""
    from growlib.replications import REPLICATIONS

    return None if exp in REPLICATIONS else _refusal("EXP", exp, REPLICATIONS)


def check_runs(runs: str, exp: str = "ant", scale: str = "full", settings: str = "a,b") -> str | None:
    """RUNS: comma-separated run labels (``a/grown-d8/seed1``) of replication EXP at REPLICATE_SCALE."""
    from growlib.replications import REPLICATIONS
    from growlib.replications import runs as replication_runs
    from growlib.study import Study

    if exp not in REPLICATIONS or scale not in paths.SCALES:
        return None  # EXP / the scale are refused on their own
    chosen = [s for s in settings.split(",") if s in REPLICATIONS[exp].settings] or None
    valid = [r.label for r in replication_runs(Study.of(scale).profile, chosen, exp)]
    return _each(f"RUNS (EXP={exp})", runs, valid)


def check_notebook(nb: str) -> str | None:
    """NB: the stem of a notebook under notebooks/ (``09_beyond_thesis``)."""
    valid = sorted(p.stem for p in (paths.ROOT / "notebooks").glob("[0-9][0-9]_*.py"))
    return None if nb in valid else _refusal("NB", nb, valid)


def problems(scale: str | None = None, family: str | None = None, approaches: str | None = None,
             exp: str | None = None, runs: str | None = None, nb: str | None = None, replicate_scale: str = "full",
             settings: str = "a,b") -> list[str]:
    """The refusal line of every given argument that is not valid (arguments left None are not checked)."""
    out = [
        check_scale(scale) if scale is not None else None,
        check_scale(replicate_scale).replace("SCALE", "REPLICATE_SCALE", 1)
        if check_scale(replicate_scale) else None,
        check_family(family) if family is not None else None,
        check_approaches(approaches, family or "") if approaches else None,
        check_exp(exp) if exp is not None else None,
        check_runs(runs, exp or "ant", replicate_scale, settings) if runs else None,
        check_notebook(nb) if nb is not None else None,
    ]
    return [line for line in out if line]


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m growlib.args [--scale S] [--family F] [--approaches A,B] [--exp E] [--runs R] [--nb N]``: exit 0
    if every given argument is valid, else print the first refusal (one line, on stderr) and exit 2."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m growlib.args", description=__doc__.splitlines()[0])
    for name in ("scale", "family", "approaches", "exp", "runs", "nb"):
        ap.add_argument(f"--{name}", default=None)
    ap.add_argument("--replicate-scale", default="full")
    ap.add_argument("--settings", default="a,b")
    a = ap.parse_args(argv)
    found = problems(a.scale, a.family, a.approaches, a.exp, a.runs, a.nb, a.replicate_scale, a.settings)
    if found:
        print(found[0], file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

