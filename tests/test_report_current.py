"""The committed report/ is current: built from the shipped results as they are now (report/SOURCES.json holds the
sha256 of every results/**/MANIFEST.json it was built from), every link and image of its entry pages exists, and it
shows every figure and table of the thesis inventory. Fails after a shipped result changed until `make report` is
rerun and report/ committed. No pixel is compared."""

from __future__ import annotations

import json
import shutil

import pandas as pd
import pytest

from growlib import comparison, pages, report, site
from growlib.paths import report_dir

REPORT = report_dir()
PAGES = ("index.html", "README.md")


def test_report_was_built_from_the_shipped_results_as_they_are():
    stale = site.stale_sources(site.read_sources(), site.manifest_hashes())
    assert not stale, "report/ is stale: run `make report` and commit report/\n" + "\n".join(stale)


def test_a_changed_or_new_result_makes_the_report_stale(tmp_path):
    """The check above can fail: a temporary copy of SOURCES.json with one hash changed and one MANIFEST dropped."""
    recorded = site.read_sources()
    changed, dropped, *_ = sorted(recorded)
    copy = {**recorded, changed: "0" * 64}
    del copy[dropped]
    path = tmp_path / site.SOURCES
    path.write_text(json.dumps({"manifests": copy}))
    assert site.stale_sources(site.read_sources(path), site.manifest_hashes()) == [
        f"{changed}: changed since the report was built", f"{dropped}: shipped after the report was built"]


@pytest.mark.parametrize("page", PAGES)
def test_every_link_and_image_of_the_entry_pages_exists(page):
    assert pages.links(REPORT / page), f"{page} links nothing"
    assert pages.missing_links(REPORT / page) == []


def test_a_broken_link_is_caught(tmp_path):
    """The check above can fail: the pages copied without the files they link."""
    for page in PAGES:
        shutil.copy(REPORT / page, tmp_path / page)
        assert f"figures/{report.ARTIFACTS[0].stem}.png" in pages.missing_links(tmp_path / page)


@pytest.mark.parametrize("page", PAGES)
def test_every_figure_table_and_notebook_of_the_report_is_on_the_entry_pages(page):
    shown = set(pages.links(REPORT / page))
    files = [p.relative_to(REPORT).as_posix() for folder in ("figures", "tables", "notebooks")
             for p in (REPORT / folder).rglob("*") if p.is_file()]
    assert files and set(files) <= shown, sorted(set(files) - shown)


def test_the_report_holds_every_figure_and_table_of_the_thesis_inventory():
    """Each artifact of the inventory (all 49 thesis ids) as a PNG or a CSV (the heatmap of a correlation table too),
    captioned with its thesis id on both pages."""
    texts = {p: (REPORT / p).read_text() for p in PAGES}
    for a in report.ARTIFACTS:
        suffixes = report.SUFFIXES[a.kind]
        wanted = ([f"figures/{a.stem}.png"] if ".png" in suffixes else []) + \
            ([f"tables/{a.stem}.csv"] if ".csv" in suffixes else [])
        for path in wanted:
            assert (REPORT / path).is_file(), path
        for text in texts.values():
            assert a.ids[0] in text


def test_the_comparison_has_thesis_ids_units_and_a_three_valued_agrees():
    table = pd.read_csv(REPORT / "comparison.csv", keep_default_na=False)
    assert len(table) > 0
    assert set(table["agrees"]) <= set(comparison.AGREEMENT)
    assert (table["agrees"] == table["agrees_detail"].map(comparison.agreement)).all()
    assert (table["thesis_ids"] != "").all() and set(table["unit"]) <= set(comparison.UNITS.values())
    inventory = set(report.inventory())
    for ids in table["thesis_ids"]:
        assert {i.rstrip("ab") for i in ids.split("; ")} <= inventory, ids


def test_the_pages_run_no_script_and_load_nothing_from_outside():
    html_pages = [REPORT / "index.html", *sorted((REPORT / "notebooks").rglob("*.html"))]
    assert len(html_pages) > 1
    for page in html_pages:
        text = page.read_text()
        assert "<script" not in text, page
        assert not [u for u in pages.links(page) if u.startswith(("http:", "https:", "//")) and f'src="{u}"' in text]
