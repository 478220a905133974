"""The point-force protocol's continuum response in a general periodic cell.

:class:`vctg_theory.pointforce.PointForceModel` sums the theory's Green's function over the
cube's lattice ``q = 2 pi n / L``; a sheared packing's images sit on the lattice of its cell,
``q = 2 pi h^-T n`` (:meth:`vctg_sim.cell.Cell.q_lattice`), which shifts the images of the
force along x by ``gamma L`` per period in y.  :class:`CellPointForceModel` is the same sum on
the cell's lattice (same protocol, same sector quadrature), so the mirror asymmetry that the
sheared images alone give an *isotropic* ``Lambda`` can be told apart from that of an
anisotropic one.  The compensating line ``y = -a`` must be a lattice plane of the cell
(simple shear of x by y: cell vector 1 along x), as :func:`vctg_sim.response.periodic_geometry`
requires; its force density has Fourier modes only on the reciprocal vectors with ``q_x = 0``.

For ``h = I`` it reproduces ``PointForceModel`` (to rounding; tested).  Units as there:
response per unit force ``F`` in ``F / L^d``; 2D only.
"""
from __future__ import annotations

import numpy as np
from scipy import special

from vctg_theory.pointforce import PointForceProtocol

from .cell import as_cell

__all__ = ["CellPointForceModel"]


class CellPointForceModel:
    """Sector-averaged response of the point-force protocol on the lattice of ``cell``.

    ``CellPointForceModel(protocol, cell, n_max=32)``: ``n_max`` modes per reduced axis;
    :meth:`response` ``(green, F) -> [n_theta, 3]`` with ``green(q [m, 2]) -> [m, 3, 2]``.
    """

    def __init__(self, protocol: PointForceProtocol, cell, n_max: int = 32):
        if not isinstance(protocol, PointForceProtocol):
            raise ValueError(f"protocol must be a PointForceProtocol, got {type(protocol).__name__}")
        cell = as_cell(cell, 2, "cell")
        if abs(cell.h[1, 0]) > 0:
            raise ValueError("cell: the compensating line y = const must be a lattice plane (cell vector 1 "
                             f"along x, h[1, 0] = 0); got h = {cell.h.tolist()}")
        if isinstance(n_max, bool) or int(n_max) != n_max or n_max < 1:
            raise ValueError(f"n_max must be a positive integer, got {n_max!r}")
        self.protocol, self.cell, self.n = protocol, cell, 3
        ax = np.arange(-int(n_max), int(n_max) + 1)
        nv = np.stack(np.meshgrid(ax, ax, indexing="ij"), -1).reshape(-1, 2)
        nv = nv[np.any(nv != 0, axis=1)]
        q = 2 * np.pi * nv @ cell.h_inv                     # rows: 2 pi h^-T n
        x = np.linalg.norm(q, axis=1) * protocol.r0
        f = np.zeros(q.shape, complex)
        f[:, 1] = -2 * special.j1(x) / x
        line = np.abs(q[:, 0]) < 1e-9 * np.abs(q).max()
        f[line, 1] += np.exp(-1j * q[line, 1] * protocol.a)
        #: lattice ``q [m, 2]``, force density per unit force ``f [m, 2]``, cell area ``V``
        self.q, self.f_unit, self.V = q, f, cell.volume
        self.S = self._sector_phases()

    def _sector_phases(self, nr=10, nt=8) -> np.ndarray:
        """Sector averages of ``exp(-i q.r)`` ``[n_theta, m]`` (the quadrature of
        ``PointForceModel``: Gauss-Legendre in r with weight r, uniform in theta)."""
        pr = self.protocol
        r1, r2 = pr.annulus
        xr, wr = np.polynomial.legendre.leggauss(nr)
        r = 0.5 * (r2 - r1) * xr + 0.5 * (r2 + r1)
        wr = wr * r
        edges = pr.sector_edges(2)
        S = np.empty((pr.n_theta, self.q.shape[0]), complex)
        for s in range(pr.n_theta):
            th = edges[s] + (np.arange(nt) + 0.5) / nt * (edges[s + 1] - edges[s])
            R, T = np.meshgrid(r, th, indexing="ij")
            W = np.broadcast_to(wr[:, None], R.shape).ravel()
            pts = np.stack([R * np.cos(T), R * np.sin(T)], -1).reshape(-1, 2)
            S[s] = (W / W.sum()) @ np.exp(-1j * pts @ self.q.T)
        return S

    def response(self, green, F: float = 1.0) -> np.ndarray:
        """Sector-averaged response ``[n_theta, 3]`` (Voigt, tensor components) to force ``F``."""
        G = green(self.q)
        if G.shape != (self.q.shape[0], 3, 2):
            raise ValueError(f"green(q) must return shape ({self.q.shape[0]}, 3, 2), got {G.shape}")
        return (self.S @ (float(F) * np.einsum("qad,qd->qa", G, self.f_unit))).real / self.V

