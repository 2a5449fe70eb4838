"""The thesis's headlines, replicated with its own incumbents: no HPO, fixed configurations, full length.

A :class:`Replication` is one headline of the thesis (grown beats static of the same size) tested without an HPO,
from the incumbent configurations the thesis lists per approach, at the thesis's own stage lengths: each
approach trained and evaluated as :mod:`growlib.experiments` defines it at a scale profile (``full``: the
thesis's; ``ci``: the same code path with tiny steps, for the tests). :data:`REPLICATIONS` holds them:

- ``ant``: Ant's network grown to depth 8 beats the static depth-8 network by up to 72% (Fig 5.15, 5.16), with
  Tab A.9's incumbents: grown-d8 (8 stages of ~250k, Net2Deeper after each) against static-d8 (2M), and grown-d4
  (4 x ~500k) against static-d4;
- ``room``: grown beats static of the same size by 48% on MiniHack Room (Fig 5.1, A.1), on Room Random 10x10
  with Tab A.3's incumbents: grown-d4 (4 x ~500k) against static-d4 (2M), and grown-d2 (2 x ~1M) against
  static-d2.

Each has settings of PPO's fixed values, part of every run's identity (its :class:`~growlib.specs.RunSpec`):
``a``, the authors' code, which produced the thesis's numbers (Ant: vf_coef 0.001, no VecNormalize, advantage
normalisation on, no contact cost and the 27-dim observation as everywhere in growlib; MiniHack: no advantage
normalisation), and ``b``, the thesis's text (SB3's defaults; Ant with VecNormalize: growlib's protocol), on the
deepest pair only.

Runs are the unit of work and of shipping: each finished run is exported (:func:`ship`) to
``results/<replication name>/<scale>/<setting>/<approach>/seed<k>/`` with its evaluation and stage rows, the final
extractor weights and a MANIFEST, and can be retrained and compared bit for bit (:func:`verify`). Every function
takes the replication by its key (``exp``, default ``ant``).
"""

from __future__ import annotations

import dataclasses
import json
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pandas as pd

from growlib import checkpoints, paths, shipping
from growlib.cluster import DaskExecutor, SerialExecutor, dask_client_or_none
from growlib.experiments import experiment, get_profile, run_spec, timeline
from growlib.perf import RUN_THREADS, configure_torch
from growlib.specs import COMPUTATION_VERSION, RunResult, RunSpec
from growlib.store import EPISODE_COMPONENTS, Store, open_store
from growlib.train import load_result, record, train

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
    """PPO seeds per arm at full scale (other scales: at most the profile's)."""
    references: tuple[str, ...] = ()
    """Static approaches run beside the pairs without a grown partner (Room's static-d1, Tab A.3's Baseline 1)."""
    controls: tuple[tuple[str, str], ...] = ()
    """(approach, donor) arms: `approach` trained with the donor approach's incumbent hyperparameters, which with
    the two arms of a pair make a 2 x 2 of schedule x hyperparameters (see :func:`arm_name`)."""

    @property
    def arms(self) -> tuple[tuple[str, str], ...]:
        """Every (approach, hyperparameters' approach) of the setting: the pairs' (grown before static), the
        references', then the controls'."""
        own = [(a, a) for pair in self.pairs for a in pair] + [(a, a) for a in self.references]
        return (*own, *self.controls)


def arm_name(approach: str, donor: str) -> str:
    """An arm's name, its folder below the setting: the approach itself, or ``<approach>@<donor>`` for `approach`
    trained with `donor`'s incumbent hyperparameters (``static-d4@grown-d4``)."""
    return approach if approach == donor else f"{approach}@{donor}"


def arm_parts(arm: str) -> tuple[str, str]:
    """(approach, donor) of an arm name: the inverse of :func:`arm_name`."""
    approach, _, donor = arm.partition("@")
    return approach, donor or approach


@dataclass(frozen=True)
class Replication:
    """One headline of the thesis replicated with the thesis's own incumbents, no HPO."""

    name: str
    """Its folder under ``results/`` (``replicate-ant``), written into every MANIFEST."""
    experiment: str
    """The experiment of the matrix (:func:`growlib.experiments.experiment`) whose approaches are replicated."""
    incumbents: dict[str, dict[str, Any]]
    """The thesis's incumbent configuration (its four tuned values) of each grown and static approach."""
    settings: dict[str, Setting]
    """Its settings of PPO's fixed values by name, in campaign order (the first pair of ``a`` is the headline)."""
    description: str
    """What it replicates, in a line (its table's caption)."""
    thesis_costs: Literal["ant_cost", "room_random_cost"]
    """The key of :data:`growlib.comparison.THESIS_REFERENCE` holding the thesis's final cost per approach."""
    chars_input: str = "dense"
    """MiniHack's input layer of every run (:attr:`growlib.specs.RunSpec.chars_input`; Ant has none: ``dense``)."""

    @property
    def stem(self) -> str:
        """Its figures' and tables' file-name prefix (``replicate_ant``)."""
        return self.name.replace("-", "_")

    @property
    def env(self) -> str:
        """Its experiment's environment, as a title names it (``Room Random 10x10``)."""
        return experiment(self.experiment).env.replace("-", " ")


_ANT = Replication(
    name="replicate-ant",
    experiment="deeper-ant",
    incumbents={
        # thesis Tab A.9 ("selected hyperparameter configurations for Ant"), row by row
        "static-d2": {"batch_size": 256, "ent_coef": 0.0020, "learning_rate": 0.0001, "n_epochs": 8},  # Baseline 2
        "static-d4": {"batch_size": 64, "ent_coef": 0.0017, "learning_rate": 0.0001, "n_epochs": 6},  # Baseline 4
        "static-d8": {"batch_size": 32, "ent_coef": 0.0017, "learning_rate": 0.0006, "n_epochs": 5},  # Baseline 8
        "grown-d4": {"batch_size": 32, "ent_coef": 0.0010, "learning_rate": 0.0001, "n_epochs": 5},  # Grow 4
        "grown-d8": {"batch_size": 256, "ent_coef": 0.0028, "learning_rate": 0.0001, "n_epochs": 12},  # Grow 8
    },
    settings={
        "a": Setting("a", "the authors' code: vf_coef 0.001, no VecNormalize",
                     {"vf_coef": 0.001, "normalize_env": False},
                     (("grown-d8", "static-d8"), ("grown-d4", "static-d4")), 5,
                     # growth or hyperparameters? the depth-4 pair's 2 x 2 (schedule x Tab A.9 values)
                     controls=(("static-d4", "grown-d4"), ("grown-d4", "static-d4"))),
        "b": Setting("b", "the thesis's text: SB3 defaults with VecNormalize", {}, (("grown-d8", "static-d8"),), 5),
    },
    description="Ant headline replicated with Tab A.9's incumbents",
    thesis_costs="ant_cost",
)
"""Ant: grown-d8 beats static-d8 by up to 72% (Fig 5.15, 5.16); the depth-8 pair of ``a`` is the headline."""

_ROOM = Replication(
    name="replicate-room",
    experiment="deeper-room-random",
    incumbents={
        # thesis Tab A.3 ("selected hyperparameter configurations for Net2DeeperNet"), its "Room" rows
        "static-d1": {"batch_size": 32, "ent_coef": 0.0011, "learning_rate": 0.00014, "n_epochs": 5},  # Baseline 1
        "static-d2": {"batch_size": 128, "ent_coef": 0.0010, "learning_rate": 0.00031, "n_epochs": 8},  # Baseline 2
        "static-d4": {"batch_size": 256, "ent_coef": 0.0013, "learning_rate": 0.00017, "n_epochs": 16},  # Baseline 4
        "grown-d2": {"batch_size": 32, "ent_coef": 0.0005, "learning_rate": 0.00020, "n_epochs": 10},  # Grow 2
        "grown-d4": {"batch_size": 32, "ent_coef": 0.0019, "learning_rate": 0.00010, "n_epochs": 8},  # Grow 4
    },
    settings={
        # PROTOCOL.md: the authors' code ran MiniHack with normalize_advantage False
        "a": Setting("a", "the authors' code: no advantage normalisation", {"normalize_advantage": False},
                     (("grown-d4", "static-d4"), ("grown-d2", "static-d2")), 5,
                     references=("static-d1",), controls=(("static-d4", "grown-d4"),)),
        "b": Setting("b", "the thesis's text: SB3 defaults", {}, (("grown-d4", "static-d4"),), 3),
    },
    description="Room Random 10x10 headline replicated with Tab A.3's incumbents",
    thesis_costs="room_random_cost",
    chars_input="sparse",  # the same network as dense, ~3x faster at full width (issue 28)
)
"""MiniHack Room Random 10x10: grown beats static of the same size by 48% (Fig 5.1, A.1); the depth-4 pair of
``a`` is the headline (Fig A.1's)."""

REPLICATIONS: dict[str, Replication] = {"ant": _ANT, "room": _ROOM}
"""Every replication by key (``--exp``), Ant's first."""

def replication(exp: str = "ant") -> Replication:
    """The replication of key `exp`; one clear error naming the valid keys for another."""
    if exp not in REPLICATIONS:
        raise ValueError(f"unknown replication {exp!r}; valid: {', '.join(REPLICATIONS)}")
    return REPLICATIONS[exp]


@dataclass(frozen=True)
class ReplicationRun:
    """One (setting, approach, seed) run of a replication."""

    exp: str
    """The key of its replication in :data:`REPLICATIONS`."""
    setting: str
    approach: str
    """The approach of the matrix trained (its architecture and growth schedule)."""
    seed: int
    spec: RunSpec
    donor: str = ""
    """The approach whose incumbent hyperparameters it is trained with ("": its own)."""

    @property
    def arm(self) -> str:
        """Its arm (:func:`arm_name`): the approach, or ``<approach>@<donor>`` for a control."""
        return arm_name(self.approach, self.donor or self.approach)

    @property
    def label(self) -> str:
        """``<setting>/<arm>/seed<k>``: its folder below the shipped scale folder."""
        return f"{self.setting}/{self.arm}/seed{self.seed}"


def _pairs_checked(rep: Replication, setting: Setting) -> None:
    exp = experiment(rep.experiment)
    for grown, static in setting.pairs:
        same = exp.same_size_static(grown)
        if same is None or same.name != static:
            raise ValueError(f"{rep.name} setting {setting.name}: {static} is not the same-size static of {grown} "
                             f"in {rep.experiment}")


def runs(scale: str = "full", settings: Iterable[str] | None = None, exp: str = "ant") -> list[ReplicationRun]:
    """Every run of replication `exp` at `scale`, in campaign order (setting by setting, pair by pair, seed by
    seed, grown before static)."""
    rep = replication(exp)
    profile, matrix_exp = get_profile(scale), experiment(rep.experiment)
    out = []
    for name in settings or rep.settings:
        if name not in rep.settings:
            raise ValueError(f"unknown setting {name!r}; valid: {', '.join(rep.settings)}")
        setting = rep.settings[name]
        _pairs_checked(rep, setting)
        seeds = setting.seeds if scale == "full" else min(setting.seeds, profile.seeds)
        # the first pair seed by seed (grown before static), each reference and control arm seed by seed, then the
        # other pairs (Room: the headline pair and its reference and control before the depth-2 pair)
        pairs = [[(a, a) for a in pair] for pair in setting.pairs]
        groups = pairs[:1] + [[arm] for arm in setting.arms[2 * len(setting.pairs):]] + pairs[1:]
        for group in groups:
            for seed in range(seeds):
                for approach, donor in group:
                    spec = run_spec(matrix_exp.approach(approach), rep.incumbents[donor], seed, profile)
                    spec = dataclasses.replace(spec, params=dataclasses.replace(spec.params, **setting.overrides),
                                               chars_input=rep.chars_input)
                    out.append(ReplicationRun(exp, name, approach, seed, spec, "" if donor == approach else donor))
    return out


# --------------------------------------------------------------------------------------------- running


def _provenance(runs_root: Path, spec: RunSpec) -> None:
    """Write who trains the run (commit, machine, start time) into its folder: once its first stage is banked it
    is kept across resumes; before that it is rewritten, so an attempt killed before it banked anything does not
    name its commit and start time in the MANIFEST of the attempt that trained the run."""
    path = runs_root / spec.key / "provenance.json"
    if not path.exists() or not checkpoints.read_sidecars(runs_root, spec.key, len(spec.stages)):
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


def missing(scale: str = "full", settings: Iterable[str] | None = None, exp: str = "ant") -> list[ReplicationRun]:
    """Replication `exp`'s runs not finished in the scale's runs folder, in campaign order."""
    return [r for r in runs(scale, settings, exp) if finished(r, paths.runs_dir(scale)) is None]


def run_missing(scale: str = "full", settings: Iterable[str] | None = None, n_workers: int = 1,
                limit: int | None = None, progress: bool = True, labels: Iterable[str] | None = None,
                exp: str = "ant") -> list[ReplicationRun]:
    """Train replication `exp`'s unfinished runs (only those of `labels` if given; at most `limit`, in campaign
    order) on `n_workers` Dask workers (one torch thread each; 1: in this process, one after the other), recording
    and shipping each as soon as it finishes, before the next one starts on its worker. Returns the runs finished by
    this call."""
    runs_root, store = paths.runs_dir(scale), open_store(scale)
    ship_finished(scale, settings, store, exp)
    todo = missing(scale, settings, exp)
    if labels is not None:
        wanted = set(labels)
        unknown = wanted - {r.label for r in runs(scale, settings, exp)}
        if unknown:
            raise ValueError(f"no {replication(exp).name} run {sorted(unknown)}; "
                             f"`python -m growlib.replicate list --exp {exp}` names them")
        todo = [r for r in todo if r.label in wanted]
    todo = todo[:limit]
    if progress:
        print(f"[replicate] {replication(exp).name} scale={scale}: {len(todo)} run(s) to train on {n_workers} "
              f"worker(s)", flush=True)
    done: list[ReplicationRun] = []
    with dask_client_or_none(n_workers > 1, n_workers) as client:
        executor = DaskExecutor(client) if client is not None else SerialExecutor()
        queue, pending = list(todo), {}

        def submit_more() -> None:
            # at most one run per worker in flight: a serial executor trains at submission, so submitting every run
            # at once would train them all before the first is shipped
            while queue and len(pending) < max(1, n_workers):
                run = queue.pop(0)
                pending[executor.submit(_train_one, run.spec, str(runs_root))] = run

        submit_more()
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
            submit_more()
    return done


def ship_finished(scale: str = "full", settings: Iterable[str] | None = None, store: Store | None = None,
                  exp: str = "ant") -> list[ReplicationRun]:
    """Record and ship every run of replication `exp` finished in the runs folder but not shipped as it is now
    (e.g. trained by an interrupted call, or on another machine into the same folder); returns them."""
    store = store if store is not None else open_store(scale)
    current = {m["label"] for m in manifests(scale, exp=exp) if not m["stale"]}
    out = []
    for run in runs(scale, settings, exp):
        result = None if run.label in current else finished(run, paths.runs_dir(scale))
        if result is not None:
            record(store, run.spec, result)
            ship(run, scale, store)
            out.append(run)
    return out


# --------------------------------------------------------------------------------------------- shipping


def shipped_dir(scale: str = "full", exp: str = "ant") -> Path:
    """Where replication `exp`'s finished runs are shipped (tracked by git): ``results/<name>/<scale>``."""
    return paths.ROOT / "results" / replication(exp).name / paths.check_scale(scale)


def _final_weights(store: Store, run_key: str) -> dict[str, np.ndarray]:
    """The final stage's extractor weight matrices and biases (no optimizer state, no heads)."""
    from growlib.results import extractor_weights

    stages = store.stages(run_key)
    last = max((s for s in stages.values() if s.checkpoint), key=lambda s: s.stage)
    return {f"layer{i}": w for i, w in enumerate(extractor_weights(store.runs_root / last.checkpoint))}


def ship(run: ReplicationRun, scale: str = "full", store: Store | None = None) -> Path:
    """Export one finished, recorded run to its replication's :func:`shipped_dir`: ``evaluations.csv``,
    ``stages.csv``, ``weights.npz`` (the final extractor) and the MANIFEST (commit, scale, machine, dates, wall
    time, env steps, sha256 per file), written whole or not at all (:func:`growlib.shipping.write_folder`)."""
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
            "name": replication(run.exp).name, "scale": scale, "setting": run.setting, "approach": run.approach,
            "arm": run.arm, "hyperparameters_of": run.donor or run.approach, "seed": run.seed, "run_key": key,
            "computation_version": COMPUTATION_VERSION,
            "spec": json.loads(run.spec.to_json()), "commit": prov["commit"], "machine": prov["machine"],
            "started": prov.get("started"), "shipped": shipping.now(), "torch_threads": TORCH_THREADS,
            "wall_s": float(stages["wall_s"].sum()), "env_steps": int(stages["step_end"].max()),
            "eval_env_steps": int(evals["length"].sum()),
        }

    return shipping.write_folder(shipped_dir(scale, run.exp) / run.label, fill)


def manifests(scale: str = "full", check: bool = False, exp: str = "ant") -> list[dict[str, Any]]:
    """The MANIFEST of every shipped run of replication `exp` (`check`: its files verified), with ``label`` and a
    ``stale`` flag: its run key is not what this code would run."""
    keys = {r.label: r.spec.key for r in runs(scale, exp=exp)}
    out = []
    for path in sorted(shipped_dir(scale, exp).glob(f"*/*/seed*/{shipping.MANIFEST}")):
        m = shipping.read_manifest(path.parent, check)
        label = f"{m['setting']}/{m.get('arm', m['approach'])}/seed{m['seed']}"
        out.append({**m, "label": label, "stale": keys.get(label) != m["run_key"]})
    return out


def status(scale: str = "full", settings: Iterable[str] | None = None, exp: str = "ant", check: bool = False,
           ) -> pd.DataFrame:
    """One row per run of replication `exp` at `scale`, in campaign order: ``label``, ``run_key``, ``state``
    (``shipped``, ``stale``: shipped with another key, or ``missing``), ``stages`` (its stage count), ``banked`` (the
    stages of a run not shipped that are finished in this machine's runs folder, which a rerun resumes after; 0 for a
    shipped run), and the shipped run's ``commit`` and ``wall_s`` (`check`: every shipped file verified against
    its MANIFEST)."""
    shipped = {m["label"]: m for m in manifests(scale, check, exp)}
    runs_root = paths.runs_dir(scale)
    rows = []
    for r in runs(scale, settings, exp):
        m = shipped.get(r.label)
        state = "missing" if m is None else "stale" if m["stale"] else "shipped"
        banked = 0 if state == "shipped" else len(checkpoints.read_sidecars(runs_root, r.spec.key, len(r.spec.stages)))
        rows.append({"label": r.label, "run_key": r.spec.key, "state": state, "stages": len(r.spec.stages),
                     "banked": banked, "commit": None if m is None else m["commit"],
                     "wall_s": np.nan if m is None else m["wall_s"]})
    return pd.DataFrame(rows, columns=["label", "run_key", "state", "stages", "banked", "commit", "wall_s"])


def nothing_shipped(scale: str = "full", exp: str = "ant") -> str:
    """The line that says replication `exp` has nothing shipped at `scale`, and what training it takes."""
    todo = runs(scale, exp=exp)
    steps = sum(s.steps for r in todo for s in r.spec.stages)
    make = f"make replicate EXP={exp}" + ("" if scale == "full" else f" REPLICATE_SCALE={scale}")
    return (f"{replication(exp).name}: nothing shipped at scale={scale}; `{make}` trains its {len(todo)} runs "
            f"({steps:,} env steps of training" + (", a cluster job here" if scale == "full" else "") + ")")


def shipped_evaluations(scale: str = "full", exp: str = "ant") -> pd.DataFrame:
    """The evaluation rows of every current (not stale), checksum-verified shipped run of replication `exp`, with
    ``setting``, ``approach`` and ``seed`` columns."""
    frames = []
    for m in manifests(scale, check=True, exp=exp):
        if m["stale"]:
            continue
        df = pd.read_csv(Path(m["path"]) / "evaluations.csv", float_precision="round_trip")
        frames.append(df.assign(setting=m["setting"], approach=m.get("arm", m["approach"]), seed=m["seed"]))
    cols = ["setting", "approach", "seed", "stage", "kind", "timestep", "episode", "return", "length", "status",
            "action_size", *EPISODE_COMPONENTS]
    # runs shipped before the reward components were recorded lack their columns: NaN there
    return pd.concat(frames, ignore_index=True).reindex(columns=cols) if frames else pd.DataFrame(columns=cols)


def growth_steps(approach: str, scale: str = "full", exp: str = "ant") -> tuple[int, ...]:
    """The env steps at which `approach` (or an arm of it, :func:`arm_name`) of replication `exp` grows at `scale`
    (vertical lines in the curves)."""
    name = arm_parts(approach)[0]
    return timeline(experiment(replication(exp).experiment).approach(name), get_profile(scale))["growth"]


# --------------------------------------------------------------------------------------------- verifying


def verify(scale: str = "full", labels: Sequence[str] | None = None, stages: int | None = 1,
           scratch: str | Path | None = None, exp: str = "ant") -> list[str]:
    """Retrain shipped runs of replication `exp` through `stages` stages (None: all) in a scratch folder and compare
    their stage and evaluation rows with the shipped ones, value for value. `labels` default to the current run
    cheapest to retrain, of those shipped from this machine's CPU kind where there are any (only they are checked
    bit for bit). Returns one line per run (:func:`growlib.shipping.verify_line`: ``OK``, or ``MISMATCH`` naming
    the first differing value, ``OTHER-CPU`` for a run shipped from another CPU kind; ``STALE`` not retrained)."""
    import tempfile

    by_label = {m["label"]: m for m in manifests(scale, exp=exp)}
    all_runs = {r.label: r for r in runs(scale, exp=exp)}

    def upto(run: ReplicationRun) -> int:
        return len(run.spec.stages) if stages is None else min(stages, len(run.spec.stages))

    def retrain_steps(label: str) -> int:
        run = all_runs[label]
        return sum(s.steps for s in run.spec.stages[:upto(run)])

    current = [label for label, m in by_label.items() if not m["stale"]]
    here = [label for label in current if shipping.same_cpu(by_label[label]["machine"]["cpu"])]
    # stable among equals; where every shipped run is stale, the first, which is reported so
    chosen = list(labels) if labels else (sorted(here or current, key=retrain_steps) or list(by_label))[:1]
    lines = []
    with tempfile.TemporaryDirectory(dir=scratch) as tmp:
        for label in chosen:
            m, run = by_label[label], all_runs[label]
            if m["stale"]:
                lines.append(f"STALE {label}: shipped run key {m['run_key']} is not this code's {run.spec.key}")
                continue
            n = upto(run)
            import torch

            before = torch.get_num_threads()
            configure_torch(TORCH_THREADS)
            try:
                result = train(run.spec, tmp, upto=n, progress=False, tensorboard=False)
            finally:
                torch.set_num_threads(before)
            ok = f"{sum(map(len, result.episodes))} evaluation rows of {n} stage(s) bit-identical (return as %.17g)"
            lines.append(shipping.verify_line(label, _difference(m, result, n), m["machine"]["cpu"], ok))
    return lines


def _difference(manifest: dict[str, Any], result: RunResult, n: int) -> str | None:
    """The first evaluation value in which `result`, retrained through `n` stages, differs from its shipped run."""
    shipped = pd.read_csv(Path(manifest["path"]) / "evaluations.csv", float_precision="round_trip")
    shipped = shipped[shipped["stage"] < n].reset_index(drop=True)
    mine = pd.DataFrame([{**dataclasses.asdict(e), "stage": k, "return": e.ret}
                         for k, eps in enumerate(result.episodes) for e in eps])
    mine = mine.sort_values(["stage", "kind", "timestep", "episode"]).reset_index(drop=True)
    cols = ["stage", "kind", "timestep", "episode", "return", "length", "status"]
    if len(mine) != len(shipped):
        return f"{len(mine)} evaluation rows retrained vs {len(shipped)} shipped (stages < {n})"
    for col in cols:
        a, b = mine[col].to_numpy(), shipped[col].to_numpy()
        diff = np.flatnonzero(a != b)
        if len(diff):
            i = int(diff[0])
            return f"evaluation row {i} {col} = {a[i]!r} retrained, {b[i]!r} shipped"
    return None


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m growlib.replicate run|ship|verify|list [--exp ant|room]``: train what is missing (shipping each
    run), ship what finished elsewhere, verify a shipped run, or list every run's state."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m growlib.replicate", description=__doc__.splitlines()[0])
    ap.add_argument("action", choices=["run", "ship", "verify", "list"])
    ap.add_argument("--exp", default="ant", help=f"the replication: {' | '.join(REPLICATIONS)}")
    ap.add_argument("--scale", default="full")
    ap.add_argument("--settings", default="a,b", help="comma-separated settings, in campaign order")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--limit", type=int, default=None, help="train at most this many runs")
    ap.add_argument("--labels", default=None, help="comma-separated runs to train, e.g. a/grown-d8/seed1")
    ap.add_argument("--stages", type=int, default=1, help="verify: stages to retrain (0: all)")
    args = ap.parse_args(argv)
    settings, exp = [s for s in args.settings.split(",") if s], args.exp
    try:
        runs(args.scale, settings, exp)  # one line for an unknown replication, scale or setting
    except ValueError as e:
        print(f"{ap.prog}: error: {e}", file=sys.stderr)
        return 2
    if args.action == "run":
        labels = [x for x in args.labels.split(",") if x] if args.labels else None
        run_missing(args.scale, settings, args.workers, args.limit, labels=labels, exp=exp)
    elif args.action == "ship":
        for run in ship_finished(args.scale, settings, exp=exp):
            print(f"[replicate] shipped {run.label} -> {shipped_dir(args.scale, exp) / run.label}")
    elif args.action == "list":
        for row in status(args.scale, settings, exp).itertuples():
            banked = f" ({row.banked} of {row.stages} stages banked here; a rerun resumes)" if row.banked else ""
            print(f"{row.label:24} {row.run_key}  " + ("STALE" if row.state == "stale" else row.state) + banked)
    else:
        lines = verify(args.scale, None, args.stages or None, exp=exp)
        print("\n".join(lines) if lines else
              f"[replicate] nothing of {replication(exp).name} shipped at scale={args.scale}: nothing to verify")
        return 0 if shipping.verified(lines) else 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
