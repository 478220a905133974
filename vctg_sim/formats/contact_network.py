"""Measured contact networks (photoelastic discs, X-ray tomography, DEM output): grain
stresses from the contact forces alone, no potential.

A :class:`ForceNetwork` is a :class:`~vctg_sim.packing.Packing` (a subclass), so every
measurement that takes a Packing --
:class:`vctg_sim.observables.stress_correlation.StressCorrelation`,
the real-space correlations, :func:`vctg_sim.observables.grain_stress.extract_stress_grains` -- runs
on
it unchanged: it has the positions, grain force moments, rattler mask and cell they use.
What a potential would give is absent: ``energy`` is NaN, ``method = 'measured'``, and
:func:`~vctg_sim.packing.relax` on it would replace the measured forces by harmonic ones.

Conventions as the native packings: ``contacts [m, 2]`` (``i < j`` after construction),
``contact_forces [m, d]`` the force *on* ``i`` *from* ``j`` (compressive contacts point
from ``j`` to ``i``), ``sigma_g = - sum_c r_gc (x) f_gc`` with ``r_gc`` from the centre of
``g`` to the contact point (compressive positive).  Without measured contact points the
contact point lies on the line of centres at ``a_i / (a_i + a_j)`` of the way from ``i``,
as for the native packings, so a network built from a native packing's own contact
forces has its grain stresses.  With tangential (frictional) forces ``sigma_g`` need
not be symmetric; its antisymmetric part is the grain's torque imbalance.

Units: lengths as given (times ``length_scale``), forces as given (times
``force_scale``), grain force moments in force x length, pressure in force / length^(d-1).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from vctg_sim.formats.arrays import cell_matrix, cube_or_cell
from vctg_sim.formats.validate import (
    ImplausibleInputWarning,
    as_cell_matrix,
    as_positions,
    as_radii,
    resolve_dimension,
    wrap_into_cell,
)
from vctg_sim.packing import Cell, Packing, grain_stress, grain_volume, is_rigid, remove_rattlers
from vctg_theory.array_types import ArrayLike

__all__ = ["ForceNetwork", "force_network", "MEASURED", "UNBALANCED_POLICIES"]

#: ``Packing.method`` (and ``reason``) of a network built from measured forces
MEASURED = "measured"
#: what :func:`force_network` does with grains above ``max_residual``
UNBALANCED_POLICIES = ("flag", "refuse")


@dataclass
class ForceNetwork(Packing):
    """A packing whose contact forces were measured, not computed (see the module docstring).

    Beyond the :class:`~vctg_sim.packing.Packing` fields: ``contact_points [m, d]`` or None
    (measured contact points, lab frame), ``grain_residual [n]`` (``|sum of contact forces
    on g| / mean contact force``; 0 for rattlers), ``unbalanced [n]`` bool (non-rattlers
    above ``max_residual``; all False without one), ``max_residual`` (float or None).
    ``force_residual`` is the largest ``grain_residual``; ``ftol`` is ``max_residual``
    (inf without one) and ``converged`` says whether every grain is within it.
    """

    contact_points: np.ndarray | None = None
    grain_residual: np.ndarray | None = None
    unbalanced: np.ndarray | None = None
    max_residual: float | None = None

    # saved like the Packing arrays (Packing.save / ForceNetwork.load)
    _ARRAYS = Packing._ARRAYS + ("grain_residual", "unbalanced")
    _OPTIONAL = Packing._OPTIONAL + ("contact_points",)

    @classmethod
    def from_packing(
        cls, packing: Packing, *, with_contact_points: bool = False, **kwargs: Any
    ) -> ForceNetwork:
        """The network of ``packing``'s own (non-rattler) contacts and contact forces;
        ``with_contact_points``: also pass the contact points on the line of centres
        explicitly (exercises the measured-contact-point route).  ``kwargs``: those of
        :func:`force_network`."""
        c, f = packing.contacts, packing.contact_forces
        points = None
        if with_contact_points:
            i, j = c[:, 0], c[:, 1]
            dr = Cell(cell_matrix(packing)).minimum_image(
                packing.positions[i] - packing.positions[j]
            )
            w = (packing.radii[i] / (packing.radii[i] + packing.radii[j]))[:, None]
            points = packing.positions[i] - w * dr
        return force_network(
            packing.positions,
            packing.radii,
            cell_matrix(packing),
            c,
            f,
            contact_points=points,
            source=kwargs.pop("source", "packing"),
            **kwargs,
        )


def _contact_arrays(contacts, forces, contact_points, n, D, source):
    try:
        c = np.array(contacts)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{source}: contacts are not integers ({e})") from None
    if c.size == 0:
        c = c.reshape(0, 2)
    if c.ndim != 2 or c.shape[1] != 2 or not (np.issubdtype(c.dtype, np.integer) or c.size == 0):
        raise ValueError(
            f"{source}: contacts must be [m, 2] integer grain indices (i, j), got "
            f"shape {c.shape} dtype {c.dtype}"
        )
    c = c.astype(np.int64)
    m = c.shape[0]
    if m and (c.min() < 0 or c.max() >= n):
        raise ValueError(
            f"{source}: contact indices must lie in [0, {n}) (0-based grain rows), "
            f"got {c.min()}..{c.max()}"
        )
    same = np.flatnonzero(c[:, 0] == c[:, 1])
    if same.size:
        raise ValueError(
            f"{source}: contact {int(same[0])} joins grain {int(c[same[0], 0])} to itself"
        )
    f = np.array(forces, dtype=np.float64)
    if f.shape != (m, D):
        raise ValueError(
            f"{source}: forces must be [m, {D}] (one vector per contact, on i "
            f"from j), got {f.shape}"
        )
    bad = ~np.all(np.isfinite(f), axis=1)
    if bad.any():
        raise ValueError(
            f"{source}: forces contain NaN or inf (first: contact {int(np.flatnonzero(bad)[0])})"
        )
    p = None
    if contact_points is not None:
        p = np.array(contact_points, dtype=np.float64)
        if p.shape != (m, D) or not np.all(np.isfinite(p)):
            raise ValueError(
                f"{source}: contact_points must be [m, {D}] finite lab positions, "
                f"got shape {p.shape}"
            )
    return c, f, p


def force_network(
    positions: ArrayLike,
    radii: ArrayLike,
    cell: float | ArrayLike | Cell,
    contacts: ArrayLike,
    forces: ArrayLike,
    *,
    contact_points: ArrayLike | None = None,
    min_force: float = 0.0,
    max_residual: float | None = None,
    unbalanced: str = "flag",
    dim: int | None = None,
    origin: ArrayLike | None = None,
    length_scale: float = 1.0,
    force_scale: float = 1.0,
    outside: str = "wrap",
    source: str = "contact network",
) -> ForceNetwork:
    """A :class:`ForceNetwork` from measured data.

    Parameters
    ----------
    positions, radii, cell, origin, dim, outside : positions ``[n, D]``, radii ``[n]``, cell
        (a side, ``[d]`` lengths or ``[d, d]`` with the cell vectors as columns): as
        :func:`~vctg_sim.formats.arrays.packing_from_arrays` (a flat third coordinate is 2D;
        the forces' and contact points' third components must then be zero).
    contacts : ``[m, 2]`` 0-based grain indices ``(i, j)``.
    forces : ``[m, D]`` force on ``i`` from ``j`` (normal and tangential parts).
    contact_points : optional ``[m, D]`` measured contact points (lab frame); default on
        the line of centres at ``a_i / (a_i + a_j)`` from ``i``.
    min_force : contacts with ``|f| <= min_force`` (measurement noise) carry no force:
        they are dropped before the recursive rattler removal (grains with fewer than
        ``d + 1`` force-bearing contacts).
    max_residual : grains whose ``|net force| / mean contact force`` exceeds it are flagged
        in ``unbalanced`` (``unbalanced='flag'``, default) or the network is refused with a
        ValueError (``unbalanced='refuse'``).
    length_scale, force_scale : multiply lengths / forces (unit conversion).
    source : how messages name the input.
    """
    x = as_positions(positions, source)
    n, D = x.shape
    r = as_radii(radii, n, source)
    h = as_cell_matrix(cell, D, source)
    c, f, pts = _contact_arrays(contacts, forces, contact_points, n, D, source)
    if origin is not None:
        o = np.asarray(origin, dtype=np.float64)
        x = x - o
        pts = None if pts is None else pts - o
    x, h, d = resolve_dimension(x, h, dim, source)
    if d < D:
        for name, a in (("forces", f), ("contact_points", pts)):
            if a is not None and np.any(a[:, 2] != (0.0 if name == "forces" else a[0, 2])):
                raise ValueError(
                    f"{source}: the packing is 2D (flat z) but {name} have z "
                    f"components that vary; give in-plane vectors"
                )
        f = np.ascontiguousarray(f[:, :2])
        pts = None if pts is None else np.ascontiguousarray(pts[:, :2])
    for name, v in (("length_scale", length_scale), ("force_scale", force_scale)):
        if isinstance(v, bool) or not (
            isinstance(v, (int, float, np.number)) and math.isfinite(v) and v > 0
        ):
            raise ValueError(f"{source}: {name} must be a finite number > 0, got {v!r}")
    if unbalanced not in UNBALANCED_POLICIES:
        raise ValueError(
            f"{source}: unbalanced must be one of {UNBALANCED_POLICIES}, got {unbalanced!r}"
        )
    x, r, h = x * length_scale, r * length_scale, h * length_scale
    pts = None if pts is None else pts * length_scale
    f = f * force_scale
    det = float(np.linalg.det(h))
    if not det > 0:
        raise ValueError(f"{source}: the cell has det h = {det:.6g} <= 0: {h.tolist()}")
    cell_obj = Cell(h)
    x = wrap_into_cell(x, cell_obj, outside, source)
    if 2.0 * r.max() >= cell_obj.max_cutoff:
        raise ValueError(
            f"{source}: the largest contact distance {2 * r.max():.3g} reaches the "
            f"cell's minimum-image bound {cell_obj.max_cutoff:.3g}: too few grains "
            f"for periodic contacts"
        )
    i, j = c[:, 0], c[:, 1]
    dr = cell_obj.minimum_image(x[i] - x[j])
    fmag = np.linalg.norm(f, axis=1)
    bearing = fmag > float(min_force)
    attractive = np.einsum("ma,ma->m", f, dr)[bearing] < 0
    if attractive.size and attractive.mean() > 0.5:
        warnings.warn(
            f"{source}: {100 * attractive.mean():.0f} % of the contact forces pull i "
            f"towards j (tensile); forces must be those on i from j (repulsive for "
            f"compressed grains) -- negate them if they are on j from i",
            ImplausibleInputWarning,
            stacklevel=2,
        )
    rattler = remove_rattlers(n, c[bearing], d)
    keep = bearing & ~(rattler[i] | rattler[j])
    # store i < j like the native packings: swapping a pair reverses its force
    swap = c[:, 0] > c[:, 1]
    c = np.where(swap[:, None], c[:, ::-1], c)
    f = np.where(swap[:, None], -f, f)
    dr = np.where(swap[:, None], -dr, dr)
    c, f, dr = c[keep], f[keep], dr[keep]
    pts = None if pts is None else pts[keep]
    i, j = c[:, 0], c[:, 1]
    if pts is None:
        sig = grain_stress(n, c, f, dr, r[i] + r[j], r)
    else:
        r_ic = cell_obj.minimum_image(pts - x[i])
        r_jc = cell_obj.minimum_image(pts - x[j])
        sig = np.zeros((n, d, d))
        np.add.at(sig, i, -r_ic[:, :, None] * f[:, None, :])
        np.add.at(sig, j, r_jc[:, :, None] * f[:, None, :])
    net = np.zeros((n, d))
    np.add.at(net, i, f)
    np.add.at(net, j, -f)
    fmean = float(np.linalg.norm(f, axis=1).mean()) if c.shape[0] else 1.0
    residual = np.where(rattler, 0.0, np.linalg.norm(net, axis=1) / fmean)
    if max_residual is not None:
        if isinstance(max_residual, bool) or not (
            isinstance(max_residual, (int, float, np.number)) and max_residual > 0
        ):
            raise ValueError(f"{source}: max_residual must be a number > 0, got {max_residual!r}")
        flagged = (~rattler) & (residual > max_residual)
    else:
        flagged = np.zeros(n, dtype=bool)
    if unbalanced == "refuse" and flagged.any():
        g = int(np.argmax(np.where(flagged, residual, -1.0)))
        raise ValueError(
            f"{source}: {int(flagged.sum())} grains out of force balance above "
            f"max_residual = {max_residual:.3g} (worst: grain {g}, residual "
            f"{residual[g]:.3g}); fix the contact list or pass unbalanced='flag'"
        )
    nr = int((~rattler).sum())
    vol = grain_volume(r, d)
    ftol = math.inf if max_residual is None else float(max_residual)
    force_res = float(residual.max(initial=0.0))
    converged = bool(force_res <= ftol)
    space = cube_or_cell(h)
    return ForceNetwork(
        positions=x,
        radii=r,
        box=det ** (1.0 / d),
        dim=d,
        rattler=rattler,
        contacts=c,
        contact_forces=f,
        grain_stress=sig,
        z=2.0 * c.shape[0] / nr if nr else 0.0,
        pressure=float(np.trace(sig, axis1=1, axis2=2).sum()) / (d * det),
        phi=float(vol[~rattler].sum()) / det,
        phi_nominal=float(vol.sum()) / det,
        A_G=float(vol.mean()),
        energy=math.nan,
        converged=converged,
        reason=MEASURED,
        force_residual=force_res,
        ftol=ftol,
        jammed=bool(converged and nr > 0 and is_rigid(c.shape[0], nr, d)),
        seed=None,
        n_iter=0,
        method=MEASURED,
        cell=None if isinstance(space, float) else np.array(h),
        contact_points=pts,
        grain_residual=residual,
        unbalanced=flagged,
        max_residual=None if max_residual is None else float(max_residual),
    )
