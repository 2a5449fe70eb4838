"""The thesis's headline on Ant, replicated with its own incumbents: no HPO, fixed configurations, full length.

The thesis's strongest claim is that Ant's network grown to depth 8 beats the static depth-8 network by up to
72% (Fig 5.15, 5.16). Its Tab A.9 lists each approach's incumbent, so the claim can be tested at the thesis's
own stage lengths without an HPO: grown-d8 (8 stages of ~250k, Net2Deeper after each) against static-d8 (2M),
and grown-d4 (4 x ~500k) against static-d4, trained and evaluated as :mod:`growlib.experiments` defines them at
a scale profile (``full``: the thesis's; ``ci``: the same code path with tiny steps, for the tests).

Two settings of PPO's fixed values, part of every run's identity (its :class:`~growlib.specs.RunSpec`):

- ``a``, the authors' code, which produced the thesis's numbers: vf_coef 0.001, no VecNormalize (advantage
  normalisation on, no contact cost and the 27-dim observation as everywhere in growlib);
- ``b``, the thesis's text: SB3's defaults with VecNormalize (growlib's protocol), the depth-8 pair only.

Runs are the unit of work and of shipping: each finished run is exported (:func:`ship`) to
``results/replicate-ant/<scale>/<setting>/<approach>/seed<k>/`` with its evaluation and stage rows, the final
extractor weights and a MANIFEST, and can be retrained and compared bit for bit (:func:`verify`).
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from growlib import paths, shipping
from growlib.cluster import DaskExecutor, SerialExecutor, dask_client_or_none
from growlib.experiments import experiment, get_profile, run_spec, timeline
from growlib.perf import RUN_THREADS, configure_torch
from growlib.specs import COMPUTATION_VERSION, RunResult, RunSpec
from growlib.store import Store, open_store
from growlib.train import load_result, record, train

NAME = "replicate-ant"
"""The replication's name (its folder under ``results/``)."""

EXPERIMENT = "deeper-ant"
"""The experiment of the matrix whose approaches are replicated."""

INCUMBENTS: dict[str, dict[str, Any]] = {
    # thesis Tab A.9 ("selected hyperparameter configurations for Ant"), row by row
    "static-d2": {"batch_size": 256, "ent_coef": 0.0020, "learning_rate": 0.0001, "n_epochs": 8},  # Baseline 2
    "static-d4": {"batch_size": 64, "ent_coef": 0.0017, "learning_rate": 0.0001, "n_epochs": 6},  # Baseline 4
    "static-d8": {"batch_size": 32, "ent_coef": 0.0017, "learning_rate": 0.0006, "n_epochs": 5},  # Baseline 8
    "grown-d4": {"batch_size": 32, "ent_coef": 0.0010, "learning_rate": 0.0001, "n_epochs": 5},  # Grow 4
    "grown-d8": {"batch_size": 256, "ent_coef": 0.0028, "learning_rate": 0.0001, "n_epochs": 12},  # Grow 8
}
"""The thesis's incumbent configuration of each Ant approach (Tab A.9)."""

TORCH_THREADS = RUN_THREADS
"""Torch threads of every replication run, trained or verified (:data:`growlib.perf.RUN_THREADS`), written into
each MANIFEST."""


@dataclass(frozen=True)
class Setting:
    """One setting of PPO's fixed values and the pairs and seeds run in it."""

    name: str
    """``a`` or ``b``."""
    description: str
    """What it is, in a line."""
    overrides: dict[str, Any]
    """:class:`~growlib.params.PPOParams` fields changed from growlib's protocol values."""
    pairs: tuple[tuple[str, str], ...]
    """(grown, static of the same size) approach names, in campaign order."""
    seeds: int
    """PPO seeds per approach at full scale (other scales: at most the profile's)."""


SETTINGS: dict[str, Setting] = {
    "a": Setting("a", "the authors' code: vf_coef 0.001, no VecNormalize", {"vf_coef": 0.001, "normalize_env": False},
                 (("grown-d8", "static-d8"), ("grown-d4", "static-d4")), 5),
    "b": Setting("b", "the thesis's text: SB3 defaults with VecNormalize", {}, (("grown-d8", "static-d8"),), 3),
}
"""The two settings, in campaign order (the depth-8 pair of ``a`` is the headline)."""


@dataclass(frozen=True)
class ReplicationRun:
    """One (setting, approach, seed) run of the replication."""

    setting: str
    approach: str
    seed: int
    spec: RunSpec

    @property
    def label(self) -> str:
        """``<setting>/<approach>/seed<k>``: its folder below the shipped scale folder."""
        return f"{self.setting}/{self.approach}/seed{self.seed}"


def _pairs_checked(setting: Setting) -> None:
    exp = experiment(EXPERIMENT)
    for grown, static in setting.pairs:
        same = exp.same_size_static(grown)
        if same is None or same.name != static:
            raise ValueError(f"setting {setting.name}: {static} is not the same-size static of {grown} in {EXPERIMENT}")


def runs(scale: str = "full", settings: Iterable[str] | None = None) -> list[ReplicationRun]:
    """Every run of the replication at `scale`, in campaign order (setting by setting, pair by pair, seed by seed,
    grown before static)."""
    profile, exp = get_profile(scale), experiment(EXPERIMENT)
    out = []
    for name in settings or SETTINGS:
        if name not in SETTINGS:
            raise ValueError(f"unknown setting {name!r}; valid: {', '.join(SETTINGS)}")
        setting = SETTINGS[name]
        _pairs_checked(setting)
        seeds = setting.seeds if scale == "full" else min(setting.seeds, profile.seeds)
        for pair in setting.pairs:
            for seed in range(seeds):
                for approach in pair:
                    spec = run_spec(exp.approach(approach), INCUMBENTS[approach], seed, profile)
                    spec = dataclasses.replace(spec, params=dataclasses.replace(spec.params, **setting.overrides))
                    out.append(ReplicationRun(name, approach, seed, spec))
    return out


# --------------------------------------------------------------------------------------------- running


def _provenance(runs_root: Path, spec: RunSpec) -> None:
    """Write who trains the run (commit, machine, start time) into its folder, once."""
    path = runs_root / spec.key / "provenance.json"
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps({"commit": shipping.commit(), "machine": shipping.machine(),
                                    "started": shipping.now()}, indent=1))


def _train_one(spec: RunSpec, runs_root: str) -> RunResult:
    """Train one run where it is scheduled (resumes its finished stages), on :data:`TORCH_THREADS` threads."""
    configure_torch(TORCH_THREADS)
    _provenance(Path(runs_root), spec)
    return train(spec, runs_root, progress=False)


def finished(run: ReplicationRun, runs_root: Path) -> RunResult | None:
    """The run's result if every stage is in its run folder, else None."""
    try:
        return load_result(run.spec, runs_root)
    except FileNotFoundError:
        return None


def missing(scale: str = "full", settings: Iterable[str] | None = None) -> list[ReplicationRun]:
    """The replication's runs not finished in the scale's runs folder, in campaign order."""
    return [r for r in runs(scale, settings) if finished(r, paths.runs_dir(scale)) is None]


def run_missing(scale: str = "full", settings: Iterable[str] | None = None, n_workers: int = 1,
                limit: int | None = None, progress: bool = True, labels: Iterable[str] | None = None,
                ) -> list[ReplicationRun]:
    """Train the replication's unfinished runs (only those of `labels` if given; at most `limit`, in campaign
    order) on `n_workers` Dask workers (one torch thread each; 1: in this process), recording and shipping each as
    soon as it finishes. Returns the runs finished by this call."""
    runs_root, store = paths.runs_dir(scale), open_store(scale)
    ship_finished(scale, settings, store)
    todo = missing(scale, settings)
    if labels is not None:
        wanted = set(labels)
        unknown = wanted - {r.label for r in runs(scale, settings)}
        if unknown:
            raise ValueError(f"no replication run {sorted(unknown)}; `python -m growlib.replicate list` names them")
        todo = [r for r in todo if r.label in wanted]
    todo = todo[:limit]
    if progress:
        print(f"[replicate] scale={scale}: {len(todo)} run(s) to train on {n_workers} worker(s)", flush=True)
    done: list[ReplicationRun] = []
    with dask_client_or_none(n_workers > 1, n_workers) as client:
        executor = DaskExecutor(client) if client is not None else SerialExecutor()
        pending = {executor.submit(_train_one, r.spec, str(runs_root)): r for r in todo}
        while pending:
            for fut in executor.wait_first(list(pending)):
                run = pending.pop(fut)
                result = fut.result()
                record(store, run.spec, result)
                ship(run, scale, store)
                done.append(run)
                if progress:
                    print(f"[replicate] done {run.label}: final return {result.stages[-1].final_return:.1f} "
                          f"({len(done)}/{len(todo)})", flush=True)
    return done


def ship_finished(scale: str = "full", settings: Iterable[str] | None = None, store: Store | None = None,
                  ) -> list[ReplicationRun]:
    """Record and ship every run finished in the runs folder but not shipped as it is now (e.g. trained by an
    interrupted call, or on another machine into the same folder); returns them."""
    store = store if store is not None else open_store(scale)
    current = {m["label"] for m in manifests(scale) if not m["stale"]}
    out = []
    for run in runs(scale, settings):
        result = None if run.label in current else finished(run, paths.runs_dir(scale))
        if result is not None:
            record(store, run.spec, result)
            ship(run, scale, store)
            out.append(run)
    return out


# --------------------------------------------------------------------------------------------- shipping


def shipped_dir(scale: str = "full") -> Path:
    """Where the replication's finished runs are shipped (tracked by git)."""
    return paths.ROOT / "results" / NAME / paths.check_scale(scale)


def _final_weights(store: Store, run_key: str) -> dict[str, np.ndarray]:
    """The final stage's extractor weight matrices and biases (no optimizer state, no heads)."""
    from growlib.results import extractor_weights

    stages = store.stages(run_key)
    last = max((s for s in stages.values() if s.checkpoint), key=lambda s: s.stage)
    return {f"layer{i}": w for i, w in enumerate(extractor_weights(store.runs_root / last.checkpoint))}


def ship(run: ReplicationRun, scale: str = "full", store: Store | None = None) -> Path:
    """Export one finished, recorded run to :func:`shipped_dir`: ``evaluations.csv``, ``stages.csv``,
    ``weights.npz`` (the final extractor) and the MANIFEST (commit, scale, machine, dates, wall time, env steps,
    sha256 per file), written whole or not at all (:func:`growlib.shipping.write_folder`)."""
    store = store if store is not None else open_store(scale)
    key = run.spec.key
    prov_path = store.runs_root / key / "provenance.json"
    prov = json.loads(prov_path.read_text()) if prov_path.exists() else {"commit": shipping.commit(),
                                                                         "machine": shipping.machine()}

    def fill(tmp: Path) -> dict[str, Any]:
        evals = store.frame("evaluations", [key]).drop(columns=["run_key"])
        evals = evals.sort_values(["stage", "kind", "timestep", "episode"])
        stages = store.frame("stages", [key]).drop(columns=["run_key", "checkpoint"]).sort_values("stage")
        evals.to_csv(tmp / "evaluations.csv", index=False, float_format="%.17g")
        stages.to_csv(tmp / "stages.csv", index=False, float_format="%.17g")
        np.savez_compressed(tmp / "weights.npz", **_final_weights(store, key))
        return {
            "name": NAME, "scale": scale, "setting": run.setting, "approach": run.approach, "seed": run.seed,
            "run_key": key, "computation_version": COMPUTATION_VERSION, "spec": json.loads(run.spec.to_json()),
            "commit": prov["commit"], "machine": prov["machine"], "started": prov.get("started"),
            "shipped": shipping.now(), "torch_threads": TORCH_THREADS, "wall_s": float(stages["wall_s"].sum()),
            "env_steps": int(stages["step_end"].max()), "eval_env_steps": int(evals["length"].sum()),
        }

    return shipping.write_folder(shipped_dir(scale) / run.label, fill)


def manifests(scale: str = "full", check: bool = False) -> list[dict[str, Any]]:
    """The MANIFEST of every shipped run (`check`: its files verified), with ``label`` and a ``stale`` flag: its
    run key is not what this code would run."""
    keys = {r.label: r.spec.key for r in runs(scale)}
    out = []
    for path in sorted(shipped_dir(scale).glob(f"*/*/seed*/{shipping.MANIFEST}")):
        m = shipping.read_manifest(path.parent, check)
        label = f"{m['setting']}/{m['approach']}/seed{m['seed']}"
        out.append({**m, "label": label, "stale": keys.get(label) != m["run_key"]})
    return out


def shipped_evaluations(scale: str = "full") -> pd.DataFrame:
    """The evaluation rows of every current (not stale), checksum-verified shipped run, with ``setting``,
    ``approach`` and ``seed`` columns."""
    frames = []
    for m in manifests(scale, check=True):
        if m["stale"]:
            continue
        df = pd.read_csv(Path(m["path"]) / "evaluations.csv", float_precision="round_trip")
        frames.append(df.assign(setting=m["setting"], approach=m["approach"], seed=m["seed"]))
    cols = ["setting", "approach", "seed", "stage", "kind", "timestep", "episode", "return", "length", "status",
            "action_size"]
    return pd.concat(frames, ignore_index=True)[cols] if frames else pd.DataFrame(columns=cols)


def growth_steps(approach: str, scale: str = "full") -> tuple[int, ...]:
    """The env steps at which `approach` grows at `scale` (vertical lines in the curves)."""
    return timeline(experiment(EXPERIMENT).approach(approach), get_profile(scale))["growth"]


# --------------------------------------------------------------------------------------------- verifying


def verify(scale: str = "full", labels: Sequence[str] | None = None, stages: int | None = 1,
           scratch: str | Path | None = None) -> list[str]:
    """Retrain shipped runs (`labels`, default the first shipped one) through `stages` stages (None: all) in a
    scratch folder and compare their stage and evaluation rows with the shipped ones, value for value. Returns
    one line per run (``OK ...`` or ``MISMATCH ...`` naming the first differing value)."""
    import tempfile

    by_label = {m["label"]: m for m in manifests(scale)}
    chosen = list(labels) if labels else list(by_label)[:1]
    all_runs = {r.label: r for r in runs(scale)}
    lines = []
    with tempfile.TemporaryDirectory(dir=scratch) as tmp:
        for label in chosen:
            m, run = by_label[label], all_runs[label]
            if m["stale"]:
                lines.append(f"STALE {label}: shipped run key {m['run_key']} is not this code's {run.spec.key}")
                continue
            n = len(run.spec.stages) if stages is None else min(stages, len(run.spec.stages))
            import torch

            before = torch.get_num_threads()
            configure_torch(TORCH_THREADS)
            try:
                result = train(run.spec, tmp, upto=n, progress=False, tensorboard=False)
            finally:
                torch.set_num_threads(before)
            lines.append(_compare(label, m, result, n))
    return lines


def _compare(label: str, manifest: dict[str, Any], result: RunResult, n: int) -> str:
    shipped = pd.read_csv(Path(manifest["path"]) / "evaluations.csv", float_precision="round_trip")
    shipped = shipped[shipped["stage"] < n].reset_index(drop=True)
    mine = pd.DataFrame([{**dataclasses.asdict(e), "stage": k, "return": e.ret}
                         for k, eps in enumerate(result.episodes) for e in eps])
    mine = mine.sort_values(["stage", "kind", "timestep", "episode"]).reset_index(drop=True)
    cols = ["stage", "kind", "timestep", "episode", "return", "length", "status"]
    if len(mine) != len(shipped):
        return f"MISMATCH {label}: {len(mine)} evaluation rows retrained vs {len(shipped)} shipped (stages < {n})"
    for col in cols:
        a, b = mine[col].to_numpy(), shipped[col].to_numpy()
        diff = np.flatnonzero(a != b)
        if len(diff):
            i = int(diff[0])
            return f"MISMATCH {label}: evaluation row {i} {col} = {a[i]!r} retrained, {b[i]!r} shipped"
    return f"OK {label}: {len(mine)} evaluation rows of {n} stage(s) bit-identical (return as %.17g)"


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m growlib.replicate run|ship|verify|list``: train what is missing (shipping each run), ship what
    finished elsewhere, verify a shipped run, or list every run's state."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m growlib.replicate", description=__doc__.splitlines()[0])
    ap.add_argument("action", choices=["run", "ship", "verify", "list"])
    ap.add_argument("--scale", default="full")
    ap.add_argument("--settings", default="a,b", help="comma-separated settings, in campaign order")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--limit", type=int, default=None, help="train at most this many runs")
    ap.add_argument("--labels", default=None, help="comma-separated runs to train, e.g. a/grown-d8/seed1")
    ap.add_argument("--stages", type=int, default=1, help="verify: stages to retrain (0: all)")
    args = ap.parse_args(argv)
    settings = [s for s in args.settings.split(",") if s]
    if args.action == "run":
        labels = [x for x in args.labels.split(",") if x] if args.labels else None
        run_missing(args.scale, settings, args.workers, args.limit, labels=labels)
    elif args.action == "ship":
        for run in ship_finished(args.scale, settings):
            print(f"[replicate] shipped {run.label} -> {shipped_dir(args.scale) / run.label}")
    elif args.action == "list":
        shipped = {m["label"]: m for m in manifests(args.scale)}
        for r in runs(args.scale, settings):
            m = shipped.get(r.label)
            print(f"{r.label:24} {r.spec.key}  " + ("missing" if m is None else "STALE" if m["stale"] else "shipped"))
    else:
        lines = verify(args.scale, None, args.stages or None)
        print("\n".join(lines) if lines else f"[replicate] nothing shipped at scale={args.scale}: nothing to verify")
        return 0 if all(line.startswith("OK") for line in lines) else 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
