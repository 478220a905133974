"""Periodic space (jax-md ``space`` style): the simulator's one home of the minimum-image
and wrapping rules.

The box is periodic with side ``box = L`` (box units; the simulator uses ``L = 1``).  An
orthorhombic box may be given as side lengths ``[dim]``: every function broadcasts
``box`` against the last axis of its position / displacement arguments.

* :func:`image_shift` -- the lattice translation ``L * rint(v / L)`` nearest to ``v``.
* :func:`minimum_image` / :func:`displacement` -- periodic separation vectors in
  ``[-L/2, L/2]`` per component.
* :func:`wrap` -- positions into ``[0, L)``.
* :func:`wrap_compensated` -- compensated positions ``x + lo`` into ``[0, L)`` without
  losing the low-order part (:func:`vctg_sim.packing.vecops.two_sum_add`).

A general (sheared, triclinic) cell has the same rules in reduced coordinates:
:class:`vctg_sim.packing.cell.Cell`.
"""

from __future__ import annotations

import numpy as np

from vctg_sim.packing.vecops import two_sum_add

__all__ = ["image_shift", "minimum_image", "displacement", "wrap", "wrap_compensated"]


def image_shift(v: np.ndarray, box=1.0) -> np.ndarray:
    """Nearest lattice translation ``L * rint(v / L)`` of vectors ``v [..., dim]`` (box
    units); returns a new array of the same shape (each component a multiple of ``L``)."""
    return box * np.rint(np.asarray(v, dtype=np.float64) / box)


def minimum_image(dr: np.ndarray, box=1.0) -> np.ndarray:
    """Minimum-image separation vectors ``dr - L rint(dr / L)`` ``[..., dim]`` (box units)
    of ``dr [..., dim]``; each component lands in ``[-L/2, L/2]``.  Returns a new array;
    a scalar-per-point ``dr [...]`` (one axis, e.g. ``y``) works the same way."""
    dr = np.asarray(dr, dtype=np.float64)
    return dr - image_shift(dr, box)


def displacement(a: np.ndarray, b: np.ndarray, box=1.0) -> np.ndarray:
    """Minimum-image ``a - b`` for positions ``a [..., dim]`` and ``b`` (broadcastable,
    e.g. one point ``[dim]``), box units -> ``[..., dim]``."""
    return minimum_image(np.asarray(a, dtype=np.float64) - b, box)


def wrap(x: np.ndarray, box=1.0) -> np.ndarray:
    """Positions ``x [n, dim]`` (box units, unwrapped allowed) folded into ``[0, L)``;
    returns a new array (strictly below ``L``, as ``scipy.spatial.cKDTree`` requires)."""
    w = np.mod(np.asarray(x, dtype=np.float64), box)
    # np.mod returns exactly `box` for tiny negative inputs
    w[w >= box] = 0.0
    return w


def wrap_compensated(x: np.ndarray, lo: np.ndarray | None, box=1.0):
    """Compensated positions ``x + lo`` ``[n, dim]`` (box units) folded into ``[0, L)``
    exactly: the lattice shifts are added with :func:`~vctg_sim.packing.vecops.two_sum_add`, so
    the low-order part survives.  ``lo`` may be None (plain float64 positions).

    Returns ``(x_wrapped [n, dim], lo_wrapped [n, dim] or None)``, new arrays; ``lo`` stays
    None only if ``lo`` was None and nothing had to move.
    """
    k = np.floor(x / box)
    if lo is None:
        lo = np.zeros_like(x)
        if not k.any():
            return x.copy(), None
    x = x.copy()
    lo = lo.copy()
    two_sum_add(x, lo, -k * box)
    over = x >= box  # rounding can land exactly on box
    if over.any():
        two_sum_add(x, lo, -box * over)
    under = x < 0
    if under.any():
        two_sum_add(x, lo, box * under)
        x[x >= box] = 0.0
    return x, lo
