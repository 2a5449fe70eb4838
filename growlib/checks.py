"""Checks of values at growlib's boundary: one clear, one-line ``ValueError`` naming the field, the value
and the valid range, raised when a spec is built (before any run folder or store row exists).

Used by the frozen dataclasses' ``__post_init__`` (:class:`growlib.nets.PPOParams`,
:class:`growlib.specs.RunSpec` / ``StageSpec`` / ``EvalSpec``) and the search-space check of a
configuration (:func:`check_config`).
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping
from typing import Any

from ConfigSpace import ConfigurationSpace

from growlib.ids import plain_value


def _is_int(value: Any) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def _is_real(value: Any) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def integer(owner: str, name: str, value: Any, lo: int | None = None, hi: int | None = None) -> None:
    """`value` is an int (not a bool, not a float such as 2.0) in [lo, hi]."""
    if not _is_int(value) or (lo is not None and value < lo) or (hi is not None and value > hi):
        bounds = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
        raise ValueError(f"{owner}.{name} must be an integer {bounds}, got {value!r}")


def real(owner: str, name: str, value: Any, lo: float | None = None, hi: float | None = None, *,
         lo_open: bool = False, hi_open: bool = False) -> None:
    """`value` is a finite real number in the interval given by lo / hi (open where said)."""
    bad = not _is_real(value) or not math.isfinite(value)
    if not bad and lo is not None:
        bad = value <= lo if lo_open else value < lo
    if not bad and hi is not None:
        bad = value >= hi if hi_open else value > hi
    if bad:
        left = "(" if lo_open else "["
        right = ")" if hi_open else "]"
        span = f"in {left}{lo}, {hi}{right}" if lo is not None and hi is not None else (
            f"{'>' if lo_open else '>='} {lo}" if lo is not None else f"{'<' if hi_open else '<='} {hi}")
        raise ValueError(f"{owner}.{name} must be a finite number {span}, got {value!r}")


def flag(owner: str, name: str, value: Any) -> None:
    """`value` is a bool."""
    if not isinstance(value, bool):
        raise ValueError(f"{owner}.{name} must be True or False, got {value!r}")


def instance(owner: str, name: str, value: Any, kind: type) -> None:
    """`value` is a `kind`."""
    if not isinstance(value, kind):
        raise ValueError(f"{owner}.{name} must be a {kind.__name__}, got {type(value).__name__} {value!r}")


def check_config(config: Mapping[str, Any], space: ConfigurationSpace, complete: bool = True) -> None:
    """Raise one clear ValueError if `config` is not a configuration of `space`: an unknown name, a value
    outside its range or choices, or (when `complete`) a missing name."""
    names = list(space.keys())
    unknown = sorted(set(config) - set(names))
    if unknown:
        raise ValueError(f"config has names outside the search space: {unknown}; valid: {', '.join(names)}")
    for name in names:
        if name not in config:
            if complete:
                raise ValueError(f"config lacks {name!r} (the search space tunes {', '.join(names)})")
            continue
        hp, value = space[name], plain_value(config[name])
        if isinstance(value, bool) or not hp.legal_value(value):
            where = f"choices {list(hp.choices)}" if hasattr(hp, "choices") else f"range [{hp.lower}, {hp.upper}]"
            raise ValueError(f"config {name}={value!r} is outside the search space ({where})")
