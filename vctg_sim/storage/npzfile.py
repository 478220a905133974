"""Reproducible ``.npz`` files: the same arrays give the same bytes.

``numpy.savez`` stamps every zip member with the current time, so two runs that compute
identical arrays still write files with different checksums.  :func:`write_npz` writes
the same format (``numpy.load`` reads it unchanged) with a fixed member timestamp
(:data:`ZIP_EPOCH`, the earliest a zip can hold) and members in the given order,
atomically through :func:`vctg_theory.fileio.atomic_write` (so the file also gets the
user's umask).
"""

from __future__ import annotations

import zipfile
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from vctg_theory.array_types import ArrayLike
from vctg_theory.fileio import atomic_write

__all__ = ["write_npz", "ZIP_EPOCH"]

#: the fixed timestamp of every zip member (the zip format's earliest date)
ZIP_EPOCH = (1980, 1, 1, 0, 0, 0)


def _write_members(fh, arrays: dict, compress: bool) -> None:
    method = zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED
    with zipfile.ZipFile(fh, mode="w", compression=method, allowZip64=True) as zf:
        for name, value in arrays.items():
            info = zipfile.ZipInfo(f"{name}.npy", date_time=ZIP_EPOCH)
            info.compress_type = method
            info.external_attr = 0o644 << 16
            with zf.open(info, "w", force_zip64=True) as member:
                np.lib.format.write_array(member, np.asanyarray(value), allow_pickle=False)


def write_npz(path: Path | str, arrays: Mapping[str, ArrayLike], compress: bool = False) -> None:
    """``arrays`` (name -> array-like; names without ``.npy``) -> ``path`` as an npz file,
    byte-reproducible, atomically.  ``compress``: deflate (as ``numpy.savez_compressed``).
    Object arrays are refused (``ValueError``), as ``numpy.load(allow_pickle=False)``
    could not read them back."""
    for name in arrays:
        if not isinstance(name, str) or not name or "/" in name:
            raise ValueError(f"array names must be non-empty strings without '/', got {name!r}")
    atomic_write(path, lambda fh: _write_members(fh, arrays, compress))
