"""An ensemble of packings made elsewhere: files read through :mod:`vctg_sim.formats`,
checked, and saved as the toolkit's own packing files so that a scene measures them exactly
as it measures the packings it jams.

The user's files are only read.  Every file is read and validated before anything is
written, so a bad file (one line naming it and its frame) leaves no partial ensemble behind.
The folder's ``manifest.json`` records each source file's path, size and SHA-256, the
format and the reader options; a rerun with the same sources reuses the saved packings, and
a folder holding another ensemble (a jammed one, or other sources) is refused, never
overwritten.

Shapes and units are those of the readers: positions ``[n, dim]`` in the file's length
unit (times ``length_scale``), energies with ``eps = 1``.
"""

from __future__ import annotations

import glob
import hashlib
import json
import os
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vctg_sim.ensemble.jammed_ensemble import MANIFEST_NAME, packing_path
from vctg_sim.formats.dispatch import read_packings
from vctg_sim.packing.jammed import Packing
from vctg_theory.fileio import write_json

__all__ = ["ImportedEnsemble", "import_ensemble", "source_files", "IMPORT_KIND"]

#: the ``kind`` of an imported ensemble's manifest
IMPORT_KIND = "vctg.ImportedEnsemble"


@dataclass
class ImportedEnsemble:
    """``packings`` (the usable ones, in source order), their saved ``paths``, ``rejected``
    (``(source, frame, why)`` of the packings left out), ``warnings`` (one line each, as
    recorded while reading) and ``sources`` (the files read)."""

    packings: list
    paths: list
    rejected: list = field(default_factory=list)
    warnings: list = field(default_factory=list)
    sources: list = field(default_factory=list)
    reused: bool = False


def source_files(patterns: str | Sequence[str], base: Path) -> list[Path]:
    """The files matched by ``patterns`` (globs, relative to ``base`` unless absolute), each
    pattern's matches sorted, in pattern order, without repeats; ValueError naming a pattern
    that matches nothing."""
    out, seen = [], set()
    for pat in patterns:
        full = pat if os.path.isabs(pat) else str(base / pat)
        hits = sorted(glob.glob(full, recursive=True))
        files = [Path(h) for h in hits if Path(h).is_file()]
        if not files:
            raise ValueError(
                f"ensemble.files: {pat!r} matches no file (looked in {base}); give paths "
                "relative to the scene file's folder, or absolute ones"
            )
        for f in files:
            key = f.resolve()
            if key not in seen:
                seen.add(key)
                out.append(key)
    return out


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _usable(p: Packing, dim: int, n: int, max_residual: float) -> str | None:
    """Why ``p`` cannot be measured as a jammed packing, or None."""
    if p.dim != dim:
        return f"{p.dim}D, the scene is {dim}D"
    if p.n != n:
        return f"{p.n} grains, the scene says n = {n}"
    if not np.isfinite(p.force_residual) or p.force_residual > max_residual:
        return (
            f"force-balance residual {p.force_residual:.3g} > ensemble.max_residual = "
            f"{max_residual:g} (set ensemble.relax = true to re-minimise)"
        )
    if not p.rigid or (np.isfinite(p.energy) and not p.energy > 0.0):
        return "not rigid (too few contacts for a jammed solid)"
    return None


def import_ensemble(
    patterns: str | Sequence[str],
    out_dir: Path | str,
    *,
    dim: int,
    n: int,
    packings: int,
    fmt: str = "auto",
    base: Path | None = None,
    max_residual: float = 1e-6,
    reader_options: dict | None = None,
    progress: bool = True,
) -> ImportedEnsemble:
    """Read the packings of the files matching ``patterns`` (every frame one packing),
    validate them, and save the first ``packings`` usable ones in ``out_dir`` as
    ``packing_00000.npz``, ...

    ``dim``, ``n``: what the scene expects (a packing of another dimension or size is
    refused); ``fmt``: a ``vctg_sim.formats.dispatch.FORMATS`` name or ``'auto'``; ``base``:
    the folder relative patterns start from (default: the working directory);
    ``max_residual``: the largest force-balance residual (relative to the mean contact
    force) a packing may have to be measured, the others are listed in ``rejected``;
    ``reader_options``: keyword arguments of the reader (``relax``, ``length_scale``,
    ``unit_box``, ``diameters_by_type``, ...).

    Raises ValueError (one line naming the file) for unreadable or invalid files and when
    fewer than two usable packings remain.
    """
    out = Path(out_dir)
    base = Path.cwd() if base is None else Path(base)
    options = dict(reader_options or {})
    files = source_files(patterns, base)
    sources = [{"file": str(f), "bytes": f.stat().st_size, "sha256": _sha256(f)} for f in files]
    record = {
        "kind": IMPORT_KIND,
        "format": fmt,
        "dim": dim,
        "n": n,
        "packings": packings,
        "max_residual": max_residual,
        "reader_options": {k: options[k] for k in sorted(options)},
        "sources": sources,
    }
    manifest = out / MANIFEST_NAME
    if manifest.exists():
        try:
            old = json.loads(manifest.read_text())
        except (OSError, ValueError):
            raise ValueError(
                f"{manifest}: unreadable manifest; delete the folder {out} or choose another "
                "output folder"
            ) from None
        if (
            old.get("kind") != IMPORT_KIND
            or {k: v for k, v in old.items() if k not in ("used", "rejected", "warnings")} != record
        ):
            raise ValueError(
                f"{out}: holds another ensemble ({old.get('kind', 'jammed')}, other sources or "
                "options); choose another output folder or delete it"
            )
        paths = [out / name for name in old["used"]]
        if all(p.exists() for p in paths):
            return ImportedEnsemble(
                packings=[Packing.load(p) for p in paths],
                paths=paths,
                rejected=[tuple(r) for r in old["rejected"]],
                warnings=list(old["warnings"]),
                sources=[str(f) for f in files],
                reused=True,
            )
    # read and check everything before writing anything
    usable, rejected, notes = [], [], []
    for f in files:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            frames = read_packings(f, fmt, **options)
        notes += [f"{f}: {w.message}" for w in caught]
        for k, p in enumerate(frames):
            why = _usable(p, dim, n, max_residual)
            if why is None:
                usable.append(p)
            else:
                rejected.append((str(f), k, why))
        if progress:
            print(f"import: {f.name}: {len(frames)} frame(s)", flush=True)
    usable = usable[:packings]
    if len(usable) < 2:
        detail = f"; first refused: {rejected[0][0]} frame {rejected[0][1]}: {rejected[0][2]}"
        raise ValueError(
            f"ensemble.files: {len(usable)} usable packing(s) in {len(files)} file(s), need "
            f">= 2{detail if rejected else ''}"
        )
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for k, p in enumerate(usable):
        path = packing_path(out, k)
        p.save(path)
        paths.append(path)
    write_json(
        manifest,
        {
            **record,
            "used": [p.name for p in paths],
            "rejected": [list(r) for r in rejected],
            "warnings": notes,
        },
    )
    return ImportedEnsemble(usable, paths, rejected, notes, [str(f) for f in files])
