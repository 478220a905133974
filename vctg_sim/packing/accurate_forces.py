"""Net contact forces with the overlap evaluated in double-double arithmetic.

Why: a contact's force is ``(eps / a) delta`` with the overlap ``delta = 1 - r/a``. In
float64, ``r`` carries a relative rounding of ~1e-16, so ``delta`` carries an absolute one
of ~1e-16 and each force a relative one of ~1e-16 / delta. Near jamming the typical
overlap is 1e-4 .. 1e-3, and the force balance of a grain cannot be checked below
~1e-12 of the mean contact force: a float64 minimiser stalls there, at a residual set by
rounding, not by the state. Here the separation ``x_i - x_j + shift`` is carried as a
double-double (error-free sums of the compensated positions), ``r^2`` and ``a^2`` as
double-doubles (error-free products), and ``a - r = (a^2 - r^2) / (a + r)`` keeps the
relative precision of ``delta`` itself, so the residual is resolved to ~1e-15.

The contact distances ``a_ij`` are the model's float64 sums of radii, as in the float64
evaluation; only the rounding of the geometry is removed.

Shapes: positions ``x, lo [n, dim]`` (box units, ``lo`` the low-order part of compensated
positions, see :func:`vctg_sim.packing.vecops.two_sum_add`); forces ``[n, dim]`` in units
of ``eps / L``.
"""

from __future__ import annotations

import numpy as np

from vctg_sim.packing.cell import Cell
from vctg_sim.packing.vecops import two_product, two_sum

__all__ = ["accurate_net_forces"]


def _image_shifts(box, dr_float, raw):
    """The lattice translations ``[c, dim]`` that turn the raw differences ``raw`` into the
    model's periodic separations ``dr_float`` (both ``[c, dim]``)."""
    if isinstance(box, Cell):
        k = np.rint(box.reduced(dr_float - raw))
        return k @ box.h.T
    return box * np.rint((dr_float - raw) / box)


def accurate_net_forces(model, x, lo=None, f_ext=None):
    """Net force on every grain ``[n, dim]`` at ``x (+ lo)``, the overlaps in double-double.

    model : a :class:`~vctg_sim.packing.pair_potential.SoftSpheres` (its current contacts,
        ``eps`` and ``box``). f_ext : optional constant external force ``[n, dim]``.

    Returns ``(F [n, dim], f_mag [c], contacts [c, 2])``: the net forces (plus ``f_ext``),
    the contact-force magnitudes and the contacts they come from.
    """
    n, dim = x.shape
    contacts, _, dr_float, a = model.contacts(x, lo)
    i, j = contacts[:, 0], contacts[:, 1]
    dlo = np.zeros((i.size, dim)) if lo is None else lo[i] - lo[j]
    s, e = two_sum(x[i], -x[j])
    shift = _image_shifts(model.box if model.cell is None else model.cell, dr_float, s + e + dlo)
    s, e2 = two_sum(s, shift)
    hi, lo_d = two_sum(s, (e + e2) + dlo)
    r2, r2_lo = np.zeros(i.size), np.zeros(i.size)
    for k in range(dim):
        p, pe = two_product(hi[:, k], hi[:, k])
        r2, se = two_sum(r2, p)
        r2_lo += se + pe + 2.0 * hi[:, k] * lo_d[:, k]
    a2, a2_lo = two_product(a, a)
    d, de = two_sum(a2, -r2)
    r = np.sqrt(r2)
    a_minus_r = (d + (de + (a2_lo - r2_lo))) / (a + r)
    f_mag = np.maximum(model.eps * a_minus_r / (a * a), 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        f = np.where(r > 0.0, f_mag / r, 0.0)[:, None] * (hi + lo_d)
    F = np.zeros((n, dim))
    for k in range(dim):
        F[:, k] = np.bincount(i, f[:, k], minlength=n) - np.bincount(j, f[:, k], minlength=n)
    if f_ext is not None:
        F += f_ext
    return F, f_mag, contacts
