"""Files: atomic writes and JSON-safe conversion -- the one home of both for the project
(the kernel cache here, packings, ensembles and scene outputs in :mod:`vctg_sim`)."""

from __future__ import annotations

import json
import math
import os
import tempfile

import numpy as np

__all__ = ["atomic_write", "atomic_write_text", "write_json", "to_jsonable"]


def _umask() -> int:
    # os.umask can only be read by setting it; restore at once (single-threaded use).
    old = os.umask(0)
    os.umask(old)
    return old


def atomic_write(path, writer) -> None:
    """Write ``path`` atomically: ``writer(fh)`` fills a binary temp file ``.tmp-*`` in the
    same directory, which is fsynced and ``os.replace``d onto ``path`` (removed on failure).

    The file gets the permissions an ordinary ``open(path, "w")`` would (``0o666 & ~umask``);
    ``mkstemp``'s private 0600 would otherwise leak into results meant to be shared."""
    path = os.fspath(path)
    d = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(dir=d, prefix=".tmp-", suffix=os.path.splitext(path)[1])
    try:
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as fh:
            writer(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_text(path, text: str) -> None:
    """``text`` (UTF-8) -> ``path``, atomically."""
    atomic_write(path, lambda fh: fh.write(text.encode("utf-8")))


def to_jsonable(x):
    """Nested dicts/lists/tuples of numpy and Python scalars/arrays -> plain JSON types.

    Non-finite floats become ``None`` (JSON has no NaN); dict keys become strings."""
    if isinstance(x, dict):
        return {str(k): to_jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [to_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return to_jsonable(x.tolist())
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(float(x)) else None
    if isinstance(x, complex):
        return {"re": to_jsonable(x.real), "im": to_jsonable(x.imag)}
    return x


def write_json(path, obj) -> None:
    """``obj`` -> ``path`` as indented JSON (via :func:`to_jsonable`), atomically."""
    atomic_write_text(path, json.dumps(to_jsonable(obj), indent=2) + "\n")
