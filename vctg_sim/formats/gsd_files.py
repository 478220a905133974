"""HOOMD-blue GSD files through the ``gsd`` package (``pip install "vctg[io]"``).

HOOMD's box (``configuration.box = [Lx, Ly, Lz, xy, xz, yz]``, tilt factors
dimensionless) has the box vectors ``a1 = (Lx, 0, 0)``, ``a2 = (xy Ly, Ly, 0)``, ``a3 =
(xz Lz, yz Lz, Lz)`` -- the columns of the toolkit's cell matrix ``h`` -- and is centred
on the origin: a particle at reduced coordinates ``s`` sits at ``h s - (a1 + a2 + a3)/2``.
``configuration.dimensions = 2`` is a 2D system (``Lz = 0``, ``z = 0``; ``a3`` unused).

Precision: HOOMD writes positions, box and diameters as float32 (about 7 digits), too
coarse for force balance (a float32 position error of ``1e-7 L`` is a force error of
``1e-7 L / (a * overlap)`` of the contact forces, ~1e-4 for near-jamming packings):
packings read from such files carry a residual
(:class:`~vctg_sim.formats.validate.UnbalancedInputWarning`;
``relax=True`` re-balances them).  :func:`write_gsd` therefore also stores the exact
float64 geometry in log chunks (``log/particles/vctg/position``, ``.../radius``,
``log/vctg/cell``), which :func:`read_gsd` prefers when they agree with the float32
chunks; ``precision='double'`` (gsd >= 4) writes positions and diameters as float64 too
(``configuration.box`` stays float32 in gsd whatever the precision).

Units: lengths as in the file (HOOMD's length unit); stresses recomputed in ``eps = 1``.
"""

from __future__ import annotations

import inspect
import os
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np

from vctg_sim.formats.arrays import grain_radii, packing_from_arrays
from vctg_sim.formats.geometry import embed_3d, export_frame, size_classes
from vctg_sim.packing.jammed import Packing

try:
    import gsd.hoomd as gsd_hoomd
except ImportError:  # the optional io extra
    gsd_hoomd = None

__all__ = ["read_gsd", "write_gsd", "hoomd_box_matrix", "LOG_PREFIX", "type_names"]

#: log-chunk namespace of the exact geometry and the per-grain results
LOG_PREFIX = "vctg"


def _require_gsd():
    if gsd_hoomd is None:
        raise ImportError('GSD files need the gsd package: pip install "vctg[io]"')


def hoomd_box_matrix(box, dimensions: int = 3):
    """HOOMD ``box = [Lx, Ly, Lz, xy, xz, yz]`` -> ``(h [d, d], origin [d])``: the box
    vectors as columns and the corner of the centred box, float64."""
    Lx, Ly, Lz, xy, xz, yz = (float(v) for v in np.asarray(box, dtype=np.float64).reshape(6))
    h = np.array([[Lx, xy * Ly, xz * Lz], [0.0, Ly, yz * Lz], [0.0, 0.0, Lz]])
    if dimensions == 2:
        h = h[:2, :2]
    return h, -0.5 * h.sum(axis=1)


def type_names(k: int) -> list:
    """HOOMD type names of ``k`` size classes: ``'A', 'B', ...`` (``'T26'``, ... beyond Z)."""
    return [chr(ord("A") + i) if i < 26 else f"T{i}" for i in range(k)]


def _exact_geometry(frame, n, source):
    """``(x [n, d], radius [n], h [d, d])`` from vctg's log chunks, or None."""
    log = frame.log
    keys = (
        f"particles/{LOG_PREFIX}/position",
        f"particles/{LOG_PREFIX}/radius",
        f"{LOG_PREFIX}/cell",
    )
    if not all(k in log for k in keys):
        return None
    x, r, h = (np.asarray(log[k], dtype=np.float64) for k in keys)
    d = h.shape[0]
    x = x.reshape(n, -1)
    if x.shape[1] != d or r.shape != (n,):
        return None
    # the frame may have been changed after vctg wrote it (a continued HOOMD run keeps no
    # log chunks of ours, but an edited frame could): trust the copy only if it matches
    lab = x - 0.5 * h.sum(axis=1)
    pos = np.asarray(frame.particles.position, dtype=np.float64)[:, :d]
    L = float(np.abs(h).max())
    if np.abs(lab - pos).max() > 1e-5 * L:
        warnings.warn(
            f"{source}: the exact vctg positions in the log chunks do not match "
            f"particles/position (frame changed after it was written); using "
            f"particles/position",
            UserWarning,
            stacklevel=3,
        )
        return None
    return x, r, h


def read_gsd(
    path: Path | str,
    *,
    frames: int | slice | Sequence[int] | None = None,
    radii_by_type: Mapping[int | str, float] | None = None,
    diameters_by_type: Mapping[int | str, float] | None = None,
    exact: bool = True,
    **options: Any,
) -> list[Packing]:
    """Packings from a HOOMD-blue GSD file -> list of Packing, one per frame.

    ``particles.position [N, 3]``, sizes from ``particles.diameter`` (the chunk must be in
    the file: gsd's default of 1.0 for a missing chunk is not taken as data) or a user map
    ``radii_by_type`` / ``diameters_by_type`` keyed by type name (``particles.types``) or
    type id; ``configuration.box`` -> the cell as in the module docstring;
    ``configuration.dimensions = 2`` -> 2D.  ``exact`` (default True): use the float64
    geometry :func:`write_gsd` stores in log chunks when present and consistent.
    ``frames``: None (all), an index, a slice or a list of indices.  ``options``: those of
    :func:`~vctg_sim.formats.arrays.packing_from_arrays`.
    """
    _require_gsd()
    path = os.fspath(path)
    try:
        traj = gsd_hoomd.open(path, "r")
    except (OSError, RuntimeError, ValueError) as e:
        raise ValueError(f"{path}: not a readable HOOMD GSD file ({e})") from None
    out = []
    with traj:
        idx = range(len(traj))
        try:
            chosen = (
                list(idx)
                if frames is None
                else [idx[frames]]
                if isinstance(frames, int)
                else list(idx[frames])
                if isinstance(frames, slice)
                else [idx[k] for k in frames]
            )
        except (IndexError, TypeError):
            raise ValueError(
                f"{path}: frames={frames!r} does not select from the {len(traj)} frames of the file"
            ) from None
        for k in chosen:
            frame = traj[k]
            source = f"{path} frame {k} (step {int(frame.configuration.step)})"
            n = int(frame.particles.N)
            dims = int(frame.configuration.dimensions)
            names = list(frame.particles.types)
            typeid = np.asarray(frame.particles.typeid, dtype=np.int64)
            types = [names[t] for t in typeid] if typeid.size == n and names else None
            type_map = radii_by_type if radii_by_type is not None else diameters_by_type
            if type_map is not None:
                type_map = {
                    **dict(type_map),
                    **{
                        names[i]: v
                        for i, v in dict(type_map).items()
                        if isinstance(i, (int, np.integer)) and 0 <= i < len(names)
                    },
                }
            geometry = _exact_geometry(frame, n, source) if exact else None
            if geometry is not None:
                x, radius, h = geometry
                origin = None
            else:
                h, origin = hoomd_box_matrix(frame.configuration.box, dims)
                x = np.asarray(frame.particles.position, dtype=np.float64).reshape(n, 3)
                if dims == 2:
                    if np.any(x[:, 2] != 0.0):
                        raise ValueError(
                            f"{source}: a 2D frame (dimensions = 2) has particles with z != 0"
                        )
                    x = x[:, :2]
                has_diameter = traj.file.chunk_exists(
                    frame=k, name="particles/diameter"
                ) or traj.file.chunk_exists(frame=0, name="particles/diameter")
                radius = (
                    0.5 * np.asarray(frame.particles.diameter, dtype=np.float64)
                    if has_diameter
                    else None
                )
            by_radius = radii_by_type is not None
            radii = grain_radii(
                n,
                source,
                radius=radius,
                types=types,
                radii_by_type=type_map if by_radius else None,
                diameters_by_type=None if by_radius else type_map,
            )
            out.append(packing_from_arrays(x, radii, h, origin=origin, source=source, **options))
    return out


def _open_for_write(path, precision):
    if precision not in ("single", "double"):
        raise ValueError(f"precision must be 'single' or 'double', got {precision!r}")
    if "precision" in inspect.signature(gsd_hoomd.open).parameters:
        return gsd_hoomd.open(path, "w", precision=precision)
    if precision == "double":
        raise ValueError(
            "precision='double' needs gsd >= 4 (this gsd writes float32 only); "
            "precision='single' keeps the exact values in log chunks"
        )
    return gsd_hoomd.open(path, "w")


def write_gsd(
    path: Path | str,
    packings: Sequence[Packing],
    *,
    precision: Literal["single", "double"] = "single",
    stress: bool = True,
) -> None:
    """Write packings (a Packing or a sequence, one frame each) as a HOOMD-blue GSD file
    that HOOMD, OVITO and freud read.

    Per frame: ``configuration.box`` and ``dimensions`` (general cells rotated rigidly into
    HOOMD's frame: ``a1`` along x, ``a2`` in the xy plane), ``particles.position``
    (centred box), ``diameter`` (``2 radius``), ``typeid`` / ``types`` (``'A'``, ``'B'``, ...
    by increasing radius), and log chunks: the exact float64 ``particles/vctg/position``
    (corner at the origin), ``particles/vctg/radius``, ``vctg/cell``, and with ``stress``
    ``particles/vctg/grain_stress [N, n_v]`` (Voigt order, eps) and
    ``particles/vctg/rattler``.  ``precision``: ``'single'`` (float32 standard chunks,
    as HOOMD writes; default) or ``'double'``.  Lengths in the packing's unit.
    """
    _require_gsd()
    path = os.fspath(path)
    packings = [packings] if not isinstance(packings, (list, tuple)) else list(packings)
    with _open_for_write(path, precision) as traj:
        for step, p in enumerate(packings):
            fr = export_frame(p)
            R, d = fr.h, fr.dim
            f = gsd_hoomd.Frame()
            f.configuration.step = step
            f.configuration.dimensions = d
            if d == 3:
                Lx, Ly, Lz = R[0, 0], R[1, 1], R[2, 2]
                f.configuration.box = [Lx, Ly, Lz, R[0, 1] / Ly, R[0, 2] / Lz, R[1, 2] / Lz]
            else:
                f.configuration.box = [R[0, 0], R[1, 1], 0.0, R[0, 1] / R[1, 1], 0.0, 0.0]
            centred = fr.positions - 0.5 * R.sum(axis=1)
            cls, classes = size_classes(fr.radii)
            f.particles.N = p.n
            f.particles.position = embed_3d(centred)
            f.particles.diameter = 2.0 * fr.radii
            f.particles.types = type_names(max(1, classes.size))
            f.particles.typeid = cls
            f.log[f"particles/{LOG_PREFIX}/position"] = fr.positions
            f.log[f"particles/{LOG_PREFIX}/radius"] = fr.radii
            f.log[f"{LOG_PREFIX}/cell"] = R
            if stress:
                f.log[f"particles/{LOG_PREFIX}/grain_stress"] = fr.voigt
                f.log[f"particles/{LOG_PREFIX}/rattler"] = fr.rattler.astype(np.uint8)
            traj.append(f)
