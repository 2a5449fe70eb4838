"""The project's own pages, as a reader follows them: in README.md, docs/*.md and the report's README every local
link names a file that exists, and every ``#anchor`` into a Markdown page names one of its headings (GitHub's
anchors: :func:`growlib.pages.anchor`; tests/test_report_site.py feeds the checks broken links); and what the pages
say of the replication is what the shipped runs and the committed report's tables say: the generated blocks
(:mod:`growlib.page_blocks`: the README's table of Room runs, the Room contrasts on both pages, docs/results.md's
probe table, the probes' summary on both) are current and are what the commands print, the count of shipped Room
runs, the numeric cells of docs/results.md's own table of runs, and the README's Ant verdicts' numbers (fails when
a run is shipped and a page not updated: ``python -m growlib.page_blocks write`` rewrites the blocks)."""

from __future__ import annotations

import re

import pytest

from growlib import archive, page_blocks, pages, probes, replicate_analysis, verdicts
from growlib.paths import ROOT, report_dir
from growlib.study import Study

PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), report_dir() / "README.md"]


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_link_of_the_page_names_a_file_and_a_heading_that_exist(page):
    assert pages.missing_links(page) == []
    assert pages.broken_anchors(page) == []


def test_the_pages_link_into_each_other_by_anchor():
    """The anchor check above is not vacuous: the pages hold links to headings, local and across pages."""
    linked = [u for p in PAGES for u in pages.links(p) if "#" in u and not u.startswith(("http:", "https:"))]
    assert any(u.startswith("#") for u in linked) and any(".md#" in u for u in linked)


RESULTS_RUN_HEADER = ("| run | commit; wall time recorded | final held-out return, levels solved "
                      "| periodic return: step 0, best (first step), last | periodic episodes reaching the goal "
                      "| what it did |")
"""The head of docs/results.md's table of the Room runs."""


@pytest.fixture(scope="module")
def shipped_room_runs():
    full = Study.of("full")
    table = replicate_analysis.run_table(archive.shipped_evaluations(full, "room"),
                                         archive.run_manifests(full, exp="room"), "room")
    assert not table.empty
    return table


def test_the_pages_generated_blocks_are_current():
    """Every block of `growlib.page_blocks.PAGES` holds what its command prints now (`python -m growlib.page_blocks
    write` rewrites them)."""
    assert page_blocks.stale() == []


def test_a_stale_or_missing_block_is_named_and_a_page_without_one_is_not_written(tmp_path):
    """The check above can fail: a changed digit in a block and a block whose markers are gone are named; `write`
    refuses a page that lacks a block and writes nothing, and with the markers back it makes every block current."""
    for page in page_blocks.PAGES:
        (tmp_path / page).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / page).write_text((ROOT / page).read_text())
    readme, results = tmp_path / "README.md", tmp_path / "docs" / "results.md"
    text = readme.read_text()
    runs = page_blocks.block(text, "room-runs")
    assert runs and runs[2].count("|") == 8
    readme.write_text(text.replace(runs[2], runs[2].replace("%", "1%", 1)))
    results.write_text(results.read_text().replace("<!-- end: room-probes -->", ""))
    assert page_blocks.stale(tmp_path) == ["README.md: room-runs (stale)", "docs/results.md: room-probes (no block: "
                                           "add lines <!-- generated: room-probes --> and <!-- end: room-probes -->)"]
    before = {p: (tmp_path / p).read_text() for p in page_blocks.PAGES}
    with pytest.raises(ValueError, match="docs/results.md: no block room-probes"):
        page_blocks.write(tmp_path)
    assert {p: (tmp_path / p).read_text() for p in page_blocks.PAGES} == before
    results.write_text((ROOT / "docs" / "results.md").read_text())
    assert page_blocks.write(tmp_path) == ["README.md"] and page_blocks.stale(tmp_path) == []
    assert readme.read_text() == (ROOT / "README.md").read_text()


def test_the_blocks_are_what_the_commands_print(capsys):
    """The README's table of runs is `replicate runs --exp room --settings a`'s output, the contrasts `replicate
    contrasts`'s, the probe table and summary `probes table --markdown`'s."""
    from growlib import replicate
    readme, results = (ROOT / "README.md").read_text(), (ROOT / "docs" / "results.md").read_text()
    assert replicate.main(["runs", "--exp", "room", "--settings", "a"]) == 0
    assert capsys.readouterr().out.splitlines() == page_blocks.block(readme, "room-runs")
    assert replicate.main(["contrasts", "--exp", "room", "--settings", "a"]) == 0
    assert capsys.readouterr().out.splitlines() == page_blocks.block(readme, "room-contrasts")
    assert probes.main(["table", "--markdown"]) == 0
    printed = capsys.readouterr().out.splitlines()
    assert printed[-1:] == page_blocks.block(results, "room-probe-summary")
    assert sorted(printed[:-2]) == sorted(page_blocks.block(results, "room-probes"))  # the page: campaign order


def test_the_readme_counts_the_shipped_room_runs(shipped_room_runs):
    counts = re.findall(r"(\d+) of its 30 setting-`a` runs are shipped", flat((ROOT / "README.md").read_text()))
    assert len(counts) >= 3 and set(counts) == {str(len(shipped_room_runs))}, counts  # intro, Room section, gaps


def test_the_results_page_s_room_runs_are_what_the_shipped_runs_did(shipped_room_runs):
    """docs/results.md's row of each shipped Room run states its numbers as `replicate_analysis.run_cells` writes
    them, begins its "commit; wall time" cell with the commit the run was begun at and states its core-hours; its
    count of shipped runs is the shipped runs'. The rest of the row (the sessions, what the run did) is prose."""
    text = (ROOT / "docs" / "results.md").read_text()
    _, found, rest = text.partition(RESULTS_RUN_HEADER + "\n")
    assert found, "docs/results.md has no table of the Room runs"
    rows = {}
    for line in rest.splitlines()[1:]:  # below the |---| line
        if not line.startswith("| `"):
            break
        cells = [c.strip() for c in line.strip("|").split(" | ")]
        rows[cells[0].split("`")[1]] = cells
    assert set(rows) == set(shipped_room_runs["label"])
    for row in shipped_room_runs.itertuples():
        c, cells = replicate_analysis.run_cells(row), rows[row.label]
        assert cells[2].startswith(f"{c['final']}, {c['solved']}"), (row.label, cells[2])
        assert (cells[3], cells[4]) == (f"{c['first']}, {c['best']}, {c['last']}", c["share"]), row.label
        assert cells[1].startswith(row.commit) and f"{c['hours']} core-hours" in cells[1], (row.label, cells[1])
    assert f"**Shipped: {len(rows)} of 30**" in text


def flat(text: str) -> str:
    """A page's text with every run of white space one space (a sentence may break anywhere)."""
    return re.sub(r"\s+", " ", text)


def judged(rows, metric: str):
    """The contrast rows of `metric` the pages state with intervals: runs on both sides, more than one seed each."""
    rows = replicate_analysis.stated(rows)
    return rows[~rows["verdict"].str.endswith(verdicts.ONE_SEED) & (rows["metric"] == metric)]


def misstated_contrasts(text: str, rows, exp: str) -> list[str]:
    """The judged contrasts whose difference of the means, Hodges-Lehmann shift or, within the 400 characters after
    them, rank test p the page does not state as :func:`replicate_analysis.contrast_parts` writes them."""
    text, out = flat(text), []
    for row in rows.itertuples():
        c = replicate_analysis.contrast_parts(row, exp)
        at = text.find(c["diff"])
        if at < 0 or c["hl"] not in text[at:at + 400] or c["p"] not in text[at:at + 400]:
            out.append(f"{row.name} ({row.setting}, {row.metric})")
    return out


@pytest.fixture(scope="module")
def ant_contrasts():
    return replicate_analysis.contrast_rows("ant", report_dir() / "tables")


def test_the_readme_s_ant_verdicts_are_notebook_10s(ant_contrasts):
    rows = judged(ant_contrasts, "return")
    assert len(rows) >= 7  # the three pairs and the four 2 x 2 contrasts
    assert misstated_contrasts((ROOT / "README.md").read_text(), rows, "ant") == []


def test_the_readme_s_ant_growth_rows_are_notebook_10s():
    text = flat((ROOT / "README.md").read_text())
    growth = replicate_analysis.growth_rows("ant", report_dir() / "tables")
    assert len(growth) == 3
    for row in growth.itertuples():  # "change +36.7 [t 95%: ...] (...)" as the table's cell "+36.7 [t 95%: ...]"
        change = replicate_analysis.growth_text(row, "ant").split(": change ", 1)[1].split(" (first")[0]
        at = text.find(f"`{row.setting}/{row.approach}` | ")
        assert at >= 0 and f"| {change} " in text[at:at + 120], row.approach


def test_a_misstated_ant_verdict_is_caught(ant_contrasts):
    rows = judged(ant_contrasts, "return").head(1)
    text = (ROOT / "README.md").read_text()
    assert misstated_contrasts(text, rows.assign(mean_diff=rows["mean_diff"] + 0.1), "ant") != []
    assert misstated_contrasts(text, rows.assign(rank_test_p_exact=0.5), "ant") != []


ROOM_CONTRAST = re.compile(r"^- (\S+ vs \S+ \([ab], (return|success), \d+ vs \d+\)"
                           r"|across growth, \S+ \([ab], \d+ seeds?\)): ")
"""A line of the pages' list of Room contrasts and of the return across growth (``python -m growlib.replicate
contrasts --exp room``)."""


def test_replicate_contrasts_prints_the_pages_lines(capsys, tmp_path, monkeypatch):
    from growlib import replicate
    assert replicate.main(["contrasts", "--exp", "room", "--settings", "a"]) == 0
    printed = capsys.readouterr().out.splitlines()
    assert printed and all(ROOM_CONTRAST.match(line) for line in printed)
    assert printed == [line for line in (ROOT / "README.md").read_text().splitlines() if ROOM_CONTRAST.match(line)]
    monkeypatch.setattr(replicate, "report_dir", lambda: tmp_path)  # a report without notebook 10's tables
    assert replicate.main(["contrasts", "--exp", "room"]) == 2
    assert "tab_replicate_room.csv is missing" in capsys.readouterr().err
