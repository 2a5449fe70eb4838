"""growlib: growing PPO feature extractors (Net2DeeperNet / Net2WiderNet) tuned by
size-as-fidelity multi-fidelity HPO. See README.md for the study built on it.

Importing growlib registers the study's environments with gymnasium (``growlib/<name>-v0``,
see :mod:`growlib.envs`); that needs gymnasium only, not torch or stable-baselines3."""

from growlib import envs  # noqa: F401 - registers the gymnasium ids on import

__version__ = "0.1.0"
