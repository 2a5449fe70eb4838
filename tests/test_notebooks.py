"""Notebook smoke tests: each notebook runs end to end at scale=ci (jupytext -> ipynb -> papermill).

Outputs go to a temporary GROWLIB_ROOT, so the tests never touch data/ or figures/.
"""

from __future__ import annotations

from pathlib import Path

import jupytext
import nbformat
import papermill
import pytest

from growlib.paths import ROOT

NOTEBOOKS = sorted((ROOT / "notebooks").glob("[0-9][0-9]_*.py"))
SMOKE_NOTEBOOKS: tuple[str, ...] = ("00", "01")
"""Notebook numbers smoke-tested here. Notebooks 02 and later read the HPO results of earlier ones
(or run the HPO): add their numbers once their ci profile runs in seconds to a minute."""


@pytest.mark.notebook
@pytest.mark.parametrize("notebook", [nb for nb in NOTEBOOKS if nb.name[:2] in SMOKE_NOTEBOOKS], ids=lambda p: p.stem)
def test_notebook_runs_at_ci_scale(notebook: Path, tmp_path, monkeypatch):
    monkeypatch.setenv("GROWLIB_ROOT", str(tmp_path))  # the kernel inherits the environment
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    source = tmp_path / f"{notebook.stem}.src.ipynb"
    nbformat.write(jupytext.read(notebook), source)
    executed = tmp_path / f"{notebook.stem}.ipynb"
    papermill.execute_notebook(
        str(source), str(executed), parameters={"scale": "ci"}, kernel_name="python3", cwd=str(ROOT), progress_bar=False
    )
    outputs = list((tmp_path / "data" / "ci" / "figures").iterdir())
    assert outputs, "the notebook wrote no figure or table"


def test_smoke_notebooks_exist():
    """Every notebook number listed for smoke tests has a notebook (a renamed one is not skipped silently)."""
    numbers = {nb.name[:2] for nb in NOTEBOOKS}
    assert set(SMOKE_NOTEBOOKS) <= numbers
