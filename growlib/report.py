"""What regenerates each thesis figure / table, and the index of those files (the comparison with the thesis's
headline numbers is :mod:`growlib.comparison`'s).

:data:`ARTIFACTS` is the one place that says which figure or table of the thesis shows what: its
kind (optimization process, training process, ...), the experiment and the approaches it
draws, the file stem under :func:`growlib.paths.figures_dir` and the notebook that writes it.
The analysis notebooks loop over :func:`artifacts` of their kind; :func:`index_frame` maps every
thesis id of the inventory (the ``thesis_ids`` of :mod:`growlib.experiments`) to its files.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from growlib import results
from growlib.experiments import EXPERIMENTS, Approach, experiment
from growlib.paths import ROOT, SCALES
from growlib.study import Study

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
    def label(self) -> str:
        """Its thesis ids as one label: ``Fig 5.9 = Fig A.3``, ``Tab A.1 (a)``."""
        return " = ".join(self.ids) + (f" ({self.part})" if self.part else "")

    @property
    def title(self) -> str:
        """Figure title: the thesis ids, what is shown, of which experiment and approaches."""
        shown = "" if self.kind in ("optimization", "hyperparameters") else f" ({', '.join(self.approaches)})"
        part = f" ({self.part})" if self.part else ""
        return f"{' = '.join(self.ids)}{part}: {KIND_TITLES[self.kind]}\n{', '.join(self.experiments)}{shown}"

    def files(self, study: Study) -> list[Path]:
        """The files it writes in `study`'s figures folder."""
        base = study.figures_dir / self.stem
        return [base.with_name(base.name + s) for s in SUFFIXES[self.kind]]


DR, DM, WR, WM, DEEPER_ANT, CUR = ("deeper-room-random", "deeper-room-monster", "wider-room-random",
                            "wider-room-monster", "deeper-ant", "curriculum")
THESIS_APPROACHES: dict[str, tuple[str, ...]] = {
    e.name: tuple(a.name for a in e.approaches if a.role in ("grown", "static")) for e in EXPERIMENTS.values()
}
"""The approaches the thesis compares per experiment: its grown and static ones (not the matrix's ablations)."""


def _same_curriculum(a: Approach, b: Approach) -> bool:
    """True if both switch environment at the same steps and end on the same one."""
    return a.switches() == b.switches() and a.envs[-1] == b.envs[-1]


def training_approaches(experiment_name: str, grown: str) -> tuple[str, ...]:
    """What a training figure shows: grown approach `grown`, the thesis's "Baseline 1" (the static depth-1
    network on the same curriculum: ``static-d1``, or the curriculum's ``static-d1-<switch>``; Ant has none)
    and the static network of the grown one's final size (:meth:`~growlib.experiments.Experiment.same_size_static`)."""
    exp = experiment(experiment_name)
    a = exp.approach(grown)
    baseline_1 = next((s for s in exp.of_role("static") if s.arch.depth == 1 and _same_curriculum(s, a)), None)
    return (a.name, *dict.fromkeys(s.name for s in (baseline_1, exp.same_size_static(grown)) if s is not None))


def _same_size(experiment_name: str, grown: str) -> str:
    """The static approach of the final size of `grown` (one clear error where the matrix has none)."""
    static = experiment(experiment_name).same_size_static(grown)
    if static is None:
        raise ValueError(f"{experiment_name}/{grown} has no static baseline of its final size")
    return static.name


def _a(ids: str | tuple[str, ...], kind: str, exp: str | tuple[str, ...], approaches: tuple[str, ...] = (),
       part: str = "", note: str = "") -> Artifact:
    """An artifact; without `approaches` it shows those the thesis compares in its experiments."""
    exps = (exp,) if isinstance(exp, str) else exp
    shown = approaches or tuple(dict.fromkeys(a for e in exps for a in THESIS_APPROACHES[e]))
    return Artifact((ids,) if isinstance(ids, str) else ids, kind, exps, shown, part, note)


def _training(ids: str | tuple[str, ...], exp: str, grown: str, note: str = "") -> Artifact:
    """The training figure of grown approach `grown` of `exp` (:func:`training_approaches`)."""
    return _a(ids, "training", exp, training_approaches(exp, grown), note=note)


ARTIFACTS: tuple[Artifact, ...] = (
    # optimization process: every approach of the experiment in one plot
    _a("Fig 5.1", "optimization", DR, note="caption says Monster; the text says Room Random"),
    _a("Fig 5.2", "optimization", DM),
    _a("Fig 5.7", "optimization", WR),
    _a("Fig 5.8", "optimization", WM),
    _a("Fig 5.14", "optimization", DEEPER_ANT, note="caption says Net2WiderNet; the Ant experiment is Net2DeeperNet"),
    _a("Fig 5.19", "optimization", CUR),
    # incumbent training process: one grown incumbent against its baselines (training_approaches)
    _training("Fig 5.3", DR, "grown-d2"),
    _training("Fig A.1", DR, "grown-d4"),
    _training("Fig 5.4", DM, "grown-d2"),
    _training("Fig 5.5", DM, "grown-d4"),
    _training(("Fig 5.9", "Fig A.3"), WR, "grown-w1024",
              note="5.9's caption says Monster and 'depths'; the text and A.3 say Room Random, widths"),
    _training(("Fig 5.10", "Fig A.4"), WR, "grown-w4096",
              note="5.10's caption says Monster; its heading and A.4 say Room Random, width 4096"),
    _training("Fig 5.11", WM, "grown-w1024"),
    _training("Fig 5.12", WM, "grown-w4096"),
    _training("Fig 5.15", DEEPER_ANT, "grown-d4"),
    _training("Fig 5.16", DEEPER_ANT, "grown-d8"),
    _training("Fig 5.20", CUR, "grown-d2-mid"),
    _training("Fig 5.21", CUR, "grown-d4-mid"),
    _training("Fig 5.22", CUR, "grown-d4-end"),
    _a("Fig 5.17", "action_size", DEEPER_ANT, ("grown-d8",)),
    # "Net2Deeper Baseline agent with depth 2 / 4": the statics of the grown approaches' final sizes
    _a("Fig A.2", "death_share", DM, (_same_size(DM, "grown-d2"),), part="a"),
    _a("Fig A.2", "death_share", DM, (_same_size(DM, "grown-d4"),), part="b"),
    # budget rank correlation of each multi-fidelity approach
    _a("Tab A.1", "correlation", DR, ("grown-d4",), part="a"),
    _a("Tab A.1", "correlation", DR, ("grown-d2",), part="b"),
    _a("Tab A.2", "correlation", DM, ("grown-d4",), part="a"),
    _a("Tab A.2", "correlation", DM, ("grown-d2",), part="b"),
    _a("Tab A.4", "correlation", WR, ("grown-w4096",), part="a"),
    _a("Tab A.4", "correlation", WR, ("grown-w1024",), part="b"),
    _a("Tab A.5", "correlation", WM, ("grown-w4096",), part="a"),
    _a("Tab A.5", "correlation", WM, ("grown-w1024",), part="b"),
    _a("Tab A.7", "correlation", DEEPER_ANT, ("grown-d4",)),
    _a("Tab A.8", "correlation", DEEPER_ANT, ("grown-d8",)),
    _a("Tab A.10", "correlation", CUR, ("grown-d2-mid",)),
    _a("Tab A.11", "correlation", CUR, ("grown-d4-mid",)),
    _a("Tab A.12", "correlation", CUR, ("grown-d4-end",)),
    # incumbent hyperparameters
    _a("Tab A.3", "hyperparameters", (DR, DM)),
    _a("Tab A.6", "hyperparameters", (WR, WM)),
    _a("Tab A.9", "hyperparameters", DEEPER_ANT),
    _a("Tab A.13", "hyperparameters", CUR),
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
    _a("Fig 5.18", "weights", DEEPER_ANT, ("grown-d8",)),
    _a("Fig A.11", "weights", DEEPER_ANT, ("grown-d4",)),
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


def available(items: Sequence[Artifact], study: Study) -> list[Artifact]:
    """The artifacts whose data exist in `study`: for optimization and hyperparameter artifacts at
    least one approach of their experiments was tuned, for the others their first (focal) approach
    was. After a whole HPO matrix every artifact is available; the index marks the files of the
    others as missing (a partial HPO, e.g. one ``FAMILY``, or the notebook smoke tests' subset)."""
    done = results.tuned(study)
    tuned_exps = {e for e, _ in done}
    return [a for a in items if (a.kind in ("optimization", "hyperparameters") and set(a.experiments) & tuned_exps)
            or (a.experiment, a.approaches[0]) in done]


def artifact_frame(items: Sequence[Artifact], study: Study) -> pd.DataFrame:
    """A table of artifacts (ids, kind, experiments, approaches, files, note) for a notebook's summary."""
    return pd.DataFrame([{"ids": a.label, "kind": a.kind,
                          "experiments": ", ".join(a.experiments), "approaches": ", ".join(a.approaches),
                          "files": ", ".join(f.name for f in a.files(study)), "note": a.note} for a in items])


# --- the inventory and its index ------------------------------------------------------------

def id_key(thesis_id: str) -> tuple[int, str, int, int]:
    """Sort key of a thesis id: figures before tables, chapter 5 before the appendix, then by number."""
    kind, number = thesis_id.split()
    chapter, item = number.split(".")
    return (0 if kind == "Fig" else 1, "" if chapter.isdigit() else chapter, int(chapter) if chapter.isdigit() else 0,
            int(item))


def inventory() -> list[str]:
    """Every thesis id the experiment matrix regenerates (``Experiment.thesis_ids``), sorted
    figures first (chapter 5, then appendix), then tables."""
    return sorted({i for e in EXPERIMENTS.values() for i in e.thesis_ids}, key=id_key)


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
    return sorted(ids, key=id_key)


def index_frame(study: Study) -> pd.DataFrame:
    """One row per inventory id: ``thesis_id, files`` (``;``-separated, relative to
    ``study.figures_dir``), ``notebook``, ``experiment`` (``;``-separated if several),
    ``scale``, ``exists`` (all its files are on disk) and ``with_trials`` (``k/n``: how many of the
    approaches it shows have recorded trials in the study's store; a figure drawn from part
    of a matrix, e.g. Net2Wider's optimization plot with only the shared depth-1 baseline, is
    partial). Raises if an id has no artifact."""
    have = results.tuned(study)
    rows = []
    for thesis_id in inventory():
        mine = [a for a in ARTIFACTS if thesis_id in a.ids]
        if not mine:
            raise LookupError(f"{thesis_id} is in the experiment matrix but no artifact regenerates it")
        files = [f for a in mine for f in a.files(study)]
        shown = list(dict.fromkeys((e, ap) for a in mine for e in a.experiments for ap in a.approaches))
        rows.append({
            "thesis_id": thesis_id, "files": ";".join(f.name for f in files),
            "notebook": ";".join(dict.fromkeys(a.notebook for a in mine)),
            "experiment": ";".join(dict.fromkeys(e for a in mine for e in a.experiments)),
            "scale": study.scale, "exists": all(f.exists() for f in files),
            "with_trials": f"{sum(k in have for k in shown)}/{len(shown)}",
        })
    return pd.DataFrame(rows)


def _present(exists: bool, with_trials: str) -> str:
    """INDEX.md's "present" cell: ``yes``, ``partial (k of n approaches have trials)`` or ``NO``."""
    k, n = with_trials.split("/")
    return "NO" if not exists else "yes" if k == n else f"partial ({k} of {n} approaches have trials)"


def index_summary(index: pd.DataFrame) -> str:
    """One line: how many ids :func:`index_frame` lists, which have missing files, which are partial."""
    missing = index[~index["exists"]]["thesis_id"]
    partial = [r.thesis_id for r in index.itertuples() if _present(r.exists, r.with_trials).startswith("partial")]
    return (f"{len(index)} thesis ids, {len(missing)} with missing files: {', '.join(missing) or 'none'}; "
            f"{len(partial)} drawn from part of their approaches: {', '.join(partial) or 'none'}")


def index_markdown(index: pd.DataFrame) -> str:
    """INDEX.md: the index as a Markdown table, one line per thesis id, with the notes on how
    inconsistent captions were read."""
    scale = index["scale"].iloc[0] if len(index) else "?"
    lines = [f"# Thesis figures and tables regenerated at scale={scale}", "",
             "Generated by notebook 08 from `index.csv`; files are relative to this folder.", "",
             "| thesis id | experiment | notebook | files | present |", "|---|---|---|---|---|"]
    for r in index.itertuples():
        links = ", ".join(f"[{f}]({f})" for f in r.files.split(";"))
        present = _present(r.exists, r.with_trials)
        lines.append(f"| {r.thesis_id} | {r.experiment} | {r.notebook} | {links} | {present} |")
    notes = [f"- {' = '.join(a.ids)}: {a.note}" for a in ARTIFACTS if a.note]
    return "\n".join([*lines, "", "## How captions were read", "", *notes, ""])


def inventory_line(study: Study) -> str:
    """``make figures``'s last line: how many ids of the thesis inventory have all their files in `study`'s
    figures folder, which do not (:func:`index_summary`), and where notebook 08's ``INDEX.md`` is (relative to the
    repository root)."""
    index = index_frame(study)
    where = study.figures_dir / "INDEX.md"
    shown = where.relative_to(ROOT) if where.is_relative_to(ROOT) else where
    missing = "" if where.exists() else " (not written: run notebook 08)"
    return (f"figures scale={study.scale}: {int(index['exists'].sum())} of {len(index)} thesis ids of the inventory "
            f"found ({index_summary(index)}); index: {shown}{missing}")


def main(argv: Sequence[str] | None = None) -> None:
    """``python -m growlib.report --scale small``: print :func:`inventory_line`."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m growlib.report", description=inventory_line.__doc__)
    parser.add_argument("--scale", default="small", choices=SCALES)
    print(inventory_line(Study.of(parser.parse_args(argv).scale)))


if __name__ == "__main__":
    main()
