"""Measures of a packing's anisotropy: contact fabric, deviatoric stress, principal axes.

* :func:`cell_stress` -- the cell's Cauchy stress ``sum_g sigma_g / V`` (compressive
  positive, as the grain stresses).
* :func:`fabric_tensor` -- ``R = <n (x) n>`` over the non-rattler contacts, ``n`` the unit
  contact normal (lab frame, minimum image of the packing's cube or cell); ``tr R = 1``,
  ``R = I / d`` for an isotropic network.
* :func:`deviator` / :func:`anisotropy` -- ``t - (tr t / d) I`` and ``|dev t| / (tr t / d)``
  (Frobenius norm): for the cell stress the deviatoric stress over the pressure, for the
  fabric its anisotropy.
* :func:`principal_angle` -- 2D angle of the major principal axis, in ``(-pi/2, pi/2]``.

Shapes: tensors ``[d, d]`` (or stacks ``[..., d, d]``); dimensionless except the stress
(``eps / L^d``).
"""

from __future__ import annotations

import numpy as np

from vctg_sim.mechanics.hessian import contact_network
from vctg_sim.packing.jammed import Packing

__all__ = ["cell_stress", "fabric_tensor", "deviator", "anisotropy", "principal_angle"]


def cell_stress(packing: Packing) -> np.ndarray:
    """Cauchy stress of the cell ``sum_g sigma_g / V`` ``[d, d]`` (compressive positive,
    ``eps / L^d``; ``V = det h`` or ``box^d``)."""
    volume = packing.space.volume if packing.cell is not None else packing.box**packing.dim
    return packing.grain_stress.sum(axis=0) / volume


def fabric_tensor(packing: Packing) -> np.ndarray:
    """Contact fabric ``<n (x) n>`` ``[d, d]`` over the non-rattler contacts of ``packing``
    (ValueError if it has none)."""
    net = contact_network(packing)
    n = net.dr / net.r[:, None]
    return n.T @ n / n.shape[0]


def deviator(t) -> np.ndarray:
    """Traceless part ``t - (tr t / d) I`` of ``t [..., d, d]``."""
    t = np.asarray(t, dtype=np.float64)
    d = t.shape[-1]
    return t - (np.trace(t, axis1=-2, axis2=-1) / d)[..., None, None] * np.eye(d)


def anisotropy(t) -> np.ndarray:
    """``|dev t| / (tr t / d)`` (Frobenius norm) of ``t [..., d, d]`` -> ``[...]``; for the
    cell stress the deviatoric stress over the pressure."""
    t = np.asarray(t, dtype=np.float64)
    d = t.shape[-1]
    return np.linalg.norm(deviator(t), axis=(-2, -1)) / (np.trace(t, axis1=-2, axis2=-1) / d)


def principal_angle(t) -> np.ndarray:
    """Angle of the major principal axis of 2D ``t [..., 2, 2]`` from x, in
    ``(-pi/2, pi/2]``: ``atan2(2 t_xy, t_xx - t_yy) / 2``."""
    t = np.asarray(t, dtype=np.float64)
    if t.shape[-2:] != (2, 2):
        raise ValueError(f"principal_angle needs 2D tensors [..., 2, 2], got {t.shape}")
    return 0.5 * np.arctan2(2.0 * t[..., 0, 1], t[..., 0, 0] - t[..., 1, 1])
