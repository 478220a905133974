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
* :func:`tensor_summary` -- the ensemble's mean cell stress and fabric and their
  anisotropy measures, with jackknife errors over packings.

Shapes: tensors ``[d, d]`` (or stacks ``[..., d, d]``); dimensionless except the stress
(``eps / L^d``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from vctg_sim.mechanics.hessian import contact_network
from vctg_sim.packing.jammed import Packing
from vctg_theory.array_types import ArrayLike, FloatArray
from vctg_theory.stats import jackknife_se, leave_one_out, mean_sem

__all__ = [
    "cell_stress",
    "fabric_tensor",
    "deviator",
    "anisotropy",
    "principal_angle",
    "shear_stress_ratio",
    "tensor_summary",
]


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


def deviator(t: ArrayLike) -> FloatArray:
    """Traceless part ``t - (tr t / d) I`` of ``t [..., d, d]``."""
    t = np.asarray(t, dtype=np.float64)
    d = t.shape[-1]
    return t - (np.trace(t, axis1=-2, axis2=-1) / d)[..., None, None] * np.eye(d)


def anisotropy(t: ArrayLike) -> FloatArray:
    """``|dev t| / (tr t / d)`` (Frobenius norm) of ``t [..., d, d]`` -> ``[...]``; for the
    cell stress the deviatoric stress over the pressure."""
    t = np.asarray(t, dtype=np.float64)
    d = t.shape[-1]
    return np.linalg.norm(deviator(t), axis=(-2, -1)) / (np.trace(t, axis1=-2, axis2=-1) / d)


def principal_angle(t: ArrayLike) -> FloatArray:
    """Angle of the major principal axis of 2D ``t [..., 2, 2]`` from x, in
    ``(-pi/2, pi/2]``: ``atan2(2 t_xy, t_xx - t_yy) / 2``."""
    t = np.asarray(t, dtype=np.float64)
    if t.shape[-2:] != (2, 2):
        raise ValueError(f"principal_angle needs 2D tensors [..., 2, 2], got {t.shape}")
    return 0.5 * np.arctan2(2.0 * t[..., 0, 1], t[..., 0, 0] - t[..., 1, 1])


def shear_stress_ratio(t: ArrayLike) -> FloatArray:
    """``-t_xy / (tr t / d)`` of ``t [..., d, d]`` -> ``[...]``: for the cell stress of a
    packing sheared along x (``x += gamma y``) the shear stress over the pressure."""
    t = np.asarray(t, dtype=np.float64)
    d = t.shape[-1]
    return -t[..., 0, 1] / (np.trace(t, axis1=-2, axis2=-1) / d)


def _wrapped(loo, full, period):
    # leave-one-out angles on the branch of the full-sample angle (an axis is defined
    # modulo ``period``): a wrap across the branch cut must not count as a jump of ``period``
    return full + (np.asarray(loo) - full + period / 2) % period - period / 2


def tensor_summary(packings: Sequence[Packing]) -> dict:
    """Anisotropy of an ensemble of packings (one geometry, any d): each measure is a
    function of the mean tensor over packings, ``{"value", "err"}`` with the jackknife error
    over packings (:func:`vctg_theory.stats.jackknife_se`):

    * ``stress_deviatoric_ratio`` -- :func:`anisotropy` of the mean :func:`cell_stress`;
    * ``fabric_anisotropy`` -- :func:`anisotropy` of the mean :func:`fabric_tensor`;
    * ``stress_ratio`` -- :func:`shear_stress_ratio` of the mean cell stress;
    * 2D only: ``stress_angle`` / ``fabric_angle`` -- :func:`principal_angle` (rad) of the
      mean tensors, and ``fabric_anisotropy_per_packing`` -- the mean and s.e. over packings
      of each packing's fabric anisotropy.

    Also ``mean_stress`` (the mean cell stress ``[d, d]`` as nested lists, ``eps / L^d``)."""
    if len(packings) < 2:
        raise ValueError(f"tensor_summary needs at least 2 packings, got {len(packings)}")
    S = np.array([cell_stress(p) for p in packings])
    R = np.array([fabric_tensor(p) for p in packings])
    dim = S.shape[-1]
    measures = [
        ("stress_deviatoric_ratio", S, anisotropy, None),
        ("fabric_anisotropy", R, anisotropy, None),
        ("stress_ratio", S, shear_stress_ratio, None),
    ]
    if dim == 2:
        measures = [
            ("stress_angle", S, principal_angle, np.pi),
            ("fabric_angle", R, principal_angle, np.pi),
        ] + measures
    out = {}
    for name, T, fn, period in measures:
        full = float(fn(T.mean(0)))
        loo = leave_one_out(lambda t, fn=fn: fn(t.mean(0)), T)
        if period is not None:
            loo = _wrapped(loo, full, period)
        out[name] = {"value": full, "err": jackknife_se(loo)}
    if dim == 2:
        m, e = mean_sem(anisotropy(R))
        out["fabric_anisotropy_per_packing"] = {"value": float(m), "err": float(e)}
    out["mean_stress"] = S.mean(0).tolist()
    return out
