"""growlib.site (with growlib.captions and growlib.pages) on known inputs: which built files a batch's notebooks wrote
(by their papermill run), captions from the inventory, a PNG's title and a table's LaTeX caption, downscaled figures,
the comparison's three-valued agrees, stale sources and broken links."""

from __future__ import annotations

import io
import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import nbformat  # noqa: E402
import pandas as pd  # noqa: E402
from PIL import Image  # noqa: E402

from growlib import comparison, pages, plots, report, site  # noqa: E402


def _executed(path: Path, start: str, end: str, scale: str = "small") -> Path:
    """An executed notebook with papermill's run metadata."""
    nb = nbformat.v4.new_notebook()
    nb.metadata["papermill"] = {"start_time": start, "end_time": end, "parameters": {"scale": scale},
                                "exception": None}
    nbformat.write(nb, path)
    return path


def _at(path: Path, iso: str) -> None:
    """Set `path`'s mtime to the ISO time `iso`."""
    t = pd.Timestamp(iso).timestamp()
    os.utime(path, (t, t))


def test_entries_are_the_files_of_this_run_with_ids_and_captions(tmp_path):
    figures = tmp_path / "figures"
    figures.mkdir()
    fig, ax = plt.subplots()
    ax.set_title("Ant, setting a: grown-d8 vs static-d8")
    ax.plot([0, 1])
    artifact = next(a for a in report.ARTIFACTS if a.kind == "training" and a.experiment == "deeper-ant")
    plots.save(ax, figures / artifact.stem, "small")
    plots.save(ax, figures / "replicate_ant_training_a_grown-d8", "small")
    plots.save(ax, figures / "old_figure", "small")
    plt.close(fig)
    plots.table_to_files(pd.DataFrame({"x": [1.5]}), figures / "tab_extra", caption="Extra rows, 95% CI & more")
    for name in (f"{artifact.stem}.png", "replicate_ant_training_a_grown-d8.png", "tab_extra.csv"):
        _at(figures / name, "2026-12-18T10:00:30+00:00")
    _at(figures / "old_figure.png", "2026-12-17T10:00:00+00:00")  # an older run's
    windows = {"04_plot_training": (pd.Timestamp("2026-12-18T10:00:00Z").timestamp(),
                                    pd.Timestamp("2026-12-18T10:01:00Z").timestamp())}
    found, left_out = site.entries(figures, "small", windows)
    by_stem = {e.stem: e for e in found}
    assert left_out == [figures / "old_figure.png"]
    assert by_stem[artifact.stem].thesis_ids == "Fig 5.15" and by_stem[artifact.stem].caption.startswith(
        "Incumbent training process: deeper-ant (grown-d4")
    assert by_stem["replicate_ant_training_a_grown-d8"].thesis_ids == "Fig 5.16"  # the figure it draws again
    assert by_stem["replicate_ant_training_a_grown-d8"].caption == "Ant, setting a: grown-d8 vs static-d8"
    assert by_stem["tab_extra"].caption == "Extra rows, 95% CI & more" and by_stem["tab_extra"].label == \
        "beyond the thesis"
    assert [e.stem for e in found][:2] == [artifact.stem, "replicate_ant_training_a_grown-d8"]  # thesis ids first


def test_a_batch_older_than_a_result_it_reads_is_refused(tmp_path, monkeypatch):
    monkeypatch.setattr(site, "data_dir", lambda scale: tmp_path / scale)
    monkeypatch.setattr(site, "shipped_dir", lambda: tmp_path / "results")
    monkeypatch.setattr(site, "ROOT", tmp_path)
    (tmp_path / "small" / "executed").mkdir(parents=True)
    _executed(tmp_path / "small" / "executed" / "nb.ipynb", "2026-12-18T10:00:00+00:00", "2026-12-18T10:01:00+00:00")
    manifest = tmp_path / "results" / "small" / "e" / "a" / "MANIFEST.json"
    manifest.parent.mkdir(parents=True)
    manifest.write_text("{}")
    batch = site.Batch("small", "t", "small", "small", ("nb",), "small/**/MANIFEST.json", "make figures SCALE=small")
    _at(manifest, "2026-12-18T09:00:00+00:00")
    assert list(site.check_batch(batch)) == ["nb"]
    _at(manifest, "2026-12-18T10:00:10+00:00")  # shipped while (or after) the notebooks ran
    try:
        site.check_batch(batch)
    except ValueError as e:
        assert "make figures SCALE=small" in str(e)
    else:
        raise AssertionError("a result newer than its figures was not refused")


def test_compact_png_downscales_and_keeps_the_title():
    fig, ax = plt.subplots(figsize=(4, 3))
    ax.plot([0, 1], [1, 0])
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=200)
    plt.close(fig)
    small = pages.compact_png(buf.getvalue(), 0.5, "Fig 5.1: a title")
    with Image.open(io.BytesIO(small)) as im:
        assert im.size == (400, 300) and im.mode == "P" and im.text["Title"] == "Fig 5.1: a title"
    assert len(small) < len(buf.getvalue())


def test_agreement_is_three_valued_as_comparison_judges():
    assert [comparison.agreement(a) for a in ("yes", "yes (CI contains 0)", "no (CIs overlap)", "inconclusive",
                                              "sign only", "n/a", "1 seed: no CI")] == \
        ["yes", "yes", "no", "inconclusive", "inconclusive", "inconclusive", "inconclusive"]
    assert comparison.format_value(0.8412, comparison.UNITS["fraction"]) == "+84%"
    assert comparison.format_value(float("nan"), comparison.UNITS["cost"]) == "--"
    assert comparison.format_value(-186.04, comparison.UNITS["cost_difference"]) == "-186"


def test_stale_sources_names_what_changed():
    recorded = {"results/a/MANIFEST.json": "1", "results/b/MANIFEST.json": "2"}
    assert site.stale_sources(recorded, dict(recorded)) == []
    assert site.stale_sources(recorded, {"results/a/MANIFEST.json": "9", "results/c/MANIFEST.json": "3"}) == [
        "results/a/MANIFEST.json: changed since the report was built",
        "results/c/MANIFEST.json: shipped after the report was built",
        "results/b/MANIFEST.json: gone since the report was built"]


def test_links_of_html_and_markdown_and_the_missing_ones(tmp_path):
    (tmp_path / "figures").mkdir()
    (tmp_path / "figures" / "a.png").write_bytes(b"")
    (tmp_path / "index.html").write_text('<a href="#x">x</a><img src="figures/a.png"><img src="figures/b.png">'
                                         '<a href="https://arxiv.org/abs/2506.11706">paper</a>')
    (tmp_path / "README.md").write_text("![a](figures/a.png) [t](tables/t.csv#top) <a id=\"x\"></a> [in](#x)\n")
    assert pages.links(tmp_path / "index.html") == ["#x", "figures/a.png", "figures/b.png",
                                                   "https://arxiv.org/abs/2506.11706"]
    assert pages.missing_links(tmp_path / "index.html") == ["figures/b.png"]
    assert pages.missing_links(tmp_path / "README.md") == ["tables/t.csv"]


def test_heading_anchors_are_github_s_and_a_link_to_a_missing_one_is_caught(tmp_path):
    assert pages.anchor("The Ant headline, replicated with the thesis's own incumbents") == (
        "the-ant-headline-replicated-with-the-thesiss-own-incumbents")
    assert pages.anchor("MiniHack Room ([docs/results.md](docs/results.md#x)), `a/static-d1` **5 seeds**") == (
        "minihack-room-docsresultsmd-astatic-d1-5-seeds")
    assert pages.anchor("growlib — growing PPO") == "growlib--growing-ppo"
    (tmp_path / "a.md").write_text("# Top\n## Same\n```\n# not a heading\n```\n## Same ##\n<a id=\"here\"></a>\n"
                                   "[ok](#same-1) [bad](#not-a-heading) [ok](b.md#b) [bad](b.md#c) [ok](#here)\n"
                                   "[not md](t.csv#c) [gone](gone.md#x) [web](https://x.org/a.md#y)\n")
    (tmp_path / "b.md").write_text("### B\n")
    assert pages.anchors(tmp_path / "a.md") == {"top", "same", "same-1", "here"}
    assert pages.broken_anchors(tmp_path / "a.md") == ["#not-a-heading", "b.md#c"]
    assert pages.missing_links(tmp_path / "a.md") == ["t.csv", "gone.md"]


def test_a_notebook_page_is_the_same_whatever_cell_ids_the_conversion_drew(tmp_path):
    pages_ = []
    for k, ids in enumerate((("3f2a9c1e", "b07d44aa"), ("c0ffee00", "d15ea5e5"))):
        nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_markdown_cell("# a title"),
                                             nbformat.v4.new_code_cell("x = 1")])
        for cell, cell_id in zip(nb.cells, ids, strict=True):
            cell["id"] = cell_id
        path = tmp_path / f"nb{k}.ipynb"
        nbformat.write(nb, path)
        pages_.append(pages.notebook_html(path, "../index.html").replace(f"nb{k}", "nb"))
    assert pages_[0] == pages_[1]
    assert "cell-id=cell-0" in pages_[0] and "cell-id=cell-1" in pages_[0] and "3f2a9c1e" not in pages_[0]
