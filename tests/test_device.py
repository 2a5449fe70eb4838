"""The run setting ``device`` without a GPU: every public path accepts it and puts its tensors there, checked on
the CPU and, where torch allows, on ``meta`` (it stands in for a GPU: mixing a meta and a CPU tensor raises, as
mixing CUDA and CPU tensors does); ``device`` is no part of a run's identity and ``device="cpu"`` changes nothing;
``growlib.nets`` / ``growlib.morph`` import with torch alone; ``benchmarks/gpu_check.py`` runs here on the CPU."""

from __future__ import annotations

import dataclasses
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from stable_baselines3 import PPO

from growlib import experiments as ex
from growlib import runner, trials
from growlib.envs import make_vec_env
from growlib.morph import grow_agent
from growlib.nets import Arch, build_ppo, extractor_mlp
from growlib.params import PPOParams
from growlib.perf import DEVICES, resolve_device, rollout_flops_per_step, update_flops
from growlib.specs import EvalSpec, RunSpec, StageSpec
from growlib.study import Study
from growlib.train import train

pytestmark = pytest.mark.filterwarnings("ignore:You are trying to run PPO on the GPU")  # SB3, for meta

ROOT = Path(__file__).resolve().parents[1]
ROOM = "Room-Random-10x10"
META = torch.device("meta")
TINY = {"n_steps": 16, "n_envs": 1, "batch_size": 16, "n_epochs": 1}
CONFIG = {"learning_rate": 3e-4, "ent_coef": 0.0, "n_epochs": 5, "batch_size": 64}

# Run before any growlib import in a subprocess: the GPU machine has torch but none of these.
TORCH_ONLY = """
import importlib.abc, sys
BLOCKED = {"gymnasium", "stable_baselines3", "nle", "minihack", "smac", "ConfigSpace", "mujoco", "distributed"}
class Blocked(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ModuleNotFoundError(f"No module named {name!r} (blocked by the test)", name=name)
sys.meta_path.insert(0, Blocked())
"""


def _torch_only(code: str, timeout: int = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", TORCH_ONLY + code], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout)


def _on(tensors, device: torch.device) -> bool:
    tensors = list(tensors)
    return len(tensors) > 0 and all(t.device.type == device.type for t in tensors)


def _adam_moments(model: PPO) -> list[torch.Tensor]:
    return [t for s in model.policy.optimizer.state.values() for k, t in s.items() if k != "step"]


# --- resolving the setting -------------------------------------------------------------------------------------


def test_resolve_device():
    assert DEVICES == ("auto", "cpu", "cuda")
    assert resolve_device() == resolve_device("cpu") == torch.device("cpu")
    assert resolve_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    assert resolve_device(META) == META  # a torch.device passes as is
    for bad in ("gpu", "CUDA", "", "cuda:0", None):
        with pytest.raises(ValueError, match=r"^unknown device .*; valid: auto, cpu, cuda$") as err:
            resolve_device(bad)  # type: ignore[arg-type]
        assert "\n" not in str(err.value)
    if not torch.cuda.is_available():  # SB3 would silently train on the CPU instead
        with pytest.raises(RuntimeError, match="sees no CUDA GPU"):
            resolve_device("cuda")


# --- building, growing, loading, counting on a device -----------------------------------------------------------


@pytest.mark.parametrize("env_name", [ROOM, "Ant"])
@pytest.mark.parametrize("device", ["cpu", META], ids=["cpu", "meta"])
def test_build_ppo_puts_the_networks_on_the_device(env_name, device):
    model = build_ppo(env_name, Arch.static(2, 16), PPOParams.for_env(env_name, **TINY), width=16, device=device)
    policy, want = model.policy, torch.device(device)
    assert policy.device.type == want.type and _on(policy.parameters(), want)
    obs = np.zeros((3, *policy.observation_space.shape), dtype=np.float32)
    with torch.no_grad():
        x, _ = policy.obs_to_tensor(obs)  # observations move to the policy's device
        features = policy.extract_features(x)  # Room: the embedding lookup on the device
        latent_pi, latent_vf = policy.mlp_extractor(features)
        out = [x, features, policy.action_net(latent_pi), policy.value_net(latent_vf)]
    assert _on(out, want) and features.shape == (3, 16)


def _meta_agent(arch: Arch) -> PPO:
    """A Room agent on meta with Adam state. Moving CPU -> meta makes new parameter tensors (CPU -> CUDA keeps
    them), so SB3's optimizer, built before the move, is rebuilt over the moved parameters; then one Adam step."""
    model = build_ppo(ROOM, arch, PPOParams.for_env(ROOM, **TINY), width=16, device=META)
    policy = model.policy
    policy.optimizer = policy.optimizer_class(policy.parameters(), lr=3e-4, **policy.optimizer_kwargs)
    for p in policy.parameters():
        p.grad = torch.zeros_like(p)
    policy.optimizer.step()
    return model


@pytest.mark.parametrize("op", ["deeper", "wider"])
def test_grow_agent_keeps_parameters_and_adam_state_on_the_device(op):
    model = _meta_agent(Arch((16, 16)))
    report = grow_agent(model, op, 2, 0.1, torch.Generator().manual_seed(0))
    policy = model.policy
    assert report.after == (Arch((16, 16, 16)) if op == "deeper" else Arch((32, 16)))
    assert extractor_mlp(model).arch == report.after and _on(policy.parameters(), META)
    opt_params = [p for g in policy.optimizer.param_groups for p in g["params"]]
    assert {id(p) for p in opt_params} == {id(p) for p in policy.parameters()}
    assert _on(_adam_moments(model), META)  # carried (wider: remapped) on the device
    for p, state in policy.optimizer.state.items():
        assert state["exp_avg"].shape == state["exp_avg_sq"].shape == p.shape
        assert state["step"].item() == 1  # the step counter stays a CPU scalar, as Adam keeps it
    with torch.no_grad():
        x, _ = policy.obs_to_tensor(np.zeros((2, 21, 79), dtype=np.float32))
        assert _on([policy.extract_features(x)], META)


def test_checkpoints_load_onto_the_device(tmp_path):
    """SB3 checkpoints are device-independent: ``PPO.load(..., device=device)`` maps the parameters and the Adam
    state onto `device`. (Not on meta: SB3 builds the policy and its optimizer on the CPU and moves the policy,
    which on meta, unlike CUDA, makes new parameter tensors that the loaded optimizer state does not belong to.)"""
    model = build_ppo(ROOM, Arch.static(1, 16), PPOParams.for_env(ROOM, **TINY), width=16)
    model.learn(16)
    model.save(tmp_path / "a.zip")
    loaded = PPO.load(tmp_path / "a.zip", env=make_vec_env(ROOM, 1), device=torch.device("cpu"))
    assert _on(loaded.policy.parameters(), torch.device("cpu")) and len(_adam_moments(loaded)) > 0


def test_train_builds_and_loads_on_the_resolved_device(tmp_path, monkeypatch):
    """train() resolves `device` once and hands that very device to build_ppo (stage 1) and PPO.load (stage 2)."""
    import growlib.train as train_module

    device, seen = torch.device("cpu"), []
    monkeypatch.setattr(train_module, "resolve_device", lambda d: device if d == "auto" else pytest.fail(d))
    build, load = train_module.build_ppo, train_module.PPO.load

    def spy(fn, what):
        def call(*args, **kwargs):
            seen.append((what, kwargs["device"]))
            return fn(*args, **kwargs)
        return call

    monkeypatch.setattr(train_module, "build_ppo", spy(build, "build"))
    monkeypatch.setattr(train_module.PPO, "load", spy(load, "load"))
    spec = RunSpec.grown(ROOM, Arch.static(1, 16), "deeper", 2, 16, PPOParams.for_env(ROOM, **TINY),
                         evaluation=EvalSpec(every=512, episodes=1, final_episodes=1), width=16)
    assert train(spec, tmp_path, progress=False, tensorboard=False, device="auto").status == "ok"
    assert [w for w, _ in seen] == ["build", "load"] and all(d is device for _, d in seen)


def test_flop_accounting_on_the_device():
    """The FLOP counts move their stand-in observations to the model's device (meta: same counts as the CPU).
    Meta tensors have no values, so torch.distributions' argument checks are switched off for that; Ant, as the
    Room embedding's backward (a bincount, whose output size depends on values) has no meta kernel."""
    params = PPOParams.for_env("Ant", **TINY)
    cpu = build_ppo("Ant", Arch.static(2, 16), params, width=16)
    meta = build_ppo("Ant", Arch.static(2, 16), params, width=16, device=META)
    validate = torch.distributions.Distribution._validate_args
    torch.distributions.Distribution.set_default_validate_args(False)
    try:
        counts = [(update_flops(m), rollout_flops_per_step(m)) for m in (meta, cpu)]
    finally:
        torch.distributions.Distribution.set_default_validate_args(validate)
    assert counts[0] == counts[1] and counts[0][0] > 0


# --- the setting through the pipeline -------------------------------------------------------------------------


def test_device_is_not_part_of_a_run_key():
    assert "device" not in {f.name for f in dataclasses.fields(RunSpec)}
    exp = ex.experiment("deeper-room-random")
    approach, profile = exp.approach("grown-d2"), ex.get_profile("ci")
    fns = [trials.TrialFunction(approach, profile, "runs", device=d) for d in DEVICES]
    keys = {tuple(spec.key for spec, _ in fn.runs(CONFIG, 2)) for fn in fns}
    assert len(keys) == 1
    assert pickle.loads(pickle.dumps(fns[2])) == fns[2] and fns[2].device == "cuda"  # Dask ships it as is
    assert trials.TrialFunction(approach, profile, "runs").device == "cpu"
    with pytest.raises(ValueError, match="unknown device 'gpu'"):
        trials.TrialFunction(approach, profile, "runs", device="gpu")
    with pytest.raises(ValueError, match="unknown device 'gpu'"):  # before any HPO starts
        runner.run_matrix(["deeper-room-random"], Study.of("ci"), device="gpu")


def _tiny_spec() -> RunSpec:
    params = PPOParams.for_env(ROOM, n_steps=64, n_envs=2, batch_size=64, n_epochs=2)
    stages = (StageSpec(ROOM, 128), StageSpec(ROOM, 128, "deeper"), StageSpec(ROOM, 128, "wider"))
    return RunSpec(Arch((16, 16)), stages, params, evaluation=EvalSpec(every=512, episodes=1, final_episodes=1),
                   width=16)


def _params(path: Path) -> list[torch.Tensor]:
    return [p.detach() for p in PPO.load(path, device="cpu").policy.parameters()]


def test_a_tiny_run_on_an_explicit_cpu_is_bit_identical_to_the_default(tmp_path):
    """Build, evaluate, dormancy, FLOPs, checkpoint, load, grow (deeper, wider) with device="cpu" passed: the
    same run folder key and exactly the same results as with the default."""
    spec = _tiny_spec()
    a = train(spec, tmp_path / "a", progress=False, tensorboard=False)
    b = train(spec, tmp_path / "b", progress=False, tensorboard=False, device="cpu")
    assert a.key == b.key and a.status == b.status == "ok"
    timing = {"wall_s": 0.0, "steps_per_s": 0.0, "checkpoint_sha256": None}  # time; zips carry their write time
    assert [dataclasses.replace(s, **timing) for s in a.stages] == [dataclasses.replace(s, **timing) for s in b.stages]
    assert a.episodes == b.episodes and a.dormant == b.dormant and a.final_return == b.final_return
    for s in a.stages:
        pa, pb = _params(tmp_path / "a" / s.checkpoint), _params(tmp_path / "b" / s.checkpoint)
        assert len(pa) == len(pb) and all(torch.equal(x, y) for x, y in zip(pa, pb, strict=True))


# --- without SB3, and the GPU check on the CPU -----------------------------------------------------------------


def test_nets_and_morph_import_with_torch_alone():
    done = _torch_only("""
import torch, growlib.nets, growlib.morph
from growlib.chars import CharsEncoder
from growlib.nets import Arch, GrowableMLP
enc, mlp = CharsEncoder((21, 79), 8), GrowableMLP(8, (8, 8))
x = mlp(enc(torch.zeros(2, 21, 79)))
grown, _ = growlib.morph.net2wider(growlib.morph.net2deeper(mlp), 2, 0.0)
torch.testing.assert_close(grown(enc(torch.zeros(2, 21, 79))), x, rtol=1e-5, atol=1e-6)
print("imported:", sorted(m for m in sys.modules if m.split(".")[0] in BLOCKED))
""")
    assert done.returncode == 0, done.stderr
    assert "imported: []" in done.stdout


def test_gpu_check_quick_runs_on_the_cpu_with_torch_alone():
    """Parts 1 and 2 of benchmarks/gpu_check.py, small, on the CPU, where SB3 & co. do not import (part 3
    then says it is skipped)."""
    done = _torch_only("""
import runpy
sys.argv = ["benchmarks/gpu_check.py", "--device", "cpu", "--quick"]
runpy.run_path("benchmarks/gpu_check.py", run_name="__main__")
""")
    assert done.returncode == 0, done.stdout + done.stderr
    out = done.stdout
    assert "[FAIL]" not in out and "all checks passed" in out
    assert out.count("[ok] Net2DeeperNet") == 4 and out.count("[ok] Net2WiderNet") == 3
    assert "[ok] embedding backward" in out and "env steps/s" in out
    assert "skipped: stable_baselines3 (ModuleNotFoundError)" in out and "part 3 skipped" in out


def _gpu_check():
    import importlib.util

    spec = importlib.util.spec_from_file_location("gpu_check", ROOT / "benchmarks" / "gpu_check.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)  # type: ignore[union-attr]
    return module


def test_gpu_check_fails_when_a_morphism_does_not_preserve(monkeypatch, capsys):
    gpu_check = _gpu_check()
    exact = gpu_check.net2deeper

    def off_by_a_bit(mlp):
        grown = exact(mlp)
        with torch.no_grad():
            grown.layers[-1].bias.add_(1e-6)
        return grown

    monkeypatch.setattr(gpu_check, "net2deeper", off_by_a_bit)
    assert gpu_check.main(["--device", "cpu", "--quick", "--skip-hpo"]) == 1
    out = capsys.readouterr().out
    assert out.count("[FAIL] Net2DeeperNet") == 4 and "FAILED: Net2DeeperNet" in out


def test_recorded_observations_are_real_room_screens():
    with np.load(ROOT / "benchmarks" / "data" / "room_obs.npz") as d:
        chars, env = d["chars"], str(d["env"])
    assert env == ROOM and chars.dtype == np.uint8 and chars.shape == (512, 21, 79)
    assert (chars == ord("@")).sum(axis=(1, 2)).min() == 1  # the agent on every screen
    assert len(np.unique(chars.reshape(len(chars), -1), axis=0)) > 100


@pytest.mark.slow
def test_gpu_check_with_the_hpo_part_on_the_cpu():
    """All three parts, the tiny ci HPO included (minutes here), on the CPU."""
    done = subprocess.run([sys.executable, "benchmarks/gpu_check.py", "--device", "cpu", "--quick"], cwd=ROOT,
                          capture_output=True, text=True, timeout=1800)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "part 3 ran" in done.stdout and "[ok] grow_agent wider" in done.stdout
