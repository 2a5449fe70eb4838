"""benchmarks/hpo_profile.py on a tiny slice: one ci-scale trial on one worker prints the full breakdown."""

from __future__ import annotations

import importlib.util
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "benchmarks" / "hpo_profile.py"


def _script_module():
    spec = importlib.util.spec_from_file_location("hpo_profile", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses resolve their module by name
    spec.loader.exec_module(module)
    return module


def test_one_trial_prints_every_share_and_they_sum_to_100_percent():
    shares = [name for _, name in _script_module().SHARES]
    out = subprocess.run(
        [sys.executable, str(SCRIPT), "--scale", "ci", "--quick", "--trials", "1", "--workers", "1",
         "--families", "deeper-ant"],
        cwd=ROOT, capture_output=True, text=True, timeout=240,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    text = out.stdout
    assert re.search(r"^\[current\] deeper-ant\s+deeper-ant/grown-d8\s+budget 1\s+[\d,]+ env steps", text, re.M), text
    rate = re.search(r"^env steps/s\s+([\d,.]+)$", text, re.M)
    assert rate and float(rate.group(1).replace(",", "")) > 0, text
    values = {}
    for name in shares:
        m = re.search(rf"^{re.escape(name)}\s+(\d+\.\d)% \(\d+\.\d s\)$", text, re.M)
        assert m, f"share {name!r} missing:\n{text}"
        values[name] = float(m.group(1))
    # 7 shares, each rounded to 0.1%
    assert abs(sum(values.values()) - 100.0) <= 0.4, values
    assert values["rollout"] > 0 and values["update"] > 0 and values["evaluation"] > 0, values
    assert not text.rstrip().splitlines()[-1].startswith("speedup")  # no baseline, no speedup
