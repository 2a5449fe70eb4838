"""Known answers for the numbers the study's findings are made of (issue 33, item 6): each test here fails when a
small plausible bug is planted in the code it covers (a wrong stage averaged, FLOPs counted n_envs times, one noise
seed for every growth, evaluation without VecNormalize, a run key that leaves a field out, a changed computation).

Numbers are worked out by hand from the inputs, never copied from a run, except the pinned tiny run's, which is
pinned per CPU kind as ``tests/test_train.py`` pins its tiny Ant run."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
import torch
from stable_baselines3 import PPO

from growlib import checkpoints, morph, shipping
from growlib import train as train_mod
from growlib.envs import make_env
from growlib.nets import Arch, GrowableMLP, training_env
from growlib.params import PPOParams
from growlib.replicate_analysis import final_scores
from growlib.specs import COMPUTATION_VERSION, EvalSpec, RunSpec, StageSpec
from growlib.train import train

ROOM, ANT = "Room-Random-10x10", "Ant"
# the tiny Ant run's batch of 24 does not divide its rollout of 64 on purpose (a partial minibatch per epoch)
pytestmark = pytest.mark.filterwarnings("ignore:You have specified a mini-batch size:UserWarning")

# --------------------------------------------------------------------------------------------- final scores


def _eval_rows(setting: str, approach: str, seed: int, stage: int, kind: str, returns: list[float]) -> list[dict]:
    return [{"setting": setting, "approach": approach, "seed": seed, "stage": stage, "kind": kind,
             "timestep": 128 * stage, "episode": i, "return": r, "forward": 2.0 * r} for i, r in enumerate(returns)]


def test_final_scores_are_the_last_stages_held_out_mean():
    """Runs of 1, 2 and 3 stages, each stage with held-out ('final') and periodic episodes: a run's score is the mean
    of its LAST stage's held-out returns only (averaging every stage's would give 4.5, 26.0 and -1.0)."""
    rows = (_eval_rows("a", "grown-d4", 0, 0, "final", [1.0, 3.0])  # 1 stage: 2.0
            + _eval_rows("a", "grown-d4", 0, 0, "periodic", [100.0])
            # 2 stages: stage 0's held-out mean 2.0 is not the score; stage 1's (10 + 20) / 2 = 15.0 is
            + _eval_rows("a", "grown-d4", 1, 0, "final", [1.0, 3.0])
            + _eval_rows("a", "grown-d4", 1, 1, "periodic", [-50.0, 70.0])
            + _eval_rows("a", "grown-d4", 1, 1, "final", [10.0, 20.0])
            # 3 stages: only stage 2's [-4, -6] -> -5.0
            + _eval_rows("b", "static-d4", 0, 0, "final", [7.0])
            + _eval_rows("b", "static-d4", 0, 1, "final", [0.0, 0.0])
            + _eval_rows("b", "static-d4", 0, 2, "final", [-4.0, -6.0])
            + _eval_rows("b", "static-d4", 0, 2, "periodic", [9.0]))
    evals = pd.DataFrame(rows).sample(frac=1.0, random_state=0)  # row order carries no meaning
    got = final_scores(evals).sort_values(["setting", "approach", "seed"]).reset_index(drop=True)
    want = pd.DataFrame({"setting": ["a", "a", "b"], "approach": ["grown-d4", "grown-d4", "static-d4"],
                         "seed": [0, 1, 0], "score": [2.0, 15.0, -5.0]})
    pd.testing.assert_frame_equal(got[want.columns.tolist()], want, check_dtype=False)
    forward = final_scores(evals, "forward").sort_values(["setting", "approach", "seed"])["score"].tolist()
    assert forward == [4.0, 30.0, -10.0]


# --------------------------------------------------------------------------------------------- one tiny wider Ant run

TINY_ANT = PPOParams.for_env(ANT, n_steps=32, n_envs=2, batch_size=24, n_epochs=3, normalize_env=True)
WIDTH = 16  # preprocessing and heads


def _wider_ant() -> RunSpec:
    """Three stages, two Net2Wider growths, 2 envs (so that a count per env step and one per vector step differ),
    a batch that does not divide the rollout (a partial minibatch per epoch); VecNormalize on."""
    return RunSpec.grown(ANT, Arch((8, 4)), "wider", 3, 128, TINY_ANT, evaluation=EvalSpec(128, 1, 2, horizon=20),
                         width=WIDTH)


class _Spy:
    """What the tiny run's growths and held-out evaluations see: the generator state and the noise each Net2Wider
    growth draws, and the first observations the policy gets in each stage's final (held-out) evaluation."""

    def __init__(self) -> None:
        self.growths: list[dict[str, Any]] = []
        self.heldout: list[np.ndarray] = []


@pytest.fixture(scope="module")
def wider_ant(tmp_path_factory) -> tuple[RunSpec, list[tuple[Path, Any, _Spy]]]:
    """The tiny run trained twice, in two fresh folders, with :class:`_Spy` watching."""
    mp = pytest.MonkeyPatch()
    real_wider, real_evaluator = morph.net2wider, train_mod.Evaluator
    spy: _Spy

    def net2wider(mlp: GrowableMLP, factor: int = 2, noise: float = morph.DEFAULT_NOISE,
                  generator: torch.Generator | None = None):
        state = None if generator is None else generator.get_state()
        grown, maps = real_wider(mlp, factor, noise, generator)
        again = None
        if state is not None:
            again = torch.Generator()
            again.set_state(state)
        plain, _ = real_wider(mlp, factor, 0.0, again)  # the same unit samples, no noise
        spy.growths.append({"state": state, "noise": [(a.weight - b.weight).detach().clone() for a, b in
                                                      zip(grown.layers, plain.layers, strict=True)]})
        return grown, maps

    class Evaluator(real_evaluator):  # type: ignore[misc,valid-type]
        def __call__(self, model: PPO, kind: str, timestep: int):
            if kind != "final":
                return super().__call__(model, kind, timestep)
            policy, real = model.policy, model.policy.obs_to_tensor
            seen: list[np.ndarray] = []
            policy.obs_to_tensor = lambda obs: (seen.append(np.array(obs)), real(obs))[1]
            try:
                return super().__call__(model, kind, timestep)
            finally:
                del policy.obs_to_tensor
                spy.heldout.append(seen[0])

    mp.setattr(morph, "net2wider", net2wider)
    mp.setattr(train_mod, "Evaluator", Evaluator)
    spec, out = _wider_ant(), []
    try:
        for i in range(2):
            spy = _Spy()
            root = tmp_path_factory.mktemp(f"wider_ant_{i}")
            out.append((root, train(spec, root, progress=False, tensorboard=False), spy))
    finally:
        mp.undo()
    return spec, out


def _linear_shapes(env: str, arch: Arch, width: int) -> list[tuple[int, int]]:
    """(in, out) of every Linear of the policy network (growlib.nets.NetSpec) of an Ant agent: preprocessing, the
    extractor, the policy head and its action layer, the value head and its value layer."""
    obs, actions = 27, 8
    assert env == ANT
    widths = [obs, width, *arch.sizes]
    body = list(zip(widths[:-1], widths[1:], strict=True))
    return body + [(arch.out, width), (width, actions), (arch.out, width), (width, 1)]


def _stage_flops_by_hand(spec: RunSpec, k: int, steps: int) -> int:
    """Matmul FLOPs of `steps` env steps of stage `k`, from its spec: every vector-env step one forward pass of
    n_envs rows (2*k*n per row per Linear(k, n)); every whole rollout of n_steps * n_envs samples one update of
    n_epochs passes over them, each sample a forward pass, the weight gradients (2*k*n) and the input gradients
    (2*k*n, none for the first layer, whose input needs no gradient)."""
    p = spec.params
    shapes = _linear_shapes(spec.stages[k].env, spec.archs[k], spec.width)
    fwd = sum(2 * a * b for a, b in shapes)  # per row
    bwd = sum(2 * a * b for a, b in shapes) + sum(2 * a * b for a, b in shapes[1:])
    rollout = (steps // p.n_envs) * p.n_envs * fwd
    updates = steps // (p.n_steps * p.n_envs)
    update = p.n_epochs * p.n_steps * p.n_envs * (fwd + bwd)
    return rollout + updates * update


def test_stage_flops_are_the_count_by_hand(wider_ant):
    spec, [(_, result, _), *_] = wider_ant
    assert [s.arch for s in result.stages] == [(8, 4), (16, 4), (32, 4)]
    for k, rec in enumerate(result.stages):
        steps = rec.step_end - rec.step_start
        assert steps == 128 and steps // (spec.params.n_steps * spec.params.n_envs) == 2
        assert rec.train_flops == _stage_flops_by_hand(spec, k, steps), k


def test_each_growth_of_a_run_draws_its_own_noise_and_a_rerun_the_same(wider_ant):
    _, [(_, first, a), (_, second, b)] = wider_ant
    assert len(a.growths) == len(b.growths) == 2  # two Net2Wider growths per run
    g1, g2 = a.growths
    assert g1["state"] is not None and g2["state"] is not None, "a growth drew from the default generator"
    assert not torch.equal(g1["state"], g2["state"]), "both growths of one run drew from the same seed"
    for g in a.growths:
        assert any(n.abs().sum() > 0 for n in g["noise"])  # noise 0.1: the split units differ
    for x, y in zip(a.growths, b.growths, strict=True):  # the same growth of the same run: the same noise
        assert torch.equal(x["state"], y["state"])
        assert all(torch.equal(n, m) for n, m in zip(x["noise"], y["noise"], strict=True))
    assert first.final_return == second.final_return


def test_net2wider_noise_comes_from_its_generator():
    mlp = GrowableMLP(6, (5, 3))
    grown = [morph.net2wider(mlp, 2, 0.1, torch.Generator().manual_seed(s))[0] for s in (1, 1, 2)]
    weights = [torch.cat([layer.weight.flatten() for layer in g.layers]) for g in grown]
    assert torch.equal(weights[0], weights[1]) and not torch.equal(weights[0], weights[2])


def test_held_out_evaluation_sees_the_normalised_observations(wider_ant):
    """With ``normalize_env`` (Ant), the policy in every stage's final evaluation gets the held-out envs' first
    observations normalised by the training VecNormalize's statistics as saved with that stage's checkpoint."""
    spec, [(root, result, spy), *_] = wider_ant
    assert len(spy.heldout) == len(result.stages)
    for k, (rec, seen) in enumerate(zip(result.stages, spy.heldout, strict=True)):
        raw = np.stack([make_env(ANT, "heldout", spec.seed, i, k).reset()[0]
                        for i in range(spec.evaluation.final_episodes)])
        venv = training_env(ANT, spec.params, spec.seed, k)
        try:
            checkpoints.load_normalization(root / rec.checkpoint, venv)
            want = venv.normalize_obs(raw)
        finally:
            venv.close()
        assert not np.allclose(seen, raw), f"stage {k}: raw observations"
        np.testing.assert_array_equal(seen, want.astype(seen.dtype))


# --------------------------------------------------------------------------------------------- run keys

EXEMPT: dict[str, str] = {}
"""Fields of a run spec that are documented as not changing results, with the reason, and so not in its key. None
today: ``EvalSpec.horizon`` leaves the key only at its default None (old keys stay valid) and is walked from there
to a value; the device a run trains on is an argument of ``train``, not a spec field."""

# another valid value for fields the generic rules below cannot change validly
_OTHER: dict[str, Any] = {
    "RunSpec.stages[0].env": "Room-Monster-10x10",
    "RunSpec.stages[1].env": "Room-Monster-10x10",
    "RunSpec.stages[1].grow": "deeper",
    "RunSpec.widen_factor": 3,
    "RunSpec.width": 32,
    "EvalSpec.horizon": 50,
    "RunSpec.chars_input": "sparse",  # the same network, rounded differently: other results, another key
    "RunSpec.stages[0].grow": None,  # the first stage never grows: no other value is valid
}


def _base() -> RunSpec:
    params = PPOParams.for_env(ROOM, n_steps=64, n_envs=2, batch_size=32, n_epochs=2)
    return RunSpec(Arch((16, 16)), (StageSpec(ROOM, 128), StageSpec(ROOM, 128, "wider")), params,
                   evaluation=EvalSpec(128, 2, 3))


def _other(path: str, value: Any) -> Any:
    """Another valid value of field `path` holding `value`."""
    if path in _OTHER:
        return _OTHER[path]
    if isinstance(value, bool):
        return not value
    if isinstance(value, int):
        return value + 1
    if isinstance(value, float):
        return value / 2 if value > 0 else 0.1
    raise AssertionError(f"no other value for {path} = {value!r}: add one to _OTHER (or to EXEMPT, with the reason)")


def _variants(obj: Any, path: str) -> list[tuple[str, Any]]:
    """(field path, `obj` with that one field changed) for every leaf field of the dataclass `obj`, nested
    dataclasses (EvalSpec, PPOParams, Arch) and the tuple of stages included; a stage more or fewer, too."""
    out = []
    for f in dataclasses.fields(obj):
        value, here = getattr(obj, f.name), f"{path}.{f.name}"
        if dataclasses.is_dataclass(value):
            name = type(value).__name__ if type(value).__name__ in ("EvalSpec", "PPOParams") else here
            out += [(p, dataclasses.replace(obj, **{f.name: v})) for p, v in _variants(value, name)]
        elif f.name == "stages":
            for i, stage in enumerate(value):
                for p, v in _variants(stage, f"{here}[{i}]"):
                    out.append((p, dataclasses.replace(obj, stages=(*value[:i], v, *value[i + 1:]))))
            out.append((f"{here}: one more", dataclasses.replace(obj, stages=(*value, value[-1]))))
            out.append((f"{here}: one fewer", dataclasses.replace(obj, stages=value[:1])))
        elif f.name == "sizes":
            out.append((f"{here}[0]", dataclasses.replace(obj, sizes=(value[0] * 2, *value[1:]))))
            out.append((f"{here}: one more layer", dataclasses.replace(obj, sizes=(*value, value[-1]))))
        elif here in EXEMPT:
            continue
        elif here in _OTHER and _OTHER[here] == value:
            continue  # no other valid value
        else:
            out.append((here, dataclasses.replace(obj, **{f.name: _other(here, value)})))
    return out


def test_every_field_that_changes_results_changes_the_run_key():
    base = _base()
    variants = _variants(base, "RunSpec")
    leaves = {p for p, _ in variants}
    for cls in (RunSpec, EvalSpec, PPOParams, StageSpec):  # every field of every class was walked (or exempted)
        name = "RunSpec.stages[1]" if cls is StageSpec else cls.__name__
        for f in dataclasses.fields(cls):
            if f.name not in ("arch", "stages", "evaluation", "params"):
                assert f"{name}.{f.name}" in leaves or f"{name}.{f.name}" in EXEMPT, f"{name}.{f.name} not walked"
    keys = {base.key}
    for path, spec in variants:
        assert spec != base and spec.key != base.key, f"{path} changes the run but not its key"
        keys.add(spec.key)
    assert len(keys) == len(variants) + 1  # no two changes collide either


# --------------------------------------------------------------------------------------------- a pinned tiny run

# The result of one tiny Net2Wider MiniHack run at the current COMPUTATION_VERSION, per CPU kind
# (`shipping.machine()["cpu"]`), beside tests/test_train.py's pinned tiny Ant run (Net2Deeper) and by the same rule:
# a commit that changes it must bump growlib.specs.COMPUTATION_VERSION and then update these pins. Made on the AMD EPYC
# VM on 2026-12-18; the Intel Xeon kinds have no pin yet (add theirs from a run of this test at a commit whose Ant pin
# passes there).
PINNED_WIDER_ROOM = {
    "AMD EPYC": {"version": 2, "final_return": -1.945, "param_sum": 10.0657},
}


def test_a_known_tiny_wider_minihack_run_is_unchanged_or_the_version_bumped(tmp_path):
    cpu = shipping.machine()["cpu"]
    if cpu not in PINNED_WIDER_ROOM:
        pytest.skip(f"no pin for this CPU kind {cpu!r}: run this test at a commit whose pins pass and add its result")
    pinned = PINNED_WIDER_ROOM[cpu]
    spec = RunSpec.grown(ROOM, Arch((8, 8)), "wider", 2, 128, PPOParams.for_env(
        ROOM, n_steps=64, n_envs=1, batch_size=32, n_epochs=2), evaluation=EvalSpec(128, 1, 2), width=16)
    result = train(spec, tmp_path, progress=False, tensorboard=False)
    assert [s.arch for s in result.stages] == [(8, 8), (16, 8)]
    model = PPO.load(tmp_path / result.stages[-1].checkpoint, device="cpu")
    got = {"version": COMPUTATION_VERSION, "final_return": round(result.final_return, 4),
           "param_sum": round(float(sum(p.detach().double().sum() for p in model.policy.parameters())), 4)}
    assert got == pinned, (
        f"a tiny Net2Wider run's result is {got}, pinned {pinned} for {cpu!r}: if this commit changes what runs "
        "compute, bump COMPUTATION_VERSION and update PINNED_WIDER_ROOM; if it should not, it is a regression")
