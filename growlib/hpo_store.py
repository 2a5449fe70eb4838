"""An HPO as the store holds it: its trials in order, as replayable records, whether it finished (and then its
result), its incumbent's row, and its runs that successive halving did not promote.

One concept, one place: an HPO *finished* when its trials are in the store and the last of them stopped it by
:meth:`growlib.tuning.HPOSettings.stop_reason` (a fixed-configuration ablation: every stage trained). The runner
reads a finished HPO back from the store instead of asking SMAC (:func:`finished_hpo`), the archive ships and
imports only finished ones, both by this module. It reads the store, and writes it only to mark unpromoted runs
``stopped``; it trains nothing and knows nothing of SMAC.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pandas as pd

from growlib.experiments import Approach, ScaleProfile
from growlib.plans import hpo_settings
from growlib.store import Store
from growlib.tuning import HPOResult, TrialRecord, TrialResult, incumbent_index


def hpo_trials(store: Store, exp_name: str, approach: str) -> pd.DataFrame:
    """The ``trials`` rows of one HPO (experiment `exp_name`, approach `approach`), in trial order, as stored
    (``config``, ``seed_costs`` and ``run_keys`` JSON text)."""
    df = store.frame("trials")
    return df[(df["experiment"] == exp_name) & (df["approach"] == approach)].sort_values("trial")


def stored_records(store: Store, exp_name: str, approach: str) -> list[TrialRecord]:
    """The trials of one HPO as the store holds them (trained here, or imported from the shipped results), in trial
    order, as replayed records (start 0, end its wall time: the store keeps durations only)."""
    return [TrialRecord(
        int(r.trial), json.loads(r.config), r.config_id, int(r.budget), int(r.smac_seed),
        TrialResult(r.cost, tuple(json.loads(r.seed_costs)), int(r.env_steps), r.status), 0.0, float(r.wall_s),
        int(r.bracket), r.origin, None if r.surrogate_budget is None or math.isnan(r.surrogate_budget)
        else int(r.surrogate_budget), replayed=True,
    ) for r in hpo_trials(store, exp_name, approach).itertuples(index=False)]


def finished_hpo(store: Store, exp_name: str, approach: Approach, profile: ScaleProfile,
                 run_dir: Path | None = None) -> HPOResult | None:
    """The result of an HPO that finished in this store, read from the store alone; None if it has not finished.

    A tuned approach finished when its trials 0..n-1 are there and the last of them stops it by
    :meth:`~growlib.tuning.HPOSettings.stop_reason` of its :func:`~growlib.plans.hpo_settings` at `profile` (env
    budget spent, or its trial count reached); a fixed-configuration ablation (``fixed_from``) when every stage is
    recorded as a trial at its budget. A finished HPO needs nothing of SMAC: its journal is not replayed, nothing
    is trained. `run_dir` is the SMAC run folder the result names."""
    recs = stored_records(store, exp_name, approach.name)
    if not recs:
        return None
    if approach.fixed_from is not None:
        if {r.budget for r in recs} != set(range(1, approach.n_stages + 1)):
            return None
        return HPOResult(tuple(recs), dict(recs[-1].config), recs[-1].result.cost,
                         sum(r.result.env_steps_per_seed for r in recs), False, run_dir)
    if [r.index for r in recs] != list(range(len(recs))):
        return None
    settings = hpo_settings(approach, profile)
    spent = sum(r.result.env_steps for r in recs)
    reason = settings.stop_reason(spent, recs[-1].result.env_steps, len(recs))
    if not reason:
        return None
    best = incumbent_index([r.budget for r in recs], [r.result.status for r in recs], [r.result.cost for r in recs],
                           max(settings.budgets))
    return HPOResult(tuple(recs), None if best is None else dict(recs[best].config),
                     None if best is None else recs[best].result.cost, spent / settings.n_seeds,
                     reason == "env budget spent", run_dir)


def incumbent_row(trials: pd.DataFrame, top_budget: int) -> pd.Series | None:
    """The incumbent's row among one HPO's trials `trials` (in trial order; columns ``budget, status, cost``) by
    :func:`growlib.tuning.incumbent_index` on `top_budget`; None when no trial qualifies."""
    i = incumbent_index(trials["budget"].tolist(), trials["status"].tolist(), trials["cost"].astype(float).tolist(),
                        top_budget)
    return None if i is None else trials.iloc[i]


def stop_unpromoted(store: Store, exp_name: str, approach: str, before_bracket: int | None = None) -> int:
    """Mark ``stopped`` the runs of an HPO's trials that are still ``running`` (successive halving did not promote
    them): of the brackets before `before_bracket` (a later bracket never continues them), or of all (the HPO
    ended)."""
    df = hpo_trials(store, exp_name, approach)
    if before_bracket is not None:
        df = df[df["bracket"] < before_bracket]
    return store.stop_runs(k for ks in df["run_keys"] for k in json.loads(ks))
