"""Hessian of the pair energy, affine-force field and affine (Born) tensors of a contact network.

Everything here works on a :class:`ContactNetwork`: the non-rattler grains of a packing in
compact indices ``0 .. n-1`` and their contacts ``c = (i, j)`` with separations
``r_c = x_i - x_j`` (periodic minimum image, box units). For the one-sided harmonic law
``V(r) = (eps/2)(1 - r/a)^2`` (docs/conventions.md: packings) each contact has the normal stiffness
``k_c = V'' = eps/a^2`` and the contact force ``f_c = -V'(r) = (eps/a)(1 - r/a) >= 0``.

* Hessian ``H = d^2 U / dx dx`` ``[n d, n d]`` (sparse CSR, grain-major: row ``d i + a``):
  pair block ``K_c = k_c n n^T - (f_c / r_c)(I - n n^T)`` (``n = r_c / r_c``); the second
  term is the stress (tension) term, which softens transverse motion of compressed contacts.
* Affine-force field ``Xi = d^2 U / dx d eps`` ``[n d, d, d]``: the force on each grain per unit
  symmetric strain ``eps`` (lab-frame displacements, ``r_c -> (I + eps) r_c``):
  ``Xi[i a, k l] = sum_c (+-) (K_ak r_l + K_al r_k) / 2`` (+ for ``i``, - for ``j``).
* Affine energy tensor ``(1/V) d^2 U / d eps d eps`` at frozen non-affine displacements:
  ``(1/V) sum_c sym(K_ik r_j r_l)`` ``[d, d, d, d]``.
* Born tensor (Lagrangian strain ``eta = (F^T F - I)/2``):
  ``C^Born_ijkl = (1/V) sum_c (k_c + f_c / r_c) r_c^2 n_i n_j n_k n_l``.
* Virial stress, tension positive: ``tau = -(1/V) sum_c (f_c / r_c) r_c (x) r_c`` (the
  project's compressive stress is ``sigma = -tau``, pressure ``P = -tr tau / d``).

Units: lengths in box units ``L``, energies in ``eps``; ``H`` in ``eps/L^2``, ``Xi`` in
``eps/L``, tensors in ``eps/L^d``. float64 throughout.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse.linalg as splinalg

from vctg_sim.packing.contact_hessian import ContactNetwork, pair_blocks, pair_hessian
from vctg_sim.packing.jammed import Packing
from vctg_sim.packing.space import displacement

__all__ = [
    "ContactNetwork",
    "contact_network",
    "pair_hessian",
    "affine_force_field",
    "affine_energy_tensor",
    "born_tensor",
    "virial_stress",
    "symmetrize_minor",
    "HessianModes",
]


def contact_network(packing: Packing, eps: float = 1.0) -> ContactNetwork:
    """The non-rattler contact network of ``packing``.

    Separations come from the compensated positions ``positions + positions_lo`` with the
    minimum image of the cubic box (pairs are shorter than half the box, which the pair
    law already requires) or of the packing's general :class:`~vctg_sim.packing.cell.Cell`
    (``volume = det h``).
    """
    if not isinstance(packing, Packing):
        raise ValueError(f"packing must be a Packing, got {type(packing).__name__}")
    if packing.contacts.shape[0] == 0:
        raise ValueError("packing has no contacts among non-rattlers (not jammed)")
    keep = np.flatnonzero(~packing.rattler)
    compact = np.full(packing.n, -1, dtype=np.int64)
    compact[keep] = np.arange(keep.size)
    ci, cj = packing.contacts[:, 0], packing.contacts[:, 1]
    x = np.asarray(packing.positions, dtype=np.float64)
    if packing.cell is None:
        box = float(packing.box)
        dr = displacement(x[ci], x[cj], box)
        volume = box**packing.dim
    else:
        cell = packing.space
        dr = cell.displacement(x[ci], x[cj])
        volume = cell.volume
    if packing.positions_lo is not None:
        lo = np.asarray(packing.positions_lo, dtype=np.float64)
        dr += lo[ci] - lo[cj]
    i, j = compact[ci], compact[cj]
    if np.any(i < 0) or np.any(j < 0):
        raise ValueError("packing.contacts reference rattlers; expected the non-rattler network")
    return ContactNetwork(
        i=i,
        j=j,
        dr=dr,
        a_ij=packing.radii[ci] + packing.radii[cj],
        eps=float(eps),
        volume=volume,
        n=int(keep.size),
        grains=keep,
    )


def symmetrize_minor(T: np.ndarray) -> np.ndarray:
    """Symmetrise a rank-4 ``[d, d, d, d]`` tensor over ``ij`` and over ``kl``."""
    T = 0.5 * (T + T.transpose(1, 0, 2, 3))
    return 0.5 * (T + T.transpose(0, 1, 3, 2))


def affine_force_field(net: ContactNetwork) -> np.ndarray:
    """``Xi = d^2 U / dx d eps`` ``[n d, d, d]`` (symmetric in the last two indices).

    Row ``d g + a`` is the ``a`` component on grain ``g``; ``-Xi[:, k, l]`` is the force
    that the affine strain ``eps_kl`` (unit, symmetric) puts on each grain.
    """
    d, n = net.dim, net.n
    K = pair_blocks(net)
    per = np.einsum("cak,cl->cakl", K, net.dr)
    per = 0.5 * (per + per.transpose(0, 1, 3, 2))
    out = np.zeros((n, d, d, d))
    flat = per.reshape(per.shape[0], -1)
    o = out.reshape(n, -1)
    for q in range(flat.shape[1]):
        o[:, q] = np.bincount(net.i, flat[:, q], n) - np.bincount(net.j, flat[:, q], n)
    return out.reshape(n * d, d, d)


def affine_energy_tensor(net: ContactNetwork) -> np.ndarray:
    """``(1/V) d^2 U / d eps d eps`` at frozen non-affine displacements ``[d, d, d, d]``
    (linear symmetric strain, ``r_c -> (I + eps) r_c``)."""
    K = pair_blocks(net)
    T = np.einsum("cik,cj,cl->ijkl", K, net.dr, net.dr) / net.volume
    return symmetrize_minor(T)


def born_tensor(net: ContactNetwork) -> np.ndarray:
    """Born term in the Lagrangian strain ``[d, d, d, d]``:
    ``(1/V) sum_c (k_c + f_c/r_c) r_c^2 n n n n`` (full minor and major symmetry)."""
    r = net.r
    n_hat = net.dr / r[:, None]
    w = (net.stiffness + net.force / r) * r**2
    return np.einsum("c,ci,cj,ck,cl->ijkl", w, n_hat, n_hat, n_hat, n_hat) / net.volume


def virial_stress(net: ContactNetwork) -> np.ndarray:
    """Cauchy stress, tension positive, ``[d, d]``: ``-(1/V) sum_c (f_c/r_c) r_c (x) r_c``."""
    t = net.force / net.r
    return -np.einsum("c,ci,cj->ij", t, net.dr, net.dr) / net.volume


class HessianModes:
    """Lowest eigenvalues of the Hessian and its zero-mode count.

    Parameters
    ----------
    n_modes : number of lowest eigenvalues to report (``>= dim + 1``).
    zero_tol : eigenvalues with ``|lambda| <= zero_tol * k_med`` count as zero modes,
        ``k_med`` the median contact stiffness ``eps/a^2``.
    dense_max : below this many degrees of freedom the full spectrum is computed densely
        (exact inertia); above it ``scipy.sparse.linalg.eigsh`` in shift-invert mode
        around ``-zero_tol * k_med`` finds the eigenvalues nearest zero (a negative
        eigenvalue far below zero could then be missed; the dense path cannot miss it).

    :meth:`compute` takes a :class:`~vctg_sim.packing.contact_hessian.ContactNetwork` or a
    :class:`~vctg_sim.packing.jammed.Packing`. Results:
    ``eigenvalues [n_modes]`` (ascending, ``eps/L^2``), ``n_zero``, ``n_negative`` (below
    ``-zero_tol k_med``), ``lowest_nontrivial [n_modes - n_zero]``, ``translation_overlap``
    (fraction of the zero-mode space spanned by the ``d`` global translations, 1 on a
    rigid packing), ``positive_semidefinite``, ``rigid_spectrum`` (PSD with exactly ``d``
    zero modes, all of them translations), ``method`` (``'dense'`` or ``'eigsh'``).
    """

    def __init__(self, n_modes: int = 8, zero_tol: float = 1e-9, dense_max: int = 2000):
        if isinstance(n_modes, bool) or not isinstance(n_modes, (int, np.integer)) or n_modes < 4:
            raise ValueError(f"n_modes must be an integer >= 4, got {n_modes!r}")
        if not zero_tol > 0:
            raise ValueError(f"zero_tol must be > 0, got {zero_tol!r}")
        self.n_modes = int(n_modes)
        self.zero_tol = float(zero_tol)
        self.dense_max = int(dense_max)

    def compute(self, system: Packing | ContactNetwork) -> HessianModes:
        """Compute the spectrum of ``system`` (see the class docstring); returns ``self``."""
        net = contact_network(system) if isinstance(system, Packing) else system
        if not isinstance(net, ContactNetwork):
            raise ValueError(
                f"system must be a Packing or ContactNetwork, got {type(system).__name__}"
            )
        H = pair_hessian(net)
        d, ndof = net.dim, H.shape[0]
        k = min(self.n_modes, ndof)
        self.k_med = float(np.median(net.stiffness[net.stiffness > 0]))
        tol = self.zero_tol * self.k_med
        if ndof <= self.dense_max:
            w, v = np.linalg.eigh(H.toarray())
            self.method = "dense"
            self.n_negative = int((w < -tol).sum())
            w, v = w[:k], v[:, :k]
        else:
            # a seeded start vector: ARPACK's own is drawn from a process-wide stream, so the
            # result depended on what ran before (a 1e-8 agreement test failed once in ~10 runs)
            v0 = np.random.default_rng(0).standard_normal(ndof)
            w, v = splinalg.eigsh(H, k=k, sigma=-tol, which="LM", v0=v0)
            order = np.argsort(w)
            w, v = w[order], v[:, order]
            self.method = "eigsh"
            self.n_negative = int((w < -tol).sum())
        zero = np.abs(w) <= tol
        self.eigenvalues = w
        self.n_zero = int(zero.sum())
        self.lowest_nontrivial = w[~zero]
        T = np.zeros((ndof, d))
        for a in range(d):
            T[a::d, a] = 1.0 / np.sqrt(net.n)
        Z = v[:, zero]
        # singular values of T^T Z are cosines of the principal angles between the spaces
        self.translation_overlap = (
            float(np.sum(np.linalg.svd(T.T @ Z, compute_uv=False) ** 2)) / d if Z.shape[1] else 0.0
        )
        self.positive_semidefinite = self.n_negative == 0
        self.rigid_spectrum = bool(
            self.positive_semidefinite and self.n_zero == d and self.translation_overlap > 1 - 1e-8
        )
        return self
