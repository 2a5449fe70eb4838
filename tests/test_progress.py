"""A long HPO says what it is doing on the terminal: the matrix's first line, live progress, one line per HPO."""

from __future__ import annotations

import io
import os
import subprocess
from pathlib import Path

import pytest

from growlib.progress import MatrixProgress, store_rate

REPO = Path(__file__).resolve().parent.parent


def test_progress_lines_count_steps_and_trials():
    out = io.StringIO()
    report = MatrixProgress("ci", {"e/a": 4000, "e/b": 6000}, every_s=0.0, out=out)
    report.announce("1 experiment(s), 2 HPO(s)", 100.0, "a test rate", "no shipped results")
    report.trial("e/a", 1000, replayed=True)
    report.trial("e/b", 3000, replayed=False)
    report.finished("e/b", 2, -1.5, 3000)
    lines = out.getvalue().splitlines()
    assert lines[0] == ("[hpo] scale=ci: 1 experiment(s), 2 HPO(s), 10,000 env steps; expected 2 min here at 100 "
                        "env steps/s (a test rate); no shipped results")
    assert lines[1].startswith("[hpo] 1,000 / 10,000 env steps (10%), 1 trials, 0 env steps/s, ETA -")
    assert lines[2].startswith("[hpo] 4,000 / 10,000 env steps (40%), 2 trials, ")  # replayed steps cost no time
    assert lines[3].startswith("[hpo] done e/b: 2 trials, incumbent cost -1.5, 3,000 env steps per seed, ")


def test_a_finished_hpo_replayed_adds_trials_not_env_steps():
    """An HPO that finished before (shipped or cached) is left out of the totals: replaying its journal must not
    move the progress, or the ETA of what really trains."""
    out = io.StringIO()
    report = MatrixProgress("ci", {"e/a": 4000}, every_s=0.0, out=out)
    report.trial("e/shipped", 2000, replayed=True)
    report.trial("e/a", 1000, replayed=False)
    assert out.getvalue().splitlines()[-1].startswith("[hpo] 1,000 / 4,000 env steps (25%), 2 trials, ")


def test_progress_lines_are_throttled():
    out = io.StringIO()
    report = MatrixProgress("ci", {"e/a": 10}, every_s=3600.0, out=out)
    report._last = report._start  # a line was just printed
    for _ in range(5):
        report.trial("e/a", 1, replayed=False)
    assert out.getvalue() == "" and report.trials == 5


def test_store_rate_is_per_worker_rate_times_workers_that_fit():
    assert store_rate([(1000, 10.0), (3000, 10.0)], n_workers=1) == 200.0
    assert store_rate([], n_workers=2) is None
    assert store_rate([(100, 1.0)], n_workers=64) == 100.0 * min(64, os.cpu_count() or 1)


@pytest.mark.notebook
def test_make_hpo_shows_the_matrix_progress_on_the_terminal(tmp_path):
    """`make hpo` at scale=ci (one tiny static HPO): the progress lines reach make's stdout, and the kernel's
    "running over TCP without encryption" warning does not reach the terminal."""
    env = {**os.environ, "GROWLIB_ROOT": str(tmp_path)}
    log = tmp_path / "make.log"  # stdout to a file, as CI logs it: nothing may truncate what came before
    with open(log, "w") as out:
        out.write("before make\n")
        out.flush()
        proc = subprocess.run(
            ["make", "hpo", "SCALE=ci", "FAMILY=deeper-ant", "APPROACHES=static-d2", "WORKERS=1",
             f"EXEC={tmp_path}/exec"], cwd=REPO, env=env, stdout=out, stderr=subprocess.PIPE, text=True, timeout=900,
        )
    assert proc.returncode == 0, proc.stderr[-3000:]
    stdout = log.read_text()
    assert stdout.startswith("before make\n") and "papermill 02_run_hpo" in stdout, stdout[:300]
    lines = [line for line in stdout.splitlines() if line.startswith("[hpo] ")]
    assert lines[0].startswith("[hpo] scale=ci: 1 experiment(s), 1 HPO(s) + 0 fixed-configuration run(s), 4,096 env ")
    assert "expected" in lines[0]
    assert any(line.startswith("[hpo] done deeper-ant/static-d2: 2 trials") for line in lines), lines
    assert "without encryption" not in proc.stderr + stdout
