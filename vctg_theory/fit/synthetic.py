"""Synthetic data in the measurement's formats, drawn from the theory (the cheap "continuum
scene" the fit layer is tested on): Gaussian stress fields with the kernel's correlations
(:class:`vctg_theory.sampler.StressFieldSampler`) -> :class:`CorrelationData`; the theory's
point-force response plus noise -> :class:`ResponseData`.  Every random step takes ``seed``."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from ..array_types import ArrayLike
from ..kernels import green
from ..moduli import ModulusClass
from ..pointforce import PointForceModel, PointForceProtocol
from ..sampler import StressFieldSampler
from ..voigt import check_dim
from .data import CorrelationData, ResponseData, half_space
from .spec import ClassSpec, screening_envelope

__all__ = ["synthetic_correlation_data", "model_correlation_data", "synthetic_response_data"]


def synthetic_correlation_data(
    m: ModulusClass,
    values: Mapping[str, float],
    grid: int | Sequence[int] = 32,
    n_samples: int = 16,
    q_max: float | None = None,
    seed: int | np.random.Generator | None = None,
    box: ArrayLike = 1.0,
    keep_samples: bool = True,
    ell: float = 0.0,
) -> CorrelationData:
    """Sampled-field correlation data for class ``m`` (a ``ModulusClass``) at ``values``;
    ``ell`` (units L, >= 0): the screening length -- each field is multiplied by
    ``(1 + ell^2 q^2)^(-1/2)``, so its correlator is ``C(q) / (1 + ell^2 q^2)`` (``ell = 0``:
    the same fields as without it).

    ``q [nq, d]``: lattice points ``0 < |q| <= q_max`` (default: strictly inside the largest
    sphere in the grid's Nyquist cube, so no Nyquist sample); ``C [nq, n, n]`` complex mean
    over ``n_samples`` fields of ``sigma(q) sigma(q)^H``; ``C_err`` complex standard error;
    the per-sample ``C`` when ``keep_samples`` (bootstrap, sandwich errors).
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
    if not (
        isinstance(ell, (int, float))
        and not isinstance(ell, bool)
        and np.isfinite(ell)
        and ell >= 0
    ):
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


def model_correlation_data(
    spec: ClassSpec,
    p: Mapping[str, float],
    q: ArrayLike,
    n_samples: int = 16,
    seed: int | np.random.Generator | None = None,
    box: float = 1.0,
    keep_samples: bool = True,
) -> CorrelationData:
    """Correlation data on any lattice -- a sheared cell's ``q = 2 pi h^-T n``, say, which the
    grid sampler of :func:`synthetic_correlation_data` cannot give: per sample and point an
    independent circular complex Gaussian ``sigma(q) [n]`` with covariance ``C(q)`` of
    ``spec`` at fit coordinates ``p`` (:meth:`~vctg_theory.fit.ClassSpec.correlator`; ``C`` has rank
    ``n - d``, so ``sigma = U sqrt(max(w, 0)) z`` from its eigen-decomposition).  That is
    what the Whittle likelihood assumes of one member of each ``+-q`` pair, so ``q [nq, d]``
    must hold one member of each pair (:func:`~vctg_theory.fit.data.half_space`) and no
    ``q = 0``.  Same units as the data the model was fitted to (``box`` passed on)."""
    if not isinstance(spec, ClassSpec):
        raise ValueError(f"spec must be a ClassSpec, got {type(spec).__name__}")
    q = np.asarray(q, float)
    if q.ndim != 2 or q.shape[1] != spec.dim or q.shape[0] == 0:
        raise ValueError(f"q must have shape (nq, {spec.dim}) with nq >= 1, got {q.shape}")
    if not np.all(np.isfinite(q)) or np.any(np.linalg.norm(q, axis=1) == 0):
        raise ValueError("q must be finite and non-zero (q = 0 carries no fluctuation)")
    if not np.all(half_space(q)):
        raise ValueError(
            "q must hold one member of each +-q pair (half_space(q) all True): "
            "sigma(-q) = conj sigma(q) is not an independent draw"
        )
    if isinstance(n_samples, bool) or int(n_samples) != n_samples or n_samples < 1:
        raise ValueError(f"n_samples must be a positive integer, got {n_samples!r}")
    C = spec.correlator(q, p)
    C = 0.5 * (C + np.conj(np.swapaxes(C, -1, -2)))
    w, U = np.linalg.eigh(C)
    A = U * np.sqrt(np.maximum(w, 0.0))[:, None, :]  # C = A A^H
    rng = np.random.default_rng(seed)
    nq, n = q.shape[0], C.shape[-1]
    z = (
        rng.standard_normal((int(n_samples), nq, n))
        + 1j * rng.standard_normal((int(n_samples), nq, n))
    ) / np.sqrt(2)
    fields = np.einsum("qij,pqj->pqi", A, z)
    return CorrelationData.from_fields(q, fields, box=box, keep_samples=keep_samples)


def synthetic_response_data(
    m: ModulusClass,
    values: Mapping[str, float],
    F: float = 10.0,
    rel_noise: float = 0.02,
    protocol: PointForceProtocol | None = None,
    seed: int | np.random.Generator | None = None,
    n_max: int | None = None,
    n_packings: int = 16,
) -> ResponseData:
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
    return ResponseData(
        protocol.sector_centres(d),
        clean + s * rng.standard_normal(clean.shape),
        np.full(clean.shape, s),
        F,
        protocol,
        n_packings,
    )
