"""The committed report, ``report/``: every figure and table of the shipped results, built from ``results/`` alone.

It copies what the executed analysis notebooks wrote, never computing a number itself. Each :class:`Batch` is one
build of notebooks: the small study (``make figures SCALE=small``: notebooks 03-09 executed into
``data/small/executed/``, their files in ``figures_dir("small")``) and the replications at the thesis's length (Ant;
Room once shipped: ``make notebook NB=10_replicate_headline SCALE=full``, into ``data/full/executed/`` and
``figures/``). A built file belongs to the report when one of its batch's executed notebooks wrote it (its mtime
lies within that notebook's papermill run, ``start_time`` to ``end_time``): one left from an older run is left out
and named. A batch older than a MANIFEST.json it reads is refused (a result shipped after the figures were drawn).

:func:`build` writes to :func:`growlib.paths.report_dir`:

- ``figures/<stem>.png``: every figure, downscaled to `dpi` (a 256-colour PNG that keeps its title),
- ``tables/<stem>.csv``: every table as written,
- ``comparison.csv``: notebook 08's comparison with the thesis, its ``agrees`` three-valued
  (:func:`growlib.comparison.agreement`; the qualified judgement in ``agrees_detail``), with the thesis ids,
- ``notebooks/<scale>/<notebook>.html``: the executed notebooks rendered by nbconvert (their images compacted
  the same way),
- ``index.html`` (plain HTML, no script) and ``README.md`` (for GitHub): every figure with its thesis id and caption,
  every table, the links,
- ``SOURCES.json``: the sha256 of every ``results/**/MANIFEST.json`` it was built from; :func:`stale_sources`
  names those that changed since (``tests/test_report_current.py``).

Each figure and table is captioned by :mod:`growlib.captions` (an artifact of the thesis inventory by its ids, title
and note; any other file by the title or caption its plot function stored in it); the pages are written, and their
links read back, by :mod:`growlib.pages`.
"""

from __future__ import annotations

import argparse
import hashlib
import html
import json
import shutil
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

import nbformat
import pandas as pd
from PIL import Image

from growlib import comparison, pages, report
from growlib.captions import caption, png_title
from growlib.paths import ROOT, data_dir, figures_dir, report_dir, shipped_dir
from growlib.shipping import MANIFEST

DPI = 100
"""Resolution of the report's figures (:func:`growlib.plots.save` draws at 200)."""

SOURCES = "SOURCES.json"
"""The report's record of the shipped results it was built from."""

MTIME_SLACK_S = 2.0
"""Seconds a file's mtime may lie outside its notebook's papermill run (file systems round mtimes)."""


@dataclass(frozen=True)
class Batch:
    """One build of analysis notebooks whose written files the report shows."""

    name: str
    """Short name, also the heading's anchor."""
    title: str
    """The report's heading of its section."""
    scale: str
    """The scale make runs the notebooks at: their executed copies are in ``data/<scale>/executed/``."""
    figures_scale: str
    """Whose :func:`growlib.paths.figures_dir` its notebooks write to."""
    notebooks: tuple[str, ...]
    """The notebooks of the batch (executed copies ``<notebook>.ipynb``)."""
    results: str
    """Glob, under ``results/``, of the MANIFEST.json files its notebooks read."""
    command: str
    """The command that builds it."""

    @property
    def executed(self) -> list[Path]:
        """The executed notebooks."""
        return [data_dir(self.scale) / "executed" / f"{nb}.ipynb" for nb in self.notebooks]

    @property
    def figures(self) -> Path:
        """Where its notebooks write."""
        return figures_dir(self.figures_scale)


def _analysis_notebooks(first: str, last: str) -> tuple[str, ...]:
    """The notebooks numbered `first` to `last` (two digits each)."""
    return tuple(sorted(p.stem for p in (ROOT / "notebooks").glob("[0-9][0-9]_*.py") if first <= p.stem[:2] <= last))


BATCHES: tuple[Batch, ...] = (
    Batch("replicate", "The headlines replicated with the thesis's own incumbents (full length)", "full", "full",
          ("10_replicate_headline",), f"replicate-*/full/**/{MANIFEST}",
          "make notebook NB=10_replicate_headline SCALE=full"),
    Batch("small", "The small study: the whole HPO matrix at 31,744 env steps per run, 2 seeds", "small", "small",
          _analysis_notebooks("03", "09"), f"small/**/{MANIFEST}", "make figures SCALE=small"),
)
"""What the report shows, in its order: the replication first (the only results that can reach significance)."""


@dataclass(frozen=True)
class Entry:
    """One figure or table of the report."""

    stem: str
    """File name without suffix, as the notebook wrote it."""
    kind: str
    """``figure`` or ``table``."""
    batch: str
    """The :class:`Batch` that wrote it."""
    notebook: str
    """The notebook that wrote it."""
    thesis_ids: str
    """The thesis ids it regenerates (``Fig 5.9 = Fig A.3``, ``Tab A.1 (a)``), empty when none."""
    caption: str
    """What it shows."""
    source: Path
    """The built file it is copied from."""

    @property
    def path(self) -> str:
        """Its path in the report."""
        return f"figures/{self.stem}.png" if self.kind == "figure" else f"tables/{self.stem}.csv"

    @property
    def label(self) -> str:
        """Its thesis ids (a replication's: those of the figure it draws again), or what it is when it has none."""
        if self.batch == "replicate":
            return f"{self.thesis_ids}, replicated" if self.thesis_ids else "replication"
        return self.thesis_ids or "beyond the thesis"


# --- sources ------------------------------------------------------------------------------------------------

def manifest_hashes(root: Path | None = None) -> dict[str, str]:
    """The sha256 of every ``MANIFEST.json`` under `root` (None: ``results/``), by its path relative to the repository
    root (posix), sorted."""
    root = shipped_dir() if root is None else root
    return {p.relative_to(root.parent).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob(MANIFEST))}


def stale_sources(recorded: dict[str, str], current: dict[str, str]) -> list[str]:
    """One line per MANIFEST whose hash differs between `recorded` (SOURCES.json's) and `current`
    (:func:`manifest_hashes`), shipped since or removed since; empty when the report is current."""
    changed = [f"{p}: changed since the report was built" for p in sorted(recorded.keys() & current.keys())
               if recorded[p] != current[p]]
    added = [f"{p}: shipped after the report was built" for p in sorted(current.keys() - recorded.keys())]
    removed = [f"{p}: gone since the report was built" for p in sorted(recorded.keys() - current.keys())]
    return changed + added + removed


def read_sources(path: Path | None = None) -> dict[str, str]:
    """The MANIFEST hashes a report recorded (`path`: its SOURCES.json; None: ``report/SOURCES.json``)."""
    path = report_dir() / SOURCES if path is None else path
    return json.loads(path.read_text())["manifests"]


def check_batch(batch: Batch) -> dict[str, tuple[float, float]]:
    """Each executed notebook of `batch` with the (start, end) POSIX times of the papermill run that wrote it; raises,
    naming the command that rebuilds it, when one is missing, failed, ran at another scale, or ran before a
    MANIFEST.json it reads was written."""
    windows = {}
    for executed in batch.executed:
        if not executed.exists():
            raise FileNotFoundError(f"{executed.relative_to(ROOT)} is missing: run `{batch.command}`")
        meta = nbformat.read(executed, 4).metadata.get("papermill", {})
        if meta.get("exception") or meta.get("parameters", {}).get("scale") != batch.scale or not meta.get("end_time"):
            raise ValueError(f"{executed.relative_to(ROOT)} failed, ran at another scale or not by papermill: "
                             f"run `{batch.command}`")
        windows[executed.stem] = (datetime.fromisoformat(meta["start_time"]).timestamp(),
                                  datetime.fromisoformat(meta["end_time"]).timestamp())
    manifests = sorted(shipped_dir().glob(batch.results))
    newest = max(manifests, key=lambda p: p.stat().st_mtime, default=None)
    first = min(start for start, _ in windows.values())
    if newest is not None and newest.stat().st_mtime > first:
        raise ValueError(f"{newest.relative_to(ROOT)} is newer than the executed notebooks of {batch.name}: "
                         f"run `{batch.command}`")
    return windows


def entries(folder: Path, batch: str, windows: dict[str, tuple[float, float]]) -> tuple[list[Entry], list[Path]]:
    """The figures (PNG) and tables (CSV) in `folder` that the notebooks of batch `batch` wrote (by the papermill
    `windows` of :func:`check_batch`), sorted by thesis id (those of none after, by notebook), and the files left out:
    in `folder` but written by no notebook of this run. The comparison (``comparison.csv``) and the index
    (``index.csv``) are not tables here: :func:`build` writes the comparison itself, and this report is the index."""
    found, left_out = [], []
    for path in sorted([*folder.glob("*.png"), *folder.glob("*.csv")]):
        if path.name in ("comparison.csv", "index.csv"):
            continue
        mtime = path.stat().st_mtime
        writer = next((nb for nb, (start, end) in windows.items()
                       if start - MTIME_SLACK_S <= mtime <= end + MTIME_SLACK_S), None)
        if writer is None:
            left_out.append(path)
            continue
        ids, text = caption(path)
        kind = "figure" if path.suffix == ".png" else "table"
        found.append(Entry(path.stem, kind, batch, writer, ids, text, path))
    first_id = {e: e.thesis_ids.split(" = ")[0].split(" (")[0] for e in found}
    found.sort(key=lambda e: (0, report.id_key(first_id[e]), e.stem) if first_id[e] else
               (1, (0, "", 0, 0), e.notebook + e.stem))
    return found, left_out


# --- writing -------------------------------------------------------------------------------------------------

def _copy_figure(src: Path, dst: Path, dpi: int) -> None:
    """`src` downscaled from the resolution it was saved at to `dpi` (:func:`growlib.pages.compact_png`)."""
    with Image.open(src) as im:
        saved = float(im.info.get("dpi", (dpi, dpi))[0]) or dpi
    dst.write_bytes(pages.compact_png(src.read_bytes(), min(1.0, dpi / saved), png_title(src)))


def comparison_table(path: Path) -> pd.DataFrame:
    """Notebook 08's ``comparison.csv`` for the report: the thesis ids first, ``agrees`` as one of
    :data:`growlib.comparison.AGREEMENT` and the qualified judgement beside it as ``agrees_detail``."""
    table = pd.read_csv(path, keep_default_na=False, na_values=[""])
    missing = {"unit", "thesis_ids"} - set(table.columns)
    if missing:
        raise ValueError(f"{path} has no {sorted(missing)} column(s): it predates them, run `make figures SCALE=small`")
    table = table.assign(agrees_detail=table["agrees"], agrees=table["agrees"].map(comparison.agreement))
    first = ["thesis_ids", "headline", "quantity", "unit", "thesis", "this_study", "ci_lo", "ci_hi", "n_seeds",
             "agrees", "agrees_detail"]
    return table[first + [c for c in table.columns if c not in first]]


def _estimate(row: pd.Series) -> str:
    """A comparison row's estimate and CI in its unit (:func:`growlib.comparison.format_value`)."""
    point = comparison.format_value(row["this_study"], row["unit"])
    if pd.isna(row["ci_lo"]):
        return point
    return f"{point} [{comparison.format_value(row['ci_lo'], row['unit'])}, " \
           f"{comparison.format_value(row['ci_hi'], row['unit'])}]"


def _comparison_view(table: pd.DataFrame) -> pd.DataFrame:
    """The comparison's columns a reader needs, the estimate with its CI in its unit."""
    return pd.DataFrame({"thesis ids": table["thesis_ids"], "claim": table["headline"], "quantity": table["quantity"],
                         "unit": table["unit"], "thesis": table["thesis"],
                         "this study [95% CI]": table.apply(_estimate, axis=1), "n seeds": table["n_seeds"],
                         "agrees": table["agrees"], "as judged": table["agrees_detail"]})


@dataclass(frozen=True)
class Site:
    """What :func:`build` gathered: the entries per batch, the comparison, the notebooks' pages, the sources."""

    entries: dict[str, list[Entry]]
    """Batch name -> its figures and tables."""
    comparison: pd.DataFrame
    """:func:`comparison_table`."""
    notebooks: dict[str, list[str]]
    """Batch name -> the report paths of its notebooks' HTML pages."""
    sources: dict[str, str]
    """:func:`manifest_hashes`."""


def _html_caption(e: Entry) -> str:
    """An entry's caption line: its label in bold, the caption, its file stem and notebook."""
    return (f"<b>{html.escape(e.label)}</b>: {html.escape(e.caption)} <small>(<code>{e.stem}</code>, "
            f"{html.escape(e.notebook)})</small>")


def _index_html(site: Site) -> str:
    """``index.html``."""
    counts = site.comparison["agrees"].value_counts()
    parts = ["<h1>growlib: the report of the shipped results</h1>",
             "<p>Every figure and table of the shipped results (<code>results/</code>), built by <code>make report"
             "</code> from them alone, no training (<code>growlib/site.py</code>). "
             f"{len(site.sources)} shipped MANIFEST.json files, their sha256 in <a href=\"{SOURCES}\">{SOURCES}</a>; "
             '<a href="README.md">README.md</a> is the same for GitHub; '
             '<a href="comparison.csv">comparison.csv</a> the comparison below.</p>', "<ul>"]
    parts += [f'<li><a href="#{b.name}">{html.escape(b.title)}</a></li>' for b in BATCHES]
    parts += ['<li><a href="#comparison">The comparison with the thesis</a></li>',
              '<li><a href="#notebooks">The executed notebooks</a></li></ul>']
    for batch in BATCHES:
        parts.append(f'<h2 id="{batch.name}">{html.escape(batch.title)}</h2>'
                     f"<p>Built by <code>{html.escape(batch.command)}</code>.</p>")
        shown = site.entries[batch.name]
        parts.append('<div class="gallery">')
        parts += [f'<figure id="{e.stem}"><a href="{e.path}"><img src="{e.path}" alt="{html.escape(e.label)}: '
                  f'{html.escape(e.caption)}"></a><figcaption>{_html_caption(e)}</figcaption></figure>'
                  for e in shown if e.kind == "figure"]
        parts.append("</div>")
        parts += [f'<section id="{e.stem}"><p>{_html_caption(e)} <a href="{e.path}">CSV</a></p>'
                  f"{pages.html_table(pd.read_csv(e.source))}</section>" for e in shown if e.kind == "table"]
    parts.append('<h2 id="comparison">The comparison with the thesis (small study, notebook 08)</h2>'
                 f"<p>{', '.join(f'{counts.get(v, 0)} {v}' for v in comparison.AGREEMENT)} of "
                 f"{len(site.comparison)}: <i>agrees</i> is yes / no as judged, inconclusive otherwise (within "
                 "neither side of a margin, a gain of the right sign only, or not judged); the judgement with its "
                 "qualifier beside it. Units per row: costs are -return (lower is better).</p>")
    parts.append(pages.html_table(_comparison_view(site.comparison), marked="agrees"))
    parts.append('<h2 id="notebooks">The executed notebooks</h2><ul>')
    parts += [f'<li><a href="{p}">{html.escape(p)}</a></li>' for b in BATCHES for p in site.notebooks[b.name]]
    parts.append("</ul>")
    return pages.html_page("growlib report", "\n".join(parts))


def _readme(site: Site) -> str:
    """``README.md``."""
    lines = ["# growlib: the report of the shipped results", "",
             "Every figure and table of the shipped results (`results/`), built by `make report` from them alone, no "
             f"training (`growlib/site.py`); [index.html](index.html) is the same as a plain page. {len(site.sources)}"
             f" shipped MANIFEST.json files, their sha256 in [{SOURCES}]({SOURCES}).", ""]
    lines += [f"- [{b.title}](#{b.name})" for b in BATCHES]
    lines += ["- [The comparison with the thesis](#comparison)", "- [The executed notebooks](#notebooks)", ""]
    for batch in BATCHES:
        lines += [f'<a id="{batch.name}"></a>', "", f"## {batch.title}", "", f"Built by `{batch.command}`.", ""]
        shown = site.entries[batch.name]
        for e in shown:
            if e.kind == "figure":
                lines += [f"![{e.label}]({e.path})", "", f"**{e.label}**: {e.caption} (`{e.stem}`, {e.notebook})", ""]
        lines += ["Tables:", ""] + [f"- **{e.label}**: {e.caption} (`{e.stem}`, {e.notebook}): [{e.stem}.csv]({e.path})"
                                    for e in shown if e.kind == "table"] + [""]
    view = _comparison_view(site.comparison)
    lines += ['<a id="comparison"></a>', "", "## The comparison with the thesis (small study, notebook 08)", "",
              "[comparison.csv](comparison.csv). *agrees*: yes / no as judged, inconclusive otherwise; costs are "
              "-return (lower is better).", "", "| " + " | ".join(view.columns) + " |",
              "|" + "---|" * len(view.columns)]
    lines += ["| " + " | ".join(pages.md_cell(v) for v in row) + " |" for row in view.itertuples(index=False)]
    lines += ["", '<a id="notebooks"></a>', "", "## The executed notebooks", ""]
    lines += [f"- [{p}]({p})" for b in BATCHES for p in site.notebooks[b.name]]
    return "\n".join(lines) + "\n"


def build(out: Path | None = None, dpi: int = DPI, batches: Sequence[Batch] = BATCHES) -> Site:
    """Write the report to `out` (None: ``report/``, replaced whole) from what `batches` built; returns what it
    gathered. Prints one line per file left out (written by no notebook of the current run) and a summary line."""
    out = report_dir() if out is None else out
    sources = manifest_hashes()
    gathered, notebooks, skipped = {}, {}, []
    for batch in batches:
        found, left_out = entries(batch.figures, batch.name, check_batch(batch))
        gathered[batch.name], skipped = found, skipped + left_out
    small = next(b for b in batches if b.name == "small")
    table = comparison_table(small.figures / "comparison.csv")
    if out.exists():
        shutil.rmtree(out)
    for folder in ("figures", "tables"):
        (out / folder).mkdir(parents=True)
    for batch in batches:
        for e in gathered[batch.name]:
            if e.kind == "figure":
                _copy_figure(e.source, out / e.path, dpi)
            else:
                shutil.copyfile(e.source, out / e.path)
        notebooks[batch.name] = []
        for executed in batch.executed:
            page = Path("notebooks") / batch.scale / f"{executed.stem}.html"
            (out / page).parent.mkdir(parents=True, exist_ok=True)
            (out / page).write_text(pages.notebook_html(executed, "../../index.html"))
            notebooks[batch.name].append(page.as_posix())
    table.to_csv(out / "comparison.csv", index=False)
    site = Site(gathered, table, notebooks, sources)
    (out / "index.html").write_text(_index_html(site))
    (out / "README.md").write_text(_readme(site))
    (out / SOURCES).write_text(json.dumps({"manifests": sources}, indent=1, sort_keys=True) + "\n")
    for path in skipped:
        print(f"left out (written by no notebook of the current run): {path.relative_to(ROOT)}")
    size = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    n_fig = sum(e.kind == "figure" for es in gathered.values() for e in es)
    print(f"report: {n_fig} figures, {sum(len(es) for es in gathered.values()) - n_fig} tables, "
          f"{sum(map(len, notebooks.values()))} notebooks, {len(sources)} MANIFESTs -> {out} ({size / 2**20:.1f} MiB)")
    return site


def main(argv: Iterable[str] | None = None) -> int:
    """``python -m growlib.site build [--dpi N] [--out DIR]`` writes the report; ``check`` prints what makes the
    committed one stale (a shipped result changed, a link to a missing file or heading) and exits 1 if anything does."""
    parser = argparse.ArgumentParser(prog="python -m growlib.site", description=__doc__.split("\n", 1)[0])
    sub = parser.add_subparsers(dest="command", required=True)
    b = sub.add_parser("build", help="write report/ from the built figures, tables and executed notebooks")
    b.add_argument("--dpi", type=int, default=DPI)
    b.add_argument("--out", type=Path, default=None)
    sub.add_parser("check", help="is report/ current with results/, and are its links whole?")
    args = parser.parse_args(None if argv is None else list(argv))
    if args.command == "build":
        build(args.out, args.dpi)
        return 0
    problems = stale_sources(read_sources(), manifest_hashes())
    problems += [f"{page}: {u} does not exist" for page in ("index.html", "README.md")
                 for u in pages.missing_links(report_dir() / page)]
    problems += [f"README.md: {u} names no heading" for u in pages.broken_anchors(report_dir() / "README.md")]
    print("\n".join(problems) or "report/ is current")
    return 1 if problems else 0


if __name__ == "__main__":
    raise SystemExit(main())
