"""growlib: growing PPO feature extractors (Net2DeeperNet / Net2WiderNet) tuned by
size-as-fidelity multi-fidelity HPO. See README.md for the study built on it."""

__version__ = "0.1.0"
