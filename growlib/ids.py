"""Stable identities: the one hash behind configuration ids and run keys."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from typing import Any

import numpy as np

ID_DIGITS = 16
"""Hex digits of sha256 kept in an id (64 bits: no collision among the study's few 10^5 ids)."""


def canonical_json(obj: Any) -> str:
    """JSON with sorted keys and no whitespace: equal values give equal text."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"))


def digest(text: str) -> str:
    """The first :data:`ID_DIGITS` hex digits of sha256 over `text` (UTF-8)."""
    return hashlib.sha256(text.encode()).hexdigest()[:ID_DIGITS]


def stable_id(obj: Any) -> str:
    """The id of a JSON value: :func:`digest` of its :func:`canonical_json`."""
    return digest(canonical_json(obj))


def plain_value(value: Any) -> Any:
    """A ConfigSpace value as a JSON type (ConfigSpace returns numpy scalars for categoricals)."""
    if isinstance(value, np.generic):
        return value.item()
    return value


def plain_config(config: Mapping[str, Any]) -> dict[str, Any]:
    """A configuration (a ConfigSpace ``Configuration`` or a mapping) as a plain, key-sorted dict of JSON types."""
    return {k: plain_value(v) for k, v in sorted(dict(config).items())}


def config_id(config: Mapping[str, Any]) -> str:
    """Stable id of a configuration: :func:`stable_id` of its plain form (the checkpoint of a configuration's
    runs and its rows in the store are found by it)."""
    return stable_id(plain_config(config))
