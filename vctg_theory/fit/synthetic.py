"""Synthetic data in the measurement's formats, drawn from the theory (the cheap "continuum
scene" the fit layer is tested on): Gaussian stress fields with the kernel's correlations
(:class:`vctg_theory.sampler.StressFieldSampler`) -> :class:`CorrelationData`; the theory's
point-force response plus noise -> :class:`ResponseData`.  Every random step takes ``seed``."""
from __future__ import annotations

import numpy as np

from ..kernels import green
from ..pointforce import PointForceModel, PointForceProtocol
from ..sampler import StressFieldSampler
from ..voigt import check_dim
from .data import CorrelationData, ResponseData
from .spec import screening_envelope

__all__ = ["synthetic_correlation_data", "synthetic_response_data"]


def synthetic_correlation_data(m, values, grid=32, n_samples=16, q_max=None, seed=None,
                               box=1.0, keep_samples=True, ell=0.0) -> CorrelationData:
    """Sampled-field correlation data for class ``m`` (a ``ModulusClass``) at ``values``;
    ``ell`` (units L, >= 0): the screening length -- each field is multiplied by
    ``(1 + ell^2 q^2)^(-1/2)``, so its correlator is ``C(q) / (1 + ell^2 q^2)`` (``ell = 0``:
    the same fields as without it).

    ``q [nq, d]``: lattice points ``0 < |q| <= q_max`` (default: strictly inside the largest
    sphere in the grid's Nyquist cube, so no Nyquist sample); ``C [nq, n, n]`` complex mean
    over ``n_samples`` fields of ``sigma(q) sigma(q)^H``; ``C_err`` complex standard error; the per-sample ``C`` when
    ``keep_samples`` (bootstrap, sandwich errors).
    """
    smp = StressFieldSampler(m, values, grid, box)
    qf = smp.q.reshape(-1, smp.dim)
    qn = np.linalg.norm(qf, axis=1)
    if q_max is None:
        # strictly inside: a Nyquist sample is real, not complex Gaussian, and after a rotation
        # the half-space rule would keep both members of its pair
        q_max = smp.nyquist_q_max() * (1 - 1e-9)
    q_max = float(q_max)
    if not np.isfinite(q_max) or q_max <= 0:
        raise ValueError(f"q_max must be finite and > 0, got {q_max}")
    keep = (qn > 0) & (qn <= q_max * (1 + 1e-12))
    if not np.any(keep):
        raise ValueError(f"no lattice q with 0 < |q| <= q_max = {q_max}")
    if isinstance(n_samples, bool) or int(n_samples) != n_samples or n_samples < 1:
        raise ValueError(f"n_samples must be a positive integer, got {n_samples!r}")
    if not (isinstance(ell, (int, float)) and not isinstance(ell, bool) and np.isfinite(ell) and ell >= 0):
        raise ValueError(f"ell must be a finite number >= 0 (a length, units of L), got {ell!r}")
    amp = np.sqrt(screening_envelope(qf[keep], float(ell) ** 2))[:, None]
    rng = smp.rng(seed)
    samples = np.empty((int(n_samples), int(keep.sum()), smp.n, smp.n), dtype=complex)
    for p in range(int(n_samples)):
        s = smp.fourier(rng).reshape(-1, smp.n)[keep]
        if ell > 0:
            s = s * amp
        samples[p] = s[:, :, None] * np.conj(s[:, None, :])
    return CorrelationData.from_samples(qf[keep], samples, box=smp.L, keep_samples=keep_samples)


def synthetic_response_data(m, values, F=10.0, rel_noise=0.02, protocol: PointForceProtocol | None = None,
                            seed=None, n_max=None, n_packings=16) -> ResponseData:
    """Theory angular response of the point-force ``protocol`` (default
    :class:`PointForceProtocol`) for class ``m`` at ``values`` and total force ``F``, plus
    Gaussian noise of standard deviation ``rel_noise * max|response|`` (reported as ``err``)."""
    d = check_dim(m.dim)
    protocol = PointForceProtocol() if protocol is None else protocol
    if not (np.isfinite(rel_noise) and rel_noise >= 0):
        raise ValueError(f"rel_noise must be finite and >= 0, got {rel_noise!r}")
    G = green(m)
    vals = dict(values)
    clean = PointForceModel(protocol, d, n_max).response(lambda q: G(q, **vals), F)
    rng = np.random.default_rng(seed)
    s = rel_noise * np.abs(clean).max()
    return ResponseData(protocol.sector_centres(d), clean + s * rng.standard_normal(clean.shape),
                        np.full(clean.shape, s), F, protocol, n_packings)
