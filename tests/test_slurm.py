"""`make slurm-check`: a one-node SLURM on this machine (munge, slurmctld, slurmd from slurm/slurm.conf) runs the
ci HPO of one approach through dask-jobqueue's SLURMCluster, the result equals a local Dask cluster's, a worker
job cancelled mid-trial costs nothing, and every daemon is stopped afterwards. ~3 min on 2 cores."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


@pytest.mark.slow
def test_slurm_check_equals_local_dask(tmp_path):
    if shutil.which("slurmctld") is None and os.geteuid() != 0:
        pytest.skip("slurm-wlm and munge are not installed, and installing them needs root")
    run_dir = tmp_path / "slurm"
    proc = subprocess.run(["make", "-s", "-o", ".venv/.installed", "slurm-check",
                           f"SLURM_ARGS=--scancel --run-dir {run_dir}"], capture_output=True, text=True, cwd=REPO,
                          timeout=1800)
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-4000:]
    assert "\nPASS:" in proc.stdout, proc.stdout
    report = json.loads((run_dir / "report.json").read_text())
    assert report["slurm"]["identical_to_local"] and report["scancel"]["identical_to_local"]
    assert report["slurm"]["n_trials"] == report["local"]["n_trials"] > 0
    assert len(report["slurm"]["job_ids"]) == 2
    killed = report["scancel"]["scancel"]
    assert killed["hpo"] == "finished" and killed["killed_job"] not in killed["jobs_after"]
    assert not any(report["left_running"].values()), report["left_running"]
