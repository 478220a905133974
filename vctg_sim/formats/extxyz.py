"""Extended XYZ files: read through ASE (``ase.io.read``; ``pip install "vctg[io]"``),
written as extxyz text that ASE, OVITO and VMD read.

Each frame: a count line, a comment line with ``Lattice="ax ay az bx by bz cx cy cz"``
(the three cell vectors; ASE's ``atoms.cell`` rows, the toolkit's cell columns),
``Properties=...`` naming the per-atom columns and ``pbc="T T T"``, then one row per
grain.  Sizes come from a per-atom ``radius`` / ``radii`` / ``diameter`` column or from a
per-species map (chemical symbols, or atomic numbers).  A 2D packing is stored with
``z = 0``; a flat z gives a 2D packing back (the third lattice vector may be anything,
even zero).

Precision: ASE's own extxyz writer formats floats as ``%16.8f`` (8 decimals), which
leaves a force residual of order ``1e-8 L / (a * overlap)`` (~1e-5 near jamming); files
from it read fine and ``relax=True`` re-balances them.  :func:`write_extxyz` writes 17
significant digits, so a round trip gives back the same float64 positions.

Units: lengths as in the file (ASE's Angstrom or whatever the file's unit is);
stresses recomputed in ``eps = 1``.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from vctg_sim.formats.arrays import grain_radii, packing_from_arrays
from vctg_sim.formats.geometry import MAX_SIZE_CLASSES, embed_3d, export_frame, size_classes
from vctg_sim.packing.jammed import Packing

try:
    import ase.io as ase_io
except ImportError:  # the optional io extra
    ase_io = None

__all__ = ["read_extxyz", "write_extxyz", "SIZE_COLUMNS", "SPECIES"]

#: per-atom columns taken as sizes, in order of preference: (name, factor to a radius)
SIZE_COLUMNS = (("radius", 1.0), ("radii", 1.0), ("diameter", 0.5))
#: placeholder species of the size classes the writer labels (smallest first)
SPECIES = ("H", "He", "Li", "Be", "B", "C", "N", "O", "F", "Ne", "Na", "Mg", "Al", "Si", "P", "S")[
    :MAX_SIZE_CLASSES
]


def _require_ase():
    if ase_io is None:
        raise ImportError('extended XYZ files need the ase package: pip install "vctg[io]"')


def read_extxyz(
    path: Path | str,
    *,
    frames: int | slice | Sequence[int] | None = None,
    radii_by_type: Mapping[int | str, float] | None = None,
    diameters_by_type: Mapping[int | str, float] | None = None,
    **options: Any,
) -> list[Packing]:
    """Packings from an extended XYZ file (through ``ase.io.read(path, index=':')``) ->
    list of Packing, one per frame.

    Cell from ``Lattice`` (required; the rows of ASE's ``atoms.cell`` are the cell
    vectors), periodicity from ``pbc`` (every axis used must be periodic), positions
    ``[n, 3]`` as stored (lab frame, the cell's corner at the origin), sizes from a
    per-atom ``radius`` / ``radii`` / ``diameter`` column (case-insensitive) or a user map
    ``radii_by_type`` / ``diameters_by_type`` keyed by chemical symbol or atomic number
    (a map wins over the columns).  ``frames``: an ASE index (``':'`` default, ``0``,
    ``'-1'``, a slice).  ``options``: those of
    :func:`~vctg_sim.formats.arrays.packing_from_arrays`.
    """
    _require_ase()
    path = os.fspath(path)
    index = ":" if frames is None else frames
    try:
        images = ase_io.read(path, index=index, format="extxyz")
    except (OSError, ValueError, KeyError, IndexError) as e:
        raise ValueError(
            f"{path}: not a readable extended XYZ file ({type(e).__name__}: {e})"
        ) from None
    if not isinstance(images, list):
        images = [images]
    out = []
    for k, atoms in enumerate(images):
        source = f"{path} frame {k}"
        n = len(atoms)
        h = np.array(atoms.cell.array, dtype=np.float64).T
        if not h[:2, :2].any():
            raise ValueError(
                f"{source}: no Lattice (periodic cell) in the comment line; the "
                f"toolkit needs periodic packings"
            )
        lower = {key.lower(): key for key in atoms.arrays}
        radius = None
        for name, factor in SIZE_COLUMNS:
            if name in lower:
                radius = factor * np.asarray(atoms.arrays[lower[name]], dtype=np.float64).reshape(n)
                break
        type_map = radii_by_type if radii_by_type is not None else diameters_by_type
        types = atoms.get_chemical_symbols()
        if type_map is not None:
            numbers = atoms.get_atomic_numbers()
            by_number = {str(z): s for z, s in zip(numbers, types)}
            type_map = {
                **{
                    by_number[str(key)]: v
                    for key, v in dict(type_map).items()
                    if str(key) in by_number
                },
                **dict(type_map),
            }
        radii = grain_radii(
            n,
            source,
            radius=radius,
            types=types,
            radii_by_type=type_map if radii_by_type is not None else None,
            diameters_by_type=type_map if diameters_by_type is not None else None,
        )
        out.append(
            packing_from_arrays(
                atoms.positions, radii, h, periodic=list(atoms.pbc), source=source, **options
            )
        )
    return out


def _num(v) -> str:
    return repr(float(v))


def write_extxyz(path: Path | str, packings: Sequence[Packing], *, stress: bool = True) -> None:
    """Write packings (a Packing or a sequence, one frame each) as extended XYZ text.

    Columns ``species pos radius`` and with ``stress`` ``grain_stress`` (Voigt order 2D
    ``xx yy xy``, 3D ``xx yy zz xy xz yz``; eps) and ``rattler`` (0/1); species are
    placeholders labelling the size classes (``H``, ``He``, ... smallest first; ``X`` for
    all when there are more than 16 radii), the radius column is the size.  Comment line:
    ``Lattice``, ``Properties``, ``pbc`` (2D: ``"T T F"``, third vector ``(0, 0, L)``) and
    ``vctg_dim``.  General cells are rotated rigidly (first vector along x, second in the
    xy plane), as the LAMMPS and GSD writers do.  17 significant digits; lengths in the
    packing's unit.
    """
    path = os.fspath(path)
    packings = [packings] if not isinstance(packings, (list, tuple)) else list(packings)
    out = []
    for p in packings:
        fr = export_frame(p)
        h = np.zeros((3, 3))
        h[: fr.dim, : fr.dim] = fr.h
        if fr.dim == 2:
            h[2, 2] = float(np.sqrt(fr.h[0, 0] * fr.h[1, 1]))
        lattice = " ".join(_num(v) for v in h.T.reshape(-1))
        props = "species:S:1:pos:R:3:radius:R:1"
        if stress:
            props += f":grain_stress:R:{fr.voigt.shape[1]}:rattler:I:1"
        pbc = "T T T" if fr.dim == 3 else "T T F"
        cls, classes = size_classes(fr.radii)
        names = np.array(SPECIES[: classes.size] if classes.size else ["X"])[cls]
        x = embed_3d(fr.positions)
        out.append(str(p.n))
        out.append(f'Lattice="{lattice}" Properties={props} pbc="{pbc}" vctg_dim={fr.dim}')
        for g in range(p.n):
            row = [str(names[g])] + [_num(v) for v in x[g]] + [_num(fr.radii[g])]
            if stress:
                row += [_num(v) for v in fr.voigt[g]] + [str(int(fr.rattler[g]))]
            out.append(" ".join(row))
    with open(path, "w") as fh:
        fh.write("\n".join(out) + "\n")
