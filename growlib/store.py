"""The SQLite results store: runs, their stages and evaluation episodes (the HPO adds trials).

One database per scale (``data/<scale>/results.sqlite``, see :mod:`growlib.paths`). Every write
is one transaction, so a run killed mid-stage leaves no trace of that stage; readers see
complete stages only. WAL journaling lets notebooks read while a run writes.

The source of truth of a run is its own folder (checkpoints plus one JSON sidecar per finished
stage, see :mod:`growlib.train`); this database is the driver's index of them. Only one
process writes it (a single run, or the HPO driver): Dask workers return their results to the
driver instead of writing one SQLite file over a network filesystem.
"""

from __future__ import annotations

import json
import sqlite3
import time
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from growlib import paths
from growlib.schema import EPISODE_COMPONENTS, SCHEMA, add_missing_columns, check_schema


def read_only_uri(path: str | Path) -> str:
    """The SQLite URI that opens the database at `path` read-only and immutable: how every shipped store is read
    (a shipped file is checksummed; a reader must not leave ``-wal`` / ``-shm`` files beside it or change it)."""
    return f"{Path(path).resolve().as_uri()}?mode=ro&immutable=1"


def read_only_frame(path: str | Path, sql: str, params: Sequence[Any] = ()) -> pd.DataFrame:
    """The rows of `sql` over the database at `path`, opened by :func:`read_only_uri`."""
    con = sqlite3.connect(read_only_uri(path), uri=True)
    try:
        return pd.read_sql_query(sql, con, params=tuple(params))
    finally:
        con.close()


@dataclass(frozen=True)
class EpisodeRecord:
    """One evaluation episode."""

    kind: str
    """``periodic`` (evaluation stream, during training) or ``final`` (held-out levels)."""
    timestep: int
    """Agent's num_timesteps when evaluated."""
    episode: int
    """Episode index within the evaluation."""
    ret: float
    """Undiscounted return."""
    length: int
    """Steps."""
    status: str
    """How it ended (see :func:`growlib.envs.end_status`)."""
    action_size: float | None = None
    """Mean squared action norm per step, the quantity Ant's control cost penalises
    (continuous actions only)."""
    forward: float | None = None
    """Ant: the episode's forward reward, the sum of Ant-v5's ``reward_forward`` (None: MiniHack, or an episode
    recorded before the components were)."""
    healthy: float | None = None
    """Ant: the sum of ``reward_survive`` (1 per healthy step): what an Ant standing still earns."""
    ctrl: float | None = None
    """Ant: the sum of ``reward_ctrl`` (minus the control cost; return = forward + healthy + ctrl)."""
    x_distance: float | None = None
    """Ant: x position at the episode's end minus at its start (forward progress in metres)."""


@dataclass(frozen=True)
class DormantRecord:
    """The share of dormant units of one extractor layer at one evaluation."""

    timestep: int
    """Agent's num_timesteps."""
    layer: int
    """Extractor layer, 0-based."""
    tau: float
    """Dormancy threshold on the normalised mean activation."""
    fraction: float
    """Share of units with score <= tau."""


@dataclass(frozen=True)
class StageRecord:
    """One finished (or diverged) training stage of a run."""

    run_key: str
    """The run."""
    stage: int
    """0-based stage index."""
    env: str
    """Environment trained on."""
    grow: str | None
    """Growth op applied before the stage."""
    arch: tuple[int, ...]
    """Extractor widths during the stage."""
    n_params: int
    """Policy parameter count."""
    step_start: int
    """num_timesteps at the start."""
    step_end: int
    """num_timesteps at the end."""
    wall_s: float
    """Wall time of the stage."""
    steps_per_s: float
    """Env steps per second (training, evaluations included)."""
    status: str
    """``ok`` or ``diverged``."""
    final_return: float | None
    """Mean held-out return after the stage (None if diverged)."""
    checkpoint: str | None
    """SB3 zip, relative to the runs folder (``<run key>/stage_<k>.zip``)."""
    checkpoint_sha256: str | None
    """Checksum of the checkpoint, verified before reuse."""
    train_flops: float | None = None
    """Counted matmul FLOPs of the stage's rollouts and updates (evaluations excluded)."""


@dataclass(frozen=True)
class TrialRow:
    """One HPO trial: a configuration at one budget, all its PPO seeds (columns of ``trials``)."""

    experiment: str
    """Experiment name."""
    approach: str
    """Approach name."""
    trial: int
    """Position in the HPO's trial sequence."""
    config_id: str
    """Stable id of the configuration."""
    config: str
    """The configuration as JSON."""
    budget: int
    """Rung 1..m (single-fidelity: 1)."""
    bracket: int
    """Bracket number from 0."""
    smac_seed: int
    """SMAC's trial seed."""
    origin: str
    """How SMAC sampled the configuration."""
    surrogate_budget: int | None
    """Budget of SMAC's last surrogate fit when the configuration was sampled."""
    cost: float
    """Mean over seeds of -(mean final return)."""
    seed_costs: str
    """JSON list of per-seed costs."""
    env_steps: int
    """Env interactions of the trial, summed over seeds."""
    wall_s: float
    """Wall time of the trial."""
    status: str
    """ok | diverged | crashed."""
    run_keys: str
    """JSON list of the trial's runs."""


_EPISODE_COLUMNS = ("kind", "timestep", "episode", "return", "length", "status", "action_size",
                    *EPISODE_COMPONENTS)

_BUSY_TIMEOUT_S = 60.0
"""How long a connection waits for another's write lock."""


class Store:
    """Results of runs in one SQLite file (created with its schema on first use)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        check_schema(self.path, _BUSY_TIMEOUT_S)
        self._use_wal()
        with self._connect() as con:
            con.executescript(SCHEMA)
        with self.transaction() as con:  # check and add in one write: concurrent openers agree
            add_missing_columns(con)

    def _use_wal(self) -> None:
        """Put the file in WAL mode (persistent: once per file, not per connection).

        Switching needs an exclusive lock, and two connections that both read the file first get
        SQLITE_BUSY at once (SQLite's deadlock avoidance: the busy timeout does not apply), which
        happened when many threads opened a fresh store together; so the switch is retried.
        """
        deadline = time.monotonic() + _BUSY_TIMEOUT_S
        while True:
            con = sqlite3.connect(self.path, timeout=_BUSY_TIMEOUT_S, uri=True)  # uri: ATTACH takes read_only_uri
            try:
                if con.execute("PRAGMA journal_mode").fetchone()[0] == "wal":
                    return
                if con.execute("PRAGMA journal_mode=WAL").fetchone()[0] == "wal":
                    return
            except sqlite3.OperationalError as e:
                if "locked" not in str(e) or time.monotonic() > deadline:
                    raise
            finally:
                con.close()
            if time.monotonic() > deadline:
                raise sqlite3.OperationalError(f"could not put {self.path} in WAL mode within {_BUSY_TIMEOUT_S:.0f} s")
            time.sleep(0.01)

    @property
    def root(self) -> Path:
        """The folder of the database."""
        return self.path.parent

    @property
    def runs_root(self) -> Path:
        """The runs folder beside the database (checkpoint paths are relative to it)."""
        return self.root / "runs"

    @contextmanager
    def _connect(self) -> Iterator[sqlite3.Connection]:
        con = sqlite3.connect(self.path, timeout=_BUSY_TIMEOUT_S, uri=True)  # uri: ATTACH takes read_only_uri
        try:
            con.execute("PRAGMA foreign_keys=ON")
            yield con
            con.commit()
        except BaseException:
            con.rollback()
            raise
        finally:
            con.close()

    @contextmanager
    def attached(self, other: str | Path, read_only: bool = False) -> Iterator[sqlite3.Connection]:
        """One atomic write into this store that reads the store at `other`, attached as schema ``src``
        (SQLite attaches only outside a transaction: attach first, then begin); `read_only`: attached as
        :func:`read_only_uri` (a shipped store)."""
        with self._connect() as con:
            con.execute("ATTACH DATABASE ? AS src", (read_only_uri(other) if read_only else str(other),))
            con.execute("BEGIN IMMEDIATE")
            yield con

    @contextmanager
    def transaction(self) -> Iterator[sqlite3.Connection]:
        """One atomic write (used by other modules that add tables, e.g. the HPO's trials)."""
        with self._connect() as con:
            con.execute("BEGIN IMMEDIATE")
            yield con

    # --- runs -------------------------------------------------------------------------------
    def register_run(self, run_key: str, spec: dict[str, Any], seed: int, n_stages: int) -> None:
        """Record a run (no-op if it exists)."""
        with self.transaction() as con:
            con.execute(
                "INSERT OR IGNORE INTO runs (run_key, spec_json, seed, n_stages, status, created) "
                "VALUES (?, ?, ?, ?, 'running', ?)",
                (run_key, json.dumps(spec, sort_keys=True), seed, n_stages, time.time()),
            )

    def set_run_status(self, run_key: str, status: str, error: str | None = None) -> None:
        """Mark a run running / finished / stopped / diverged / failed (`error`: why it failed)."""
        with self.transaction() as con:
            con.execute("UPDATE runs SET status = ?, error = ? WHERE run_key = ?", (status, error, run_key))

    def stop_runs(self, run_keys: Iterable[str]) -> int:
        """Mark those of `run_keys` still ``running`` as ``stopped``: trained through fewer stages than their spec and
        never to be continued (successive halving did not promote them; their stages say how far they got). A rerun
        that trains one on records it anew. Returns how many were marked."""
        with self.transaction() as con:
            cur = con.execute("UPDATE runs SET status = 'stopped' WHERE status = 'running' AND run_key IN "
                              "(SELECT value FROM json_each(?))", (json.dumps(sorted(set(run_keys))),))
            return int(cur.rowcount)

    def run_error(self, run_key: str) -> str | None:
        """Why a failed run failed (None if it did not)."""
        with self._connect() as con:
            row = con.execute("SELECT error FROM runs WHERE run_key = ?", (run_key,)).fetchone()
        return row[0] if row else None

    def run_status(self, run_key: str) -> str | None:
        """Status of a run, None if unknown."""
        with self._connect() as con:
            row = con.execute("SELECT status FROM runs WHERE run_key = ?", (run_key,)).fetchone()
        return row[0] if row else None

    def record_run(
        self,
        run_key: str,
        spec: dict[str, Any],
        seed: int,
        n_stages: int,
        status: str,
        stages: Sequence[tuple[StageRecord, Sequence[EpisodeRecord], Sequence[DormantRecord]]],
    ) -> None:
        """Record a run with its stages, episodes and dormancy, all in one transaction (idempotent)."""
        with self.transaction() as con:
            con.execute(
                "INSERT OR IGNORE INTO runs (run_key, spec_json, seed, n_stages, status, created) "
                "VALUES (?, ?, ?, ?, ?, ?)",
                (run_key, json.dumps(spec, sort_keys=True), seed, n_stages, status, time.time()),
            )
            con.execute("UPDATE runs SET status = ?, error = NULL WHERE run_key = ?", (status, run_key))
            for record, episodes, dormant in stages:
                self._write_stage(con, record, episodes, dormant)

    # --- stages -----------------------------------------------------------------------------
    @staticmethod
    def _write_stage(
        con: sqlite3.Connection, record: StageRecord, episodes: Sequence[EpisodeRecord],
        dormant: Sequence[DormantRecord] = (),
    ) -> None:
        row = asdict(record)
        row["arch"] = json.dumps(list(record.arch))
        con.execute("DELETE FROM dormant WHERE run_key = ? AND stage = ?", (record.run_key, record.stage))
        con.executemany(
            "INSERT INTO dormant VALUES (?, ?, ?, ?, ?, ?)",
            [(record.run_key, record.stage, d.timestep, d.layer, d.tau, d.fraction) for d in dormant],
        )
        con.execute("DELETE FROM evaluations WHERE run_key = ? AND stage = ?", (record.run_key, record.stage))
        con.execute(
            f"INSERT OR REPLACE INTO stages ({', '.join(row)}) VALUES ({', '.join('?' * len(row))})",
            tuple(row.values()),
        )
        con.executemany(
            f"INSERT INTO evaluations (run_key, stage, {', '.join(_EPISODE_COLUMNS)}) "
            f"VALUES ({', '.join('?' * (2 + len(_EPISODE_COLUMNS)))})",
            [
                (record.run_key, record.stage, e.kind, e.timestep, e.episode, e.ret, e.length, e.status,
                 e.action_size, *(getattr(e, c) for c in EPISODE_COMPONENTS))
                for e in episodes
            ],
        )

    def write_stage(
        self, record: StageRecord, episodes: Sequence[EpisodeRecord], dormant: Sequence[DormantRecord] = ()
    ) -> None:
        """Write a stage, its evaluation episodes and dormancy in one transaction (replacing stale rows)."""
        with self.transaction() as con:
            self._write_stage(con, record, episodes, dormant)

    def stages(self, run_key: str) -> dict[int, StageRecord]:
        """The recorded stages of a run, by index."""
        with self._connect() as con:
            con.row_factory = sqlite3.Row
            rows = con.execute("SELECT * FROM stages WHERE run_key = ? ORDER BY stage", (run_key,)).fetchall()
        out = {}
        for r in rows:
            d = dict(r)
            d["arch"] = tuple(json.loads(d["arch"]))
            out[d["stage"]] = StageRecord(**d)
        return out

    def episodes(self, run_key: str, stage: int | None = None) -> list[EpisodeRecord]:
        """Evaluation episodes of a run (optionally of one stage), in order."""
        query = f"SELECT {', '.join(_EPISODE_COLUMNS)} FROM evaluations WHERE run_key = ?"  # noqa: S608 - ours
        args: tuple[Any, ...] = (run_key,)
        if stage is not None:
            query, args = query + " AND stage = ?", (run_key, stage)
        with self._connect() as con:
            rows = con.execute(query + " ORDER BY stage, kind, timestep, episode", args).fetchall()
        return [EpisodeRecord(*r) for r in rows]

    # --- trials -----------------------------------------------------------------------------
    def write_trial(self, row: TrialRow) -> None:
        """Record (or replace, on a replayed resume) one HPO trial."""
        d = asdict(row)
        with self.transaction() as con:
            con.execute(f"INSERT OR REPLACE INTO trials ({', '.join(d)}) VALUES ({', '.join('?' * len(d))})",
                        tuple(d.values()))

    def trial(self, experiment: str, approach: str, index: int) -> dict[str, Any] | None:
        """One recorded trial as a dict (None if not recorded)."""
        with self._connect() as con:
            con.row_factory = sqlite3.Row
            row = con.execute("SELECT * FROM trials WHERE experiment = ? AND approach = ? AND trial = ?",
                              (experiment, approach, index)).fetchone()
        return None if row is None else dict(row)

    # --- pandas -----------------------------------------------------------------------------
    def frame(self, table: str, run_keys: Iterable[str] | None = None) -> pd.DataFrame:
        """A table (``runs``, ``stages``, ``evaluations`` or any added one) as a DataFrame,
        joined with the run's seed, optionally restricted to `run_keys`."""
        with self._connect() as con:
            tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
            if table not in tables:
                raise ValueError(f"unknown table {table!r}; tables: {', '.join(sorted(tables))}")
            query = f"SELECT * FROM {table}"
            if table in ("stages", "evaluations", "dormant"):
                query = f"SELECT t.*, r.seed FROM {table} t JOIN runs r USING (run_key)"
            df = pd.read_sql_query(query, con)
        if run_keys is not None:
            df = df[df["run_key"].isin(list(run_keys))]
        return df.reset_index(drop=True)


def open_store(scale: str) -> Store:
    """The results store of the scale called `scale` (``data/<scale>/results.sqlite``)."""
    return Store(paths.db_path(scale))
