"""LAMMPS text files: dump files (``dump custom`` / ``dump atom``) and data files
(``read_data`` / ``write_data``, ``atom_style sphere`` and the position-only styles).

Box conventions (LAMMPS ``Howto triclinic`` and ``dump`` documentation): an orthogonal box
is ``lo hi`` per axis; a restricted triclinic box has the origin ``(xlo, ylo, zlo)`` and
edge vectors ``a = (xhi - xlo, 0, 0)``, ``b = (xy, yhi - ylo, 0)``, ``c = (xz, yz, zhi -
zlo)``.  A *dump* of a triclinic box writes the bounding box of the parallelepiped,

    ITEM: BOX BOUNDS xy xz yz pp pp pp
    xlo_bound xhi_bound xy         xlo_bound = xlo + min(0, xy, xz, xy + xz)
    ylo_bound yhi_bound xz         xhi_bound = xhi + max(0, xy, xz, xy + xz)
    zlo_bound zhi_bound yz         ylo_bound = ylo + min(0, yz), yhi_bound = yhi + max(0, yz)

which the reader inverts.  A general triclinic dump (``ITEM: BOX BOUNDS abc origin``, rows
``ax ay az origin_x`` / ``bx by bz origin_y`` / ``cx cy cz origin_z``) is read as the cell
with columns ``a, b, c``.  The cell matrix of the toolkit has these edge vectors as
columns; positions are taken relative to the origin.

Units: lengths as in the file (LAMMPS ``units``; use ``length_scale`` / ``unit_box`` of
:func:`~vctg_sim.formats.arrays.packing_from_arrays` to change them); the energy scale is
the toolkit's ``eps = 1`` whatever pair style made the file.  2D runs (``dimension 2``)
write ``z = 0`` and a z extent: a flat third coordinate gives a 2D packing.
"""

from __future__ import annotations

import gzip
import io
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from vctg_sim.formats.arrays import grain_radii, packing_from_arrays
from vctg_sim.formats.geometry import embed_3d, export_frame, size_classes
from vctg_sim.packing.jammed import Packing

__all__ = [
    "read_lammps_dump",
    "read_lammps_data",
    "write_lammps_dump",
    "write_lammps_data",
    "dump_box",
    "DATA_STYLES",
]

#: the Atoms-section columns of the atom styles the data reader knows (trailing image
#: flags ``ix iy iz`` are allowed after any of them)
DATA_STYLES = {
    "sphere": ("id", "type", "diameter", "density", "x", "y", "z"),
    "bpm/sphere": ("id", "molecule", "type", "diameter", "density", "x", "y", "z"),
    "atomic": ("id", "type", "x", "y", "z"),
    "charge": ("id", "type", "q", "x", "y", "z"),
    "bond": ("id", "molecule", "type", "x", "y", "z"),
    "angle": ("id", "molecule", "type", "x", "y", "z"),
    "molecular": ("id", "molecule", "type", "x", "y", "z"),
    "full": ("id", "molecule", "type", "q", "x", "y", "z"),
}

#: coordinate column sets of a dump, in order of preference: (names, scaled)
_COORDS = (
    (("x", "y", "z"), False),
    (("xu", "yu", "zu"), False),
    (("xs", "ys", "zs"), True),
    (("xsu", "ysu", "zsu"), True),
)


def _open_text(path):
    path = os.fspath(path)
    if path.endswith(".gz"):
        return gzip.open(path, "rt")
    return open(path)


def _floats(tokens, where):
    try:
        return [float(t) for t in tokens]
    except ValueError:
        raise ValueError(f"{where}: expected numbers, got {' '.join(tokens)!r}") from None


def dump_box(header_tokens, rows, where):
    """``(h [3, 3], origin [3], periodic [3] bool)`` from a dump's ``ITEM: BOX BOUNDS``
    line tokens (after ``BOX BOUNDS``) and its three value rows."""
    flags = [t for t in header_tokens if len(t) == 2 and set(t) <= set("pfsm")]
    periodic = [f == "pp" for f in flags] if len(flags) == 3 else [True, True, True]
    vals = [_floats(r.split(), where) for r in rows]
    if "abc" in header_tokens:
        if any(len(v) != 4 for v in vals):
            raise ValueError(f"{where}: a general triclinic box needs rows 'ax ay az origin'")
        h = np.array([v[:3] for v in vals]).T
        return h, np.array([v[3] for v in vals]), periodic
    tilted = "xy" in header_tokens
    need = 3 if tilted else 2
    if any(len(v) < need for v in vals):
        raise ValueError(
            f"{where}: BOX BOUNDS rows need {need} numbers ('lo hi{' tilt' if tilted else ''}')"
        )
    (xlo, xhi), (ylo, yhi), (zlo, zhi) = (v[:2] for v in vals)
    xy = xz = yz = 0.0
    if tilted:
        xy, xz, yz = vals[0][2], vals[1][2], vals[2][2]
        # the rows hold the bounding box of the tilted cell: undo it
        xlo -= min(0.0, xy, xz, xy + xz)
        xhi -= max(0.0, xy, xz, xy + xz)
        ylo -= min(0.0, yz)
        yhi -= max(0.0, yz)
    h = np.array([[xhi - xlo, xy, xz], [0.0, yhi - ylo, yz], [0.0, 0.0, zhi - zlo]])
    return h, np.array([xlo, ylo, zlo]), periodic


def _dump_frames(path):
    """Raw frames ``(timestep, columns, rows [n] str, box tokens, box rows, first line)``."""
    with _open_text(path) as fh:
        lines = fh.read().splitlines()
    frames, i, cur = [], 0, {}
    while i < len(lines):
        line = lines[i].strip()
        if not line:
            i += 1
            continue
        where = f"{path} line {i + 1}"
        if not line.startswith("ITEM:"):
            raise ValueError(
                f"{where}: expected an 'ITEM:' line, got {line[:60]!r}; is this a "
                f"LAMMPS dump (dump atom/custom) file?"
            )
        item = line[5:].strip()
        nxt = lines[i + 1].strip() if i + 1 < len(lines) else ""
        if item.startswith("TIMESTEP"):
            cur = {"timestep": int(_floats([nxt], where)[0]), "line": i + 1}
            i += 2
        elif item.startswith("NUMBER OF ATOMS"):
            cur["n"] = int(_floats([nxt], where)[0])
            i += 2
        elif item.startswith("BOX BOUNDS"):
            cur["box"] = (item.split()[2:], lines[i + 1 : i + 4], where)
            i += 4
        elif item.startswith("ATOMS"):
            if "n" not in cur or "box" not in cur:
                raise ValueError(f"{where}: ITEM: ATOMS before NUMBER OF ATOMS and BOX BOUNDS")
            n = cur["n"]
            rows = lines[i + 1 : i + 1 + n]
            if len(rows) < n or any(not r.strip() or r.startswith("ITEM:") for r in rows):
                raise ValueError(
                    f"{where}: ITEM: ATOMS has fewer rows than NUMBER OF ATOMS "
                    f"= {n} (truncated file?)"
                )
            cur["columns"], cur["rows"] = item.split()[1:], rows
            frames.append(cur)
            cur = {"timestep": cur["timestep"], "line": cur["line"]}
            i += 1 + n
        else:
            i += 2  # ITEM: UNITS / TIME and other one-value items
    if not frames:
        raise ValueError(f"{path}: no 'ITEM: ATOMS' frame found; is this a LAMMPS dump file?")
    return frames


def _select(frames, which, path):
    if which is None:
        return list(enumerate(frames))
    idx = range(len(frames))
    try:
        chosen = (
            [idx[which]]
            if isinstance(which, int)
            else (list(idx[which]) if isinstance(which, slice) else [idx[k] for k in which])
        )
    except (IndexError, TypeError):
        raise ValueError(
            f"{path}: frames={which!r} does not select from the {len(frames)} frames of the file"
        ) from None
    return [(k, frames[k]) for k in chosen]


def _dump_column(table, cols, name, source, numeric=True):
    """Column ``name`` of a dump frame's ``table`` (object array ``[n, len(cols)]``) as float64
    (or str), None if the frame has no such column."""
    if name not in cols:
        return None
    v = table[:, cols.index(name)]
    if not numeric:
        return v.astype(str)
    try:
        return v.astype(np.float64)
    except ValueError:
        raise ValueError(f"{source}: column {name} is not numeric") from None


def read_lammps_dump(
    path: Path | str,
    *,
    frames: int | slice | Sequence[int] | None = None,
    radii_by_type: Mapping[int | str, float] | None = None,
    diameters_by_type: Mapping[int | str, float] | None = None,
    **options: Any,
) -> list[Packing]:
    """Packings from a LAMMPS dump text file (``.gz`` too) -> list of Packing, one per frame.

    Per frame: ``ITEM: TIMESTEP``, ``ITEM: NUMBER OF ATOMS``, ``ITEM: BOX BOUNDS`` (orthogonal
    ``lo hi`` rows, restricted triclinic ``xy xz yz`` with the bounding-box rows, or general
    triclinic ``abc origin``; the periodicity flags must be ``pp`` along every axis used),
    ``ITEM: ATOMS`` with its columns in any order: coordinates ``x y [z]`` (wrapped),
    ``xu yu [zu]`` (unwrapped), ``xs ys [zs]`` / ``xsu ysu [zsu]`` (scaled, reduced
    coordinates of the cell; the first set present is used), sizes from ``radius`` or
    ``diameter`` or a user map ``radii_by_type`` / ``diameters_by_type`` on the ``type``
    column (a map wins over the columns), ``id`` (rows are sorted by it, as LAMMPS writes
    them in any order).  Other columns are ignored.  ``frames``: None (all), an index, a
    slice or a list of indices.  Lengths as in the file (``[n, d]`` positions relative to
    the box origin); stresses are recomputed in ``eps = 1``.  ``options``: those of
    :func:`~vctg_sim.formats.arrays.packing_from_arrays`.
    """
    path = os.fspath(path)
    out = []
    for k, fr in _select(_dump_frames(path), frames, path):
        source = f"{path} frame {k} (timestep {fr['timestep']})"
        cols = fr["columns"]
        try:
            table = np.array([r.split() for r in fr["rows"]], dtype=object)
        except ValueError:
            table = None
        if table is None or table.ndim != 2 or table.shape[1] != len(cols):
            raise ValueError(
                f"{source}: ITEM: ATOMS rows do not all have the {len(cols)} "
                f"columns {' '.join(cols)}"
            )

        order = np.arange(table.shape[0])
        if "id" in cols:
            ids = _dump_column(table, cols, "id", source)
            order = np.argsort(ids, kind="stable")
            if np.unique(ids).size != ids.size:
                raise ValueError(f"{source}: duplicate atom ids")
            table = table[order]
        found = None
        for names, scaled in _COORDS:
            if names[0] in cols and names[1] in cols:
                found = (names if names[2] in cols else names[:2]), scaled
                break
        if found is None:
            raise ValueError(
                f"{source}: no coordinate columns (x y z, xu yu zu, xs ys zs or "
                f"xsu ysu zsu) among {' '.join(cols)}"
            )
        names, scaled = found
        x = np.column_stack([_dump_column(table, cols, c, source) for c in names])
        h, origin, periodic = dump_box(*fr["box"][:2], fr["box"][2])
        D = x.shape[1]
        h, origin = h[:D, :D], origin[:D]
        radii = grain_radii(
            x.shape[0],
            source,
            radius=_dump_column(table, cols, "radius", source),
            diameter=_dump_column(table, cols, "diameter", source),
            types=_dump_column(table, cols, "type", source, numeric=False),
            radii_by_type=radii_by_type,
            diameters_by_type=diameters_by_type,
        )
        out.append(
            packing_from_arrays(
                x,
                radii,
                h,
                fractional=scaled,
                origin=None if scaled else origin,
                periodic=periodic,
                source=source,
                **options,
            )
        )
    return out


# ----------------------------------------------------------------------------- data files
_HEADER_KEYS = (
    "atoms",
    "atom types",
    "xlo xhi",
    "ylo yhi",
    "zlo zhi",
    "xy xz yz",
    "avec",
    "bvec",
    "cvec",
    "abc origin",
)


def _header_key(body):
    for key in _HEADER_KEYS:
        if body.endswith(key):
            return key
    return None


def read_lammps_data(
    path: Path | str,
    *,
    atom_style: str | None = None,
    radii_by_type: Mapping[int | str, float] | None = None,
    diameters_by_type: Mapping[int | str, float] | None = None,
    **options: Any,
) -> list[Packing]:
    """The packing of a LAMMPS data file (``read_data`` format) -> ``[Packing]``.

    Header: ``N atoms``, ``xlo xhi`` / ``ylo yhi`` / ``zlo zhi`` and optionally ``xy xz yz``
    (restricted triclinic) or ``avec`` / ``bvec`` / ``cvec`` / ``abc origin`` (general
    triclinic).  ``Atoms`` section rows as the atom style says (its ``# style`` comment, or
    ``atom_style=``, or guessed from the column count: 7 or 10 -> sphere, 5 or 8 ->
    atomic): ``sphere`` is ``id type diameter density x y z [ix iy iz]``; the styles
    without sizes (atomic, charge, bond, molecular, full, ...) need ``radii_by_type`` /
    ``diameters_by_type`` (keys: the numeric types or their ``Atom Type Labels``).  Image
    flags are ignored (the positions are wrapped).  Other sections are skipped.  Lengths
    as in the file; the box is taken as periodic.  ``options``: those of
    :func:`~vctg_sim.formats.arrays.packing_from_arrays`.
    """
    path = os.fspath(path)
    with _open_text(path) as fh:
        lines = fh.read().splitlines()
    header, sections, current = {}, {}, None
    for lineno, raw in enumerate(lines[1:], 2):  # line 1 is the title
        body, _, comment = raw.partition("#")
        body = body.strip()
        if not body:
            continue
        where = f"{path} line {lineno}"
        key = _header_key(body) if current is None else None
        if key is not None:
            header[key] = _floats(body[: -len(key)].split(), where)
            continue
        if body[0].isalpha():
            current = body
            sections[current] = {"style": comment.strip() or None, "rows": []}
            continue
        if current is None:
            raise ValueError(f"{where}: unexpected line {body[:60]!r} in the header")
        sections[current]["rows"].append((lineno, body.split()))
    if "Atoms" not in sections:
        raise ValueError(f"{path}: no Atoms section; is this a LAMMPS data file?")
    for need in ("xlo xhi", "ylo yhi"):
        if need not in header:
            raise ValueError(f"{path}: the header has no '{need}' line")
    source = f"{path} frame 0"
    rows = sections["Atoms"]["rows"]
    n_expected = int(header.get("atoms", [len(rows)])[0])
    if len(rows) != n_expected:
        raise ValueError(
            f"{source}: the Atoms section has {len(rows)} rows but the header "
            f"says {n_expected} atoms"
        )
    style = atom_style or sections["Atoms"]["style"]
    if style is None:
        width = len(rows[0][1]) if rows else 0
        style = {7: "sphere", 10: "sphere", 5: "atomic", 8: "atomic"}.get(width)
        if style is None:
            raise ValueError(
                f"{source}: the Atoms section names no atom style and has "
                f"{width} columns; pass atom_style= (one of {', '.join(DATA_STYLES)})"
            )
    style = style.split()[0]
    if style not in DATA_STYLES:
        raise ValueError(
            f"{source}: atom style {style!r} is not supported (supported: "
            f"{', '.join(DATA_STYLES)}); pass atom_style= if the comment is wrong"
        )
    names = DATA_STYLES[style]
    table = []
    for lineno, tokens in rows:
        if len(tokens) not in (len(names), len(names) + 3):
            raise ValueError(
                f"{path} line {lineno}: {len(tokens)} values, atom style {style} "
                f"has {len(names)} (+ 3 image flags)"
            )
        table.append(tokens[: len(names)])
    table = np.array(table, dtype=object)

    def col(name):
        return np.array(_floats(table[:, names.index(name)], source))

    order = np.argsort(col("id"), kind="stable")
    table = table[order]
    x = np.column_stack([col(c) for c in ("x", "y", "z")])
    types = table[:, names.index("type")].astype(str)
    labels = {
        str(int(float(t[0]))): t[1]
        for _, t in sections.get("Atom Type Labels", {"rows": []})["rows"]
        if len(t) >= 2
    }
    type_map = radii_by_type if radii_by_type is not None else diameters_by_type
    if type_map is not None and labels:
        type_map = dict(type_map)
        for num, label in labels.items():
            if label in type_map and num not in type_map:
                type_map[num] = type_map[label]
    radii = grain_radii(
        x.shape[0],
        source,
        diameter=col("diameter") if "diameter" in names else None,
        types=types,
        radii_by_type=type_map if radii_by_type is not None else None,
        diameters_by_type=type_map if diameters_by_type is not None else None,
    )
    if "avec" in header:
        h = np.array([header["avec"], header["bvec"], header["cvec"]]).T
        origin = np.array(header.get("abc origin", [0.0, 0.0, 0.0]))
    else:
        (xlo, xhi), (ylo, yhi) = header["xlo xhi"], header["ylo yhi"]
        zlo, zhi = header.get("zlo zhi", [-0.5, 0.5])
        xy, xz, yz = header.get("xy xz yz", [0.0, 0.0, 0.0])
        h = np.array([[xhi - xlo, xy, xz], [0.0, yhi - ylo, yz], [0.0, 0.0, zhi - zlo]])
        origin = np.array([xlo, ylo, zlo])
    return [packing_from_arrays(x, radii, h, origin=origin, source=source, **options)]


# ----------------------------------------------------------------------------- writers
def _num(v) -> str:
    """Shortest text that reads back as the same float64."""
    return repr(float(v))


def _as_list(packings):
    return [packings] if not isinstance(packings, (list, tuple)) else list(packings)


def _box_3d(frame):
    """``(h [3, 3], z extent)`` of an export frame; a 2D cell gets ``c = (0, 0, side)``
    and the z range ``[-side/2, side/2)`` (2D LAMMPS runs straddle z = 0)."""
    if frame.dim == 3:
        return frame.h, (0.0, frame.h[2, 2])
    side = float(np.sqrt(frame.h[0, 0] * frame.h[1, 1]))
    h = np.zeros((3, 3))
    h[:2, :2] = frame.h
    h[2, 2] = side
    return h, (-0.5 * side, 0.5 * side)


def write_lammps_dump(
    path: Path | str,
    packings: Sequence[Packing],
    *,
    timesteps: Sequence[int] | None = None,
    stress: bool = True,
) -> None:
    """Write packings (one Packing or a sequence, one frame each) as a LAMMPS ``dump custom``
    text file that LAMMPS ``read_dump``, OVITO and VMD read.

    Columns ``id type x y z radius`` (``type`` = 1, 2, ... by increasing radius), then with
    ``stress`` the grain force moments ``sigma_xx sigma_yy [sigma_zz] sigma_xy [sigma_xz
    sigma_yz]`` (Voigt order, eps) and ``rattler`` (0/1).  Numbers with 17 significant
    digits, so :func:`read_lammps_dump` gives back the same float64 positions.  A general
    cell is rotated rigidly into LAMMPS's restricted triclinic frame (``a`` along x, ``b``
    in the xy plane); a tilted cell gets ``BOX BOUNDS xy xz yz`` with the bounding box.
    2D packings: ``z = 0`` and a z range of ``[-L/2, L/2)`` (``L`` the box side).  Lengths
    in the packing's unit (1 = the box side for native packings).
    """
    path = os.fspath(path)
    packings = _as_list(packings)
    timesteps = range(len(packings)) if timesteps is None else list(timesteps)
    buf = io.StringIO()
    for step, p in zip(timesteps, packings, strict=True):
        fr = export_frame(p)
        h, (zlo, zhi) = _box_3d(fr)
        x = embed_3d(fr.positions)
        xy, xz, yz = h[0, 1], h[0, 2], h[1, 2]
        buf.write(f"ITEM: TIMESTEP\n{int(step)}\nITEM: NUMBER OF ATOMS\n{p.n}\n")
        if xy == 0.0 and xz == 0.0 and yz == 0.0:
            buf.write("ITEM: BOX BOUNDS pp pp pp\n")
            for lo, hi in ((0.0, h[0, 0]), (0.0, h[1, 1]), (zlo, zhi)):
                buf.write(f"{_num(lo)} {_num(hi)}\n")
        else:
            buf.write("ITEM: BOX BOUNDS xy xz yz pp pp pp\n")
            xlo, xhi, ylo, yhi = 0.0, h[0, 0], 0.0, h[1, 1]
            lo_x, hi_x = min(0.0, xy, xz, xy + xz), max(0.0, xy, xz, xy + xz)
            buf.write(f"{_num(xlo + lo_x)} {_num(xhi + hi_x)} {_num(xy)}\n")
            buf.write(f"{_num(ylo + min(0.0, yz))} {_num(yhi + max(0.0, yz))} {_num(xz)}\n")
            buf.write(f"{_num(zlo)} {_num(zhi)} {_num(yz)}\n")
        types, _ = size_classes(fr.radii)
        cols = ["id", "type", "x", "y", "z", "radius"]
        data = [np.arange(1, p.n + 1), types + 1, x[:, 0], x[:, 1], x[:, 2], fr.radii]
        fmt = ["%d", "%d"] + ["%.17g"] * 4
        if stress:
            cols += [f"sigma_{lab}" for lab in fr.voigt_labels] + ["rattler"]
            data += list(fr.voigt.T) + [fr.rattler.astype(int)]
            fmt += ["%.17g"] * len(fr.voigt_labels) + ["%d"]
        buf.write("ITEM: ATOMS " + " ".join(cols) + "\n")
        np.savetxt(buf, np.column_stack(data), fmt=" ".join(fmt))
    with open(path, "w") as fh:
        fh.write(buf.getvalue())


def write_lammps_data(path: Path | str, packing: Packing, *, density: float = 1.0) -> None:
    """Write one packing as a LAMMPS data file for ``atom_style sphere`` (``read_data``):
    rows ``id type diameter density x y z``, ``type`` by increasing radius, the box
    ``0 L`` per axis plus ``xy xz yz`` for a tilted cell (general cells rotated as in
    :func:`write_lammps_dump`; 2D: ``z = 0``, ``zlo zhi = -L/2 L/2``).  17 significant
    digits; lengths in the packing's unit."""
    path = os.fspath(path)
    fr = export_frame(packing)
    h, (zlo, zhi) = _box_3d(fr)
    x = embed_3d(fr.positions)
    types, classes = size_classes(fr.radii)
    n_types = max(1, classes.size)
    lines = [
        f"vctg packing: {packing.n} grains, {packing.dim}D (atom_style sphere)",
        "",
        f"{packing.n} atoms",
        f"{n_types} atom types",
        "",
        f"0.0 {_num(h[0, 0])} xlo xhi",
        f"0.0 {_num(h[1, 1])} ylo yhi",
        f"{_num(zlo)} {_num(zhi)} zlo zhi",
    ]
    if h[0, 1] != 0.0 or h[0, 2] != 0.0 or h[1, 2] != 0.0:
        lines.append(f"{_num(h[0, 1])} {_num(h[0, 2])} {_num(h[1, 2])} xy xz yz")
    lines += ["", "Atoms # sphere", ""]
    for g in range(packing.n):
        lines.append(
            f"{g + 1} {types[g] + 1} {_num(2.0 * fr.radii[g])} {_num(float(density))} "
            f"{_num(x[g, 0])} {_num(x[g, 1])} {_num(x[g, 2])}"
        )
    with open(path, "w") as fh:
        fh.write("\n".join(lines) + "\n")
