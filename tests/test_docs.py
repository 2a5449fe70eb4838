"""The project's own pages, as a reader follows them: in README.md, docs/*.md and the report's README every local
link names a file that exists, and every ``#anchor`` into a Markdown page names one of its headings (GitHub's
anchors: :func:`growlib.pages.anchor`). The checks can fail: tests/test_report_site.py feeds them broken links."""

from __future__ import annotations

import pytest

from growlib import pages
from growlib.paths import ROOT, report_dir

PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), report_dir() / "README.md"]


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_link_of_the_page_names_a_file_and_a_heading_that_exist(page):
    assert pages.missing_links(page) == []
    assert pages.broken_anchors(page) == []


def test_the_pages_link_into_each_other_by_anchor():
    """The anchor check above is not vacuous: the pages hold links to headings, local and across pages."""
    linked = [u for p in PAGES for u in pages.links(p) if "#" in u and not u.startswith(("http:", "https:"))]
    assert any(u.startswith("#") for u in linked) and any(".md#" in u for u in linked)
