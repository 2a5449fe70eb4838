"""Make's arguments are checked before anything starts (growlib/args.py): a bad SCALE, FAMILY, APPROACHES, EXP,
RUNS or NB gives one line naming the valid values (with a "did you mean" where one is close), exit status 2, and
leaves nothing behind (no data folder, no notebook copy); good values pass."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

from growlib import args

ROOT = Path(__file__).resolve().parent.parent

BAD = [  # (make arguments, what the one line must say)
    (["hpo", "FAMILY=nonexistent"], "FAMILY='nonexistent' is not valid; valid: deeper-room, wider-room, deeper-ant"),
    (["hpo", "APPROACHES=grwon-d4"], "APPROACHES='grwon-d4' is not valid (did you mean grown-d4?)"),
    (["hpo", "FAMILY=deeper-ant", "APPROACHES=grown-d4,static-d1"],
     "APPROACHES (FAMILY=deeper-ant)='static-d1' is not valid"),
    (["figures", "SCALE=medium"], "SCALE='medium' is not valid; valid: ci, small, full"),
    (["reproduce", "SCALE=smal"], "SCALE='smal' is not valid; valid: ci, small, full"),
    (["replicate", "EXP=rom"], "EXP='rom' is not valid (did you mean room?); valid: ant, room"),
    (["replicate", "RUNS=a/grown-d8/sed1"], "RUNS (EXP=ant)='a/grown-d8/sed1' is not valid (did you mean "
                                            "a/grown-d8/seed1?)"),
    (["replicate", "EXP=room", "RUNS=a/grown-d8/seed1"], "RUNS (EXP=room)='a/grown-d8/seed1' is not valid"),
    (["notebook", "NB=09_beyond"], "NB='09_beyond' is not valid (did you mean 09_beyond_thesis?)"),
]


@pytest.mark.skipif(shutil.which("make") is None or not (ROOT / ".venv" / "bin" / "python").exists(),
                    reason="needs GNU make and the project's .venv")
@pytest.mark.parametrize(("argv", "says"), BAD, ids=[" ".join(a) for a, _ in BAD])
def test_a_bad_make_argument_is_one_line_and_starts_nothing(tmp_path, argv, says):
    data = tmp_path / "data"
    proc = subprocess.run(["make", "--no-print-directory", "-C", str(ROOT), f"DATA={data}", *argv],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and says in lines[0], proc.stderr
    assert proc.stdout == "" and not data.exists()  # no kernel, no notebook copy, no fragment


def test_good_arguments_pass_and_each_check_names_its_argument():
    assert args.problems(scale="small", family="deeper-room", approaches="grown-d4,mf-static-d4", exp="room",
                         runs="a/static-d1/seed0", nb="10_replicate_headline") == []
    assert args.problems(family="") == []  # empty FAMILY: every family
    assert args.main(["--exp", "ant", "--runs", "a/static-d4@grown-d4/seed4,b/grown-d8/seed3"]) == 0
    assert args.main(["--exp", "ant", "--runs", "a/static-d4@grown-d4/seed5"]) == 2
    assert args.check_scale("full") is None and args.check_scale("Full").startswith("SCALE='Full'")
    assert "did you mean" not in args.check_exp("monster")  # nothing close: no guess
    assert args.problems(replicate_scale="large") == ["REPLICATE_SCALE='large' is not valid; valid: ci, small, full"]
