"""One entry for every reader: a format name (or ``'auto'``, from the file name) to the list
of packings in a file (one per frame)."""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import Any

from vctg_sim.packing.jammed import Packing

__all__ = ["FORMATS", "guess_format", "read_packings"]

#: format name -> (module, reader) of :mod:`vctg_sim.formats`
FORMATS = {
    "npz": ("arrays", "read_npz"),
    "csv": ("arrays", "read_csv"),
    "lammps-dump": ("lammps", "read_lammps_dump"),
    "lammps-data": ("lammps", "read_lammps_data"),
    "gsd": ("gsd_files", "read_gsd"),
    "extxyz": ("extxyz", "read_extxyz"),
}

#: file-name endings that name a format (``'auto'``)
_SUFFIXES = {
    ".npz": "npz",
    ".csv": "csv",
    ".dump": "lammps-dump",
    ".lammpstrj": "lammps-dump",
    ".data": "lammps-data",
    ".lmp": "lammps-data",
    ".gsd": "gsd",
    ".xyz": "extxyz",
    ".extxyz": "extxyz",
}


def guess_format(path: Path | str) -> str:
    """The format of ``path`` from its name (``.gz`` is looked through); ValueError naming
    the file if the name does not say."""
    p = Path(path)
    suffixes = [s.lower() for s in p.suffixes]
    if suffixes and suffixes[-1] == ".gz":
        suffixes = suffixes[:-1]
    fmt = _SUFFIXES.get(suffixes[-1]) if suffixes else None
    if fmt is None:
        raise ValueError(
            f"{p}: cannot tell the format from the file name; give it ({', '.join(FORMATS)})"
        )
    return fmt


def read_packings(path: Path | str, fmt: str = "auto", **options: Any) -> list[Packing]:
    """Every frame of ``path`` as a :class:`~vctg_sim.packing.Packing` (or
    :class:`~vctg_sim.formats.contact_network.ForceNetwork`), read by the reader of
    ``fmt`` (a key of :data:`FORMATS`, or ``'auto'``); ``options`` go to that reader (and
    on to :func:`~vctg_sim.formats.arrays.packing_from_arrays`)."""
    if fmt == "auto":
        fmt = guess_format(path)
    if fmt not in FORMATS:
        raise ValueError(f"format must be 'auto' or one of {', '.join(FORMATS)}, got {fmt!r}")
    module, reader = FORMATS[fmt]
    fn = getattr(importlib.import_module(f"vctg_sim.formats.{module}"), reader)
    out = fn(path, **options)
    return list(out) if isinstance(out, (list, tuple)) else [out]
