"""Compare two results stores (and figure folders) row by row, timings aside: did a change alter any result?

    python tools/compare_results.py OLD/data/ci NEW/data/ci

Compares every table of ``results.sqlite`` (runs, stages, evaluations, dormant, trials) on its primary key,
ignoring only wall-clock columns (:data:`TIMING`; a checkpoint zip's checksum too, as zips hold file times;
the parameters inside are compared by the tests), and every CSV under
``figures/`` byte for byte, except columns that are wall times. Prints the first differences per table and
exits 1 if any, 0 if the two are identical. Used to show that a refactor changed no result (issue 16).
"""

from __future__ import annotations

import argparse
import sqlite3
import sys
from pathlib import Path

import pandas as pd

TABLES = {
    "runs": ["run_key"],
    "stages": ["run_key", "stage"],
    "evaluations": ["run_key", "stage", "kind", "timestep", "episode"],
    "dormant": ["run_key", "stage", "timestep", "layer", "tau"],
    "trials": ["experiment", "approach", "trial"],
}
"""Each table and its primary key."""

TIMING = {"created", "wall_s", "steps_per_s", "wall_time", "seconds", "wall_min", "env_steps_per_s", "run_wall_s",
          "hpo_wall_s", "checkpoint_sha256"}
"""Columns that measure time, not results (a checkpoint zip's sha256 too: the zip stores file times)."""


def _table(db: Path, name: str) -> pd.DataFrame:
    with sqlite3.connect(f"file:{db}?mode=ro", uri=True) as con:
        df = pd.read_sql_query(f"SELECT * FROM {name}", con)  # noqa: S608 - names are ours
    keep = [c for c in df.columns if c not in TIMING]
    return df[keep].sort_values(TABLES.get(name, keep)).reset_index(drop=True)


def _diff(a: pd.DataFrame, b: pd.DataFrame, what: str, limit: int = 5) -> list[str]:
    if list(a.columns) != list(b.columns):
        return [f"{what}: columns differ: {list(a.columns)} vs {list(b.columns)}"]
    if len(a) != len(b):
        return [f"{what}: {len(a)} rows vs {len(b)}"]
    out = []
    for col in a.columns:
        x, y = a[col], b[col]
        same = (x == y) | (x.isna() & y.isna())
        for i in list(same[~same].index[:limit]):
            out.append(f"{what} row {i} column {col}: {x[i]!r} vs {y[i]!r}")
    return out


def compare(old: Path, new: Path) -> list[str]:
    """Every difference between two data folders (``data/<scale>``), timings aside."""
    problems = []
    for name in TABLES:
        problems += _diff(_table(old / "results.sqlite", name), _table(new / "results.sqlite", name), name)
    csvs = sorted(p.relative_to(old) for p in (old / "figures").rglob("*.csv"))
    mine = sorted(p.relative_to(new) for p in (new / "figures").rglob("*.csv"))
    if csvs != mine:
        problems.append(f"figure CSVs differ: only old {sorted(set(csvs) - set(mine))}, "
                        f"only new {sorted(set(mine) - set(csvs))}")
    for rel in sorted(set(csvs) & set(mine)):
        a, b = pd.read_csv(old / rel), pd.read_csv(new / rel)
        a = a[[c for c in a.columns if c not in TIMING]]
        b = b[[c for c in b.columns if c not in TIMING]]
        problems += _diff(a, b, str(rel))
    return problems


def main(argv: list[str] | None = None) -> int:
    """Print the differences; 1 if any."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("old", type=Path)
    ap.add_argument("new", type=Path)
    args = ap.parse_args(argv)
    problems = compare(args.old, args.new)
    for line in problems:
        print(line)
    counts = {n: len(_table(args.new / "results.sqlite", n)) for n in TABLES}
    print(("DIFFERENT: " if problems else "IDENTICAL: ") + ", ".join(f"{n} {c} rows" for n, c in counts.items()))
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
