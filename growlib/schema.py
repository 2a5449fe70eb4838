"""The results store's schema: its tables and columns, the check that refuses a foreign file, and the columns
added to a store made before they existed.

:class:`growlib.store.Store` creates :data:`SCHEMA` on first use and, on every opening, first refuses a file that
is not a growlib store (:func:`check_schema`), then adds what an older store lacks (:func:`add_missing_columns`,
NULL for its old rows).
"""

from __future__ import annotations

import sqlite3
from pathlib import Path

SCHEMA = """
CREATE TABLE IF NOT EXISTS runs (
    run_key    TEXT PRIMARY KEY,          -- hash of the run spec's canonical JSON (seed included)
    spec_json  TEXT NOT NULL,
    seed       INTEGER NOT NULL,
    n_stages   INTEGER NOT NULL,
    status     TEXT NOT NULL,             -- running | finished | stopped | diverged | failed
    created    REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS stages (
    run_key     TEXT NOT NULL REFERENCES runs(run_key),
    stage       INTEGER NOT NULL,         -- 0-based
    env         TEXT NOT NULL,
    grow        TEXT,                     -- growth op applied before this stage (NULL: none)
    arch        TEXT NOT NULL,            -- JSON list of extractor layer widths
    n_params    INTEGER NOT NULL,         -- whole policy
    step_start  INTEGER NOT NULL,         -- num_timesteps at the stage's start
    step_end    INTEGER NOT NULL,
    wall_s      REAL NOT NULL,
    steps_per_s REAL NOT NULL,
    status      TEXT NOT NULL,            -- ok | diverged
    final_return REAL,                    -- mean return on the held-out levels
    checkpoint  TEXT,                     -- path relative to the store's folder
    checkpoint_sha256 TEXT,
    train_flops REAL,                     -- counted matmul FLOPs of rollouts + updates (no evaluations)
    PRIMARY KEY (run_key, stage)
);
CREATE TABLE IF NOT EXISTS evaluations (
    run_key   TEXT NOT NULL REFERENCES runs(run_key),
    stage     INTEGER NOT NULL,
    kind      TEXT NOT NULL,              -- periodic (eval stream) | final (held-out levels)
    timestep  INTEGER NOT NULL,
    episode   INTEGER NOT NULL,
    return    REAL NOT NULL,
    length    INTEGER NOT NULL,
    status    TEXT NOT NULL,              -- success | death | timeout | healthy_end | unhealthy
    action_size REAL,                     -- Ant: mean squared action norm per step
    forward   REAL,                       -- Ant: the episode's forward reward (sum of reward_forward)
    healthy   REAL,                       -- Ant: its healthy reward (sum of reward_survive)
    ctrl      REAL,                       -- Ant: its control cost term (sum of reward_ctrl, <= 0)
    x_distance REAL,                      -- Ant: x position at the end minus at the start
    PRIMARY KEY (run_key, stage, kind, timestep, episode)
);
CREATE INDEX IF NOT EXISTS evaluations_run ON evaluations(run_key);
CREATE TABLE IF NOT EXISTS dormant (
    run_key   TEXT NOT NULL REFERENCES runs(run_key),
    stage     INTEGER NOT NULL,
    timestep  INTEGER NOT NULL,           -- at a periodic evaluation, on its observations
    layer     INTEGER NOT NULL,           -- extractor layer, 0-based
    tau       REAL NOT NULL,
    fraction  REAL NOT NULL,              -- share of tau-dormant units (Sokar et al., 2023)
    PRIMARY KEY (run_key, stage, timestep, layer, tau)
);
CREATE TABLE IF NOT EXISTS trials (
    experiment  TEXT NOT NULL,
    approach    TEXT NOT NULL,
    trial       INTEGER NOT NULL,         -- position in the HPO's trial sequence (SMAC's ask order)
    config_id   TEXT NOT NULL,
    config      TEXT NOT NULL,            -- JSON
    budget      INTEGER NOT NULL,         -- rung 1..m (single-fidelity: 1)
    bracket     INTEGER NOT NULL,
    smac_seed   INTEGER NOT NULL,
    origin      TEXT NOT NULL,            -- SMAC's: initial design or acquisition maximizer
    surrogate_budget INTEGER,             -- budget SMAC's surrogate was fit on when it was sampled
    cost        REAL NOT NULL,            -- mean over PPO seeds of -(mean final return)
    seed_costs  TEXT NOT NULL,            -- JSON list, one per PPO seed
    env_steps   INTEGER NOT NULL,         -- spent by this trial, summed over seeds
    wall_s      REAL NOT NULL,
    status      TEXT NOT NULL,            -- ok | diverged | crashed
    run_keys    TEXT NOT NULL,            -- JSON list of its runs, one per seed
    PRIMARY KEY (experiment, approach, trial)
);
"""

EPISODE_COMPONENTS: tuple[str, ...] = ("forward", "healthy", "ctrl", "x_distance")
"""The evaluation columns of Ant's reward components and distance (NULL for MiniHack and for older rows)."""


def required_columns() -> dict[str, set[str]]:
    """The columns of each table of :data:`SCHEMA` that a store must have: those that ``ALTER TABLE ADD COLUMN``
    cannot add when a store is opened (primary-key columns and NOT NULL ones without a default); the others are
    added to older stores on opening."""
    con = sqlite3.connect(":memory:")
    try:
        con.executescript(SCHEMA)
        tables = [r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type = 'table'")]
        # PRAGMA table_info rows: (cid, name, type, notnull, dflt_value, pk)
        return {t: {r[1] for r in con.execute(f"PRAGMA table_info({t})") if r[5] or (r[3] and r[4] is None)}
                for t in tables}
    finally:
        con.close()


def check_schema(path: Path, timeout_s: float) -> None:
    """Refuse, in one line naming the file and before anything is written to it, a file at `path` that is not an
    SQLite database or whose tables of :data:`SCHEMA` lack a column that opening cannot add (a foreign schema); a
    missing or empty file is a new store. `timeout_s`: how long to wait for another connection's write lock."""
    if not path.exists() or path.stat().st_size == 0:
        return  # a new store
    con = sqlite3.connect(path, timeout=timeout_s)
    try:
        have = {t: {r[1] for r in con.execute(f"PRAGMA table_info({t})")} for t in required_columns()}
    except sqlite3.DatabaseError as e:
        raise ValueError(f"{path} is not a results store ({e}): move it away or delete it, and a new store "
                         "is made there") from None
    finally:
        con.close()
    for table, need in required_columns().items():
        missing = sorted(need - have[table]) if have[table] else []  # an absent table is created
        if missing:
            raise ValueError(f"{path} is not a growlib results store: its table {table} has no column "
                             f"{', '.join(missing)} (a foreign or damaged schema): move it away or use another "
                             "path")


def add_missing_columns(con: sqlite3.Connection) -> None:
    """Add to a store made before a column existed that column (NULL for old rows), inside the caller's write
    transaction `con` (check and add in one write: concurrent openers agree)."""
    have = {r[1] for r in con.execute("PRAGMA table_info(stages)")}
    if "train_flops" not in have:
        con.execute("ALTER TABLE stages ADD COLUMN train_flops REAL")
    if "error" not in {r[1] for r in con.execute("PRAGMA table_info(runs)")}:
        con.execute("ALTER TABLE runs ADD COLUMN error TEXT")
    have = {r[1] for r in con.execute("PRAGMA table_info(evaluations)")}
    for col in EPISODE_COMPONENTS:
        if col not in have:
            con.execute(f"ALTER TABLE evaluations ADD COLUMN {col} REAL")
