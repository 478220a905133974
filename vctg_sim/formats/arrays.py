"""Packings from plain arrays: positions, radii and a periodic cell, as any code or
experiment has them; and the array files that hold them (``.npz``, CSV, jax-md's arrays).

:func:`packing_from_arrays` is the one door every reader of :mod:`vctg_sim.formats` goes
through.  It builds a :class:`~vctg_sim.packing.Packing` -- contacts, contact forces,
grain force moments, rattlers, pressure, force-balance residual -- under the toolkit's
one-sided harmonic potential ``V = (eps/2)(1 - r/a_ij)^2`` (``a_ij`` = sum of radii,
``eps = 1``) from the positions as given, *without moving them*: the native
:func:`~vctg_sim.packing.relax` with an infinite force tolerance, i.e. a minimisation of
zero iterations, so imported and native packings are evaluated by the same code (contact
detection, recursive rattler removal of grains with fewer than ``d + 1`` force-bearing
contacts, ``sigma_g = - sum_c r_gc (x) f_gc``, compressive positive).  ``relax=True``
re-minimises instead (the state then moves to the nearest harmonic minimum).

Units.  Lengths stay in the input's unit unless ``length_scale`` (multiply every length:
positions, radii, cell) or ``unit_box=True`` (rescale so that the cell volume is 1, the
native convention ``L = 1``) is given.  The energy scale is the toolkit's ``eps = 1``
whatever the input's potential was, so contact forces are in ``eps`` per length unit,
grain force moments ``sigma_g`` in ``eps`` (unchanged by a length rescaling: ``r ~ s``,
``f ~ 1/s``) and the pressure in ``eps`` per length unit to the power ``d``.
"""

from __future__ import annotations

import dataclasses
import math
import os
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from vctg_sim.formats.validate import (
    MAX_CONTACT_OVERLAP,
    UnbalancedInputWarning,
    as_cell_matrix,
    as_positions,
    as_radii,
    check_contacts_present,
    check_overlaps,
    check_periodic,
    resolve_dimension,
    sizes_from_types,
    wrap_into_cell,
)
from vctg_sim.packing import METHODS, Cell, Packing, SoftSpheres, grain_volume
from vctg_sim.packing import relax as relax_packing
from vctg_theory.array_types import ArrayLike, FloatArray

__all__ = [
    "packing_from_arrays",
    "packing_from_jax_md",
    "grain_radii",
    "read_npz",
    "read_csv",
    "cube_or_cell",
    "cell_matrix",
    "EVALUATED",
]

#: ``Packing.method`` of a packing evaluated at the given positions (zero iterations)
EVALUATED = "evaluated"


def cell_matrix(packing: Packing) -> np.ndarray:
    """The periodic cell of ``packing`` as a matrix ``h [d, d]`` (columns = cell vectors,
    the packing's length unit): ``packing.cell``, or ``box * I`` for the cube."""
    if packing.cell is not None:
        return np.array(packing.cell, dtype=np.float64)
    return np.eye(packing.dim) * float(packing.box)


def grain_radii(
    n: int,
    source: str,
    *,
    radius: ArrayLike | None = None,
    diameter: ArrayLike | None = None,
    types: ArrayLike | None = None,
    radii_by_type: Mapping[int | str, float] | None = None,
    diameters_by_type: Mapping[int | str, float] | None = None,
) -> FloatArray:
    """Radii ``[n]`` from whatever size information a file has, in this order: a per-type
    map given by the user (``radii_by_type`` or ``diameters_by_type``, applied to
    ``types [n]``), a per-grain ``radius [n]``, a per-grain ``diameter [n]``.  ValueError
    naming ``source`` when there is none."""
    if radii_by_type is not None or diameters_by_type is not None:
        if types is None:
            raise ValueError(
                f"{source}: a per-type size map was given but the data have no type column"
            )
        return sizes_from_types(types, source, radii_by_type, diameters_by_type)
    if radius is not None:
        return np.asarray(radius, dtype=np.float64)
    if diameter is not None:
        return 0.5 * np.asarray(diameter, dtype=np.float64)
    raise ValueError(
        f"{source}: no grain sizes (no radius or diameter per grain); give "
        f"radii_by_type= or diameters_by_type= (a map from type to size)"
    )


def cube_or_cell(h: np.ndarray) -> float | Cell:
    """The cube side (float) when ``h`` is ``L I``, else the
    :class:`~vctg_sim.packing.cell.Cell` ``h``."""
    d = h.shape[0]
    if np.all(h == np.eye(d) * h[0, 0]):
        return float(h[0, 0])
    return Cell(h)


def _stub(x, radii, h, d, ftol):
    """A Packing holding only the geometry, for :func:`~vctg_sim.packing.relax` to evaluate."""
    n = radii.size
    space = cube_or_cell(h)
    volume = float(np.linalg.det(h))
    vol = grain_volume(radii, d)
    return Packing(
        positions=x,
        radii=radii,
        box=volume ** (1.0 / d),
        dim=d,
        rattler=np.zeros(n, dtype=bool),
        contacts=np.zeros((0, 2), dtype=np.int64),
        contact_forces=np.zeros((0, d)),
        grain_stress=np.zeros((n, d, d)),
        z=0.0,
        pressure=0.0,
        phi=0.0,
        phi_nominal=float(vol.sum()) / volume,
        A_G=float(vol.mean()),
        energy=0.0,
        converged=False,
        reason="not evaluated",
        force_residual=math.nan,
        ftol=ftol,
        jammed=False,
        seed=None,
        n_iter=0,
        method=EVALUATED,
        cell=None if isinstance(space, float) else np.array(h),
    )


def _contact_overlaps(p: Packing) -> np.ndarray:
    """``1 - r/a_ij`` ``[m]`` of the packing's (non-rattler) contacts."""
    c = p.contacts
    if c.shape[0] == 0:
        return np.zeros(0)
    dr = Cell(cell_matrix(p)).minimum_image(p.positions[c[:, 0]] - p.positions[c[:, 1]])
    return 1.0 - np.linalg.norm(dr, axis=1) / (p.radii[c[:, 0]] + p.radii[c[:, 1]])


def _worst_grain(p: Packing):
    """``(grain, |net force| / mean contact force)`` of the least balanced grain."""
    model = SoftSpheres(p.radii, p.space)
    F = model.forces(p.positions, p.positions_lo)
    norms = np.linalg.norm(F, axis=1)
    g = int(np.argmax(norms))
    fmean = float(np.linalg.norm(p.contact_forces, axis=1).mean()) if p.contacts.size else 1.0
    return g, float(norms[g]) / fmean


def _positive(name, v, source):
    if (
        isinstance(v, bool)
        or not isinstance(v, (int, float, np.integer, np.floating))
        or not math.isfinite(v)
        or not v > 0
    ):
        raise ValueError(f"{source}: {name} must be a finite number > 0, got {v!r}")
    return float(v)


def packing_from_arrays(
    positions: ArrayLike,
    radii: ArrayLike,
    cell: float | ArrayLike | Cell | None,
    *,
    dim: int | None = None,
    origin: ArrayLike | None = None,
    fractional: bool = False,
    length_scale: float = 1.0,
    unit_box: bool = False,
    outside: str = "wrap",
    periodic: Sequence[bool] | None = None,
    relax: bool = False,
    ftol: float = 1e-12,
    method: str = "cg",
    max_residual: float | None = None,
    max_overlap: float | None = MAX_CONTACT_OVERLAP,
    source: str = "arrays",
) -> Packing:
    """A :class:`~vctg_sim.packing.Packing` of grains at ``positions`` under the harmonic
    potential (see the module docstring for what is computed and the units).

    Parameters
    ----------
    positions : ``[n, D]`` lab-frame centres (``D`` = 2 or 3), or reduced coordinates in
        ``[0, 1)`` with ``fractional=True``.  ``D = 3`` with a constant third column is a
        2D packing (unless ``dim=3``).
    radii : ``[n]`` grain radii (same length unit), > 0.
    cell : the periodic cell: a side ``L`` (cube), side lengths ``[d]`` or a matrix
        ``h [d, d]`` whose *columns* are the cell vectors, or a
        :class:`~vctg_sim.packing.Cell`.  The cell spans ``origin + h s``, ``0 <= s < 1``.
    dim : None (from the data), 2 or 3.
    origin : ``[D]`` lab position of the cell's corner (LAMMPS ``xlo ylo zlo``; HOOMD's
        centred box has ``-(a1 + a2 + a3)/2``); default 0.  Subtracted from ``positions``.
    length_scale : every length (positions, radii, cell) is multiplied by it.
    unit_box : rescale lengths so that the cell volume is 1 (not with ``length_scale``).
    outside : grains outside the cell: ``'wrap'`` (default; fold them in, a periodic image
        is the same packing), ``'warn'`` (fold and warn) or ``'refuse'`` (ValueError).
    periodic : optional per-axis periodicity flags of the input; a non-periodic axis in
        use is a ValueError.
    relax : False (default): evaluate at the given positions; True: re-minimise with
        ``method`` (``'cg'``, ``'fire'`` or ``'lbfgs'``) to ``ftol``.
    ftol : the balance criterion ``max |net force| / mean contact force`` (as native
        packings); ``converged`` and ``jammed`` of the result use it.  An evaluated packing
        above it raises :class:`~vctg_sim.formats.validate.UnbalancedInputWarning`.
    max_residual : refuse (ValueError) a packing whose residual exceeds it (after the
        re-minimisation with ``relax=True``); None: accept any.
    max_overlap : refuse a contact overlap ``1 - r/a_ij`` above it (default 0.5: sizes or
        units wrong); a mean overlap above ``MAX_MEAN_OVERLAP`` (0.10) warns.  None: no limit.
    source : how messages name the input (the readers pass ``"file frame k"``).

    Returns a Packing with ``method = 'evaluated'``, ``n_iter = 0`` (or the minimiser's
    with ``relax=True``), ``seed = None``, positions wrapped into the cell, ``cell`` None
    for a cube (then ``box`` is its side) and the matrix otherwise.  Bad input: ValueError
    naming ``source``; see :mod:`vctg_sim.formats.validate`.
    """
    x = as_positions(positions, source)
    n = x.shape[0]
    r = as_radii(radii, n, source)
    h = as_cell_matrix(cell, x.shape[1], source)
    if fractional:
        if h.shape[0] != x.shape[1]:
            raise ValueError(
                f"{source}: fractional positions have {x.shape[1]} columns but "
                f"the cell is {h.shape[0]}D"
            )
        x = x @ h.T
    if origin is not None:
        o = np.asarray(origin, dtype=np.float64)
        if o.shape != (x.shape[1],) or not np.all(np.isfinite(o)):
            raise ValueError(
                f"{source}: origin must be {x.shape[1]} finite numbers, got {o.tolist()}"
            )
        x = x - o
    x, h, d = resolve_dimension(x, h, dim, source)
    check_periodic(periodic, d, source)
    scale = _positive("length_scale", length_scale, source)
    det = float(np.linalg.det(h))
    if not det > 0:
        raise ValueError(
            f"{source}: the cell has det h = {det:.6g} <= 0 (cell vectors are the "
            f"columns of h and must be right-handed): {h.tolist()}"
        )
    if unit_box:
        if scale != 1.0:
            raise ValueError(f"{source}: give length_scale or unit_box, not both")
        scale = det ** (-1.0 / d)
    if scale != 1.0:
        x, r, h = x * scale, r * scale, h * scale
    if method not in METHODS:
        raise ValueError(f"{source}: method must be one of {METHODS}, got {method!r}")
    ftol = _positive("ftol", ftol, source)
    if max_residual is not None:
        max_residual = _positive("max_residual", max_residual, source)
    x = wrap_into_cell(x, Cell(h), outside, source)
    try:
        # ftol = inf: the minimiser stops before its first step, so build_packing's
        # bookkeeping runs on the positions exactly as given
        p = relax_packing(_stub(x, r, h, d, ftol), method="cg", ftol=math.inf)
    except ValueError as e:
        raise ValueError(f"{source}: {e}") from None
    check_overlaps(_contact_overlaps(p), source, max_overlap)
    balanced = bool(p.force_residual <= ftol)
    p = dataclasses.replace(
        p,
        ftol=ftol,
        converged=balanced,
        jammed=bool(p.jammed and balanced),
        reason="balanced" if balanced else "unbalanced",
        method=EVALUATED,
        n_iter=0,
        seed=None,
        backend="",  # no minimiser ran here (relax=True below records its own)
    )
    if relax:
        p = relax_packing(p, method=method, ftol=ftol)
    check_contacts_present(p.n_nonrattlers, n, source)
    if max_residual is not None and not p.force_residual <= max_residual:
        g, res = _worst_grain(p)
        raise ValueError(
            f"{source}: not mechanically balanced under the harmonic potential: "
            f"force residual {p.force_residual:.3g} > max_residual = "
            f"{max_residual:.3g} (worst grain {g}: {res:.3g}); pass relax=True to "
            f"re-minimise, or raise max_residual"
        )
    if not relax and not balanced and max_residual is None:
        g, res = _worst_grain(p)
        warnings.warn(
            f"{source}: force residual {p.force_residual:.3g} > ftol = {ftol:.3g} "
            f"under the harmonic potential (worst grain {g}); relax=True re-minimises, "
            f"max_residual= refuses",
            UnbalancedInputWarning,
            stacklevel=2,
        )
    return p


# ----------------------------------------------------------------------------- jax-md
def _jax_md_radii(n, source, species, diameters, diameter, sigma):
    given = [
        k
        for k, v in (("diameters", diameters), ("diameter", diameter), ("sigma", sigma))
        if v is not None
    ]
    if len(given) != 1:
        raise ValueError(
            f"{source}: give exactly one of diameters (per species, with species), "
            f"diameter (scalar or per grain) and sigma (jax-md's pair contact "
            f"distance: scalar or [S, S] per species pair); got {given or 'none'}"
        )
    if diameter is not None:
        return 0.5 * np.broadcast_to(np.asarray(diameter, dtype=np.float64), (n,))
    if sigma is not None:
        s = np.asarray(sigma, dtype=np.float64)
        if s.ndim == 0:
            return np.full(n, 0.5 * float(s))
        if s.ndim != 2 or s.shape[0] != s.shape[1]:
            raise ValueError(f"{source}: sigma must be a scalar or an [S, S] matrix, got {s.shape}")
        diag = np.diag(s)
        additive = 0.5 * (diag[:, None] + diag[None, :])
        if not np.allclose(s, additive, rtol=1e-12, atol=0):
            raise ValueError(
                f"{source}: sigma is not additive (sigma_ab != (sigma_aa + "
                f"sigma_bb)/2), so no radii reproduce it; the toolkit's contact "
                f"distance is the sum of radii"
            )
        diameters = diag
    if species is None:
        raise ValueError(
            f"{source}: per-species sizes need species [n] (integer species of each grain)"
        )
    sp_ = np.asarray(species)
    dia = np.asarray(diameters, dtype=np.float64).reshape(-1)
    if (
        sp_.shape != (n,)
        or not np.issubdtype(sp_.dtype, np.integer)
        or sp_.min() < 0
        or sp_.max() >= dia.size
    ):
        raise ValueError(
            f"{source}: species must be [n] integers in [0, {dia.size}) (one "
            f"size per species given), got shape {sp_.shape}"
        )
    return 0.5 * dia[sp_]


def packing_from_jax_md(
    R: ArrayLike,
    box: float | ArrayLike,
    *,
    species: ArrayLike | None = None,
    diameters: ArrayLike | None = None,
    diameter: float | ArrayLike | None = None,
    sigma: float | ArrayLike | None = None,
    fractional_coordinates: bool = False,
    source: str = "jax-md arrays",
    **options: Any,
) -> Packing:
    """A Packing from jax-md's arrays (numpy or jax arrays).

    ``R [n, d]``: positions; with ``space.periodic(box_size)`` lab-frame in ``[0, L)``
    (``box`` the side, scalar or ``[d]``); with ``space.periodic_general(box)``, ``box`` is
    the ``[d, d]`` transformation (columns = cell vectors, ``x = box @ s``) and ``R`` are
    reduced coordinates if ``fractional_coordinates=True`` (jax-md's default there).
    Sizes (exactly one): ``diameter`` (scalar or ``[n]``), ``species [n]`` with
    ``diameters [S]``, or jax-md's ``sigma`` of ``energy.soft_sphere_pair`` (scalar or
    ``[S, S]``, which must be additive).  jax-md's soft sphere with ``alpha = 2`` is the
    toolkit's potential; its ``epsilon`` is not used (stresses come out in ``eps = 1``).
    ``options``: those of :func:`packing_from_arrays`.
    """
    x = as_positions(np.asarray(R), source)
    radii = _jax_md_radii(x.shape[0], source, species, diameters, diameter, sigma)
    return packing_from_arrays(
        x,
        radii,
        np.asarray(box, dtype=np.float64),
        fractional=fractional_coordinates,
        source=source,
        **options,
    )


# ----------------------------------------------------------------------------- npz
_POSITION_KEYS = ("positions", "R", "pos")
_CELL_KEYS = ("cell", "box", "box_size")


def _first_key(z, keys):
    for k in keys:
        if k in z:
            return k
    return None


def read_npz(
    path: Path | str,
    *,
    fractional: bool | None = None,
    radii_by_type: Mapping[int | str, float] | None = None,
    diameters_by_type: Mapping[int | str, float] | None = None,
    **options: Any,
) -> list[Packing]:
    """Packings from a ``.npz`` of arrays -> list of :class:`~vctg_sim.packing.Packing`.

    Keys (first match wins): positions ``positions`` | ``R`` | ``pos`` -- ``[n, D]`` or
    ``[frames, n, D]``; cell ``cell`` | ``box`` | ``box_size`` -- a side, ``[d]``,
    ``[d, d]`` (columns = cell vectors), or ``[frames, d, d]`` (one per frame); sizes ``radii`` |
    ``radius`` (per grain), ``diameter`` (scalar or per grain), ``species`` (or ``types``)
    with ``diameters`` (per species) or jax-md's ``sigma``; optional ``origin [D]`` and
    ``fractional_coordinates`` (bool, as jax-md's periodic_general; the ``fractional``
    argument overrides it).  Per-grain arrays may be ``[frames, n]``.  A file
    written by :meth:`~vctg_sim.packing.jammed.Packing.save` is loaded with
    :meth:`~vctg_sim.packing.jammed.Packing.load` unchanged.
    ``radii_by_type`` / ``diameters_by_type`` map ``species`` values to sizes.
    ``options``: those of :func:`packing_from_arrays`.  Lengths as stored (see
    ``length_scale`` / ``unit_box``).
    """
    path = os.fspath(path)
    try:
        z = dict(np.load(path, allow_pickle=False))
    except (OSError, ValueError) as e:
        raise ValueError(f"{path}: not a readable .npz file ({e})") from None
    if "meta" in z and "grain_stress" in z:
        return [Packing.load(path)]
    pk, ck = _first_key(z, _POSITION_KEYS), _first_key(z, _CELL_KEYS)
    if pk is None or ck is None:
        raise ValueError(
            f"{path}: needs positions (one of {', '.join(_POSITION_KEYS)}) and a "
            f"cell (one of {', '.join(_CELL_KEYS)}); has {', '.join(sorted(z))}"
        )
    pos = np.asarray(z[pk], dtype=np.float64)
    frames = pos[None] if pos.ndim == 2 else pos
    if frames.ndim != 3:
        raise ValueError(f"{path}: {pk} must be [n, D] or [frames, n, D], got {pos.shape}")
    nf, n = frames.shape[:2]
    if fractional is None:
        fractional = bool(z.get("fractional_coordinates", False))
    cells = np.asarray(z[ck], dtype=np.float64)
    per_frame_cell = cells.ndim == 3

    def per_frame(a, k):
        """Frame ``k`` of a per-grain array ``[frames, n]``; a shared ``[n]`` as it is."""
        a = np.asarray(a)
        return a[k] if pos.ndim == 3 and a.ndim == 2 else a

    out = []
    for k in range(nf):
        source = f"{path} frame {k}"
        if radii_by_type is not None or diameters_by_type is not None:
            types = (
                per_frame(z.get("species", z.get("types")), k)
                if ("species" in z or "types" in z)
                else None
            )
            radii = grain_radii(
                n,
                source,
                types=types,
                radii_by_type=radii_by_type,
                diameters_by_type=diameters_by_type,
            )
        elif "radii" in z or "radius" in z:
            radii = per_frame(z.get("radii", z.get("radius")), k)
        else:
            species = z.get("species", z.get("types"))
            radii = _jax_md_radii(
                n,
                source,
                None if species is None else per_frame(species, k),
                z.get("diameters"),
                None if "diameter" not in z else per_frame(z["diameter"], k),
                z.get("sigma"),
            )
        out.append(
            packing_from_arrays(
                frames[k],
                radii,
                cells[k] if per_frame_cell else cells,
                origin=z.get("origin"),
                fractional=fractional,
                source=source,
                **options,
            )
        )
    return out


# ----------------------------------------------------------------------------- csv
_CSV_NAMES = {
    "x": "x",
    "y": "y",
    "z": "z",
    "radius": "radius",
    "r": "radius",
    "radii": "radius",
    "diameter": "diameter",
    "d": "diameter",
    "type": "type",
    "species": "type",
}


def _csv_cell(line, path):
    key, _, rest = line.partition(":")
    key = key.strip().lower()
    vals = rest.replace(",", " ").split()
    try:
        v = np.array([float(t) for t in vals])
    except ValueError:
        raise ValueError(
            f"{path}: cannot read the numbers of the '# {key}:' line: {rest.strip()!r}"
        ) from None
    if key == "box":
        return v[0] if v.size == 1 else v
    if v.size not in (4, 9):
        raise ValueError(
            f"{path}: '# cell:' needs 4 (2D) or 9 (3D) numbers, row-major h with "
            f"the cell vectors as columns; got {v.size}"
        )
    k = int(round(math.sqrt(v.size)))
    return v.reshape(k, k)


def read_csv(
    path: Path | str,
    cell: float | ArrayLike | Cell | None = None,
    *,
    delimiter: str | None = None,
    radii_by_type: Mapping[int | str, float] | None = None,
    diameters_by_type: Mapping[int | str, float] | None = None,
    **options: Any,
) -> list[Packing]:
    """One packing from a CSV / whitespace table -> ``[Packing]``.

    A header row names the columns (any order, case-insensitive): ``x y [z]``, and a size
    ``radius`` (``r``) or ``diameter`` (``d``), or a ``type`` (``species``) column with a
    ``radii_by_type`` / ``diameters_by_type`` map.  The cell comes from ``cell=`` (a side,
    ``[d]`` or ``[d, d]`` with the cell vectors as columns) or a comment line ``# box: L``
    / ``# box: Lx Ly [Lz]`` / ``# cell: h00 h01 h10 h11`` (row-major ``h``, 4 or 9
    numbers); ``cell=`` wins.  Other ``#`` lines are comments.  Lengths as stored.
    ``options``: those of :func:`packing_from_arrays`.
    """
    path = os.fspath(path)
    with open(path) as fh:
        lines = fh.read().splitlines()
    header, rows, file_cell = None, [], None
    for lineno, raw in enumerate(lines, 1):
        line = raw.strip()
        if not line:
            continue
        if line.startswith("#"):
            body = line.lstrip("#").strip()
            if body.lower().startswith(("box:", "cell:")):
                file_cell = _csv_cell(body, path)
            continue
        sep = delimiter if delimiter is not None else ("," if "," in line else None)
        tokens = [t.strip() for t in line.split(sep)]
        if header is None:
            header = [_CSV_NAMES.get(t.lower()) for t in tokens]
            missing = [c for c in ("x", "y") if c not in header]
            if missing:
                raise ValueError(
                    f"{path} line {lineno}: the header must name the columns x, y "
                    f"[, z] and a size (radius or diameter); got {tokens}"
                )
            continue
        if len(tokens) != len(header):
            raise ValueError(
                f"{path} line {lineno}: {len(tokens)} values but the header has "
                f"{len(header)} columns"
            )
        rows.append((lineno, tokens))
    if header is None or not rows:
        raise ValueError(f"{path}: no header row and data rows found")
    cols: dict[str, list] = {name: [] for name in header if name is not None}
    for lineno, tokens in rows:
        for name, t in zip(header, tokens):
            if name is None:
                continue
            if name == "type":
                cols[name].append(t)
                continue
            try:
                cols[name].append(float(t))
            except ValueError:
                raise ValueError(
                    f"{path} line {lineno}: column {name} is not a number: {t!r}"
                ) from None
    axes = ["x", "y"] + (["z"] if "z" in cols else [])
    positions = np.column_stack([cols[a] for a in axes])
    source = f"{path} frame 0"
    radii = grain_radii(
        positions.shape[0],
        source,
        radius=cols.get("radius"),
        diameter=cols.get("diameter"),
        types=cols.get("type"),
        radii_by_type=radii_by_type,
        diameters_by_type=diameters_by_type,
    )
    return [
        packing_from_arrays(
            positions, radii, cell if cell is not None else file_cell, source=source, **options
        )
    ]
