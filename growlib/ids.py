"""Stable identities: the one hash behind configuration ids and run keys."""

from __future__ import annotations

import hashlib
import json
from typing import Any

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
