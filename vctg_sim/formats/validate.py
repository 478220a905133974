"""Checks on packings coming in from other codes and experiments.

Every check names its ``source`` (a file name and frame, or the argument that was
passed) and says what to do, in one line: a :class:`ValueError` for input the toolkit
cannot use, a warning (a subclass of
:class:`~vctg_sim.packing.ImplausibleInputWarning`, recorded with ``warnings``) for
input that is valid but physically suspicious.

Shapes: ``n`` grains, ``D`` the number of coordinate columns as given (2 or 3), ``d`` the
dimension of the packing (2 or 3; data stored as 3D with a flat third coordinate become
``d = 2``).  Cell matrices ``h [d, d]`` have the cell vectors as *columns* (the
convention of :class:`~vctg_sim.packing.Cell`); lengths are in the units of the input.
"""

from __future__ import annotations

import warnings

import numpy as np

from vctg_sim.packing import Cell, ImplausibleInputWarning

__all__ = [
    "MAX_MEAN_OVERLAP",
    "MAX_CONTACT_OVERLAP",
    "OUTSIDE_POLICIES",
    "UnbalancedInputWarning",
    "ImplausibleInputWarning",
    "as_positions",
    "as_radii",
    "as_cell_matrix",
    "resolve_dimension",
    "wrap_into_cell",
    "check_overlaps",
    "check_contacts_present",
    "sizes_from_types",
    "check_periodic",
]

#: mean contact overlap ``1 - r/a_ij`` above which an input packing is implausible for the
#: near-jamming harmonic theory (warning); the same bound as ``vctg_sim.packing.MAX_OVERLAP``,
#: which jam applies to its affine overlap estimate
MAX_MEAN_OVERLAP = 0.10
#: largest single contact overlap ``1 - r/a_ij`` accepted by default (ValueError above):
#: centres closer than half their contact distance mean the sizes or units are wrong
#: (e.g. a diameter read as a radius gives overlaps near 1/2 everywhere)
MAX_CONTACT_OVERLAP = 0.5
#: what to do with grains whose reduced coordinates lie outside ``[0, 1)``
OUTSIDE_POLICIES = ("wrap", "warn", "refuse")


class UnbalancedInputWarning(ImplausibleInputWarning):
    """An input packing whose recomputed harmonic forces do not balance to ``ftol``."""


def as_positions(positions, source: str) -> np.ndarray:
    """``positions`` as float64 ``[n, D]`` (``D`` = 2 or 3), finite; ValueError naming
    ``source`` and the first bad grain otherwise."""
    try:
        x = np.array(positions, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{source}: positions are not numbers ({e})") from None
    if x.ndim != 2 or x.shape[1] not in (2, 3) or x.shape[0] < 2:
        raise ValueError(
            f"{source}: positions must have shape [n, 2] or [n, 3] with n >= 2, got {x.shape}"
        )
    bad = ~np.all(np.isfinite(x), axis=1)
    if bad.any():
        g = int(np.flatnonzero(bad)[0])
        raise ValueError(
            f"{source}: positions contain NaN or inf ({int(bad.sum())} grains, "
            f"first grain {g}: {x[g].tolist()}); remove or repair those rows"
        )
    return x


def as_radii(radii, n: int, source: str) -> np.ndarray:
    """``radii`` as float64 ``[n]``, finite and > 0; ValueError naming ``source`` and the
    first bad grain otherwise."""
    try:
        r = np.array(radii, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{source}: radii are not numbers ({e})") from None
    if r.ndim == 0:
        r = np.full(n, float(r))
    if r.shape != (n,):
        raise ValueError(f"{source}: radii must have shape ({n},) (one per grain), got {r.shape}")
    bad = ~np.isfinite(r) | (r <= 0)
    if bad.any():
        g = int(np.flatnonzero(bad)[0])
        raise ValueError(
            f"{source}: radii must be finite and > 0 ({int(bad.sum())} bad, first "
            f"grain {g}: {r[g]!r}); a zero diameter marks a point particle, give "
            f"the grain sizes (a radius/diameter column or a per-type size map)"
        )
    return r


def as_cell_matrix(cell, ncols: int, source: str) -> np.ndarray:
    """The periodic cell as a float64 matrix ``h [k, k]`` (columns = cell vectors, ``k`` =
    2 or 3) from a scalar side ``L``, side lengths ``[k]``, a matrix ``[k, k]`` or a
    :class:`~vctg_sim.packing.Cell`; ``ncols`` (the positions' column count) fills in
    ``k`` for a scalar.  Finite entries only; the determinant is checked later, after
    a flat third axis has been dropped (its cell vector may be zero)."""
    if isinstance(cell, Cell):
        return np.array(cell.h)
    if cell is None:
        raise ValueError(
            f"{source}: no periodic cell given; pass cell= (a side L, side "
            f"lengths [d] or a [d, d] matrix with the cell vectors as columns)"
        )
    try:
        c = np.array(cell, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{source}: cell is not numbers ({e})") from None
    if not np.all(np.isfinite(c)):
        raise ValueError(f"{source}: cell contains NaN or inf: {c.tolist()}")
    if c.ndim == 0:
        c = np.eye(ncols) * float(c)
    elif c.ndim == 1 and c.size in (2, 3):
        c = np.diag(c)
    elif not (c.ndim == 2 and c.shape[0] == c.shape[1] and c.shape[0] in (2, 3)):
        raise ValueError(
            f"{source}: cell must be a side L, side lengths [d] or a [d, d] "
            f"matrix (d = 2 or 3), got shape {c.shape}"
        )
    return c


def resolve_dimension(x, h, dim, source: str):
    """Positions ``x [n, D]`` and cell ``h [k, k]`` -> ``(x [n, d], h [d, d], d)``.

    Data stored as 3D with a constant third coordinate (LAMMPS and HOOMD write 2D runs so;
    OVITO and ASE always do) become 2D when ``dim`` is None or 2: the third column and the
    cell's third row and column are dropped.  That needs the first two cell vectors to
    lie in the plane (``h[2, 0] = h[2, 1] = 0``); the third vector may be anything, even
    zero (a tilt of it does not change the lattice of one layer).  ``dim = 3`` keeps
    three columns.  A dimension mismatch is a ValueError naming ``source``."""
    D, k = x.shape[1], h.shape[0]
    if dim is not None and dim not in (2, 3):
        raise ValueError(f"{source}: dim must be None, 2 or 3, got {dim!r}")
    if D == 2:
        if k != 2:
            raise ValueError(
                f"{source}: positions are 2D but the cell is {k}D; give a 2D cell "
                f"(side lengths [2] or a [2, 2] matrix)"
            )
        if dim == 3:
            raise ValueError(f"{source}: dim=3 requested but the positions have 2 columns")
        return x, h, 2
    flat = bool(np.ptp(x[:, 2]) == 0.0)
    if dim == 3 or (dim is None and not flat):
        if k != 3:
            raise ValueError(
                f"{source}: positions are 3D (z varies by {np.ptp(x[:, 2]):.3g}) "
                f"but the cell is {k}D; give a 3D cell"
            )
        return x, h, 3
    if not flat:
        raise ValueError(
            f"{source}: dim=2 requested but the third coordinate varies by "
            f"{np.ptp(x[:, 2]):.3g}; drop dim=2 to read a 3D packing"
        )
    if k == 3 and (h[2, 0] != 0.0 or h[2, 1] != 0.0):
        raise ValueError(
            f"{source}: the positions are flat in z (2D) but the first two cell "
            f"vectors leave the xy plane (h[2, :2] = {h[2, :2].tolist()}); "
            f"rotate the data so the layer is the xy plane"
        )
    return np.ascontiguousarray(x[:, :2]), np.array(h[:2, :2]), 2


def wrap_into_cell(x, cell: Cell, outside: str, source: str) -> np.ndarray:
    """Positions ``x [n, d]`` folded into the cell (reduced coordinates in ``[0, 1)``).

    ``outside``: ``'wrap'`` folds silently (a periodic image is the same packing; unwrapped
    trajectories and codes that re-wrap only at re-neighbouring put grains outside),
    ``'warn'`` folds and warns how many moved, ``'refuse'`` raises ValueError naming the
    first grain outside."""
    if outside not in OUTSIDE_POLICIES:
        raise ValueError(f"{source}: outside must be one of {OUTSIDE_POLICIES}, got {outside!r}")
    s = cell.reduced(x)
    out = np.any((s < 0.0) | (s >= 1.0), axis=1)
    if not out.any():
        return x
    g = int(np.flatnonzero(out)[0])
    msg = (
        f"{source}: {int(out.sum())} of {x.shape[0]} grains lie outside the cell (first: "
        f"grain {g} at reduced coordinates {np.round(s[g], 6).tolist()})"
    )
    if outside == "refuse":
        raise ValueError(msg + "; pass outside='wrap' to fold them in periodically")
    if outside == "warn":
        warnings.warn(msg + "; folded in periodically", UserWarning, stacklevel=3)
    return cell.wrap(x)


def check_periodic(periodic, dim: int, source: str) -> None:
    """ValueError unless the cell is periodic along every one of the ``dim`` axes used
    (``periodic``: one flag per axis of the input, or None = all periodic)."""
    if periodic is None:
        return
    axes = "xyz"
    bad = [axes[k] for k, p in enumerate(list(periodic)[:dim]) if not p]
    if bad:
        raise ValueError(
            f"{source}: the cell is not periodic along {', '.join(bad)}; the "
            f"toolkit's packings are periodic in every direction (walls and "
            f"free surfaces are not supported)"
        )


def check_overlaps(overlap, source: str, max_overlap: float | None) -> None:
    """Contact overlaps ``1 - r/a_ij`` ``[m]`` (only ``> 0``): ValueError if any exceeds
    ``max_overlap``, :class:`ImplausibleInputWarning` if their mean exceeds
    :data:`MAX_MEAN_OVERLAP`; ``max_overlap`` None: no limit."""
    if overlap.size == 0:
        return
    worst = float(overlap.max())
    if max_overlap is not None and worst > max_overlap:
        raise ValueError(
            f"{source}: a contact overlaps by {100 * worst:.0f} % of its contact "
            f"distance (> max_overlap = {100 * max_overlap:.0f} %); check that "
            f"radii are radii (not diameters) and positions and sizes share one "
            f"length unit, or raise max_overlap"
        )
    mean = float(overlap.mean())
    if mean > MAX_MEAN_OVERLAP:
        warnings.warn(
            f"{source}: contacts overlap by {100 * mean:.0f} % of their contact "
            f"distance on average (> {100 * MAX_MEAN_OVERLAP:.0f} %), far from the "
            f"near-jamming regime of the harmonic theory",
            ImplausibleInputWarning,
            stacklevel=3,
        )


def check_contacts_present(n_nonrattlers: int, n: int, source: str) -> None:
    """Warn when every grain is a rattler (no force-bearing network at all)."""
    if n_nonrattlers == 0:
        warnings.warn(
            f"{source}: no force-bearing contact network (all {n} grains are "
            f"rattlers); if the packing should be jammed, the radii may be half "
            f"their true value (a radius read as a diameter?)",
            ImplausibleInputWarning,
            stacklevel=3,
        )


def sizes_from_types(types, source: str, radii_by_type=None, diameters_by_type=None):
    """Radii ``[n]`` from per-grain type labels ``types [n]`` and a mapping type -> radius
    (``radii_by_type``) or type -> diameter (``diameters_by_type``), exactly one given.
    Keys match the labels as given or as their string form (LAMMPS type ``1`` matches key
    ``1`` or ``'1'``)."""
    if (radii_by_type is None) == (diameters_by_type is None):
        raise ValueError(f"{source}: give exactly one of radii_by_type and diameters_by_type")
    mapping, factor = (
        (radii_by_type, 1.0) if radii_by_type is not None else (diameters_by_type, 0.5)
    )
    lookup = {}
    for k, v in dict(mapping).items():
        lookup[k] = v
        lookup[str(k)] = v
    labels = list(types)
    out = np.empty(len(labels))
    missing = []
    for g, t in enumerate(labels):
        key = t.item() if isinstance(t, np.generic) else t
        v = lookup.get(key, lookup.get(str(key)))
        if v is None:
            missing.append(key)
            continue
        out[g] = float(v) * factor
    if missing:
        raise ValueError(
            f"{source}: type {missing[0]!r} has no size in the per-type map (known "
            f"types: {', '.join(map(repr, dict(mapping)))}); add it"
        )
    return out
