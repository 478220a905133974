"""The contact network of grains and its pair Hessian (no packing machinery).

A :class:`ContactNetwork` is a set of contacts ``c = (i, j)`` among ``n`` grains with
separations ``r_c = x_i - x_j`` (box units); for the one-sided harmonic law ``V(r) =
(eps/2)(1 - r/a)^2`` each contact has the normal stiffness ``k_c = eps/a^2`` and the contact
force ``f_c = (eps/a)(1 - r/a) >= 0``.  :func:`pair_hessian` assembles
``H = d^2 U / dx dx`` ``[n d, n d]`` (sparse CSR, grain-major rows ``d i + a``) from the pair
blocks ``K_c = k_c n n^T - (f_c / r_c)(I - n n^T)``.  Built from a packing by
:func:`vctg_sim.mechanics.hessian.contact_network`; used directly by the minimiser's Newton polish
(:mod:`vctg_sim.packing.newton`), which must not import the packing layer.

Units: ``H`` in ``eps/L^2``.  float64 throughout.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sparse

__all__ = ["ContactNetwork", "pair_blocks", "pair_hessian"]


@dataclass(frozen=True)
class ContactNetwork:
    """Contacts among ``n`` grains (compact indices).

    i, j : ``[m]`` int64 grain indices of each contact. dr : ``[m, dim]`` separations
    ``x_i - x_j`` (box units). a_ij : ``[m]`` contact distances. eps : energy scale.
    volume : cell volume ``L^d``. n : number of grains. grains : ``[n]`` indices of these
    grains in the packing they came from (``arange(n)`` if built directly).
    """

    i: np.ndarray
    j: np.ndarray
    dr: np.ndarray
    a_ij: np.ndarray
    eps: float
    volume: float
    n: int
    grains: np.ndarray

    @property
    def dim(self) -> int:
        return int(self.dr.shape[1])

    @property
    def r(self) -> np.ndarray:
        """Contact lengths ``[m]``."""
        return np.sqrt(np.einsum("ca,ca->c", self.dr, self.dr))

    @property
    def stiffness(self) -> np.ndarray:
        """``k_c = eps / a^2`` ``[m]`` for contacts (overlap > 0), 0 for pairs apart."""
        return np.where(self.r < self.a_ij, self.eps / self.a_ij**2, 0.0)

    @property
    def force(self) -> np.ndarray:
        """Repulsive contact-force magnitudes ``f_c = (eps/a)(1 - r/a)_+`` ``[m]``."""
        return self.eps / self.a_ij * np.maximum(1.0 - self.r / self.a_ij, 0.0)

    def net_force(self) -> np.ndarray:
        """Net contact force on every grain ``[n, dim]`` (zero at mechanical equilibrium)."""
        fvec = (self.force / self.r)[:, None] * self.dr
        out = np.zeros((self.n, self.dim))
        for a in range(self.dim):
            out[:, a] = np.bincount(self.i, fvec[:, a], self.n) - np.bincount(
                self.j, fvec[:, a], self.n
            )
        return out

    def force_residual(self) -> float:
        """``max_g |net force| / mean contact force`` on this network."""
        f = self.force
        fmean = float(f[f > 0].mean()) if np.any(f > 0) else 0.0
        if fmean == 0.0:
            return 0.0
        return float(np.sqrt((self.net_force() ** 2).sum(axis=1).max())) / fmean


def pair_blocks(net: ContactNetwork) -> np.ndarray:
    """Pair Hessian blocks ``K_c`` ``[m, d, d]`` (zero for pairs apart)."""
    r = net.r
    n_hat = net.dr / r[:, None]
    nn = n_hat[:, :, None] * n_hat[:, None, :]
    t = net.force / r
    eye = np.eye(net.dim)[None]
    return net.stiffness[:, None, None] * nn - t[:, None, None] * (eye - nn)


def pair_hessian(net: ContactNetwork) -> sparse.csr_matrix:
    """Hessian ``d^2 U / dx dx`` ``[n d, n d]`` (CSR, symmetric, grain-major rows)."""
    d, n = net.dim, net.n
    K = pair_blocks(net)
    ga, gb = np.meshgrid(np.arange(d), np.arange(d), indexing="ij")
    a, b = ga.ravel(), gb.ravel()
    ri = (d * net.i[:, None] + a[None]).ravel()
    rj = (d * net.j[:, None] + a[None]).ravel()
    ci = (d * net.i[:, None] + b[None]).ravel()
    cj = (d * net.j[:, None] + b[None]).ravel()
    v = K.reshape(-1, d * d).ravel()
    rows = np.concatenate([ri, rj, ri, rj])
    cols = np.concatenate([ci, cj, cj, ci])
    vals = np.concatenate([v, v, -v, -v])
    return sparse.coo_matrix((vals, (rows, cols)), shape=(d * n, d * n)).tocsr()
