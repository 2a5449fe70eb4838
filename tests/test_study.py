"""The study handle (growlib.study): frozen, a scale's name resolved once, its store opened at most once; and, read
from the sources (nothing imported), no module below the entry points turns a scale's name into a profile or
opens a store."""

from __future__ import annotations

import ast
import dataclasses
import threading
from pathlib import Path

import pytest

import growlib
from growlib import experiments, paths, study
from growlib.store import Store
from growlib.study import Study

PACKAGE = Path(growlib.__file__).parent

RESOLVERS = ("get_profile", "open_store")
"""The calls that turn a scale's name into its profile or its store."""

ALLOWED: dict[tuple[str, str], str] = {
    ("experiments", "get_profile"): "defines it: the profiles are the experiment matrix's data",
    ("store", "open_store"): "defines it: the store's file at a scale",
    ("study", "get_profile"): "Study.of, the one place a scale's name becomes a profile",
    ("study", "open_store"): "Study.of, the one place a scale's store is opened (on first use)",
}
"""Every module that names a resolver, and why."""


def test_a_study_is_frozen_and_resolves_its_profile_once():
    s = Study.of("ci")
    assert (s.scale, s.profile) == ("ci", experiments.PROFILES["ci"])
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.scale = "full"  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.profile = experiments.PROFILES["full"]  # type: ignore[misc]
    assert s.data_dir == paths.data_dir("ci") and s.runs_dir == paths.runs_dir("ci")
    assert s.smac_dir == paths.smac_dir("ci") and s.db_path == paths.db_path("ci")


def test_the_profile_is_looked_up_once_per_study(monkeypatch):
    calls = []

    def counting(scale: str) -> experiments.ScaleProfile:
        calls.append(scale)
        return experiments.PROFILES[scale]

    monkeypatch.setattr(study, "get_profile", counting)
    s = Study.of("small")
    for _ in range(3):
        assert s.profile.seeds == experiments.PROFILES["small"].seeds
    assert calls == ["small"]


def test_a_bad_scale_is_refused_in_one_line():
    with pytest.raises(ValueError, match=r"^unknown scale 'medium'; valid scales: ci, small, full$"):
        Study.of("medium")
    with pytest.raises(ValueError, match="use Study.of"):
        Study("ci", experiments.PROFILES["full"], Study.of("full")._store)


def test_the_store_is_opened_on_first_use_and_at_most_once(tmp_path, monkeypatch):
    monkeypatch.setattr(paths, "ROOT", tmp_path)
    opened = []

    def counting(scale: str) -> Store:
        opened.append(scale)
        return Store(paths.db_path(scale))

    monkeypatch.setattr(study, "open_store", counting)
    s = Study.of("ci")
    assert opened == [] and not s.db_path.exists()  # a study whose store is never read creates no file
    threads = [threading.Thread(target=lambda: s.store) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert s.store is s.store and s.store.path == tmp_path / "data" / "ci" / "results.sqlite"
    assert opened == ["ci"]
    given = Store(tmp_path / "other.sqlite")
    assert Study.of("ci", given).store is given and opened == ["ci"]  # a given store is never opened again


def _called(source: str) -> set[str]:
    """The names of :data:`RESOLVERS` that `source` calls or imports."""
    out = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Call):
            f = node.func
            name = f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else None
            if name in RESOLVERS:
                out.add(name)
        elif isinstance(node, ast.FunctionDef) and node.name in RESOLVERS:
            out.add(node.name)
        elif isinstance(node, ast.ImportFrom):
            out |= {a.name for a in node.names if a.name in RESOLVERS}
    return out


def test_the_finder_sees_calls_imports_and_definitions():
    assert _called("from growlib.experiments import get_profile\n") == {"get_profile"}
    assert _called("def f(s):\n    return store.open_store(s)\n") == {"open_store"}
    assert _called("def open_store(scale):\n    pass\n") == {"open_store"}
    assert _called("def f(study):\n    return study.profile, study.store\n") == set()


def test_no_module_below_the_entry_points_resolves_a_scale_name():
    """Only the modules of :data:`ALLOWED` name ``get_profile`` or ``open_store``: every other takes a Study."""
    found = {(p.stem, name) for p in sorted(PACKAGE.glob("*.py")) for name in _called(p.read_text())}
    assert found == set(ALLOWED), f"unexpected: {sorted(found - set(ALLOWED))}, gone: {sorted(set(ALLOWED) - found)}"
