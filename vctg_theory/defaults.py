"""Protocol defaults -- the one place every layer takes them from.

Plain constants and one rule (no imports beyond the standard library), so the prediction
layer, :mod:`vctg_theory.fit`, the simulator and the scene parser all agree:

* :func:`default_q_max` -- the q cutoff of correlations and fits;
* :data:`POINT_FORCE` -- the point-force response protocol
  (:class:`vctg_theory.pointforce.PointForceProtocol`);
* :data:`SIGNIFICANCE` -- the level of the likelihood-ratio tests that select a class;
* :data:`SANDWICH_MIN_PACKINGS` -- from this many packings on, reported errors are the
  sandwich (per-packing score) errors; below it the model (Fisher) errors;
* :data:`RESPONSE_ERROR_FLOOR` -- response standard errors are floored at this fraction of
  the component's median error (a s.e. over few packings can be ~0 by accident in one sector,
  which would give that sector all the weight);
* :data:`NU_REF` -- the Poisson-like ratio of an isotropic starting guess.
"""

from __future__ import annotations

import math
from typing import TypedDict

__all__ = [
    "default_q_max",
    "POINT_FORCE",
    "SIGNIFICANCE",
    "SANDWICH_MIN_PACKINGS",
    "RESPONSE_ERROR_FLOOR",
    "NU_REF",
]

SIGNIFICANCE = 0.01
SANDWICH_MIN_PACKINGS = 10
RESPONSE_ERROR_FLOOR = 0.5
NU_REF = 0.25


class _PointForce(TypedDict):
    """The keys and value types of :data:`POINT_FORCE`."""

    force: float
    r0: float
    a: float
    annulus: tuple[float, float]
    n_theta: int
    n_grid: int
    max_centres: int
    symmetrize: bool


#: The point-force protocol, lengths in units of the box side L. A force -F y_hat spread over a
#: disc (ball) of radius r0 at the centre, +F y_hat on the line (plane) y = -a; the angular
#: response is averaged over n_theta sectors of the annulus r1 <= r <= r2.  force is F in units
#: of the packing's mean contact force (1e-3: inside the measured linear regime).
POINT_FORCE: _PointForce = {
    "force": 1e-3,
    "r0": 0.05,
    "a": 0.45,
    "annulus": (0.075, 0.3),
    "n_theta": 24,
    "n_grid": 32,
    "max_centres": 8,
    "symmetrize": False,
}


def default_q_max(n: int, dim: int) -> float:
    """Default ``q_max = 2 pi M`` (units 1/L), ``M = clip(round(n^(1/d) / 4), 2, 8)``: a few
    lattice shells, well below the grain scale ``2 pi n^(1/d)`` (the continuum theory has no
    grain scale; measured K drifts by 5-15 % between q_max d_small ~ 0.5 and 2)."""
    if int(n) != n or n < 1:
        raise ValueError(f"n must be a positive integer (grains per packing), got {n!r}")
    if dim not in (2, 3):
        raise ValueError(f"dim must be 2 or 3, got {dim!r}")
    return 2.0 * math.pi * max(2, min(8, int(round(n ** (1.0 / dim) / 4))))
