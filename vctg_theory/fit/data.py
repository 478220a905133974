"""Data containers of the fit layer (plain arrays; never imports ``vctg_sim``).

* :class:`CorrelationData` -- lattice ``q``, mean ``C``, ``C_err``, optional per-packing ``C``;
* :class:`AngularProfileData` -- bin-centre angular profiles;
* :class:`ResponseData` -- the angular point-force response on the annulus, with its
  :class:`~vctg_theory.pointforce.PointForceProtocol` (the one protocol type, shared with
  :mod:`vctg_sim.observables.point_force_response`; re-exported here).

Each ``from_measurement`` adapter reads the public attributes of the simulator's
accumulators (``StressCorrelation``: ``q, C, C_err, n_packings, L``;
``PointForceResponse``: ``angular(), F, protocol, n_packings``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, Protocol

import numpy as np

from ..array_types import ArrayLike, BoolArray, ComplexArray, FloatArray
from ..defaults import RESPONSE_ERROR_FLOOR
from ..pointforce import PointForceProtocol, check_cell_matrix
from ..stats import mean_sem
from ..voigt import voigt_size

__all__ = [
    "CorrelationData",
    "AngularProfileData",
    "ResponseData",
    "PointForceProtocol",
    "half_space",
    "CorrelationMeasurement",
    "ResponseMeasurement",
]


class CorrelationMeasurement(Protocol):
    """What :meth:`~vctg_theory.fit.CorrelationData.from_measurement` and
    :meth:`~vctg_theory.fit.AngularProfileData.from_measurement` read of a measured stress
    correlation (a ``vctg_sim.observables.stress_correlation.StressCorrelation`` has these):
    ``q [nq, d]`` lattice wavevectors (1/L), ``C [nq, n, n]`` the mean correlator and
    ``C_err`` its standard error (complex), ``n_packings``, ``L`` the box side(s), ``q_max``
    and :meth:`angular_profile`."""

    q: FloatArray
    C: ComplexArray
    C_err: ComplexArray
    n_packings: int
    L: ArrayLike
    q_max: float | None

    def angular_profile(self, kind: Literal["mean", "integral"] = ...) -> tuple[FloatArray, ...]:
        """``(theta, value, err)`` (2D) or ``(theta, phi, value, err)`` (3D)."""
        ...


class ResponseMeasurement(Protocol):
    """What :meth:`~vctg_theory.fit.ResponseData.from_measurement` reads of a measured
    point-force response (a ``vctg_sim.observables.point_force_response.PointForceResponse``
    has these): the total force ``F``, the ``protocol``, ``n_packings`` and :meth:`angular`;
    its ``cell``, the packings' cell matrix, is read when present."""

    F: float
    protocol: PointForceProtocol
    n_packings: int

    def angular(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``(theta [n_theta], response [n_theta, n], err [n_theta, n])``."""
        ...


def half_space(q: ArrayLike) -> BoolArray:
    """Mask ``[nq]`` keeping one of each ``+-q`` pair (first non-zero component positive)."""
    q = np.asarray(q, float)
    tol = 1e-12 * np.linalg.norm(q, axis=1, keepdims=True)
    nz = np.abs(q) > tol
    first = np.argmax(nz, axis=1)
    return q[np.arange(q.shape[0]), first] > 0


@dataclass
class CorrelationData:
    """Measured correlator on lattice ``q``.

    ``q [nq, d]`` (1/L); ``C [nq, n, n]`` complex mean over packings of
    ``Delta sigma(q) Delta sigma(q)^H`` (docs/conventions.md: measurements normalisation: the
    kernel's);
    ``C_err`` complex standard error (real part: s.e. of Re C); ``n_packings``; optional
    ``samples [P, nq, n, n]`` per-packing ``C`` (for the bootstrap and sandwich errors);
    ``box`` side(s) ``L``; optional ``leak [nq, n, n]`` complex, a known additive term of the
    measured ``C`` that the theory does not describe (the paper protocol's mean-subtraction
    leak, measured from the same packings; the correlation term adds it to the model), with
    its per-packing ``leak_samples [P, nq, n, n]`` when ``samples`` are kept.
    """

    q: np.ndarray
    C: np.ndarray
    C_err: np.ndarray | None
    n_packings: int
    samples: np.ndarray | None = None
    box: object = 1.0
    leak: np.ndarray | None = None
    leak_samples: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.q = np.asarray(self.q, float)
        self.C = np.asarray(self.C)
        if self.q.ndim != 2 or self.q.shape[1] not in (2, 3):
            raise ValueError(f"q must have shape (nq, 2) or (nq, 3), got {self.q.shape}")
        d = self.q.shape[1]
        n = voigt_size(d)
        if self.C.shape != (self.q.shape[0], n, n):
            raise ValueError(
                f"C must have shape ({self.q.shape[0]}, {n}, {n}) for q of shape "
                f"{self.q.shape}; got {self.C.shape}"
            )
        if self.C_err is not None:
            self.C_err = np.asarray(self.C_err)
            if self.C_err.shape != self.C.shape:
                raise ValueError(f"C_err shape {self.C_err.shape} != C shape {self.C.shape}")
        if self.samples is not None:
            self.samples = np.asarray(self.samples)
            if self.samples.ndim != 4 or self.samples.shape[1:] != self.C.shape:
                raise ValueError(
                    f"samples must have shape (P,) + {self.C.shape}, got {self.samples.shape}"
                )
            self.n_packings = self.samples.shape[0]
        if (
            isinstance(self.n_packings, bool)
            or int(self.n_packings) != self.n_packings
            or self.n_packings < 1
        ):
            raise ValueError(f"n_packings must be a positive integer, got {self.n_packings!r}")
        self.n_packings = int(self.n_packings)
        if not np.all(np.isfinite(self.C)):
            raise ValueError("C contains non-finite values")
        if not np.all(np.isfinite(self.q)):
            raise ValueError("q contains non-finite values")
        if self.leak_samples is not None:
            self.leak_samples = np.asarray(self.leak_samples)
            if self.leak_samples.shape != (self.n_packings,) + self.C.shape:
                raise ValueError(
                    f"leak_samples must have shape ({self.n_packings},) + {self.C.shape}, "
                    f"got {self.leak_samples.shape}"
                )
            if self.leak is None:
                self.leak = self.leak_samples.mean(axis=0)
        if self.leak is not None:
            self.leak = np.asarray(self.leak)
            if self.leak.shape != self.C.shape or not np.all(np.isfinite(self.leak)):
                raise ValueError(
                    f"leak must be finite with the shape of C {self.C.shape}, got {self.leak.shape}"
                )

    @property
    def dim(self) -> int:
        return self.q.shape[1]

    @property
    def n(self) -> int:
        return voigt_size(self.dim)

    @classmethod
    def from_samples(
        cls,
        q: ArrayLike,
        samples: ArrayLike,
        box: ArrayLike = 1.0,
        keep_samples: bool = True,
        leak_samples: ArrayLike | None = None,
    ) -> CorrelationData:
        """From per-packing correlators ``samples [P, nq, n, n]`` (and optionally their leaks,
        same shape)."""
        s = np.asarray(samples)
        if s.ndim != 4:
            raise ValueError(f"samples must have shape (P, nq, n, n), got {s.shape}")
        mean, err = mean_sem(s)
        if s.shape[0] < 2:
            err = np.full(mean.shape, np.nan + 1j * np.nan)
        leak = None if leak_samples is None else np.asarray(leak_samples).mean(axis=0)
        return cls(
            q,
            mean,
            err,
            s.shape[0],
            s if keep_samples else None,
            box,
            leak,
            leak_samples if keep_samples else None,
        )

    @classmethod
    def from_fields(
        cls,
        q: ArrayLike,
        fields: ArrayLike,
        box: ArrayLike = 1.0,
        keep_samples: bool = True,
        leak_samples: ArrayLike | None = None,
    ) -> CorrelationData:
        """From per-packing Fourier fields ``fields [P, nq, n]`` (``Delta sigma^p(q)``);
        ``leak_samples [P, nq, n, n]`` optional (see the class docstring)."""
        f = np.asarray(fields)
        if f.ndim != 3:
            raise ValueError(f"fields must have shape (P, nq, n), got {f.shape}")
        return cls.from_samples(
            q, f[..., :, None] * np.conj(f[..., None, :]), box, keep_samples, leak_samples
        )

    @classmethod
    def from_measurement(
        cls, sc: CorrelationMeasurement, samples: ArrayLike | None = None
    ) -> CorrelationData:
        """From a ``vctg_sim.observables.stress_correlation.StressCorrelation`` (``q, C, C_err,
        n_packings, L``);
        ``samples`` (per-packing C) optional."""
        if samples is not None:
            return cls.from_samples(sc.q, samples, box=sc.L)
        return cls(sc.q, sc.C, sc.C_err, sc.n_packings, None, sc.L)

    def select(self, q_max: float | None = None, half: bool = True) -> CorrelationData:
        """Points with ``0 < |q| <= q_max`` (and one of each ``+-q`` pair if ``half``)."""
        qn = np.linalg.norm(self.q, axis=1)
        keep = qn > 0
        if q_max is not None:
            q_max = float(q_max)
            if not np.isfinite(q_max) or q_max <= 0:
                raise ValueError(f"q_max must be finite and > 0, got {q_max}")
            keep &= qn <= q_max * (1 + 1e-12)
        if half:
            keep &= half_space(self.q)
        if not np.any(keep):
            raise ValueError(f"no data points with 0 < |q| <= q_max = {q_max}")
        return CorrelationData(
            self.q[keep],
            self.C[keep],
            None if self.C_err is None else self.C_err[keep],
            self.n_packings,
            None if self.samples is None else self.samples[:, keep],
            self.box,
            None if self.leak is None else self.leak[keep],
            None if self.leak_samples is None else self.leak_samples[:, keep],
        )

    def resample(self, idx: ArrayLike) -> CorrelationData:
        """Bootstrap replicate: the packings ``idx`` (needs ``samples``)."""
        if self.samples is None:
            raise ValueError("bootstrap needs per-packing samples (CorrelationData.samples)")
        idx = np.asarray(idx)
        if self.leak is not None and self.leak_samples is None:
            raise ValueError("bootstrap of leak-corrected data needs per-packing leak_samples")
        return CorrelationData.from_samples(
            self.q,
            self.samples[idx],
            self.box,
            True,
            None if self.leak is None else self.leak_samples[idx],
        )


@dataclass
class AngularProfileData:
    """Angular profile ``value [nb, n, n]`` (``err`` same shape) at bin-centre directions.

    2D: ``theta [nb]`` (``q = (cos, sin)``); 3D: ``theta [nt]``, ``phi [np]`` (polar angle of
    ``q`` from z, azimuth) with ``value [nt, np, n, n]``.  ``kind='mean'`` (plain lattice
    mean in the bin, model ``C(theta)``) or ``'integral'`` (``int q^{d-1} dq C``: model
    ``C(theta) q_max^d / d``).  Antipodal bins duplicate each other; only half are used.
    """

    theta: np.ndarray
    value: np.ndarray
    err: np.ndarray
    n_packings: int
    kind: str = "mean"
    q_max: float | None = None
    phi: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.kind not in ("mean", "integral"):
            raise ValueError(f"kind must be 'mean' or 'integral', got {self.kind!r}")
        if self.kind == "integral" and not self.q_max:
            raise ValueError("kind='integral' needs q_max")

    @classmethod
    def from_measurement(
        cls, sc: CorrelationMeasurement, kind: Literal["mean", "integral"] = "mean"
    ) -> AngularProfileData:
        """From ``StressCorrelation.angular_profile(kind)``."""
        out = sc.angular_profile(kind)
        if len(out) == 3:
            return cls(out[0], out[1], out[2], sc.n_packings, kind, sc.q_max)
        return cls(out[0], out[2], out[3], sc.n_packings, kind, sc.q_max, phi=out[1])

    def directions(self) -> tuple[FloatArray, ComplexArray, ComplexArray]:
        """``(q_hat [m, d], value [m, n, n], err [m, n, n])`` of the bins used."""
        t = np.asarray(self.theta, float)
        v, e = np.asarray(self.value), np.asarray(self.err)
        if self.phi is None:
            qh = np.stack([np.cos(t), np.sin(t)], -1)
            keep = (t >= -np.pi / 2 - 1e-12) & (t < np.pi / 2 - 1e-12)
            if v.shape[:1] != t.shape:
                raise ValueError(f"value must have shape ({t.size}, n, n), got {v.shape}")
        else:
            p = np.asarray(self.phi, float)
            T, Pp = np.meshgrid(t, p, indexing="ij")
            qh = np.stack([np.sin(T) * np.cos(Pp), np.sin(T) * np.sin(Pp), np.cos(T)], -1).reshape(
                -1, 3
            )
            keep = (T < np.pi / 2).ravel()
            v, e = v.reshape((-1,) + v.shape[-2:]), e.reshape((-1,) + e.shape[-2:])
        keep &= np.all(np.isfinite(v.real), axis=(-1, -2))
        return qh[keep], v[keep], e[keep]


@dataclass
class ResponseData:
    """Angular point-force response on the annulus.

    ``theta [nt]`` sector centres (2D: ``atan2(y, x)``; 3D: polar angle from ``+y``),
    ``value [nt, n]``, ``err [nt, n]`` (stress response to a total force ``F``: ``-F y_hat``
    on the disc of radius ``protocol.r0`` at the origin, ``+F y_hat`` on ``y = -protocol.a``),
    ``protocol`` (:class:`PointForceProtocol`, its ``n_theta`` must equal ``nt``), ``n_packings``,
    ``h``: the packings' periodic cell ``[d, d]`` (columns the cell vectors, box units; None:
    the cube of side ``protocol.box``), whose lattice the model's force images sit on.
    ``component_corr [n, n]``: the correlation between the ``n`` components of one sector's
    response, the same in every sector (:meth:`from_packings` pools it over sectors); None:
    independent errors.  Why: the normal components share a sector's contact forces, and on
    3D N = 512 packings their errors correlate at +0.41 -- treated as independent, the
    response chi^2 understates the noise along a pressure-like change of the model.
    """

    theta: np.ndarray
    value: np.ndarray
    err: np.ndarray
    F: float
    protocol: PointForceProtocol = field(default_factory=PointForceProtocol)
    n_packings: int = 1
    h: np.ndarray | None = None
    component_corr: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.theta = np.asarray(self.theta, float)
        self.value = np.asarray(self.value, float)
        self.err = np.asarray(self.err, float)
        if not isinstance(self.protocol, PointForceProtocol):
            raise ValueError(
                f"protocol must be a PointForceProtocol, got {type(self.protocol).__name__}"
            )
        if (
            self.value.ndim != 2
            or self.value.shape[0] != self.theta.size
            or self.value.shape[1] not in (3, 6)
        ):
            raise ValueError(
                f"value must have shape ({self.theta.size}, 3 or 6), got {self.value.shape}"
            )
        if self.err.shape != self.value.shape:
            raise ValueError(f"err shape {self.err.shape} != value shape {self.value.shape}")
        if self.theta.size != self.protocol.n_theta:
            raise ValueError(
                f"theta has {self.theta.size} sectors but protocol.n_theta = "
                f"{self.protocol.n_theta}"
            )
        if not (np.isfinite(self.F) and self.F != 0):
            raise ValueError(f"F must be finite and non-zero, got {self.F!r}")
        if (
            isinstance(self.n_packings, bool)
            or int(self.n_packings) != self.n_packings
            or self.n_packings < 1
        ):
            raise ValueError(f"n_packings must be a positive integer, got {self.n_packings!r}")
        if self.h is not None:
            self.h = check_cell_matrix(self.h, self.dim)
        if self.component_corr is not None:
            R = np.asarray(self.component_corr, float)
            n = self.value.shape[1]
            if (
                R.shape != (n, n)
                or not np.all(np.isfinite(R))
                or not np.allclose(R, R.T, atol=1e-12)
            ):
                raise ValueError(
                    f"component_corr must be a finite symmetric ({n}, {n}) matrix, got shape "
                    f"{R.shape}"
                )
            if not np.allclose(np.diag(R), 1.0, atol=1e-9) or np.linalg.eigvalsh(R).min() <= 1e-9:
                raise ValueError(
                    "component_corr must be a correlation matrix: unit diagonal, positive definite"
                )
            if not np.all(np.isfinite(self.err)) or np.any(self.err <= 0):
                raise ValueError(
                    "component_corr needs a finite, positive err in every sector and component"
                )
            self.component_corr = R

    @property
    def dim(self) -> int:
        return 2 if self.value.shape[1] == 3 else 3

    @classmethod
    def from_packings(
        cls,
        per_packing: ArrayLike,
        F: float,
        protocol: PointForceProtocol,
        h: ArrayLike | None = None,
        error_floor: float = RESPONSE_ERROR_FLOOR,
        correlated: bool = True,
    ) -> ResponseData:
        """From the responses of single packings ``per_packing [P, n_theta, n]`` (each to the
        total force ``F``): their mean, its standard error over the packings (floored as in
        :meth:`floored`) and, with ``correlated``, the components' correlation within a sector
        pooled over the sectors (``(P - 1) n_theta`` degrees of freedom: from 8 packings a
        sector's own 6 x 6 correlation is noise, the pooled one is not)."""
        a = np.asarray(per_packing, float)
        if a.ndim != 3 or a.shape[0] < 3 or a.shape[2] not in (3, 6):
            raise ValueError(
                f"per_packing must have shape (P >= 3, n_theta, 3 or 6), got {a.shape}"
            )
        if not np.all(np.isfinite(a)):
            raise ValueError("per_packing must be finite")
        P = a.shape[0]
        m, sd = a.mean(0), a.std(0, ddof=1)
        R = None
        if correlated:
            ok = np.all(sd > 0, axis=1)
            if not np.any(ok):
                raise ValueError(
                    "per_packing: no sector whose components all vary over the packings"
                )
            z = (a[:, ok] - m[ok]) / sd[ok]
            R = np.einsum("kti,ktj->ij", z, z) / ((P - 1) * int(ok.sum()))
            R = 0.5 * (R + R.T)
            d = np.sqrt(np.diag(R))
            R = R / d[:, None] / d[None, :]
        dim = 2 if a.shape[2] == 3 else 3
        out = cls(protocol.sector_centres(dim), m, sd / np.sqrt(P), F, protocol, P, h).floored(
            error_floor
        )
        return cls(out.theta, out.value, out.err, F, protocol, P, out.h, R)

    @classmethod
    def from_measurement(
        cls, resp: ResponseMeasurement, error_floor: float = RESPONSE_ERROR_FLOOR
    ) -> ResponseData:
        """From a ``vctg_sim.observables.point_force_response.PointForceResponse`` (``angular(), F,
        protocol,
        n_packings``, ``cell``: the packings' cell matrix or None), errors floored as in
        :meth:`floored`."""
        th, v, e = resp.angular()
        return cls(
            th, v, e, resp.F, resp.protocol, resp.n_packings, getattr(resp, "cell", None)
        ).floored(error_floor)

    def floored(self, fraction: float = RESPONSE_ERROR_FLOOR) -> ResponseData:
        """Copy with every standard error floored at ``fraction`` x its component's median
        error (a s.e. over few packings can be ~0 by accident in one sector, which would give
        that sector all the weight); ``fraction = 0`` leaves them."""
        if not (np.isfinite(fraction) and fraction >= 0):
            raise ValueError(f"fraction must be finite and >= 0, got {fraction!r}")
        err = self.err
        if fraction > 0:
            # a component with no finite error (one packing: no s.e.) has no median to floor at
            fin = np.isfinite(err)
            med = np.array(
                [
                    np.median(err[fin[:, j], j]) if fin[:, j].any() else np.nan
                    for j in range(err.shape[1])
                ]
            )
            err = np.where(np.isfinite(med)[None, :], np.maximum(err, fraction * med[None, :]), err)
        return ResponseData(
            self.theta,
            self.value,
            err,
            self.F,
            self.protocol,
            self.n_packings,
            self.h,
            self.component_corr,
        )
