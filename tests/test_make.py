"""The Makefile's dependency rule: a notebook reruns when its own source or a growlib module it imports
(transitively) changes, never for a module it does not import; the HPO never reruns for a plotting change.

Fast, trains nothing: ``make -n -W FILE`` (what if FILE were just modified: nothing is touched, nothing runs)
against a temporary DATA folder of fresh fake executed notebooks and result files, with a fresh temporary
STAMP (so an out-of-date .venv never makes every notebook look stale). The notebook-dependency fragment is
generated into that folder too. Plus unit tests of tools/notebook_deps.py on a tiny fake package.
"""

from __future__ import annotations

import importlib.util
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
NOTEBOOKS = sorted(p.stem for p in (ROOT / "notebooks").glob("[0-9][0-9]_*.py"))
HPO = "02_run_hpo"
INDEX_NB = "08_compare_thesis"
RESULT_FILES = ("index.csv", "INDEX.md", "comparison.csv")

_spec = importlib.util.spec_from_file_location("notebook_deps", ROOT / "tools" / "notebook_deps.py")
notebook_deps = importlib.util.module_from_spec(_spec)
sys.modules["notebook_deps"] = notebook_deps
_spec.loader.exec_module(notebook_deps)

pytestmark = pytest.mark.skipif(shutil.which("make") is None, reason="needs GNU make")


def _grouped_targets() -> bool:
    """GNU make >= 4.3: the result files are targets (older makes stop at the executed notebooks)."""
    version = subprocess.run(["make", "--version"], capture_output=True, text=True).stdout
    m = re.search(r"GNU Make (\d+)\.(\d+)", version)
    return m is not None and (int(m.group(1)), int(m.group(2))) >= (4, 3)


# --- make -n -W against fake outputs --------------------------------------------------------------------------

def _inputs() -> list[Path]:
    return [*(ROOT / "notebooks").glob("*.py"), *(ROOT / "growlib").rglob("*.py"), ROOT / "tools" / "notebook_deps.py",
            ROOT / "requirements.lock", ROOT / "pyproject.toml"]


@pytest.fixture
def outputs(tmp_path) -> Path:
    """DATA with an executed copy of every notebook and the result files, all newer than every input."""
    data = tmp_path / "data"
    stamp = tmp_path / "installed"
    files = [stamp, *(data / "executed" / f"{nb}.ipynb" for nb in NOTEBOOKS),
             data / "executed" / f"{HPO}-deeper-room.ipynb", *(data / "figures" / f for f in RESULT_FILES)]
    for f in files:
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_text("{}\n")
    fresh = max([time.time(), *(p.stat().st_mtime for p in _inputs() if p.exists())])
    for f in files:
        os.utime(f, (fresh, fresh))
    return data


def _make(data: Path, *args: str, goal: str = "reproduce") -> str:
    env = {k: v for k, v in os.environ.items() if k not in ("MAKEFLAGS", "MFLAGS", "MAKELEVEL", "MAKEOVERRIDES")}
    proc = subprocess.run(["make", "--no-print-directory", "-C", str(ROOT), "-n", "SCALE=ci", f"DATA={data}",
                           f"STAMP={data.parent / 'installed'}", *args, goal],
                          capture_output=True, text=True, env=env, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "pip install" not in proc.stdout, "make would rebuild .venv"
    return proc.stdout


def _scheduled(out: str, data: Path) -> list[str]:
    """The notebooks `make -n` would run, in order (each starts with jupytext writing its .src.ipynb)."""
    pattern = re.compile(rf"jupytext .*--output {re.escape(str(data / 'executed'))}/(\S+)\.src\.ipynb")
    return [m.group(1) for m in map(pattern.search, out.splitlines()) if m]


def _deps() -> dict[str, set[str]]:
    """What the Makefile uses: each notebook's transitive growlib imports."""
    deps = notebook_deps.dependencies(sorted((ROOT / "notebooks").glob("[0-9][0-9]_*.py")),
                                      sorted((ROOT / "growlib").rglob("*.py")), ROOT / "growlib")
    return {nb: {p.relative_to(ROOT).as_posix() for p in files} for nb, files in deps.items()}


def test_fresh_outputs_schedule_nothing(outputs):
    assert _scheduled(_make(outputs), outputs) == []
    assert (outputs / ".notebook-deps.mk").exists(), "the fragment goes under DATA"


def test_plotting_change_reruns_its_importers_not_the_hpo(outputs):
    scheduled = _scheduled(_make(outputs, "-W", "growlib/plots.py"), outputs)
    assert HPO not in scheduled
    assert {"03_plot_optimization", "04_plot_training"} <= set(scheduled)
    assert set(scheduled) == {nb for nb, mods in _deps().items() if "growlib/plots.py" in mods}
    assert "growlib/plots.py" not in _deps()[HPO]  # the HPO notebook imports no plotting module
    assert _scheduled(_make(outputs, "-W", "growlib/plots.py", "FAMILY=deeper-room", goal="hpo"), outputs) == []


def test_training_change_reruns_the_hpo_then_the_analysis(outputs):
    scheduled = _scheduled(_make(outputs, "-W", "growlib/train.py"), outputs)
    assert HPO in scheduled
    analysis = [nb for nb in NOTEBOOKS if nb > HPO]
    assert set(analysis) <= set(scheduled), "the analysis notebooks read the HPO's results"
    assert all(scheduled.index(HPO) < scheduled.index(nb) for nb in analysis)
    assert scheduled.index(INDEX_NB) == len(scheduled) - 1, "the index notebook runs last"
    untouched = {nb for nb, mods in _deps().items() if nb < HPO and "growlib/train.py" not in mods}
    assert untouched and not untouched & set(scheduled), "00 does not import train"
    family = _make(outputs, "-W", "growlib/train.py", "FAMILY=deeper-room", goal="hpo")
    assert _scheduled(family, outputs) == [f"{HPO}-deeper-room"]


def test_notebook_change_reruns_that_notebook_only(outputs):
    assert _scheduled(_make(outputs, "-W", "notebooks/05_tabulate_correlations.py"), outputs) == [
        "05_tabulate_correlations"]


@pytest.mark.skipif(shutil.which("make") is None or not _grouped_targets(), reason="needs GNU make >= 4.3")
def test_result_files_are_targets(outputs):
    index = outputs / "figures" / "index.csv"
    assert _scheduled(_make(outputs, goal=str(index)), outputs) == []
    assert _scheduled(_make(outputs, "-W", f"notebooks/{INDEX_NB}.py", goal=str(index)), outputs) == [INDEX_NB]
    index.unlink()
    assert _scheduled(_make(outputs), outputs) == [INDEX_NB], "a missing result file reruns its notebook"


def test_fragment_naming_a_removed_module_is_regenerated(outputs):
    """A module renamed away (its mtime unchanged, the fragment newer than everything) must not break make."""
    fragment = outputs / ".notebook-deps.mk"
    fragment.write_text("NB_DEPS_INPUTS := growlib/gone.py\nNB_DEPS_SKIP :=\n"
                        + "".join(f"NB_DEPS_{nb} := growlib/gone.py\n" for nb in NOTEBOOKS))
    assert _scheduled(_make(outputs), outputs) == []
    assert "gone.py" not in fragment.read_text()
    assert "NB_DEPS_03_plot_optimization :=" in fragment.read_text()


def test_help_writes_no_fragment(tmp_path):
    proc = subprocess.run(["make", "--no-print-directory", "-C", str(ROOT), f"DATA={tmp_path / 'data'}", "help"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and "reproduce" in proc.stdout
    assert not (tmp_path / "data").exists()


# --- tools/notebook_deps.py on a fake package ---------------------------------------------------------------

FAKE = {
    "pkg/__init__.py": "from pkg import h  # noqa\n",
    "pkg/a.py": "from typing import TYPE_CHECKING\nfrom pkg import b\nif TYPE_CHECKING:\n    from pkg import f\n",
    "pkg/b.py": "from pkg.c import thing\n\ndef later():\n    import pkg.g\n",
    "pkg/c.py": "from . import e\nthing = 1\n",
    "pkg/d.py": "",
    "pkg/e.py": "",
    "pkg/f.py": "",
    "pkg/g.py": "",
    "pkg/h.py": "",
    "pkg/sub/__init__.py": "",
    "pkg/sub/s.py": "from ..d import x\n",
    "nb1.py": "# %%\nimport numpy\nfrom pkg import a\n",
    "nb2.py": "import pkg.d as d\n",
    "nb3.py": "import importlib\nimportlib.import_module('pkg.sub.s')\n",
    "nb4.py": "from pkg import (\n",
}


@pytest.fixture
def fake(tmp_path, monkeypatch) -> Path:
    for name, text in FAKE.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    monkeypatch.chdir(tmp_path)
    return tmp_path


def _names(files) -> set[str]:
    return {Path(f).as_posix() for f in files}


def test_closure_is_transitive(fake):
    deps = notebook_deps.dependencies([Path("nb1.py"), Path("nb2.py"), Path("nb3.py")],
                                      sorted(Path("pkg").rglob("*.py")), Path("pkg"))
    # nb1 -> a -> b -> c -> e (relative), b -> g (inside a function); a's TYPE_CHECKING import f never runs;
    # every import of pkg.x runs pkg/__init__.py, which imports h
    assert _names(deps["nb1"]) == {"pkg/__init__.py", "pkg/h.py", "pkg/a.py", "pkg/b.py", "pkg/c.py", "pkg/e.py",
                                   "pkg/g.py"}
    assert _names(deps["nb2"]) == {"pkg/__init__.py", "pkg/h.py", "pkg/d.py"}
    # import_module("pkg.sub.s") runs pkg/__init__, pkg/sub/__init__, s; s imports ..d
    assert _names(deps["nb3"]) == {"pkg/__init__.py", "pkg/h.py", "pkg/sub/__init__.py", "pkg/sub/s.py",
                                   "pkg/d.py"}


def test_skip_drops_what_only_the_skipped_module_imports(fake):
    deps = notebook_deps.dependencies([Path("nb1.py")], sorted(Path("pkg").rglob("*.py")), Path("pkg"),
                                      {"nb1": [Path("pkg/b.py")]})
    assert _names(deps["nb1"]) == {"pkg/__init__.py", "pkg/h.py", "pkg/a.py"}


def test_fragment_from_the_command_line(fake, capsys):
    files = ["nb1.py", "nb2.py", "nb4.py", *sorted(p.as_posix() for p in Path("pkg").rglob("*.py"))]
    assert notebook_deps.main(["--package", "pkg", "--output", "out/deps.mk", "--skip", "nb2=pkg/d.py", *files]) == 0
    lines = dict(line.split(" := ", 1) for line in Path("out/deps.mk").read_text().splitlines()
                 if " := " in line)
    assert lines["NB_DEPS_INPUTS"] == " ".join(files)
    assert lines["NB_DEPS_SKIP"] == "nb2=pkg/d.py"
    assert set(lines["NB_DEPS_nb1"].split()) == {"pkg/__init__.py", "pkg/h.py", "pkg/a.py", "pkg/b.py", "pkg/c.py",
                                                 "pkg/e.py", "pkg/g.py"}
    assert set(lines["NB_DEPS_nb2"].split()) == {"pkg/__init__.py", "pkg/h.py"}
    # a notebook that does not parse (mid-edit) depends on every module
    assert set(lines["NB_DEPS_nb4"].split()) == {p for p in files if p.startswith("pkg/")}
    assert "cannot parse" in capsys.readouterr().err
