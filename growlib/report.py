"""What regenerates each thesis figure / table, the index of those files, and the comparison with
the thesis's headline numbers.

:data:`ARTIFACTS` is the one place that says which figure or table of the thesis shows what: its
kind (optimization process, training process, ...), the experiment and the approaches it
draws, the file stem under :func:`growlib.paths.figures_dir` and the notebook that writes it.
The analysis notebooks loop over :func:`artifacts` of their kind; :func:`index_frame` maps every
thesis id of the inventory (the ``thesis_ids`` of :mod:`growlib.experiments`) to its files.

:data:`THESIS_REFERENCE` holds the thesis's headline numbers, typed in from PROTOCOL.md's
"Headline results" (which reads them off the thesis's figures and tables). They are REFERENCE
values to compare against in :func:`comparison`, never results of this study.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from growlib import results
from growlib.experiments import EXPERIMENTS, scale_profile
from growlib.paths import figures_dir
from growlib.store import Store

NOTEBOOKS: dict[str, str] = {
    "optimization": "03_plot_optimization",
    "training": "04_plot_training",
    "action_size": "04_plot_training",
    "death_share": "04_plot_training",
    "correlation": "05_tabulate_correlations",
    "hyperparameters": "06_tabulate_hyperparameters",
    "weights": "07_plot_weights",
}
"""The notebook that writes each kind of artifact."""

SUFFIXES: dict[str, tuple[str, ...]] = {
    "optimization": (".png", ".pdf"), "training": (".png", ".pdf"), "action_size": (".png", ".pdf"),
    "death_share": (".png", ".pdf"), "weights": (".png", ".pdf"),
    "correlation": (".csv", ".tex", ".png", ".pdf"),  # the table, and the same matrix as a heatmap
    "hyperparameters": (".csv", ".tex"),
}
"""Files written per artifact kind (figures: PNG + PDF; tables: CSV + LaTeX)."""

KIND_TITLES: dict[str, str] = {
    "optimization": "Optimization process", "training": "Incumbent training process",
    "action_size": "Return vs mean squared action norm", "death_share": "Evaluation episodes ending in death",
    "correlation": "Budget rank correlation (Spearman)", "hyperparameters": "Incumbent hyperparameters",
    "weights": "|W|, 50x50 block per extractor layer",
}
"""Figure titles per kind."""


@dataclass(frozen=True)
class Artifact:
    """One figure or table (or one part, a / b, of it) that regenerates thesis ids."""

    ids: tuple[str, ...]
    """Thesis ids it regenerates, e.g. ``("Fig 5.9", "Fig A.3")`` where the thesis shows one plot twice."""
    kind: str
    """A key of :data:`NOTEBOOKS`."""
    experiments: tuple[str, ...]
    """Experiments it reads (several only for the hyperparameter tables)."""
    approaches: tuple[str, ...]
    """Approaches it shows (the grown one first); optimization and hyperparameter artifacts: all
    those the thesis compares (:data:`THESIS_APPROACHES`, not the matrix's ablations)."""
    part: str = ""
    """Sub-table / sub-figure letter of the thesis (``a``, ``b``), empty if none."""
    note: str = ""
    """How the thesis's (sometimes inconsistent) caption was read."""

    @property
    def experiment(self) -> str:
        """The (first) experiment."""
        return self.experiments[0]

    @property
    def notebook(self) -> str:
        """The notebook that writes it."""
        return NOTEBOOKS[self.kind]

    @property
    def stem(self) -> str:
        """File name without suffix, e.g. ``fig_5_3_training_deeper-room-random_grown-d2``."""
        first = re.sub(r"[ .]", "_", self.ids[0].lower()) + self.part
        what = "+".join(self.experiments) if self.kind == "hyperparameters" else self.experiment
        focus = f"_{self.approaches[0]}" if self.kind not in ("optimization", "hyperparameters") else ""
        return f"{first}_{self.kind}_{what}{focus}"

    @property
    def title(self) -> str:
        """Figure title: the thesis ids, what is shown, of which experiment and approaches."""
        shown = "" if self.kind in ("optimization", "hyperparameters") else f" ({', '.join(self.approaches)})"
        part = f" ({self.part})" if self.part else ""
        return f"{' = '.join(self.ids)}{part}: {KIND_TITLES[self.kind]}\n{', '.join(self.experiments)}{shown}"

    def files(self, scale: str) -> list[Path]:
        """The files it writes at `scale`."""
        base = figures_dir(scale) / self.stem
        return [base.with_name(base.name + s) for s in SUFFIXES[self.kind]]


def _a(ids: str | tuple[str, ...], kind: str, exp: str | tuple[str, ...], approaches: tuple[str, ...],
       part: str = "", note: str = "") -> Artifact:
    return Artifact((ids,) if isinstance(ids, str) else ids, kind, (exp,) if isinstance(exp, str) else exp,
                    approaches, part, note)


DR, DM, WR, WM, ANT, CUR = ("deeper-room-random", "deeper-room-monster", "wider-room-random",
                            "wider-room-monster", "deeper-ant", "curriculum")
_DEEPER = ("grown-d2", "grown-d4", "static-d1", "static-d2", "static-d4")
_WIDER = ("grown-w1024", "grown-w4096", "static-d1", "static-w1024", "static-w4096")
THESIS_APPROACHES: dict[str, tuple[str, ...]] = {
    DR: _DEEPER, DM: _DEEPER, WR: _WIDER, WM: _WIDER,
    ANT: ("grown-d4", "grown-d8", "static-d2", "static-d4", "static-d8"),
    CUR: ("grown-d2-mid", "grown-d4-mid", "grown-d4-end", "static-d1-mid", "static-d1-end", "static-d2-mid",
          "static-d4-mid", "static-d4-end"),
}
"""The approaches the thesis compares per experiment (the matrix may hold more, e.g. ablations)."""
ARTIFACTS: tuple[Artifact, ...] = (
    # optimization process: every approach of the experiment in one plot
    _a("Fig 5.1", "optimization", DR, THESIS_APPROACHES[DR], note="caption says Monster; the text says Room Random"),
    _a("Fig 5.2", "optimization", DM, THESIS_APPROACHES[DM]),
    _a("Fig 5.7", "optimization", WR, THESIS_APPROACHES[WR]),
    _a("Fig 5.8", "optimization", WM, THESIS_APPROACHES[WM]),
    _a("Fig 5.14", "optimization", ANT, THESIS_APPROACHES[ANT],
       note="caption says Net2WiderNet; the Ant experiment is Net2DeeperNet"),
    _a("Fig 5.19", "optimization", CUR, THESIS_APPROACHES[CUR]),
    # incumbent training process: the grown incumbent against static baselines, as each caption lists
    _a("Fig 5.3", "training", DR, ("grown-d2", "static-d1", "static-d2")),
    _a("Fig A.1", "training", DR, ("grown-d4", "static-d1", "static-d4")),
    _a("Fig 5.4", "training", DM, ("grown-d2", "static-d1", "static-d2")),
    _a("Fig 5.5", "training", DM, ("grown-d4", "static-d1", "static-d4")),
    _a(("Fig 5.9", "Fig A.3"), "training", WR, ("grown-w1024", "static-d1", "static-w1024"),
       note="5.9's caption says Monster and 'depths'; the text and A.3 say Room Random, widths"),
    _a(("Fig 5.10", "Fig A.4"), "training", WR, ("grown-w4096", "static-d1", "static-w4096"),
       note="5.10's caption says Monster; its heading and A.4 say Room Random, width 4096"),
    _a("Fig 5.11", "training", WM, ("grown-w1024", "static-d1", "static-w1024")),
    _a("Fig 5.12", "training", WM, ("grown-w4096", "static-d1", "static-w4096")),
    _a("Fig 5.15", "training", ANT, ("grown-d4", "static-d4")),
    _a("Fig 5.16", "training", ANT, ("grown-d8", "static-d8")),
    _a("Fig 5.20", "training", CUR, ("grown-d2-mid", "static-d1-mid", "static-d2-mid")),
    _a("Fig 5.21", "training", CUR, ("grown-d4-mid", "static-d1-mid", "static-d4-mid")),
    _a("Fig 5.22", "training", CUR, ("grown-d4-end", "static-d1-end", "static-d4-end")),
    _a("Fig 5.17", "action_size", ANT, ("grown-d8",)),
    _a("Fig A.2", "death_share", DM, ("static-d2",), part="a"),
    _a("Fig A.2", "death_share", DM, ("static-d4",), part="b"),
    # budget rank correlation of each multi-fidelity approach
    _a("Tab A.1", "correlation", DR, ("grown-d4",), part="a"),
    _a("Tab A.1", "correlation", DR, ("grown-d2",), part="b"),
    _a("Tab A.2", "correlation", DM, ("grown-d4",), part="a"),
    _a("Tab A.2", "correlation", DM, ("grown-d2",), part="b"),
    _a("Tab A.4", "correlation", WR, ("grown-w4096",), part="a"),
    _a("Tab A.4", "correlation", WR, ("grown-w1024",), part="b"),
    _a("Tab A.5", "correlation", WM, ("grown-w4096",), part="a"),
    _a("Tab A.5", "correlation", WM, ("grown-w1024",), part="b"),
    _a("Tab A.7", "correlation", ANT, ("grown-d4",)),
    _a("Tab A.8", "correlation", ANT, ("grown-d8",)),
    _a("Tab A.10", "correlation", CUR, ("grown-d2-mid",)),
    _a("Tab A.11", "correlation", CUR, ("grown-d4-mid",)),
    _a("Tab A.12", "correlation", CUR, ("grown-d4-end",)),
    # incumbent hyperparameters
    _a("Tab A.3", "hyperparameters", (DR, DM), _DEEPER),
    _a("Tab A.6", "hyperparameters", (WR, WM), _WIDER),
    _a("Tab A.9", "hyperparameters", ANT, THESIS_APPROACHES[ANT]),
    _a("Tab A.13", "hyperparameters", CUR, THESIS_APPROACHES[CUR]),
    # weights of the incumbent's final checkpoint, PPO seed 0 (the thesis's "first worker")
    _a("Fig 5.6", "weights", DR, ("grown-d4",)),
    _a("Fig A.5", "weights", DR, ("grown-d2",)),
    _a("Fig A.6", "weights", DM, ("grown-d2",)),
    _a("Fig A.7", "weights", DM, ("grown-d4",)),
    _a("Fig 5.13", "weights", WR, ("grown-w4096",),
       note="heading says width 1024 (that is A.8); the text says the four-times grown extractor"),
    _a("Fig A.8", "weights", WR, ("grown-w1024",)),
    _a("Fig A.9", "weights", WM, ("grown-w1024",)),
    _a("Fig A.10", "weights", WM, ("grown-w4096",)),
    _a("Fig 5.18", "weights", ANT, ("grown-d8",)),
    _a("Fig A.11", "weights", ANT, ("grown-d4",)),
    _a("Fig 5.23", "weights", CUR, ("grown-d2-mid",)),
    _a("Fig A.12", "weights", CUR, ("grown-d4-mid",)),
    _a("Fig A.13", "weights", CUR, ("grown-d4-end",)),
)
"""Every figure and table of the inventory, with what it shows (from the thesis's captions and text)."""


def artifacts(kind: str) -> list[Artifact]:
    """The artifacts of one kind, in :data:`ARTIFACTS` order."""
    if kind not in NOTEBOOKS:
        raise ValueError(f"unknown artifact kind {kind!r}; valid: {', '.join(NOTEBOOKS)}")
    return [a for a in ARTIFACTS if a.kind == kind]


def available(items: Sequence[Artifact], scale: str, *, store: Store | None = None) -> list[Artifact]:
    """The artifacts whose data exist at `scale`: for optimization and hyperparameter artifacts at
    least one approach of their experiments was tuned, for the others their first (focal) approach
    was. After a whole HPO matrix every artifact is available; the index marks the files of the
    others as missing (a partial HPO, e.g. one ``FAMILY``, or the notebook smoke tests' subset)."""
    done = results.tuned(scale, store=store)
    tuned_exps = {e for e, _ in done}
    return [a for a in items if (a.kind in ("optimization", "hyperparameters") and set(a.experiments) & tuned_exps)
            or (a.experiment, a.approaches[0]) in done]


# --- the inventory and its index ------------------------------------------------------------

def _id_key(thesis_id: str) -> tuple[int, str, int, int]:
    kind, number = thesis_id.split()
    chapter, item = number.split(".")
    return (0 if kind == "Fig" else 1, "" if chapter.isdigit() else chapter, int(chapter) if chapter.isdigit() else 0,
            int(item))


def inventory() -> list[str]:
    """Every thesis id the experiment matrix regenerates (``Experiment.thesis_ids``), sorted
    figures first (chapter 5, then appendix), then tables."""
    return sorted({i for e in EXPERIMENTS.values() for i in e.thesis_ids}, key=_id_key)


def parse_inventory(markdown: str) -> list[str]:
    """The ids of PROTOCOL.md's table "Experiments, figures and tables to regenerate": its last
    column, e.g. ``Fig 5.1-5.6, A.1, A.5-A.7; Tab A.1-A.3``, with ranges expanded."""
    ids: set[str] = set()
    section = markdown.split("## Experiments, figures and tables to regenerate", 1)[1].split("\n## ", 1)[0]
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) < 4 or not re.match(r"^(Fig|Tab) ", cells[-1]):
            continue
        for group in cells[-1].split(";"):
            kind, rest = group.strip().split(" ", 1)
            for item in rest.split(","):
                m = re.fullmatch(r"([0-9A-Z]+)\.(\d+)(?:-(?:[0-9A-Z]+\.)?(\d+))?", item.strip())
                if m is None:
                    raise ValueError(f"cannot parse {item!r} in {line!r}")
                chapter, lo, hi = m.group(1), int(m.group(2)), int(m.group(3) or m.group(2))
                ids.update(f"{kind} {chapter}.{k}" for k in range(lo, hi + 1))
    return sorted(ids, key=_id_key)


def index_frame(scale: str) -> pd.DataFrame:
    """One row per inventory id: ``thesis_id, files`` (``;``-separated, relative to
    ``figures_dir(scale)``), ``notebook``, ``experiment`` (``;``-separated if several),
    ``scale``, and ``exists`` (all its files are on disk). Raises if an id has no artifact."""
    rows = []
    for thesis_id in inventory():
        mine = [a for a in ARTIFACTS if thesis_id in a.ids]
        if not mine:
            raise LookupError(f"{thesis_id} is in the experiment matrix but no artifact regenerates it")
        files = [f for a in mine for f in a.files(scale)]
        rows.append({
            "thesis_id": thesis_id, "files": ";".join(f.name for f in files),
            "notebook": ";".join(dict.fromkeys(a.notebook for a in mine)),
            "experiment": ";".join(dict.fromkeys(e for a in mine for e in a.experiments)),
            "scale": scale, "exists": all(f.exists() for f in files),
        })
    return pd.DataFrame(rows)


def index_markdown(index: pd.DataFrame) -> str:
    """INDEX.md: the index as a Markdown table, one line per thesis id, with the notes on how
    inconsistent captions were read."""
    scale = index["scale"].iloc[0] if len(index) else "?"
    lines = [f"# Thesis figures and tables regenerated at scale={scale}", "",
             "Generated by notebook 08 from `index.csv`; files are relative to this folder.", "",
             "| thesis id | experiment | notebook | files | present |", "|---|---|---|---|---|"]
    for r in index.itertuples():
        links = ", ".join(f"[{f}]({f})" for f in r.files.split(";"))
        lines.append(f"| {r.thesis_id} | {r.experiment} | {r.notebook} | {links} | {'yes' if r.exists else 'NO'} |")
    notes = [f"- {' = '.join(a.ids)}: {a.note}" for a in ARTIFACTS if a.note]
    return "\n".join([*lines, "", "## How captions were read", "", *notes, ""])


# --- the comparison with the thesis's headline results --------------------------------------

THESIS_REFERENCE: dict[str, object] = {
    # PROTOCOL.md, "Headline results to compare against (thesis; cost = -return, lower is better)":
    # "Ant, 100M interactions: grown depth 8 about -1875, grown depth 4 about -1450; static 2/4/8
    #  about -1150/-1105/-1090."  (read off thesis Fig 5.14)
    "ant_cost": {"grown-d8": -1875.0, "grown-d4": -1450.0, "static-d2": -1150.0, "static-d4": -1105.0,
                 "static-d8": -1090.0},
    # "Room Random 10x10: static depth 1 solves it (-1.0); grown 4 about -0.66, grown 2 about -0.52;
    #  static 2 about +0.22, static 4 about +0.33."  (read off thesis Fig 5.1)
    "room_random_cost": {"static-d1": -1.0, "grown-d4": -0.66, "grown-d2": -0.52, "static-d2": 0.22,
                         "static-d4": 0.33},
    # "Paper: grown beats static of the same size by up to 72% on Ant, 48% on MiniHack Room."
    "max_gain": {"deeper-ant": 0.72, "deeper-room": 0.48},
    # "Budget correlations (Net2Deeper) 0.58-0.94; Net2Wider much lower on Room Random (0.10-0.49)."
    #  (thesis Tab A.1, A.2 and A.4a)
    "correlation_range": {"deeper-room": (0.58, 0.94), "wider-room-random": (0.10, 0.49)},
}
"""The thesis's headline numbers (REFERENCE values, quoted from PROTOCOL.md; never results)."""

_SAME_SIZE = {"deeper-ant": (("grown-d4", "static-d4"), ("grown-d8", "static-d8")),
              "deeper-room-random": (("grown-d2", "static-d2"), ("grown-d4", "static-d4")),
              "deeper-room-monster": (("grown-d2", "static-d2"), ("grown-d4", "static-d4"))}


def _fmt_range(lo: float, hi: float) -> str:
    return f"{lo:.2f} to {hi:.2f}"


def _off_diagonal(matrices: Iterable[pd.DataFrame]) -> np.ndarray:
    vals = [m.to_numpy(float)[~np.eye(len(m), dtype=bool)] for m in matrices]
    flat = np.concatenate(vals) if vals else np.array([])
    return flat[np.isfinite(flat)]


def comparison(scale: str, *, store: Store | None = None, rng: np.random.Generator | None = None) -> pd.DataFrame:
    """Each headline result of the thesis beside this study's at `scale`.

    Columns: ``headline`` (the claim), ``quantity``, ``thesis`` (reference value, as text),
    ``this_study`` (point estimate), ``ci_lo``, ``ci_hi`` (95% bootstrap CI over PPO seeds of the
    incumbent's per-seed costs; NaN where not applicable), ``n_seeds``, ``agrees`` (``yes`` / ``no``
    / ``n/a``), ``criterion`` (how agreement is judged) and ``scale``. Costs are the incumbents'
    (best configuration on the highest budget; -mean final return). A cost agrees when its CI
    contains the thesis value (with one seed the CI has zero width); an ordering agrees when the
    point estimates are ordered as in the thesis (qualified ``CIs overlap`` when they do, ``1
    seed: no CI`` at ci scale); the largest relative gain agrees when it is within +-50% of the
    thesis's (``sign only`` when grown wins by another margin); correlations agree when this
    study's range of off-diagonal entries overlaps the thesis's.
    """
    rng = rng if rng is not None else np.random.default_rng(0)
    seeds = scale_profile(scale).seeds
    ref = THESIS_REFERENCE
    rows: list[dict[str, object]] = []
    est: dict[tuple[str, str], tuple[float, float, float]] = {}

    def estimate(exp: str, approach: str) -> tuple[float, float, float] | None:
        if (exp, approach) not in est:
            try:
                est[(exp, approach)] = tuple(results.seed_cost_estimate(scale, exp, approach, store=store, rng=rng))
            except LookupError:
                return None
        return est[(exp, approach)]

    def row(headline: str, quantity: str, thesis: str, value: float, lo: float, hi: float, agrees: str,
            criterion: str) -> None:
        rows.append({"headline": headline, "quantity": quantity, "thesis": thesis, "this_study": value,
                     "ci_lo": lo, "ci_hi": hi, "n_seeds": seeds, "agrees": agrees, "criterion": criterion,
                     "scale": scale})

    for exp, key, headline in (("deeper-ant", "ant_cost", "Ant: incumbent cost after the full budget"),
                               ("deeper-room-random", "room_random_cost", "Room Random 10x10: incumbent cost")):
        for approach, value in ref[key].items():  # type: ignore[attr-defined]
            e = estimate(exp, approach)
            if e is None:
                row(headline, f"{exp}/{approach} cost", f"{value:+.2f}", np.nan, np.nan, np.nan, "n/a",
                    "no trials")
                continue
            inside = e[1] <= value <= e[2]
            row(headline, f"{exp}/{approach} cost", f"{value:+.2f}", *e, "yes" if inside else "no",
                "95% CI over seeds contains the thesis value")
    def ordered(first: tuple[float, float, float], second: tuple[float, float, float], thesis_first: bool) -> str:
        """``yes``/``no``: the point estimates order as in the thesis; qualified when not significant."""
        verdict = "yes" if (first[0] < second[0]) == thesis_first else "no"
        if seeds == 1:
            return verdict + " (1 seed: no CI)"
        overlap = first[1] <= second[2] and second[1] <= first[2]
        return verdict + (" (CIs overlap)" if overlap else "")

    for exp, pairs in _SAME_SIZE.items():
        for grown, static in pairs:
            g, s = estimate(exp, grown), estimate(exp, static)
            thesis_first = not (exp == "deeper-room-monster" and grown == "grown-d4")  # Fig 5.2: d4 does not win
            claim = "grown < static" if thesis_first else "grown >= static (Fig 5.2: growth to 4 does not win)"
            quantity = f"{exp}: cost({grown}) - cost({static})"
            if g is None or s is None:
                row("Grown beats static of the same size", quantity, claim, np.nan, np.nan, np.nan, "n/a",
                    "no trials")
                continue
            row("Grown beats static of the same size", quantity, claim, g[0] - s[0], np.nan, np.nan,
                ordered(g, s, thesis_first), "same ordering of the incumbents' mean costs")
    room = {a: estimate("deeper-room-random", a) for a in ref["room_random_cost"]}  # type: ignore[attr-defined]
    others = [e for a, e in room.items() if a != "static-d1" and e is not None]
    if room["static-d1"] is None or not others:
        row("Room Random 10x10: static depth 1 is the best approach", "cost(static-d1) - min(cost of the others)",
            "static-d1 best", np.nan, np.nan, np.nan, "n/a", "no trials")
    else:
        best_other = min(others, key=lambda e: e[0])
        row("Room Random 10x10: static depth 1 is the best approach", "cost(static-d1) - min(cost of the others)",
            "static-d1 best", room["static-d1"][0] - best_other[0], np.nan, np.nan,
            ordered(room["static-d1"], best_other, True), "static-d1 has the lowest mean cost")
    for family, value in ref["max_gain"].items():  # type: ignore[attr-defined]
        gains = []
        for exp in [e for e in _SAME_SIZE if e.startswith(family)]:
            for grown, static in _SAME_SIZE[exp]:
                g, s = estimate(exp, grown), estimate(exp, static)
                if g is not None and s is not None and s[0] != 0:
                    gains.append((s[0] - g[0]) / abs(s[0]))
        best = max(gains) if gains else np.nan
        verdict = ("n/a" if not gains else "no" if best <= 0 else
                   "yes" if abs(best - value) <= 0.5 * value else "sign only")
        row("Largest gain of grown over static of the same size", f"{family}: max (cost_s - cost_g) / |cost_s|",
            f"{value:.0%}", best, np.nan, np.nan, verdict,
            "yes: grown wins by a gain within +-50% of the thesis's; sign only: grown wins by a different margin")
    matrices = {
        "deeper-room": [results.budget_correlation(scale, e, a, store=store) for e in ("deeper-room-random",
                        "deeper-room-monster") for a in ("grown-d2", "grown-d4")],
        "wider-room-random": [results.budget_correlation(scale, "wider-room-random", "grown-w4096", store=store)],
    }
    means = {}
    for family, (lo, hi) in ref["correlation_range"].items():  # type: ignore[attr-defined]
        vals = _off_diagonal(matrices[family])
        means[family] = float(vals.mean()) if len(vals) else np.nan
        if len(vals) == 0:
            row("Budget rank correlations", f"{family}: off-diagonal Spearman range", _fmt_range(lo, hi), np.nan,
                np.nan, np.nan, "n/a", "too few configurations on both budgets (needs >= 3)")
            continue
        overlap = vals.min() <= hi and lo <= vals.max()
        row("Budget rank correlations", f"{family}: off-diagonal Spearman (mean; range in CI columns)",
            _fmt_range(lo, hi), means[family], float(vals.min()), float(vals.max()), "yes" if overlap else "no",
            "this study's range overlaps the thesis's")
    d, w = means["deeper-room"], means["wider-room-random"]
    row("Budget rank correlations", "mean(Net2Wider Room Random) - mean(Net2Deeper Room)", "Net2Wider lower",
        w - d, np.nan, np.nan, "n/a" if np.isnan(d) or np.isnan(w) else ("yes" if w < d else "no"),
        "same ordering of the mean correlations")
    return pd.DataFrame(rows)


def summary_line(table: pd.DataFrame) -> str:
    """One sentence counting the verdicts of a :func:`comparison` table."""
    counts = table["agrees"].str.split(" (", regex=False).str[0].value_counts()
    return (f"scale={table['scale'].iloc[0]}: {counts.get('yes', 0)} of {len(table)} comparisons agree with the "
            f"thesis, {counts.get('sign only', 0)} in sign only, {counts.get('no', 0)} disagree, "
            f"{counts.get('n/a', 0)} cannot be judged.")


def artifact_frame(items: Sequence[Artifact], scale: str) -> pd.DataFrame:
    """A table of artifacts (ids, kind, experiments, approaches, files, note) for a notebook's summary."""
    return pd.DataFrame([{"ids": " = ".join(a.ids) + (f" ({a.part})" if a.part else ""), "kind": a.kind,
                          "experiments": ", ".join(a.experiments), "approaches": ", ".join(a.approaches),
                          "files": ", ".join(f.name for f in a.files(scale)), "note": a.note} for a in items])
