"""Plain pages and compact images: what the report (:mod:`growlib.site`) is written with, and the links of a page
read back.

A PNG is flattened on white and reduced to 256 colours (:func:`compact_png`); a page is plain HTML with no script and
no external resource (:func:`html_page`), an executed notebook one such page (:func:`notebook_html`, its images
compacted); a table is an HTML table (:func:`html_table`) or Markdown cells (:func:`md_cell`). :func:`links` reads
back every link and image an HTML or Markdown page references, :func:`missing_links` those whose file is missing,
:func:`anchors` the anchors a Markdown page's headings get, and :func:`broken_anchors` the links whose ``#anchor``
names no heading of the Markdown page they point to.
"""

from __future__ import annotations

import base64
import html
import io
import re
from html.parser import HTMLParser
from pathlib import Path

import nbformat
import pandas as pd
from PIL import Image, PngImagePlugin


def compact_png(data: bytes, scale: float = 1.0, title: str = "") -> bytes:
    """A PNG `scale` times its size (Lanczos), flattened on white and reduced to 256 colours, with `title` kept as
    its ``Title`` text (what :func:`growlib.plots.save` stores)."""
    with Image.open(io.BytesIO(data)) as im:
        rgba = im.convert("RGBA")
    flat = Image.alpha_composite(Image.new("RGBA", rgba.size, "white"), rgba).convert("RGB")
    if scale != 1.0:
        flat = flat.resize((max(1, round(flat.width * scale)), max(1, round(flat.height * scale))),
                           Image.Resampling.LANCZOS)
    info = PngImagePlugin.PngInfo()
    if title:
        info.add_text("Title", title)
    out = io.BytesIO()
    flat.quantize(256, method=Image.Quantize.MEDIANCUT).save(out, "PNG", optimize=True, pnginfo=info)
    return out.getvalue()


def compact_outputs(nb: nbformat.NotebookNode) -> None:
    """Every PNG output of `nb` through :func:`compact_png` (same size, 256 colours), in place."""
    for cell in nb.cells:
        for out in cell.get("outputs", []):
            png = out.get("data", {}).get("image/png")
            if png:
                out["data"]["image/png"] = base64.b64encode(compact_png(base64.b64decode(png))).decode()


PAGE_CSS = """body{font-family:system-ui,sans-serif;max-width:1200px;margin:1em auto;padding:0 1em;color:#222}
table{border-collapse:collapse;font-size:12px;margin:.5em 0}td,th{border:1px solid #ccc;padding:2px 5px;
vertical-align:top;text-align:left}th{background:#f3f3f3}.gallery{display:flex;flex-wrap:wrap;gap:1em;align-items:flex-start}
figure{flex:1 1 540px;max-width:640px;margin:0}img{max-width:100%;height:auto}
figcaption{font-size:13px;color:#333}.yes{background:#dff0d8}.no{background:#f2dede}.inconclusive{background:#eee}
pre,code{font-size:12px}pre{background:#f7f7f7;padding:.4em;overflow-x:auto}.table-wrap{overflow-x:auto}"""


def html_page(title: str, body: str, css: str = PAGE_CSS) -> str:
    """A plain HTML page: no script, no external resource."""
    return (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>'
            f'<link rel="icon" href="data:,"><style>{css}</style></head>\n<body>\n{body}\n</body></html>\n')


def notebook_html(executed: Path, back: str) -> str:
    """An executed notebook as a plain page (nbconvert's ``basic`` template: no script, no CDN), images compacted and
    cells numbered (``cell-<i>``: jupytext draws random cell ids at each conversion, which would change the page
    at every build of the same notebook)."""
    from nbconvert import HTMLExporter

    nb = nbformat.read(executed, 4)
    compact_outputs(nb)
    for i, cell in enumerate(nb.cells):
        cell["id"] = f"cell-{i}"
    body, _ = HTMLExporter(template_name="basic").from_notebook_node(nb)
    css = PAGE_CSS + ".jp-InputPrompt,.jp-OutputPrompt{display:none}.jp-InputArea{border-left:3px solid #9ab}"
    return html_page(executed.stem, f'<p><a href="{back}">back to the report</a></p>\n{body}', css)


def _cell(value: object) -> str:
    """A table cell's text: floats to 4 significant digits, ``--`` for a missing value."""
    if isinstance(value, float):
        return "--" if value != value else f"{value:.4g}"
    return str(value)


def html_table(df: pd.DataFrame, marked: str | None = None) -> str:
    """`df` as an HTML table; the cells of column `marked` carry their value as a CSS class (coloured)."""
    head = "".join(f"<th>{html.escape(str(c))}</th>" for c in df.columns)
    rows = []
    for row in df.itertuples(index=False):
        cells = [(f'<td class="{html.escape(str(v))}">' if c == marked else "<td>") + html.escape(_cell(v)) + "</td>"
                 for c, v in zip(df.columns, row, strict=True)]
        rows.append(f"<tr>{''.join(cells)}</tr>")
    return f'<div class="table-wrap"><table><thead><tr>{head}</tr></thead><tbody>{"".join(rows)}</tbody></table></div>'


def md_cell(value: object) -> str:
    """A Markdown table cell."""
    return str(value).replace("|", "\\|").replace("\n", " ")


class _Links(HTMLParser):
    """The ``href`` and ``src`` values of a page."""

    def __init__(self) -> None:
        super().__init__()
        self.found: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.found += [v for k, v in attrs if k in ("href", "src") and v]


_MD_LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")


def links(path: Path) -> list[str]:
    """Every link and image a page references: ``href``/``src`` of an HTML page, ``[..](..)`` / ``![..](..)`` of a
    Markdown one (HTML anchors in it too)."""
    text = path.read_text()
    parser = _Links()
    parser.feed(text)
    return [*parser.found, *(_MD_LINK.findall(text) if path.suffix == ".md" else [])]


def missing_links(path: Path) -> list[str]:
    """The local links of `path` (:func:`links`; not ``http(s):``, ``mailto:``, ``data:`` or a bare ``#anchor``)
    whose file does not exist beside it."""
    local = [u.split("#", 1)[0] for u in links(path) if not re.match(r"^(https?:|mailto:|data:|#)", u)]
    return [u for u in dict.fromkeys(local) if u and not (path.parent / u).exists()]


_HEADING = re.compile(r"^ {0,3}(#{1,6})[ \t]+(.+?)(?:[ \t]+#+)?[ \t]*$")
_FENCE = re.compile(r"^ {0,3}(```|~~~)")
_HTML_ID = re.compile(r"""<a\s[^>]*\b(?:id|name)=["']([^"']+)["']""")


def anchor(heading: str) -> str:
    """The anchor GitHub gives a Markdown heading: its text as rendered (a link or image by its text, code ticks and
    emphasis stars dropped), lower-cased, every character but letters, digits, ``_``, ``-`` and spaces removed, and
    each space a ``-`` (``What the small study found`` -> ``what-the-small-study-found``; ``thesis's`` ->
    ``thesiss``)."""
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", heading)
    text = re.sub(r"[`*]", "", text).strip().lower()
    return re.sub(r"[^\w\- ]", "", text).replace(" ", "-")


def anchors(path: Path) -> set[str]:
    """The anchors of Markdown page `path`: each heading's (:func:`anchor`; outside fenced code; a repeated one as
    GitHub numbers it, ``-1``, ``-2``, ...) and each HTML ``<a id=..>`` / ``<a name=..>``."""
    out: set[str] = set()
    seen: dict[str, int] = {}
    fenced = False
    for line in path.read_text().splitlines():
        if _FENCE.match(line):
            fenced = not fenced
            continue
        m = None if fenced else _HEADING.match(line)
        if m:
            slug = anchor(m.group(2))
            out.add(slug if slug not in seen else f"{slug}-{seen[slug]}")
            seen[slug] = seen.get(slug, 0) + 1
        out.update(_HTML_ID.findall(line))
    return out


def broken_anchors(path: Path) -> list[str]:
    """The links of `path` (:func:`links`) to ``page.md#anchor`` or to ``#anchor`` of a Markdown `path` whose page
    exists but has no such anchor (:func:`anchors`)."""
    out = []
    for u in dict.fromkeys(links(path)):
        if "#" not in u or re.match(r"^(https?:|mailto:|data:)", u):
            continue
        page, frag = u.split("#", 1)
        target = path if not page else path.parent / page
        if target.suffix == ".md" and target.is_file() and frag not in anchors(target):
            out.append(u)
    return out
