"""The study handle: a scale's name resolved once into its profile, its folders and its store.

An entry point (a command line's ``main``, a notebook's cell after its parameters) builds one with
:meth:`Study.of` and passes it down; the functions below take the handle, never a name they look up again (like
SMAC's ``Scenario``). The folder layout stays :mod:`growlib.paths`'s, the profiles :mod:`growlib.experiments`'s;
the store is opened on first use, at most once per handle (a handle of a scale whose store is never read creates
no file).
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from growlib import paths
from growlib.experiments import ScaleProfile, get_profile
from growlib.store import Store, open_store


class _Once:
    """A store made by `make` on first use, at most once even when threads ask together."""

    def __init__(self, make: Callable[[], Store]) -> None:
        self._make, self._value, self._lock = make, None, threading.Lock()

    def get(self) -> Store:
        with self._lock:
            if self._value is None:
                self._value = self._make()
            return self._value


@dataclass(frozen=True)
class Study:
    """One scale of the study, resolved: build it with :meth:`Study.of`."""

    scale: str
    """The scale's name (``ci`` | ``small`` | ``full``)."""
    profile: ScaleProfile
    """Its profile (:data:`growlib.experiments.PROFILES`): every axis the scale shrinks."""
    _store: _Once = field(repr=False, compare=False)
    """Its results store, opened on first use (:attr:`store`)."""

    def __post_init__(self) -> None:
        if self.profile.name != self.scale:
            raise ValueError(f"Study({self.scale!r}) given the profile of {self.profile.name!r}: use Study.of")

    @classmethod
    def of(cls, scale: str, store: Store | None = None) -> Study:
        """The study at the scale called `scale` (one clear error for an unknown one:
        :func:`growlib.paths.check_scale`), reading and writing `store` if given (tests pass a small synthetic one),
        else the scale's (``data/<scale>/results.sqlite``, opened on first use)."""
        profile = get_profile(paths.check_scale(scale))
        return cls(scale, profile, _Once((lambda: store) if store is not None else (lambda: open_store(scale))))

    @property
    def store(self) -> Store:
        """The results store, opened the first time it is asked for and kept."""
        return self._store.get()

    @property
    def data_dir(self) -> Path:
        """Run outputs: ``data/<scale>/`` (:func:`growlib.paths.data_dir`)."""
        return paths.data_dir(self.scale)

    @property
    def runs_dir(self) -> Path:
        """Per-run folders, named by run key (:func:`growlib.paths.runs_dir`)."""
        return paths.runs_dir(self.scale)

    @property
    def smac_dir(self) -> Path:
        """SMAC's output folders (:func:`growlib.paths.smac_dir`)."""
        return paths.smac_dir(self.scale)

    @property
    def figures_dir(self) -> Path:
        """Figures and tables, created if missing (:func:`growlib.paths.figures_dir`)."""
        return paths.figures_dir(self.scale)

    @property
    def db_path(self) -> Path:
        """The scale's SQLite store's path (:func:`growlib.paths.db_path`)."""
        return paths.db_path(self.scale)
