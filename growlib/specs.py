"""What determines a run (:class:`RunSpec`, its stages and evaluation protocol) and what it returns
(:class:`RunResult`); the run key is the hash of the spec and :data:`COMPUTATION_VERSION`."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

from growlib import checks
from growlib.chars import CHAR_CHANNELS, check_chars_input
from growlib.envs import HELDOUT_EPISODES, env_spec
from growlib.ids import canonical_json, digest
from growlib.morph import DEFAULT_NOISE, GROWTH_OPS
from growlib.nets import Arch, check_fits, default_width
from growlib.params import PPOParams
from growlib.store import DormantRecord, EpisodeRecord, StageRecord

COMPUTATION_VERSION = 2
"""What a run computes, beyond its spec: part of every run key. Bump it in any commit that changes a run's
results for the same spec (``tests/test_train.py::test_a_known_tiny_run_is_unchanged_or_the_version_bumped``
pins a tiny run's result to it). 1: up to 9548595. 2: the thesis's protocol as written (issue 12: SB3's
defaults, VecNormalize on Ant, Eq. 4.1 reward, MiniHack timeouts truncate) and fused Adam with denormals
flushed (issue 13)."""


@dataclass(frozen=True)
class StageSpec:
    """One stage of a run."""

    env: str
    """Environment trained on during the stage."""
    steps: int
    """Env steps of the stage (SB3 rounds up to whole rollouts of n_steps * n_envs)."""
    grow: str | None = None
    """Growth op (``deeper`` / ``wider``) applied at the stage's start; None for no growth."""

    def __post_init__(self) -> None:
        env_spec(self.env)  # one clear error listing the valid names
        checks.integer("StageSpec", "steps", self.steps, 1)
        if self.grow is not None and self.grow not in GROWTH_OPS:
            raise ValueError(f"StageSpec.grow must be None or one of {', '.join(GROWTH_OPS)}; got {self.grow!r}")


@dataclass(frozen=True)
class EvalSpec:
    """The evaluation protocol."""

    every: int = 25_000
    """Periodic evaluation interval in env steps (also one at step 0)."""
    episodes: int = 10
    """Episodes per periodic evaluation (evaluation seed stream)."""
    final_episodes: int = HELDOUT_EPISODES
    """Episodes of the final evaluation after each stage (fixed held-out levels)."""
    horizon: int | None = None
    """Most env steps of an evaluation episode (None: the env's own limit, the protocol). The ci and small
    profiles cap Ant's 1000-step episodes, whose evaluations otherwise cost more env steps than training there."""

    def __post_init__(self) -> None:
        for name in ("every", "episodes", "final_episodes"):
            checks.integer("EvalSpec", name, getattr(self, name), 1)
        if self.horizon is not None:
            checks.integer("EvalSpec", "horizon", self.horizon, 1)

    def key_fields(self) -> dict[str, Any]:
        """The fields in a run key: all of them, less a ``horizon`` of None (the field came after runs were keyed and
        shipped; omitting its default keeps those keys valid)."""
        fields = asdict(self)
        if self.horizon is None:
            del fields["horizon"]
        return fields


_IN_FEATURES = {"minihack": CHAR_CHANNELS * 21 * 79, "mujoco": 27}
"""Input width of the preprocessing's Linear: MiniHack's 21x79 chars, 2 channels each; Ant's 27-dim observation."""
_N_ACTIONS = 8  # MiniHack's 8 compass directions; Ant's 8 joint torques


def _n_params(env: str, arch: Arch, width: int) -> int:
    """Parameters of the policy network of `env` around `arch`, `width` wide (:class:`growlib.nets.NetSpec`): the
    preprocessing's Linear, the extractor, the policy and value heads; MiniHack's 256 x 2 char table and Ant's
    log-std add a few more (a lower bound, for :func:`growlib.nets.check_fits`)."""
    widths = (_IN_FEATURES[env_spec(env).kind], width, *arch.sizes)
    body = sum(a * b + b for a, b in zip(widths[:-1], widths[1:], strict=True))
    head = arch.out * width + width  # one hidden layer, as many for the policy as for the value
    return body + 2 * head + (width * _N_ACTIONS + _N_ACTIONS) + (width + 1)


@dataclass(frozen=True)
class RunSpec:
    """Everything that determines a run; its identity is the hash of its canonical JSON."""

    arch: Arch
    """Extractor architecture of the first stage."""
    stages: tuple[StageSpec, ...]
    """The stages in order."""
    params: PPOParams
    """PPO hyperparameters."""
    seed: int = 0
    """PPO seed (network init, sampling, env seed streams)."""
    evaluation: EvalSpec = field(default_factory=EvalSpec)
    """Evaluation protocol."""
    widen_factor: int = 2
    """Net2WiderNet factor."""
    widen_noise: float = DEFAULT_NOISE
    """Net2WiderNet symmetry-breaking noise."""
    width: int | None = None
    """Preprocessing / head width (None: the protocol's, see :func:`growlib.nets.default_width`)."""
    chars_input: str = "dense"
    """MiniHack's input layer (:data:`growlib.chars.CHARS_INPUTS`): ``dense`` (every screen position) or ``sparse``
    (only where the screen varies: the same network, rounded differently). Ant has none and takes only ``dense``."""

    def __post_init__(self) -> None:
        own = "RunSpec"
        checks.instance(own, "arch", self.arch, Arch)
        checks.instance(own, "params", self.params, PPOParams)
        checks.instance(own, "evaluation", self.evaluation, EvalSpec)
        if not isinstance(self.stages, tuple) or not self.stages:
            raise ValueError(f"RunSpec.stages must be a non-empty tuple of StageSpec, got {self.stages!r}")
        for s in self.stages:
            checks.instance(own, "stages[i]", s, StageSpec)
        checks.integer(own, "seed", self.seed, 0)
        checks.integer(own, "widen_factor", self.widen_factor, 2)
        checks.real(own, "widen_noise", self.widen_noise, 0.0)
        if self.width is not None:
            checks.integer(own, "width", self.width, 1)
        kinds = {env_spec(s.env).kind for s in self.stages}
        if len(kinds) > 1:
            raise ValueError(f"all stages of a run must use one environment family, got {sorted(kinds)}")
        if self.stages[0].grow is not None:
            raise ValueError("the first stage cannot grow (there is nothing trained to grow yet)")
        if check_chars_input(self.chars_input) != "dense" and kinds != {"minihack"}:
            raise ValueError(f"RunSpec.chars_input {self.chars_input!r} is for MiniHack runs; "
                             f"{self.stages[0].env} has no chars input")
        _ = self.archs  # validates that every growth is possible
        self._check_fits()

    def _check_fits(self) -> None:
        """One clear error when the run's largest network cannot be trained in this machine's memory."""
        env = self.stages[0].env
        width = self.width if self.width is not None else default_width(env)
        arch = max(self.archs, key=lambda a: _n_params(env, a, width))
        what = (f"RunSpec.width={width} (extractor {arch.sizes} at its largest, {env})" if self.width is not None
                else f"RunSpec.arch {arch.sizes} at its largest (width {width}, {env})")
        check_fits(what, _n_params(env, arch, width))

    @property
    def archs(self) -> tuple[Arch, ...]:
        """Extractor architecture during each stage."""
        out = [self.arch]
        for s in self.stages[1:]:
            a = out[-1]
            out.append(a.deeper() if s.grow == "deeper" else a.wider(self.widen_factor) if s.grow else a)
        return tuple(out)

    @property
    def total_steps(self) -> int:
        """Env steps over all stages (before SB3's rounding to whole rollouts)."""
        return sum(s.steps for s in self.stages)

    def to_json(self) -> str:
        """Canonical JSON (sorted keys, no whitespace) of the fields that identify the run, less a ``chars_input``
        of ``dense`` (the field came after runs were keyed and shipped; omitting its default keeps those keys)."""
        fields = {**asdict(self), "evaluation": self.evaluation.key_fields()}
        if self.chars_input == "dense":
            del fields["chars_input"]
        return canonical_json(fields)

    @property
    def key(self) -> str:
        """The run's identity: sha256 of the computation version and its canonical JSON (seed included),
        16 hex digits."""
        return digest(f"v{COMPUTATION_VERSION}:{self.to_json()}")

    @classmethod
    def grown(
        cls,
        envs: str | list[str],
        arch: Arch,
        op: str | None,
        n_stages: int,
        steps_per_stage: int,
        params: PPOParams,
        **kwargs: Any,
    ) -> RunSpec:
        """`n_stages` stages of `steps_per_stage`, growing by `op` before every stage but the
        first; `envs` is one env name or one per stage (a curriculum). `op=None` keeps the
        network static across stages (multi-fidelity without growth)."""
        names = [envs] * n_stages if isinstance(envs, str) else list(envs)
        if len(names) != n_stages:
            raise ValueError(f"need one env per stage: {n_stages} stages, {len(names)} envs")
        stages = tuple(StageSpec(e, steps_per_stage, op if i else None) for i, e in enumerate(names))
        return cls(arch=arch, stages=stages, params=params, **kwargs)


@dataclass(frozen=True)
class RunResult:
    """The outcome of training a run up to some stage."""

    key: str
    """Run identity."""
    status: str
    """``ok`` (trained up to the requested stage) or ``diverged``."""
    stages: tuple[StageRecord, ...]
    """Recorded stages (0..upto-1, or up to the divergence)."""
    episodes: tuple[tuple[EpisodeRecord, ...], ...]
    """Evaluation episodes of each recorded stage."""
    dormant: tuple[tuple[DormantRecord, ...], ...]
    """Dormancy of each recorded stage's extractor layers at its periodic evaluations."""
    final_return: float
    """Mean held-out return after the last requested stage (worst return if diverged)."""

    @property
    def cost(self) -> float:
        """The thesis's cost: -(mean final evaluation return); lower is better."""
        return -self.final_return

    @property
    def env_steps(self) -> int:
        """Env steps of the recorded stages."""
        return sum(s.step_end - s.step_start for s in self.stages)
