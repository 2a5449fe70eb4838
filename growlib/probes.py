"""What a run's recorded evaluations do not show: its final policy played three ways on the same held-out levels.

Every recorded evaluation plays the policy's deterministic action (a categorical policy's argmax), as SB3's
``EvalCallback`` does by default and the thesis authors' code does; PPO trains, and acts by, the distribution.
Where that distribution stays near uniform, the two can disagree widely, and neither says what a policy that
learned nothing would score on the same levels. A probe plays a shipped run's final checkpoint (in this machine's
runs folder: checkpoints are not shipped) on `levels` held-out levels of the run's last stage, one episode each
(the first ``final_episodes`` of them are the levels its final evaluation recorded):

- ``deterministic``: the recorded evaluations' policy; its first levels must give the recorded rows again, bit for
  bit (``matches_record``: a check that the checkpoint is the run's and the replay exact);
- ``stochastic``: actions drawn from the policy's distribution (a seeded ``torch.Generator``);
- ``uniform``: the uniform random policy (a seeded ``numpy.random.Generator``);

and the mean entropy of the policy's distribution on every observation each mode acted on, beside the uniform
policy's (ln of the action count). One level is one paired unit: :func:`table` compares the modes' solved levels by
the exact McNemar test and gives each share its Wilson interval. Shipped per run as
``probes/<setting>/<arm>/seed<N>/`` beside the replication's runs (``levels.csv`` and a MANIFEST naming the run key
it probed); a probe of a key that is not the run's current one is stale and left out. ``python -m growlib.probes
run|table --exp room`` is the command line.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pandas as pd
import torch
from stable_baselines3 import PPO

from growlib import archive, prose, shipping
from growlib.checkpoints import final_checkpoint, load_normalization
from growlib.envs import is_minihack, make_env
from growlib.evaluation import Actor, Evaluator, Normalize, normalizer, policy_actor, policy_entropy, uniform_actor
from growlib.nets import training_env
from growlib.perf import configure_torch, fast_numerics
from growlib.replications import ReplicationRun, replication, runs
from growlib.ship import COMPARED, EVALUATION_ORDER
from growlib.stats import mcnemar_exact_p, mean_t_ci, share_wilson_ci
from growlib.study import Study

MODES: tuple[str, ...] = ("deterministic", "stochastic", "uniform")
"""How a probe plays the levels: the policy's argmax (what every evaluation records), a draw from its
distribution, and the uniform random policy."""
PROBES = "probes"
"""The folder of a replication's shipped probes, beside its settings' folders."""
LEVEL_COLUMNS: tuple[str, ...] = ("mode", "level", "level_seed", "return", "length", "status")
"""The columns of a probe's ``levels.csv``: one row per mode and level (``level_seed``: the seed NetHack generated
the level from, the same in every mode)."""


def applies(run: ReplicationRun) -> bool:
    """Whether a probe describes the run: a MiniHack run, whose levels are solved or not (an Ant episode is not)."""
    return is_minihack(run.spec.stages[-1].env)


def probe_dir(study: Study, exp: str, label: str) -> Path:
    """Where the probe of run `label` of replication `exp` is shipped."""
    return archive.shipped_dir(study, exp) / PROBES / label


def final_policy(run: ReplicationRun, study: Study) -> tuple[PPO, Normalize | None, Path]:
    """The run's final checkpoint in the runs folder of `study`, loaded on the CPU, with its observation
    normalization (None where the run does not normalize) and the checkpoint's path."""
    spec = run.spec
    path = final_checkpoint(study.runs_dir, study.store.stages(spec.key).values())
    if path is None or not path.is_file():
        raise FileNotFoundError(f"{run.label}: no final checkpoint of run {spec.key} in {study.runs_dir} "
                                "(checkpoints are not shipped: probe a run on the machine that trained it)")
    model = PPO.load(str(path), device="cpu")
    normalize = None
    if spec.params.normalize_env:  # the training VecNormalize's statistics, frozen, as the final evaluation had
        venv = training_env(spec.stages[-1].env, spec.params, spec.seed, stage=len(spec.stages) - 1)
        load_normalization(path, venv)
        normalize = normalizer(venv)
        venv.close()
    return model, normalize, path


def probe(run: ReplicationRun, study: Study, levels: int | None = None, seed: int = 0,
          ) -> tuple[pd.DataFrame, dict[str, Any]]:
    """Play the run's final policy on `levels` held-out levels of its last stage (default: the scale profile's
    ``probe_levels``) in every mode of :data:`MODES` (draws seeded by `seed`); the rows (:data:`LEVEL_COLUMNS`) and
    what the MANIFEST records: the stage, the mean entropy of the policy (nats) on every observation each mode acted
    on, the uniform policy's (ln of the action count), and whether the deterministic mode gave the recorded final
    rows again, and the torch threads it played on (the run's)."""
    spec = run.spec
    k, episodes = len(spec.stages) - 1, spec.evaluation.final_episodes
    levels = study.profile.probe_levels if levels is None else levels
    if levels < episodes:
        raise ValueError(f"a probe plays at least the {episodes} recorded held-out levels, got levels={levels}")
    before, threads = torch.get_num_threads(), archive.shipped_run_threads(study, run.exp, run.label)
    configure_torch(threads)  # as the run trained
    fast_numerics()  # as in the training process that recorded the final evaluation
    try:
        df, entropy, space = _play_modes(run, study, levels, seed)
    finally:
        torch.set_num_threads(before)
    n_actions = getattr(space, "n", None)
    return df, {"stage": k, "entropy": entropy, "uniform_entropy": None if n_actions is None else
                float(np.log(n_actions)), "matches_record": _matches_record(run, study, df, k, episodes),
                "torch_threads": threads}


def _play_modes(run: ReplicationRun, study: Study, levels: int, seed: int,
                ) -> tuple[pd.DataFrame, dict[str, float], gym.Space]:
    """:func:`probe`'s episodes: the rows, the mean policy entropy per mode, and the action space."""
    spec = run.spec
    k = len(spec.stages) - 1
    model, normalize, _ = final_policy(run, study)
    rows, entropy = [], {}
    probe_env = make_env(spec.stages[k].env)
    space = probe_env.action_space
    probe_env.close()
    actors = {"deterministic": policy_actor(model),
              "stochastic": policy_actor(model, torch.Generator().manual_seed(seed)),
              "uniform": uniform_actor(space, np.random.default_rng(seed))}
    for mode in MODES:
        # a fresh evaluator per mode: every reset of a held-out env draws the stream's next level, and every mode
        # plays the same levels (the first ones: those the final evaluation recorded), so levels pair the modes
        with Evaluator(spec.stages[k].env, "heldout", spec.seed, k, levels, normalize,
                       spec.evaluation.horizon) as play:
            seen: list[tuple[float, int]] = []  # (mean entropy, observations) of each step's batch
            episodes_played = play.play(_measuring(actors[mode], model, seen), mode, model.num_timesteps)
            level_seeds = [env.episode_seed for env in play.envs]
        entropy[mode] = sum(h * n for h, n in seen) / sum(n for _, n in seen)
        rows += [(mode, e.episode, s, e.ret, e.length, e.status) for e, s in zip(episodes_played, level_seeds,
                                                                                   strict=True)]
    df = pd.DataFrame(rows, columns=list(LEVEL_COLUMNS))
    if df.groupby("level")["level_seed"].nunique().max() != 1:
        raise RuntimeError(f"{run.label}: the probe's modes played different levels")  # the pairing the tests need
    return df, entropy, space


def _measuring(act: Actor, model: PPO, seen: list[tuple[float, int]]) -> Actor:
    """`act`, recording in `seen` the mean entropy of `model`'s policy on each batch of observations it acts on."""
    def measured(batch: np.ndarray) -> np.ndarray:
        seen.append((policy_entropy(model, batch), len(batch)))
        return act(batch)

    return measured


def _matches_record(run: ReplicationRun, study: Study, df: pd.DataFrame, k: int, episodes: int) -> bool:
    """Whether the deterministic mode's first `episodes` levels give the shipped run's final rows of stage `k`
    again, bit for bit (return, length, status)."""
    shipped = archive.shipped_dir(study, run.exp) / run.label / "evaluations.csv"
    recorded = pd.read_csv(shipped, float_precision="round_trip")
    recorded = recorded[(recorded["kind"] == "final") & (recorded["stage"] == k)].sort_values(EVALUATION_ORDER)
    replayed = df[(df["mode"] == "deterministic") & (df["level"] < episodes)].sort_values("level")
    compared = [c for c in COMPARED if c not in EVALUATION_ORDER]  # return, length, status
    return len(recorded) == episodes and all(
        list(recorded[c]) == list(replayed[c]) for c in compared)


def ship_probe(run: ReplicationRun, study: Study, levels: int | None = None, seed: int = 0) -> Path:
    """Probe the run (:func:`probe`) and ship it to :func:`probe_dir`: ``levels.csv`` and a MANIFEST (the run key,
    levels, seed, stage, entropies, the record check, commit, machine)."""
    df, meta = probe(run, study, levels, seed)

    def fill(tmp: Path) -> dict[str, Any]:
        df.to_csv(tmp / "levels.csv", index=False, float_format="%.17g")
        return {"name": replication(run.exp).name, "scale": study.scale, "label": run.label, "run_key": run.spec.key,
                "levels": int(df["level"].nunique()), "seed": seed, **meta, "commit": shipping.commit(),
                "machine": shipping.machine(), "shipped": shipping.now()}

    return shipping.write_folder(probe_dir(study, run.exp, run.label), fill)


def probe_manifests(study: Study, exp: str = "room") -> list[dict[str, Any]]:
    """The MANIFEST of every shipped probe of replication `exp` (its files checked), with a ``stale`` flag: the run
    key it probed is not the run's current one."""
    keys = {r.label: r.spec.key for r in runs(study.profile, exp=exp)}
    root = archive.shipped_dir(study, exp) / PROBES
    out = []
    for path in sorted(root.glob(f"*/*/seed*/{shipping.MANIFEST}")):
        m = shipping.read_manifest(path.parent, check=True)
        out.append({**m, "stale": keys.get(m["label"]) != m["run_key"]})
    return out


def table(study: Study, exp: str = "room", confidence: float = 0.95) -> pd.DataFrame:
    """One row per current shipped probe and mode: the levels, the mean return with Student's t interval, the share
    of levels solved with its Wilson interval, the exact McNemar test (paired by level) against the uniform policy
    and against the deterministic policy, the mean policy entropy beside the uniform policy's, and the record check."""
    rows = []
    for m in probe_manifests(study, exp):
        if m["stale"]:
            continue
        df = pd.read_csv(Path(m["path"]) / "levels.csv")
        solved = {mode: (g.sort_values("level")["status"] == "success").to_numpy() for mode, g in df.groupby("mode")}
        for mode in MODES:
            share = share_wilson_ci(solved[mode], confidence)
            ret = mean_t_ci(df.loc[df["mode"] == mode, "return"], confidence)
            rows.append({
                "label": m["label"], "mode": mode, "levels": len(solved[mode]),
                "mean_return": ret.point, "mean_return_t_lo": ret.lo, "mean_return_t_hi": ret.hi,
                "solved_share": share.point, "solved_wilson_lo": share.lo, "solved_wilson_hi": share.hi,
                "mcnemar_p_vs_uniform": np.nan if mode == "uniform" else mcnemar_exact_p(solved[mode],
                                                                                         solved["uniform"]),
                "mcnemar_p_vs_deterministic": np.nan if mode == "deterministic" else mcnemar_exact_p(
                    solved[mode], solved["deterministic"]),
                "policy_entropy": np.nan if mode == "uniform" else m["entropy"][mode],
                "uniform_entropy": m["uniform_entropy"], "matches_record": m["matches_record"],
                "commit": m["commit"][:7], "cpu": m["machine"]["cpu"],
            })
    return pd.DataFrame(rows)


PAGE_HEADER = ("| run | argmax: levels solved [Wilson 95%], mean return [t 95%] | sampled from the policy "
               "| uniform random policy (the same levels) | exact McNemar p against the uniform policy (argmax / "
               "sampled) | policy entropy on the states visited (argmax / sampled; uniform: ln 8 = 2.08 nats) |"
               "\n|---|---|---|---|---|---|")
"""The head of the pages' table of probes (:func:`page_rows`; docs/results.md)."""


def page_rows(probes: pd.DataFrame) -> dict[str, str]:
    """The rows of :data:`PAGE_HEADER`'s table by run label, from :func:`table`: per mode the share of levels solved
    with its Wilson interval (in %) and the mean return with its t interval, the exact McNemar test's p against the
    uniform policy by the argmax and sampled from, then the policy's entropy under each (:mod:`growlib.prose`'s
    numbers)."""
    def num(x: float) -> str:
        return prose.number(x, 2)

    out = {}
    for label, run in probes.groupby("label", sort=False):
        by = run.set_index("mode")
        cells = [f"{r.solved_share:.0%} [{100 * r.solved_wilson_lo:.1f}, {100 * r.solved_wilson_hi:.1f}], "
                 f"{num(r.mean_return)} [{num(r.mean_return_t_lo)}, {num(r.mean_return_t_hi)}]"
                 for r in (by.loc[mode] for mode in MODES)]
        p = " / ".join(prose.p_value(by.loc[mode, "mcnemar_p_vs_uniform"]) for mode in ("deterministic", "stochastic"))
        entropy = f"{by.loc['deterministic', 'policy_entropy']:.2f} / {by.loc['stochastic', 'policy_entropy']:.2f}"
        out[label] = f"| `{label}` | {' | '.join(cells)} | {p} | {entropy} |"
    return out


def versus_uniform(probes: pd.DataFrame, alpha: float = 0.05) -> pd.DataFrame:
    """Per run and policy mode (``deterministic``, ``stochastic``), how its levels solved compare with the uniform
    random policy's on the same levels: ``fewer`` or ``more`` where the exact McNemar test (paired by level) gives
    p < `alpha`, else ``not distinguishable``; with the share solved and the policy's entropy."""
    uniform = probes[probes["mode"] == "uniform"].set_index("label")["solved_share"]
    rows = []
    for r in probes[probes["mode"] != "uniform"].itertuples():
        side = "fewer" if r.solved_share < uniform[r.label] else "more"
        rows.append({"label": r.label, "mode": r.mode, "solved_share": r.solved_share,
                     "uniform_share": uniform[r.label], "policy_entropy": r.policy_entropy,
                     "versus_uniform": side if r.mcnemar_p_vs_uniform < alpha else "not distinguishable"})
    return pd.DataFrame(rows)


def summary_line(probes: pd.DataFrame, alpha: float = 0.05) -> str:
    """The pages' one-sentence account of :func:`table`: of the runs probed, how many solve fewer, more and not
    distinguishably many levels than the uniform random policy (and its share, where the levels are the same for
    every run), by their argmax and sampled from, and the range of the policy entropy of those whose argmax solves
    fewer (``tests/test_docs.py`` checks the README holds it)."""
    vs = versus_uniform(probes, alpha)
    runs_probed, levels = vs["label"].nunique(), int(probes["levels"].iloc[0])

    def n(mode: str) -> pd.Series:
        return vs.loc[vs["mode"] == mode, "versus_uniform"].value_counts()

    det, sto = n("deterministic"), n("stochastic")
    worse = vs[(vs["mode"] == "deterministic") & (vs["versus_uniform"] == "fewer")]["policy_entropy"]
    entropy = (f" The {len(worse)} whose argmax solves fewer act from distributions of entropy {worse.min():.2f}-"
               f"{worse.max():.2f} nats (uniform: {probes['uniform_entropy'].iloc[0]:.2f})." if len(worse) else "")
    uniform = probes.loc[probes["mode"] == "uniform", ["solved_share", "solved_wilson_lo", "solved_wilson_hi"]]
    u = uniform.drop_duplicates().iloc[0]
    chance = (f" (it solves {u.solved_share:.0%} [Wilson 95%: {100 * u.solved_wilson_lo:.1f}, "
              f"{100 * u.solved_wilson_hi:.1f}] of them)" if len(uniform.drop_duplicates()) == 1 else "")
    return (f"Of the {runs_probed} final policies probed on {levels} held-out levels each, by their argmax "
            f"{det.get('fewer', 0)} solve fewer levels than the uniform random policy on the same levels{chance}, "
            f"{det.get('more', 0)} more and {det.get('not distinguishable', 0)} are not distinguishable from it; "
            f"sampled from, {sto.get('fewer', 0)} fewer, {sto.get('more', 0)} more and "
            f"{sto.get('not distinguishable', 0)} not distinguishable (exact McNemar tests paired by level, "
            f"p < {alpha:g}).{entropy}")


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m growlib.probes run|table [--exp room] [--scale full] [--labels ...] [--markdown]``: probe and ship
    every current shipped run whose final checkpoint is here and whose probe is missing or stale (or the `labels`),
    or print the table of the shipped probes (`--markdown`: as the pages' rows, :func:`page_rows`)."""
    ap = argparse.ArgumentParser(prog="python -m growlib.probes", description=__doc__.splitlines()[0])
    ap.add_argument("action", choices=["run", "table"])
    ap.add_argument("--exp", default="room", help="the replication: ant | room")
    ap.add_argument("--scale", default="full")
    ap.add_argument("--labels", default=None, help="comma-separated runs to probe (again), e.g. a/static-d4/seed0")
    ap.add_argument("--levels", type=int, default=None, help="held-out levels per mode (default: the scale's)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the stochastic and uniform draws")
    ap.add_argument("--markdown", action="store_true",
                    help="table: print the pages' Markdown rows and their one-sentence summary")
    args = ap.parse_args(argv)
    try:
        study = Study.of(args.scale)
        all_runs = {r.label: r for r in runs(study.profile, exp=args.exp)}
        labels = [x for x in args.labels.split(",") if x] if args.labels else None
        unknown = sorted(set(labels or []) - set(all_runs))
        if unknown:
            raise ValueError(f"no {replication(args.exp).name} run {unknown}; "
                             f"`python -m growlib.replicate list --exp {args.exp}` names them")
        shipped = {m["label"] for m in archive.run_manifests(study, exp=args.exp) if not m["stale"]}
        not_shipped = sorted(set(labels or []) - shipped)
        if not_shipped:
            raise ValueError(f"{not_shipped} not shipped as this code runs it: a probe needs the shipped record")
        if not any(applies(r) for r in all_runs.values()):
            raise ValueError(f"{replication(args.exp).name} is not a MiniHack replication: a probe counts levels "
                             "solved (--exp room)")
    except ValueError as e:
        print(f"{ap.prog}: error: {e}", file=sys.stderr)
        return 2
    if args.action == "table":
        out = table(study, args.exp)
        if out.empty:
            print(f"[probes] no current probe of {replication(args.exp).name} at scale={study.scale}")
        else:
            print("\n".join([PAGE_HEADER, *page_rows(out).values(), "", summary_line(out)]) if args.markdown
                  else out.to_string(index=False))
        return 0
    if labels is None:
        probed = {m["label"] for m in probe_manifests(study, args.exp) if not m["stale"]}
        labels = [label for label in all_runs if label in shipped and label not in probed]
    failed = 0
    for label in labels:
        try:
            path = ship_probe(all_runs[label], study, args.levels, args.seed)
        except (FileNotFoundError, ValueError) as e:
            print(f"[probes] skipped {e}", file=sys.stderr)
            failed += 1
            continue
        replay = "exact" if json.loads((path / shipping.MANIFEST).read_text())["matches_record"] else "DIFFERS"
        print(f"[probes] {label} -> {path} (the recorded levels replayed: {replay})")
    return 1 if failed and args.labels else 0


if __name__ == "__main__":
    raise SystemExit(main())
