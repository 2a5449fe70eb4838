"""benchmarks/learned_policy_cost.py on two tiny Room checkpoints: it times both and prints their ratio."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

from growlib.nets import Arch, build_ppo
from growlib.params import PPOParams

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "benchmarks" / "learned_policy_cost.py"
ROOM = "Room-Random-10x10"


def test_two_checkpoints_are_timed_side_by_side_and_their_ratio_printed(tmp_path):
    for seed in (0, 1):
        params = PPOParams.for_env(ROOM, n_steps=16, n_envs=5, batch_size=16, n_epochs=1)
        build_ppo(ROOM, Arch.static(1, 8), params, seed=seed, width=8).save(tmp_path / f"run{seed}" / "stage_0.zip")
    out = subprocess.run([sys.executable, str(SCRIPT), str(tmp_path / "run0"), str(tmp_path / "run1" / "stage_0.zip"),
                          "--repeats", "1", "--resets", "3"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    lines = out.stdout.splitlines()
    timed = [line for line in lines if "training env steps/s" in line]
    assert len(timed) == 2 and all(re.search(r"rollout \d+\.\d s \(\d+ episodes ended", t) for t in timed), lines
    assert re.fullmatch(r"ratio \d+\.\d\dx", lines[-1]), lines
    missing = subprocess.run([sys.executable, str(SCRIPT), str(tmp_path), str(tmp_path)], cwd=ROOT,
                             capture_output=True, text=True, timeout=120)
    assert missing.returncode != 0 and "no stage_<i>.zip in" in missing.stderr
