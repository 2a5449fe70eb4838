"""One HPO at a time per store (issue 33): a second process that starts the same HPO waits for the first, or, with
a timeout, refuses in one line naming the holder (pid, host); a holder killed with SIGKILL blocks nobody."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from growlib.hpo import run_hpo
from growlib.ids import config_id
from growlib.journal import JOURNAL_NAME
from growlib.params import search_space
from growlib.tuning import HPOSettings, TrialResult

REPO = Path(__file__).resolve().parent.parent
SETTINGS = dict(schedule=(4, 2), min_trials=3, n_seeds=2, env_budget_per_seed=1000 * 6)

HOLDER = textwrap.dedent(
    """
    import json, sys, time
    from growlib.hpo import run_hpo
    from growlib.ids import config_id
    from growlib.params import search_space
    from growlib.tuning import HPOSettings, TrialResult
    out, calls, delay = sys.argv[1], sys.argv[2], float(sys.argv[3])
    def target(cfg, budget, seed):
        with open(calls, "a") as f:
            f.write(json.dumps([config_id(cfg), budget]) + "\\n")
        time.sleep(delay)
        c = cfg["ent_coef"] + cfg["batch_size"] / 1000 - 0.1 * budget
        return TrialResult(c, (c, c), 2000)
    s = HPOSettings(**json.loads(sys.argv[4]))
    run_hpo(target, search_space(), s, out, "grown", progress=False)
    """
)


def _holder(tmp: Path, delay: float) -> tuple[subprocess.Popen, Path]:
    script = tmp / "holder.py"
    script.write_text(HOLDER)
    calls = tmp / "holder_calls.jsonl"
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, str(script), str(tmp / "out"), str(calls), str(delay),
                             json.dumps(SETTINGS)], env=env, stdin=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline and not (calls.exists() and calls.read_text().strip()):  # it holds the lock now
        assert proc.poll() is None, "the holder ended early"
        time.sleep(0.05)
    assert calls.exists(), "the holder never started a trial"
    return proc, calls


def _calls_here(calls: list) -> object:
    def target(cfg: dict, budget: int, seed: int) -> TrialResult:
        calls.append((config_id(cfg), budget))
        c = cfg["ent_coef"] + cfg["batch_size"] / 1000 - 0.1 * budget
        return TrialResult(c, (c, c), 2000)
    return target


def _journal(tmp: Path) -> list[dict]:
    return [json.loads(x) for x in (tmp / "out" / "grown" / "0" / JOURNAL_NAME).read_text().splitlines()[1:]]


def test_a_second_process_waits_for_the_holder_and_then_computes_nothing(tmp_path, capsys):
    """Before issue 33 both processes ran the HPO: every trial computed twice, every journal entry twice."""
    proc, holder_calls = _holder(tmp_path, delay=0.4)
    mine: list = []
    res = run_hpo(_calls_here(mine), search_space(), HPOSettings(**SETTINGS), tmp_path / "out", "grown",
                  progress=False)
    assert proc.wait(timeout=120) == 0
    out = capsys.readouterr().out
    assert f"is being run by pid {proc.pid} on host {socket.gethostname()}" in out and "waiting for it" in out
    assert mine == [] and all(r.replayed for r in res.records) and len(res.records) == 6
    entries = _journal(tmp_path)
    assert sorted(e["index"] for e in entries) == list(range(6))  # each trial journaled once
    assert len(holder_calls.read_text().splitlines()) == 6


def test_a_timeout_refuses_naming_the_holder_and_a_killed_holder_blocks_nobody(tmp_path, capsys):
    proc, holder_calls = _holder(tmp_path, delay=60.0)  # stays in its first trial
    mine: list = []
    with pytest.raises(RuntimeError, match=f"is being run by pid {proc.pid} on host {socket.gethostname()}"):
        run_hpo(_calls_here(mine), search_space(), HPOSettings(**SETTINGS), tmp_path / "out", "grown",
                progress=False, lock_timeout_s=0)
    assert mine == []
    proc.send_signal(signal.SIGKILL)
    assert proc.wait(timeout=30) == -signal.SIGKILL
    t0 = time.time()
    res = run_hpo(_calls_here(mine), search_space(), HPOSettings(**SETTINGS), tmp_path / "out", "grown",
                  progress=False, lock_timeout_s=30)
    assert time.time() - t0 < 30 and len(res.records) == 6 and len(mine) == 6  # the killed one journaled nothing
    assert f"last holder, pid {proc.pid} on host {socket.gethostname()}" in capsys.readouterr().out
    assert sorted(e["index"] for e in _journal(tmp_path)) == list(range(6))
    # released cleanly now: the next holder takes it at once and finds nobody's record in it
    from growlib.locks import hpo_lock, lock_path

    with hpo_lock(lock_path(tmp_path / "out", "grown", 0), "again", timeout_s=0):
        pass
    assert "last holder" not in capsys.readouterr().out
