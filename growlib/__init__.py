"""growlib: growing PPO feature extractors (Net2DeeperNet / Net2WiderNet) tuned by
size-as-fidelity multi-fidelity HPO. See README.md for the study built on it.

Importing growlib registers the study's environments with gymnasium (``growlib/<name>-v0``,
see :mod:`growlib.envs`); that needs gymnasium only, not torch or stable-baselines3. Without gymnasium (a
torch-only GPU machine, ``benchmarks/gpu_check.py``) nothing is registered and the pure-torch networks of
:mod:`growlib.nets` and the morphisms of :mod:`growlib.morph` still import."""

try:
    import gymnasium  # noqa: F401
except ModuleNotFoundError as missing:
    if missing.name != "gymnasium":  # gymnasium is there but broken: say so
        raise
else:
    from growlib import envs  # noqa: F401 - registers the gymnasium ids on import

__version__ = "0.1.0"
