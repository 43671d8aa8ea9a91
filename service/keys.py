"""Content keys: the SHA-256 of canonical JSON, the one hash every job, trial and spec uses.

Canonical JSON sorts keys, drops insignificant white space and refuses NaN, so two dicts that
mean the same thing hash the same, whatever their key order (docs/architecture.md, "Content keys").
"""

from __future__ import annotations

import hashlib
import json
from typing import Any


def canonical_json(obj: Any) -> str:
    """``obj`` as canonical JSON: sorted keys, no spaces, NaN refused (ValueError)."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False)


def content_key(obj: Any) -> str:
    """The hex SHA-256 of ``obj``'s canonical JSON."""
    return hashlib.sha256(canonical_json(obj).encode()).hexdigest()
