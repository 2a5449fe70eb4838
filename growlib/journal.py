"""The journal of an HPO's finished trials: JSON lines beside SMAC's files, fsynced, replayed on a rerun.

A rerun of the same HPO replays the journal into a fresh, identically seeded SMAC (:func:`growlib.hpo.run_hpo`),
so nothing is lost and nothing runs twice; a journal written with other settings is refused, naming them.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict
from pathlib import Path
from typing import Any

from growlib.tuning import TrialResult

JOURNAL_NAME = "growlib_journal.jsonl"
"""File name of the journal of finished trials, inside SMAC's run folder ``<out>/<approach>/<seed>/``."""


class Journal:
    """JSON lines: a header (the settings' fingerprint), then one line per finished trial, fsynced."""

    def __init__(self, path: Path, fingerprint: dict[str, Any]) -> None:
        self.path = path
        self.entries: dict[int, dict[str, Any]] = {}
        if path.exists():
            self._load(fingerprint)
        else:
            path.parent.mkdir(parents=True, exist_ok=True)
            self._append({"header": fingerprint})

    def _load(self, fingerprint: dict[str, Any]) -> None:
        raw = self.path.read_bytes()
        good = raw.rfind(b"\n") + 1  # a SIGKILL can leave a partial last line: drop it
        if good < len(raw):
            with open(self.path, "r+b") as f:
                f.truncate(good)
        lines = [json.loads(line) for line in raw[:good].decode().splitlines() if line.strip()]
        if not lines or "header" not in lines[0]:
            raise ValueError(f"{self.path} is not a growlib.hpo journal (no header line); move it away")
        old = lines[0]["header"]
        if old != json.loads(json.dumps(fingerprint)):
            diff = sorted(k for k in set(old) | set(fingerprint) if old.get(k) != fingerprint.get(k))
            where = self.path.parent
            raise ValueError(f"{where} holds an HPO run with other settings ({', '.join(diff)}); use another folder")
        for entry in lines[1:]:
            self.entries[int(entry["index"])] = entry

    def _append(self, obj: dict[str, Any]) -> None:
        with open(self.path, "a") as f:
            f.write(json.dumps(obj) + "\n")
            f.flush()
            os.fsync(f.fileno())

    def add(self, entry: dict[str, Any]) -> None:
        """Persist one finished trial (before anything else learns of it)."""
        self._append(entry)
        self.entries[int(entry["index"])] = entry


def journal_entry(index: int, config_id: str, config: dict[str, Any], budget: int, seed: int, origin: str,
                  result: TrialResult, start: float, end: float) -> dict[str, Any]:
    """The journal line of finished trial `index`: what SMAC asked (configuration, budget, seed, origin), what it
    returned and when it ran."""
    return {
        "index": index,
        "config_id": config_id,
        "config": config,
        "budget": budget,
        "seed": seed,
        "origin": origin,
        "result": asdict(result),
        "start_time": start,
        "end_time": end,
    }


def check_replay(entry: dict[str, Any], index: int, config_id: str, budget: int, seed: int) -> None:
    """A resumed SMAC must ask what the journal says it asked (its new configurations are the journal's, see
    :class:`growlib.smac_ext._JournalReplay`; promotions follow from the recorded costs); anything else is a changed
    setup."""
    if (entry["config_id"], int(entry["budget"]), int(entry["seed"])) != (config_id, budget, seed):
        raise RuntimeError(
            f"journal trial {index} was config {entry['config_id']} budget {entry['budget']} seed {entry['seed']}, "
            f"but SMAC now asks {config_id} budget {budget} seed {seed}: the schedule or SMAC changed since "
            "the journal was written; use another folder"
        )
