"""One-node SLURM check: the study's Dask workers as SLURM jobs give the same HPO as a local Dask cluster.

`make slurm-check` runs this with .venv's Python. It
1. renders ``slurm/slurm.conf`` into the run folder (``data/slurm-check/`` by default, wiped first) and starts,
   as children of this process, ``munged`` (its own key in the run folder, its socket in a fresh /tmp folder),
   ``slurmctld`` and
   ``slurmd`` (one node, ``localhost``, cgroup-free);
2. runs the ci HPO of one approach (default ``deeper-ant`` / ``grown-d4``) twice, each in a child Python process
   with its own scratch ``GROWLIB_ROOT`` (growlib fixes its paths at import):
   ``local`` on a ``distributed.LocalCluster`` of 2 one-thread workers (``run_approach(..., n_workers=2)``), and
   ``slurm`` through ``dask_jobqueue.SLURMCluster``: 2 jobs of 1 core, 1 worker process with 1 thread each,
   ``.venv/bin/python``, ``GROWLIB_ROOT`` and ``OMP_NUM_THREADS=1`` exported in the job script
   (``run_approach(..., n_workers=2, dask_client=client)``);
3. with ``--scancel``, a third run (``scancel``) like ``slurm`` that cancels one worker's job while it runs a trial;
4. compares the trial tables (trial order, configuration, budget, cost, per-seed costs, status, env steps): every
   SLURM run must equal the local one exactly;
5. stops every daemon it started (and cancels the jobs left) whatever happened.

Writes ``<run dir>/report.json`` (times, job ids, worker peak memory, what happened to the killed trial) and the
daemons' and jobs' logs under ``<run dir>/log/``. Exit status 0 only if the tables are identical.

Usage: ``python slurm/check.py [--experiment deeper-ant --approach grown-d4 --scale ci --scancel]``
"""

from __future__ import annotations

import argparse
import getpass
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
TEMPLATE = REPO / "slurm" / "slurm.conf"
DAEMONS = ("munged", "slurmctld", "slurmd")
COLUMNS = ("trial", "config_id", "config", "budget", "cost", "seed_costs", "status", "env_steps")
"""Columns of the trials table that must be identical (wall times and run folders may differ)."""
N_WORKERS = 2
WORKER_MEMORY = "3GB"
"""Per SLURM job (``--mem``) and the Dask worker's memory limit; the ci workers peak well below it."""
WALLTIME = "00:30:00"


# ------------------------------------------------------------------------------------------ the cluster

class OneNodeSlurm:
    """munged + slurmctld + slurmd of this machine, configured from ``slurm/slurm.conf``, as child processes."""

    def __init__(self, run_dir: Path, cpus: int, memory_mb: int, ctld_port: int, slurmd_port: int):
        self.run_dir, self.procs = run_dir, {}
        self.conf = run_dir / "slurm.conf"
        for sub in ("munge", "state", "spool", "log"):
            (run_dir / sub).mkdir(parents=True, exist_ok=True)
        # munged wants every folder above its socket searchable by all, which a run folder under a private
        # temporary folder (pytest's are 0700) is not: the socket gets a folder of its own in /tmp
        self.socket_dir = Path(tempfile.mkdtemp(prefix="growlib-munge-"))
        self.socket_dir.chmod(0o755)
        self.socket = self.socket_dir / "munge.socket"
        values = {"RUN_DIR": str(run_dir), "MUNGE_SOCKET": str(self.socket), "USER": getpass.getuser(),
                  "CPUS": str(cpus), "MEMORY_MB": str(memory_mb), "CTLD_PORT": str(ctld_port),
                  "SLURMD_PORT": str(slurmd_port)}
        text = TEMPLATE.read_text()
        for key, value in values.items():
            text = text.replace(f"@{key}@", value)
        self.conf.write_text(text)
        self.env = {**os.environ, "SLURM_CONF": str(self.conf)}

    def _start(self, name: str, cmd: list[str]) -> None:
        log = open(self.run_dir / "log" / f"{name}.out", "w")
        self.procs[name] = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=self.env,
                                            cwd=self.run_dir, start_new_session=True)

    def start(self, timeout: float = 60) -> float:
        """Start the three daemons; returns the seconds until the node was idle."""
        t0 = time.perf_counter()
        key = self.run_dir / "munge" / "munge.key"
        subprocess.run(["mungekey", "--create", f"--keyfile={key}"], check=True, capture_output=True)
        self._start("munged", ["munged", "--foreground", f"--socket={self.socket}", f"--key-file={key}",
                               f"--log-file={self.run_dir / 'log' / 'munged.log'}",
                               f"--pid-file={self.run_dir / 'munge' / 'munged.pid'}",
                               f"--seed-file={self.run_dir / 'munge' / 'munged.seed'}"])
        self._wait(lambda: self.socket.exists(), timeout, "munged did not create its socket")
        self._start("slurmctld", ["slurmctld", "-D", "-f", str(self.conf)])
        self._start("slurmd", ["slurmd", "-D", "-N", "localhost", "-f", str(self.conf)])
        self._wait(lambda: self.node_state() == "idle", timeout, "the node did not become idle")
        return time.perf_counter() - t0

    def _wait(self, ok, timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while not ok():
            dead = {n: p.returncode for n, p in self.procs.items() if p.poll() is not None}
            if dead or time.monotonic() > deadline:
                logs = "\n".join(f"--- {p.name}\n{p.read_text()[-2000:]}"
                                 for p in sorted((self.run_dir / "log").glob("*")) if p.is_file())
                raise RuntimeError(f"{what} (exited: {dead}); logs:\n{logs}")
            time.sleep(0.5)

    def run(self, *cmd: str, check: bool = True) -> str:
        return subprocess.run(cmd, env=self.env, capture_output=True, text=True, check=check, timeout=60).stdout

    def node_state(self) -> str:
        try:
            return self.run("sinfo", "-h", "-N", "-o", "%T").strip()
        except (subprocess.CalledProcessError, subprocess.TimeoutExpired):
            return ""

    def jobs(self) -> list[str]:
        return self.run("squeue", "-h", "-o", "%i", check=False).split()

    def stop(self) -> list[str]:
        """Cancel every job, shut the daemons down, kill what is left of them; returns what had to be killed."""
        killed = []
        if self.procs.get("slurmctld") and self.procs["slurmctld"].poll() is None:
            try:
                if self.jobs():
                    self.run("scancel", "--full", *self.jobs(), check=False)
                    deadline = time.monotonic() + 30
                    while self.jobs() and time.monotonic() < deadline:
                        time.sleep(1)
                self.run("scontrol", "shutdown", check=False)  # slurmctld and every slurmd
            except Exception as e:  # the daemons are killed below anyway
                print(f"slurm shutdown: {type(e).__name__}: {e}", file=sys.stderr)
        for name in ("slurmd", "slurmctld", "munged"):
            proc = self.procs.get(name)
            if proc is None:
                continue
            if proc.poll() is None and name == "munged":
                subprocess.run(["munged", "--stop", f"--socket={self.socket}"], capture_output=True, timeout=30)
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.send_signal(signal.SIGKILL)
                proc.wait(timeout=10)
                killed.append(name)
        # job steps (slurmstepd) and their tasks were started by slurmd in its session: none may outlive it
        for sid in [p.pid for p in self.procs.values()]:
            for pid in _session_members(sid):
                try:
                    os.kill(pid, signal.SIGKILL)
                    killed.append(f"pid {pid} of session {sid}")
                except ProcessLookupError:
                    pass
        shutil.rmtree(self.socket_dir, ignore_errors=True)
        return killed


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _session_members(sid: int) -> list[int]:
    """Live processes whose session id is `sid` (the daemons above each lead their own session)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[3]) == sid and fields[0] != "Z":  # fields: state, ppid, pgrp, session, ...
            out.append(int(stat.parent.name))
    return out


# ------------------------------------------------------------------------------------------ the drivers

def _trial_table(study, experiment: str, approach: str) -> list[dict]:
    from growlib import results

    df = results.trials(study, experiment)
    df = df[df["approach"] == approach].sort_values("trial")
    return json.loads(df[list(COLUMNS)].to_json(orient="records", double_precision=15))


def _peak_rss_mb() -> float:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def drive(mode: str, args: argparse.Namespace) -> dict:
    """One HPO in this process (its GROWLIB_ROOT set by the caller): mode local, slurm or scancel."""
    from growlib import experiments as ex
    from growlib import runner
    from growlib.study import Study

    exp, study = ex.experiment(args.experiment), Study.of(args.scale)
    approach = exp.approach(args.approach)
    out: dict = {"mode": mode, "growlib_root": os.environ["GROWLIB_ROOT"]}
    t0 = time.perf_counter()
    if mode == "local":
        runner.run_approach(exp, approach, study, n_workers=N_WORKERS, progress=False)
    else:
        from dask_jobqueue import SLURMCluster
        from distributed import Client

        run_dir = Path(args.run_dir)
        cluster = SLURMCluster(
            cores=1, processes=1, memory=WORKER_MEMORY, walltime=WALLTIME,
            python=str(REPO / ".venv" / "bin" / "python"),
            job_name=f"growlib-{mode}", log_directory=str(run_dir / "log" / f"jobs-{mode}"),
            local_directory=str(run_dir / f"dask-{mode}"),
            job_script_prologue=[f"export GROWLIB_ROOT={os.environ['GROWLIB_ROOT']}", "export OMP_NUM_THREADS=1",
                                 f"cd {REPO}"],
            scheduler_options={"host": "127.0.0.1", "dashboard_address": None},
        )
        out["job_script"] = cluster.job_script()
        client = Client(cluster)
        try:
            cluster.scale(jobs=N_WORKERS)
            client.wait_for_workers(N_WORKERS, timeout=180)
            out["workers_up_s"] = round(time.perf_counter() - t0, 1)
            out["job_ids"] = sorted(job.job_id for job in cluster.workers.values())
            if mode == "scancel":
                out["scancel"] = _hpo_with_a_killed_job(ex, exp, approach, study, cluster, client,
                                                        args.scancel_signal)
            else:
                runner.run_approach(exp, approach, study, n_workers=N_WORKERS, dask_client=client, progress=False)
            try:
                out["worker_peak_rss_mb"] = sorted(round(v, 1) for v in client.run(_peak_rss_mb).values())
            except Exception as e:
                out["worker_peak_rss_mb"] = f"{type(e).__name__}: {e}"
        finally:
            client.close()
            cluster.close()
    out["hpo_s"] = round(time.perf_counter() - t0, 1)
    out["trials"] = _trial_table(study, exp.name, approach.name)
    return out


def _hpo_with_a_killed_job(ex, exp, approach, study, cluster, client, sig: str) -> dict:
    """Run the HPO in a thread; once a worker has been running a trial for a few seconds, scancel its job.
    Returns what was seen: which job, whether the job was replaced, whether the HPO finished or raised."""
    box: dict = {}

    def target() -> None:
        from growlib import runner

        try:
            runner.run_approach(exp, approach, study, n_workers=N_WORKERS, dask_client=client, progress=False)
            box["hpo"] = "finished"
        except BaseException as e:  # reported, not raised: the point is to see what happens
            box["hpo"] = f"raised {type(e).__name__}: {e}"

    thread = threading.Thread(target=target, daemon=True)
    thread.start()
    seen: dict[str, float] = {}
    victim = None
    while thread.is_alive() and victim is None:
        now = time.monotonic()
        for addr, keys in client.processing().items():
            if keys:
                if now - seen.setdefault(addr, now) > 5:
                    victim = addr
                    break
            else:
                seen.pop(addr, None)
        time.sleep(0.5)
    if victim is None:
        return {"killed": None, "hpo": "finished before any trial ran 5 s on one worker"}
    name = str(client.scheduler_info()["workers"][victim]["name"])
    job = next(j for key, j in cluster.workers.items() if name == str(key) or name.startswith(f"{key}-"))
    task = client.processing()[victim]
    t_kill = time.time()
    if sig == "TERM":  # scancel: SIGTERM to the job's processes (the Dask nanny closes its worker), SIGKILL later
        subprocess.run(["scancel", str(job.job_id)], check=True)
    else:  # a node crash or the OOM killer: nanny and worker die at once, nothing closes (scancel --signal=KILL
        # would not do this: SLURM treats it as a cancel and sends SIGTERM first)
        for pid in next(iter(client.run(lambda: (os.getppid(), os.getpid()), workers=[victim]).values())):
            os.kill(pid, signal.SIGKILL)
    thread.join(timeout=900)
    jobs_after = sorted(j.job_id for j in cluster.workers.values())
    story = [(str(start), str(finish), str(stimulus)) for k, start, finish, _, stimulus, _ in
             client.run_on_scheduler(lambda dask_scheduler: dask_scheduler.story(*task))]
    return {"signal": sig, "killed_job": job.job_id, "killed_worker": victim, "task_running": [str(k) for k in task],
            "task_story": story, "hpo": box.get("hpo", "still running after 900 s"),
            "jobs_after": jobs_after, "workers_after": len(client.scheduler_info()["workers"]),
            "seconds_after_kill": round(time.time() - t_kill, 1)}


def _child(mode: str, args: argparse.Namespace, slurm: OneNodeSlurm | None) -> dict:
    """Run `drive(mode)` in a fresh Python with its own GROWLIB_ROOT; returns its JSON output."""
    root = Path(args.run_dir) / f"root-{mode}"
    out = Path(args.run_dir) / f"{mode}.json"
    env = {**(slurm.env if slurm else os.environ), "GROWLIB_ROOT": str(root), "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, str(Path(__file__).resolve()), "--driver", mode, "--out", str(out),
           "--experiment", args.experiment, "--approach", args.approach, "--scale", args.scale,
           "--run-dir", str(args.run_dir), "--scancel-signal", args.scancel_signal]
    with open(Path(args.run_dir) / "log" / f"driver-{mode}.log", "w") as log:
        proc = subprocess.run(cmd, env=env, stdout=log, stderr=subprocess.STDOUT, cwd=REPO, timeout=args.timeout)
    if proc.returncode != 0:
        raise RuntimeError(f"the {mode} HPO failed ({proc.returncode}); see {log.name}:\n"
                           f"{Path(log.name).read_text()[-4000:]}")
    return json.loads(out.read_text())


def differences(a: list[dict], b: list[dict]) -> list[str]:
    """What differs between two trial tables (empty: identical)."""
    if len(a) != len(b):
        return [f"{len(a)} trials vs {len(b)}"]
    return [f"trial {x['trial']}: {col} {x[col]!r} != {y[col]!r}" for x, y in zip(a, b, strict=True)
            for col in COLUMNS if x[col] != y[col]]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--experiment", default="deeper-ant")
    ap.add_argument("--approach", default="grown-d4")
    ap.add_argument("--scale", default="ci")
    ap.add_argument("--run-dir", type=Path, default=REPO / "data" / "slurm-check")
    ap.add_argument("--scancel", action="store_true", help="also cancel one worker's job mid-trial (a third run)")
    ap.add_argument("--scancel-signal", default="TERM", choices=("TERM", "KILL"),
                    help="TERM: scancel the job (SIGTERM, then SIGKILL); KILL: SIGKILL its nanny and worker")
    ap.add_argument("--timeout", type=float, default=1800, help="seconds per HPO run")
    ap.add_argument("--driver", choices=("local", "slurm", "scancel"), help=argparse.SUPPRESS)
    ap.add_argument("--out", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)

    if args.driver:  # a child: one HPO
        args.out.write_text(json.dumps(drive(args.driver, args), indent=1))
        return 0

    for tool in ("munged", "mungekey", "slurmctld", "slurmd", "sbatch", "scancel", "squeue", "sinfo", "scontrol"):
        if shutil.which(tool) is None:
            print(f"{tool} not found: apt-get install -y slurm-wlm munge", file=sys.stderr)
            return 2
    run_dir = args.run_dir = args.run_dir.resolve()
    shutil.rmtree(run_dir, ignore_errors=True)
    run_dir.mkdir(parents=True)
    report: dict = {"experiment": args.experiment, "approach": args.approach, "scale": args.scale,
                    "workers": N_WORKERS, "worker_memory": WORKER_MEMORY, "walltime": WALLTIME}
    t0 = time.perf_counter()
    slurm = OneNodeSlurm(run_dir, cpus=max(os.cpu_count() or 1, N_WORKERS), memory_mb=8000,
                         ctld_port=_free_port(), slurmd_port=_free_port())
    ok = False
    try:
        report["daemons_up_s"] = round(slurm.start(), 1)
        report["slurm_version"] = slurm.run("sinfo", "--version").strip()
        runs = {"local": _child("local", args, None), "slurm": _child("slurm", args, slurm)}
        if args.scancel:
            runs["scancel"] = _child("scancel", args, slurm)
        ref = runs["local"]["trials"]
        for mode, run in runs.items():
            diff = [] if mode == "local" else differences(ref, run["trials"])
            report[mode] = {k: v for k, v in run.items() if k != "trials"} | {
                "n_trials": len(run["trials"]), "identical_to_local": not diff, "differences": diff[:20]}
        ok = len(ref) > 0 and all(report[m]["identical_to_local"] for m in runs)
    finally:
        report["killed_at_stop"] = slurm.stop()
        report["left_running"] = {n: p.poll() is None for n, p in slurm.procs.items()}
        report["total_s"] = round(time.perf_counter() - t0, 1)
        (run_dir / "report.json").write_text(json.dumps(report, indent=1))
    for mode in ("local", "slurm", "scancel"):
        if mode in report:
            r = report[mode]
            print(f"{mode:8s} {r['n_trials']} trials in {r['hpo_s']} s"
                  + (f" (workers up after {r['workers_up_s']} s, jobs {r['job_ids']}, worker peak RSS "
                     f"{r['worker_peak_rss_mb']} MB)" if "job_ids" in r else "")
                  + ("" if mode == "local" else f": {'identical to local' if r['identical_to_local'] else 'DIFFERS'}"))
            for d in r["differences"]:
                print(f"    {d}")
            if "scancel" in r:
                print(f"    scancel: {json.dumps(r['scancel'])}")
    print(f"{'PASS' if ok else 'FAIL'}: {args.experiment}/{args.approach} at {args.scale} through a one-node SLURM "
          f"({report.get('slurm_version', '?')}) vs a local Dask cluster; daemons up in "
          f"{report.get('daemons_up_s')} s, "
          f"all stopped (killed: {report['killed_at_stop'] or 'none'}); {report['total_s']} s in all. "
          f"Report: {run_dir / 'report.json'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
