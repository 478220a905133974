"""The point-force protocol and its prediction: the angular stress response on an annulus.

:class:`PointForceProtocol` is the one value type of the protocol's geometry (used by the
measurement :mod:`vctg_sim.observables.point_force_response`, the fit's response term and the
synthetic data);
:class:`PointForceModel` turns a Green's function ``G(q)`` into the sector-averaged
response the measurement reports.  numpy/scipy.special only (a prediction, not inference).

Model: ``sigma(r) = (1/V) sum_{q != 0} G(q) f(q) exp(-i q.r)`` on the periodic lattice
``q = 2 pi n / L`` (or, for a general periodic cell ``h`` -- columns the cell vectors, e.g. a
sheared packing's -- ``q = 2 pi h^-T n`` and ``V = det h``: the images of the force sit on the
cell's lattice, which a sheared cell shifts along x by ``gamma L`` per period in y), with
``f(q)`` the Fourier transform of the applied force density:
``-F y_hat`` times the disc (ball) form factor of radius ``r0`` at the origin, plus
``+F y_hat exp(-i q_y a)`` on the line (plane) ``y = -a`` (only ``q_perp = 0`` modes).  The
uniform ``q = 0`` part is not predicted.  The response is averaged over ``n_theta``
sectors of the annulus ``r1 <= r <= r2`` (2D: sectors of ``theta = atan2(y, x)`` over
``(-pi, pi]``; 3D: cones of the polar angle from ``+y`` over ``[0, pi]``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import special

from .defaults import POINT_FORCE
from .voigt import check_dim, voigt_size

__all__ = ["PointForceProtocol", "PointForceModel", "check_cell_matrix"]


def check_cell_matrix(h, dim: int) -> np.ndarray:
    """``h [dim, dim]`` (columns the cell vectors, box units; or an object with that matrix as
    its ``h``, e.g. a ``vctg_sim.packing.cell.Cell``) as a float array: finite, ``det h > 0``, and
    ``y = const`` a lattice plane (every column but the second with zero y component), which
    the protocol's counter-force line needs.  ValueError naming ``h``."""
    try:
        h = np.array(getattr(h, "h", h), dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"h must be a [{dim}, {dim}] cell matrix, got {h!r}") from None
    if h.shape != (dim, dim) or not np.all(np.isfinite(h)):
        raise ValueError(
            f"h must be a finite [{dim}, {dim}] cell matrix (columns the cell vectors), "
            f"got shape {h.shape}"
        )
    if not np.linalg.det(h) > 0:
        raise ValueError(
            f"h must have det h > 0 (a right-handed cell), got det = {np.linalg.det(h):.4g}"
        )
    if np.any(np.delete(h[1], 1) != 0):
        raise ValueError(
            "h: the point-force protocol's counter-force line needs lattice planes y = const "
            "(every cell vector but the second with zero y component, e.g. simple shear of x "
            f"by y); got {h.tolist()}"
        )
    return h


@dataclass(frozen=True)
class PointForceProtocol:
    """Geometry of the point-force protocol (lengths in units of the box side, ``box = L``).

    ``r0`` disc (ball) radius of the applied force; ``a`` distance of the counter-force line
    (plane) ``y = -a``; ``annulus = (r1, r2)`` of the angular response; ``n_theta`` sectors
    (even); ``box`` the periodic box side ``L``.  Defaults:
    :data:`vctg_theory.defaults.POINT_FORCE`.
    """

    r0: float = POINT_FORCE["r0"]
    a: float = POINT_FORCE["a"]
    annulus: tuple = POINT_FORCE["annulus"]
    n_theta: int = POINT_FORCE["n_theta"]
    box: float = 1.0

    def __post_init__(self):
        for name in ("r0", "a", "box"):
            v = getattr(self, name)
            if (
                isinstance(v, bool)
                or not isinstance(v, (int, float))
                or not math.isfinite(v)
                or v <= 0
            ):
                raise ValueError(
                    f"PointForceProtocol: {name} must be a finite number > 0, got {v!r}"
                )
        if not self.a > self.r0:
            raise ValueError(
                f"PointForceProtocol: a must be > r0, got a={self.a!r}, r0={self.r0!r}"
            )
        try:
            r1, r2 = (float(x) for x in self.annulus)
        except (TypeError, ValueError):
            raise ValueError(
                f"PointForceProtocol: annulus must be (r_in, r_out), got {self.annulus!r}"
            ) from None
        if not 0 <= r1 < r2 <= self.box / 2:
            raise ValueError(
                f"PointForceProtocol: annulus must satisfy 0 <= r_in < r_out <= box/2, "
                f"got {self.annulus!r}"
            )
        n = self.n_theta
        if isinstance(n, bool) or int(n) != n or n < 2 or n % 2:
            raise ValueError(f"PointForceProtocol: n_theta must be an even integer >= 2, got {n!r}")
        object.__setattr__(self, "annulus", (r1, r2))
        object.__setattr__(self, "n_theta", int(n))
        for name in ("r0", "a", "box"):
            object.__setattr__(self, name, float(getattr(self, name)))

    def sector_edges(self, dim: int) -> np.ndarray:
        """Sector edges ``[n_theta + 1]`` (2D: ``atan2(y, x)`` over ``[-pi, pi]``; 3D: polar
        angle from ``+y`` over ``[0, pi]``), radians."""
        if check_dim(dim) == 2:
            return np.linspace(-np.pi, np.pi, self.n_theta + 1)
        return np.linspace(0.0, np.pi, self.n_theta + 1)

    def sector_centres(self, dim: int) -> np.ndarray:
        """Sector centres ``[n_theta]`` (radians)."""
        e = self.sector_edges(dim)
        return 0.5 * (e[1:] + e[:-1])

    def to_dict(self) -> dict:
        return {
            "r0": self.r0,
            "a": self.a,
            "annulus": list(self.annulus),
            "n_theta": self.n_theta,
            "box": self.box,
        }


class PointForceModel:
    """Sector-averaged response of the protocol for any Green's function.

    ``PointForceModel(protocol, dim, n_max=None, h=None)``: ``n_max`` lattice modes per axis
    (default 64 in 2D, 14 in 3D; 2D 32 -> 64 -> 96 changes the model by 2e-3, 1e-3 relative);
    ``h`` ``[d, d]``: the periodic cell (columns the cell vectors, box units; None: the cube of
    side ``protocol.box``).  The counter-force line (plane) ``y = -a`` must be a lattice plane
    of the cell: every cell vector but the second has zero y component (simple shear of x by y).
    :meth:`response` ``(green, F)`` -> ``[n_theta, n]`` stress (units of F / L^d)
    with ``green(q [m, d]) -> G [m, n, d]`` complex (:func:`vctg_theory.green`).
    """

    def __init__(self, protocol: PointForceProtocol, dim: int, n_max: int | None = None, h=None):
        if not isinstance(protocol, PointForceProtocol):
            raise ValueError(
                f"protocol must be a PointForceProtocol, got {type(protocol).__name__}"
            )
        d = self.dim = check_dim(dim)
        self.protocol = protocol
        self.n = voigt_size(d)
        n_max = int(n_max or (64 if d == 2 else 14))
        if n_max < 1:
            raise ValueError(f"n_max must be a positive integer, got {n_max!r}")
        self.h = None if h is None else check_cell_matrix(h, d)
        L = protocol.box
        ax = np.arange(-n_max, n_max + 1)
        nv = np.stack(np.meshgrid(*([ax] * d), indexing="ij"), -1).reshape(-1, d)
        nz = np.any(nv != 0, axis=1)
        if self.h is None:
            k = 2 * np.pi / L
            q = nv[nz] * k
            k1, to_reduced, V = ax * k, None, L**d
        else:
            # q . r = 2 pi n . s with s = h^-1 r: the phases stay separable in reduced coordinates
            h_inv = np.linalg.inv(self.h)
            q = 2 * np.pi * nv[nz] @ h_inv
            k1, to_reduced, V = 2 * np.pi * ax, h_inv, float(np.linalg.det(self.h))
        x = np.linalg.norm(q, axis=1) * protocol.r0
        form = 2 * special.j1(x) / x if d == 2 else 3 * (np.sin(x) - x * np.cos(x)) / x**3
        f = np.zeros(q.shape, complex)
        f[:, 1] = -form
        # the line's modes: q normal to the plane y = -a, i.e. n = 0 but along the second axis
        # (for a cell the plane is spanned by the other cell vectors)
        line = np.all(np.delete(nv[nz], 1, axis=1) == 0, axis=1)
        f[line, 1] += np.exp(-1j * q[line, 1] * protocol.a)
        # the stress is real: sigma(-q) = conj(sigma(q)) and S(-q) = conj(S(q)), so the sum over
        # the lattice is twice the real part of the sum over the half with the first nonzero
        # component of n positive (half the Green's function evaluations)
        span = 2 * n_max + 1
        half = (nv[nz] @ (span ** np.arange(d - 1, -1, -1))) > 0
        #: half lattice ``q [m, d]`` (n lexicographically positive), force density per unit
        #: force ``f [m, d]``, cell volume ``V``
        self.q, self.f_unit, self.V = q[half], f[half], V
        self.n_vectors = nv[nz][half]
        self.S = self._sector_phases(k1, to_reduced)[:, np.flatnonzero(nz)[half]]

    def _sector_phases(self, k1, to_reduced=None, nr=10, nt=8, nphi=16):
        """Sector averages of ``exp(-i q.r)`` on the product lattice ``k1^d`` -> ``[nb, nq]``
        (separable per axis: only ``npts x len(k1)`` exponentials per sector); with
        ``to_reduced`` (``h^-1``) the quadrature points are taken to reduced coordinates
        first (``q.r = k1_n . s``)."""
        d, pr = self.dim, self.protocol
        r1, r2 = pr.annulus
        xr, wr = np.polynomial.legendre.leggauss(nr)
        r = 0.5 * (r2 - r1) * xr + 0.5 * (r2 + r1)
        wr = wr * r ** (d - 1)
        edges = pr.sector_edges(d)
        m = k1.size
        S = np.empty((pr.n_theta, m**d), complex)
        for s in range(pr.n_theta):
            if d == 2:
                th = edges[s] + (np.arange(nt) + 0.5) / nt * (edges[s + 1] - edges[s])
                R, T = np.meshgrid(r, th, indexing="ij")
                W = np.broadcast_to(wr[:, None], R.shape)
                pts = np.stack([R * np.cos(T), R * np.sin(T)], -1).reshape(-1, 2)
            else:  # polar angle from +y, uniform in cos within the cone
                c = np.cos(edges[s]) + (np.arange(nt) + 0.5) / nt * (
                    np.cos(edges[s + 1]) - np.cos(edges[s])
                )
                ph = (np.arange(nphi) + 0.5) / nphi * 2 * np.pi
                R, Cc, Ph = np.meshgrid(r, c, ph, indexing="ij")
                W = np.broadcast_to(wr[:, None, None], R.shape)
                sn = np.sqrt(1 - Cc**2)
                pts = np.stack([R * sn * np.cos(Ph), R * Cc, R * sn * np.sin(Ph)], -1).reshape(
                    -1, 3
                )
            w = W.ravel() / W.sum()
            if to_reduced is not None:
                pts = pts @ to_reduced.T
            e = [np.exp(-1j * pts[:, i : i + 1] * k1[None, :]) for i in range(d)]  # [npts, m]
            A = (e[0] * w[:, None])[:, :, None] * e[1][:, None, :]  # [npts, m, m]
            if d == 2:
                S[s] = A.sum(0).ravel()
            else:
                S[s] = (A.reshape(A.shape[0], -1).T @ e[2]).ravel()
        return S

    def fourier_stress(self, green, F: float = 1.0, rotation=None) -> np.ndarray:
        """``sigma(q) = G(q) f(q)`` ``[m, n]`` complex on the model's half lattice ``self.q``;
        with ``rotation = (Q [d, d], Rv [n, n])`` ``green`` is given in the frame rotated by
        ``Q`` and the result is that frame's ``G(q Q) Q^T f(q)`` (rotate it to the lab with
        ``Rv``, as :meth:`response` does after the sector sums)."""
        q, f = self.q, self.f_unit
        if rotation is not None:
            Q = self._rotation(rotation)[0]
            q, f = q @ Q, f @ Q
        G = green(q)
        if G.shape != (self.q.shape[0], self.n, self.dim):
            raise ValueError(
                f"green(q) must return shape ({self.q.shape[0]}, {self.n}, {self.dim}), "
                f"got {G.shape}"
            )
        return float(F) * np.einsum("qad,qd->qa", G, f)

    def response(self, green, F: float = 1.0, rotation=None) -> np.ndarray:
        """Sector-averaged response ``[n_theta, n]`` (Voigt, tensor components) to force ``F``.

        ``rotation = (Q, Rv)``: ``green`` is the Green's function in axes rotated by ``Q``
        (``[d, d]``; ``Rv [n, n]`` its Voigt rotation), i.e. the lab one is
        ``Rv G(q Q) Q^T`` (:meth:`vctg_theory.fit.ClassSpec.green`); the rotations are applied to
        the ``[m, d]`` force and the ``[n_theta, n]`` sector sums instead of ``m`` matrices."""
        out = 2 * (self.S @ self.fourier_stress(green, F, rotation)).real / self.V
        return out if rotation is None else out @ self._rotation(rotation)[1].T

    def _rotation(self, rotation):
        """``(Q [d, d], Rv [n, n])`` checked (ValueError naming the expected form)."""
        try:
            Q, Rv = (np.asarray(r, float) for r in rotation)
        except (TypeError, ValueError):
            raise ValueError(
                f"rotation must be a pair (Q [{self.dim}, {self.dim}], Rv [{self.n}, {self.n}])"
            ) from None
        if (
            Q.shape != (self.dim, self.dim)
            or Rv.shape != (self.n, self.n)
            or not np.allclose(Q @ Q.T, np.eye(self.dim), atol=1e-10)
        ):
            raise ValueError(
                f"rotation must be (Q, Rv) with Q a ({self.dim}, {self.dim}) rotation and Rv "
                f"({self.n}, {self.n}); got shapes {Q.shape}, {Rv.shape}"
            )
        return Q, Rv
