"""A result computed once and kept as a JSON file: :func:`cached_json` returns the stored
record or computes, stores (atomically) and returns it; :func:`cache_key` names a record by
the parameters it depends on (a short hash, part of the file name)."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from vctg_theory.fileio import write_json

__all__ = ["cached_json", "cache_key", "jsonable"]


def jsonable(x: object) -> list | int | float | bool | str:
    """``json.dumps`` fallback: numpy arrays -> lists, numpy scalars -> Python scalars;
    TypeError naming the type otherwise."""
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return x.item()
    raise TypeError(f"not JSON-serialisable: {type(x).__name__}")


def cached_json(path: Path | str, fn: Callable[[], dict[str, Any]]) -> dict[str, Any]:
    """The JSON record stored at ``path``, or ``fn()`` (a dict of JSON-able values, numpy
    arrays included) written there atomically (folders made) and returned as read back --
    the same types whether computed now or reused (arrays become lists, non-finite floats
    ``None``)."""
    path = Path(path)
    if path.exists():
        return json.loads(path.read_text())
    out = json.loads(json.dumps(fn(), default=jsonable))
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json(path, out)
    return out


def cache_key(*parts: object) -> str:
    """12 hex digits of the SHA-1 of ``parts`` as sorted-key JSON (``str`` for anything
    else): equal parameters give equal keys across processes and sessions."""
    return hashlib.sha1(json.dumps(parts, sort_keys=True, default=str).encode()).hexdigest()[:12]
