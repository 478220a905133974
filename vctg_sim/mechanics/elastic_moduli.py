"""Mechanical (Hessian) elastic moduli of a packing's fixed periodic cell.

The quasi-static elastic tensor is the affine term minus the non-affine relaxation
through the Hessian (:mod:`vctg_sim.mechanics.hessian` has the pieces):

    C = C^aff - (1/V) Xi^T H^+ Xi,

with ``H^+ Xi`` from one sparse LU solve of ``H`` with one grain pinned (the ``d`` global
translations are the null space of a rigid packing's Hessian and ``Xi`` is orthogonal to
them, so the pinned solve projected onto the complement of the translations is exactly
``H^+ Xi``). Under a prestress ``tau`` (Cauchy, tension positive; the project's
compressive stress is ``sigma = -tau``) three tensors differ by terms of order the
pressure; :class:`ElasticModuli` gives all three, per unit reference volume ``V``:

``energy``  ``(1/V) d^2 U / d eps d eps`` of the *relaxed* energy in the linear symmetric
    strain ``eps`` (cell and positions mapped by ``F = I + eps``). This is the tensor of
    ``jax_md.elasticity.athermal_moduli`` (``U/V = U_0/V + tau:eps + eps:C:eps/2``).
``lagrangian``  the same in the Lagrangian strain ``eta = (F^T F - I)/2``:
    ``C^eta = energy - S(tau)``, ``S_ijkl = sym_(ij),(kl) delta_ik tau_jl``; its affine
    part is the Born term :func:`~vctg_sim.mechanics.hessian.born_tensor`.
``stress_response``  ``d tau_ij / d eps_kl`` of the Cauchy stress after re-minimisation
    (strain, re-minimise, measure the stress; the Birch coefficients):
    ``B = C^eta + 2 S(tau) - tau (x) delta``. Under hydrostatic pressure ``p``,
    ``B = C^eta + p (delta_ij delta_kl - delta_ik delta_jl - delta_il delta_jk)``; ``B``
    is then also the Hessian of the enthalpy ``U + p V`` in the cell strain, so its
    eigenvalues decide whether the fixed cell is stable to a homogeneous strain
    (Dagois-Bohy et al., PRL 109, 095703 (2012)).

Moduli (:func:`isotropic_moduli`, applied to any of the tensors): bulk
``K_bulk = T_iijj / d^2`` (for ``stress_response``: ``-V dP/dV``), shear = the orientation
average of the simple-shear modulus ``mu = (T_ijij - T_iijj/d) / ((d-1)(d+2))`` (jax-md's
angle-averaged ``G``), ``lam = K_bulk - 2 mu / d`` (the isotropic part
``lam delta delta + mu (delta delta + delta delta)``). Differences under hydrostatic ``p``:
``K_bulk(stress_response) = K_bulk(energy) + p (d - 1)/d`` and
``mu(stress_response) = mu(energy) - p/2``. Comparisons with O'Hern et al. (2003) use the
stress-response moduli (their ``B = phi dp/dphi`` and shear stress per shear strain).

Voigt matrices (project convention, docs/conventions.md: Voigt order): ``L[a, b] = T_ijkl R_b``
(``vctg_theory.voigt.tensor_to_voigt_matrix``); the isotropic ``L`` has diagonal
``lam + 2 mu``, normal off-diagonal ``lam``, shear diagonal ``2 mu`` like the paper's
``Lambda^{-1}``. Units ``eps/L^d``.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sparse
import scipy.sparse.linalg as splinalg

from vctg_sim.mechanics.hessian import (
    ContactNetwork,
    affine_energy_tensor,
    affine_force_field,
    born_tensor,
    contact_network,
    pair_hessian,
    symmetrize_minor,
    virial_stress,
)
from vctg_sim.packing.jammed import Packing
from vctg_theory.array_types import FloatArray
from vctg_theory.voigt import tensor_to_voigt_matrix, voigt_pairs

__all__ = [
    "ElasticModuli",
    "IsotropicModuli",
    "isotropic_moduli",
    "mandel_matrix",
    "mandel_eigenvalues",
    "prestress_tensor",
    "nonaffine_solve",
    "paper_K_nu",
]


def prestress_tensor(tau: np.ndarray) -> np.ndarray:
    """``S_ijkl(tau) = (d_ik tau_jl + d_il tau_jk + d_jk tau_il + d_jl tau_ik) / 4``
    ``[d, d, d, d]`` for a symmetric stress ``tau [d, d]``."""
    tau = np.asarray(tau, dtype=np.float64)
    e = np.eye(tau.shape[0])
    return 0.25 * (
        np.einsum("ik,jl->ijkl", e, tau)
        + np.einsum("il,jk->ijkl", e, tau)
        + np.einsum("jk,il->ijkl", e, tau)
        + np.einsum("jl,ik->ijkl", e, tau)
    )


def mandel_matrix(T: np.ndarray) -> np.ndarray:
    """Mandel form ``[n, n]`` of a rank-4 tensor ``[d, d, d, d]`` (minor symmetric):
    ``M_ab = w_a w_b T_ab`` with ``w = 1`` (normal) or ``sqrt 2`` (shear), Voigt order.
    ``eps:T:eps = m^T M m`` with ``m_a = w_a eps_a``, so the eigenvalues of its symmetric
    part are the stiffnesses of the homogeneous strain modes (isotropic: ``d K_bulk`` once
    and ``2 mu`` for the other ``n - 1``)."""
    T = np.asarray(T, dtype=np.float64)
    pairs = voigt_pairs(T.shape[0])
    w = np.array([1.0 if i == j else np.sqrt(2.0) for i, j in pairs])
    M = np.array([[T[i, j, k, l] for (k, l) in pairs] for (i, j) in pairs])
    return M * w[:, None] * w[None, :]


def mandel_eigenvalues(T: np.ndarray) -> np.ndarray:
    """Ascending eigenvalues ``[n]`` of the symmetric part of :func:`mandel_matrix`."""
    M = mandel_matrix(T)
    return np.linalg.eigvalsh(0.5 * (M + M.T))


class IsotropicModuli:
    """Isotropic projection of a rank-4 elastic tensor ``T [d, d, d, d]``.

    Attributes: ``bulk = T_iijj / d^2``, ``shear = (T_ijij - T_iijj/d)/((d-1)(d+2))``,
    ``lam = bulk - 2 shear / d``, ``shear_over_bulk``; the paper's Poisson ratio
    ``nu = lam / (2(lam + mu))`` and stiffness ``K`` (:func:`paper_K_nu`); the standard
    Poisson ratio ``poisson_standard`` (``lam/(lam + 2 mu)`` in 2D, ``lam/(2(lam + mu))``
    in 3D); ``anisotropy``: norm of ``T`` minus its isotropic part over the norm of ``T``.
    """

    def __init__(self, T: np.ndarray):
        T = np.asarray(T, dtype=np.float64)
        d = T.shape[0]
        if T.shape != (d,) * 4 or d not in (2, 3):
            raise ValueError(f"T must have shape (d, d, d, d) with d = 2 or 3, got {T.shape}")
        iijj = float(np.einsum("iijj->", T))
        ijij = float(np.einsum("ijij->", T))
        self.dim = d
        self.bulk = iijj / d**2
        self.shear = (ijij - iijj / d) / ((d - 1) * (d + 2))
        self.lam = self.bulk - 2.0 * self.shear / d
        e = np.eye(d)
        iso = self.lam * np.einsum("ij,kl->ijkl", e, e) + self.shear * (
            np.einsum("ik,jl->ijkl", e, e) + np.einsum("il,jk->ijkl", e, e)
        )
        self.anisotropy = float(np.linalg.norm(T - iso) / np.linalg.norm(T))
        with np.errstate(divide="ignore", invalid="ignore"):
            self.shear_over_bulk = self.shear / self.bulk
            self.K_paper, self.nu_paper = paper_K_nu(self.lam, self.shear, d)
            self.poisson_standard = (
                self.lam / (self.lam + 2 * self.shear)
                if d == 2
                else self.lam / (2 * (self.lam + self.shear))
            )

    def as_dict(self) -> dict:
        return {
            k: float(getattr(self, k))
            for k in (
                "bulk",
                "shear",
                "lam",
                "shear_over_bulk",
                "K_paper",
                "nu_paper",
                "poisson_standard",
                "anisotropy",
            )
        }


def isotropic_moduli(T: np.ndarray) -> IsotropicModuli:
    """:class:`IsotropicModuli` of ``T [d, d, d, d]``."""
    return IsotropicModuli(T)


def paper_K_nu(lam: float, mu: float, dim: int) -> tuple[float, float]:
    """The paper's ``(K, nu)`` from Lame constants: ``nu = lam/(2(lam + mu))``,
    ``K_2D = mu (lam + mu)/(lam + 2 mu)``, ``K_3D = (4 mu/9)(3 lam + 2 mu)/(lam + 2 mu)``
    (docs/conventions.md: Voigt order; the emergent moduli are reported in the same variables)."""
    if dim == 2:
        K = mu * (lam + mu) / (lam + 2 * mu)
    elif dim == 3:
        K = (4 * mu / 9) * (3 * lam + 2 * mu) / (lam + 2 * mu)
    else:
        raise ValueError(f"dim must be 2 or 3, got {dim!r}")
    return K, lam / (2 * (lam + mu))


def nonaffine_solve(H: sparse.spmatrix, rhs: np.ndarray, dim: int) -> tuple[FloatArray, float]:
    """Minimum-norm solution ``u = H^+ rhs`` ``[n d, q]`` for a Hessian whose null space
    is the ``d`` global translations and right-hand sides ``rhs [n d, q]`` orthogonal to
    them (the affine-force field is: each contact adds and subtracts the same vector).

    One grain (the one with the largest diagonal) is pinned, the reduced matrix is
    factorised once (``scipy.sparse.linalg.splu``), and the solution is shifted to zero
    mean displacement. Returns ``(u, relative_residual)`` with
    ``|H u - rhs| / |rhs|`` (Frobenius). ValueError if the reduced Hessian is singular
    (a floppy, non-rigid network).
    """
    ndof = H.shape[0]
    n = ndof // dim
    diag = H.diagonal().reshape(n, dim).sum(axis=1)
    pin = int(np.argmax(diag))
    keep = np.ones(ndof, dtype=bool)
    keep[dim * pin : dim * pin + dim] = False
    Hr = H.tocsr()[keep][:, keep].tocsc()
    try:
        lu = splinalg.splu(Hr, permc_spec="MMD_AT_PLUS_A")
    except RuntimeError as e:
        raise ValueError(
            f"Hessian with one grain pinned is singular ({e}): the contact network is not rigid"
        ) from None
    u = np.zeros((ndof, rhs.shape[1]))
    u[keep] = lu.solve(np.ascontiguousarray(rhs[keep]))
    u3 = u.reshape(n, dim, -1)
    u3 -= u3.mean(axis=0, keepdims=True)
    res = float(np.linalg.norm(H @ u - rhs) / np.linalg.norm(rhs))
    if not np.isfinite(res):
        raise ValueError(
            "non-affine solve produced non-finite values: the contact network is not rigid"
        )
    return u, res


class ElasticModuli:
    """Quasi-static elastic tensors of the fixed periodic cell of one packing.

    Parameters
    ----------
    eps : energy scale of the pair law (the simulator's is 1).
    solve_rtol : largest accepted relative residual of the non-affine solve; above it
        :meth:`compute` raises ValueError.

    :meth:`compute` takes a :class:`~vctg_sim.packing.jammed.Packing` (its non-rattler contact
    network) or a :class:`~vctg_sim.mechanics.hessian.ContactNetwork` and returns ``self``.

    Results (tensors ``[d, d, d, d]`` in ``eps/L^d``; see the module docstring for which
    is which): ``born`` (Lagrangian Born term), ``affine`` (affine energy tensor in
    ``eps``), ``nonaffine`` (``Xi^T H^+ Xi / V``), ``energy``, ``lagrangian``,
    ``stress_response``; ``stress`` (Cauchy, tension positive, ``[d, d]``), ``pressure``
    (``-tr stress / d``); ``nonaffine_displacement`` ``[n, d, n_voigt]`` (``H^+ Xi`` per
    unit Voigt strain), ``solve_residual``, ``force_residual`` (max net force on the
    network / mean contact force), ``cell_eigenvalues`` (:func:`mandel_eigenvalues` of
    ``stress_response``) and ``cell_stable`` (all of them > 0: the rule that decides
    whether a packing enters ensemble averages, see :mod:`vctg_sim.mechanics.moduli_ensemble`).
    :meth:`voigt` returns any tensor as the project's Voigt matrix, :meth:`isotropic`
    its :class:`IsotropicModuli`.
    """

    def __init__(self, eps: float = 1.0, solve_rtol: float = 1e-8):
        if not eps > 0:
            raise ValueError(f"eps must be > 0, got {eps!r}")
        if not solve_rtol > 0:
            raise ValueError(f"solve_rtol must be > 0, got {solve_rtol!r}")
        self.eps = float(eps)
        self.solve_rtol = float(solve_rtol)

    #: the names of the tensors :meth:`voigt` and :meth:`isotropic` take
    TENSORS = ("born", "affine", "nonaffine", "energy", "lagrangian", "stress_response")

    def compute(self, system: Packing | ContactNetwork) -> ElasticModuli:
        """Compute every tensor of ``system`` (see the class docstring); returns ``self``."""
        if isinstance(system, Packing):
            net = contact_network(system, self.eps)
        elif isinstance(system, ContactNetwork):
            net = system
        else:
            raise ValueError(
                f"system must be a Packing or ContactNetwork, got {type(system).__name__}"
            )
        d = net.dim
        pairs = voigt_pairs(d)
        H = pair_hessian(net)
        Xi = affine_force_field(net)
        rhs = np.stack([Xi[:, k, l] for (k, l) in pairs], axis=1)
        u, res = nonaffine_solve(H, rhs, d)
        if res > self.solve_rtol:
            # Xi of a perfect crystal vanishes by symmetry (every grain an inversion
            # centre), so rhs is rounding noise whose net force -- a translation, which no
            # displacement balances -- dominates the residual: solve with it removed
            r3 = rhs.reshape(net.n, d, -1)
            rhs_t = (r3 - r3.mean(axis=0, keepdims=True)).reshape(rhs.shape)
            u, res_t = nonaffine_solve(H, rhs_t, d)
            res = res_t * float(np.linalg.norm(rhs_t) / np.linalg.norm(rhs))
        if res > self.solve_rtol:
            raise ValueError(
                f"non-affine solve residual {res:.3g} > solve_rtol "
                f"{self.solve_rtol:.3g}: Hessian too ill-conditioned or not rigid"
            )
        na = np.zeros((d,) * 4)
        for b, (k, l) in enumerate(pairs):
            col = np.einsum("gij,g->ij", Xi, u[:, b])
            na[:, :, k, l] = col
            na[:, :, l, k] = col
        na = symmetrize_minor(0.5 * (na + na.transpose(2, 3, 0, 1))) / net.volume
        tau = virial_stress(net)
        S = prestress_tensor(tau)
        self.network = net
        self.dim = d
        self.stress = tau
        self.pressure = float(-np.trace(tau) / d)
        self.born = born_tensor(net)
        self.affine = affine_energy_tensor(net)
        self.nonaffine = na
        self.energy = self.affine - na
        self.lagrangian = self.energy - S
        self.stress_response = self.lagrangian + 2.0 * S - np.einsum("ij,kl->ijkl", tau, np.eye(d))
        self.nonaffine_displacement = u.reshape(net.n, d, len(pairs))
        self.solve_residual = res
        self.force_residual = net.force_residual()
        self.cell_eigenvalues = mandel_eigenvalues(self.stress_response)
        self.cell_stable = bool(self.cell_eigenvalues[0] > 0.0)
        return self

    def voigt(self, name: str = "stress_response") -> np.ndarray:
        """Voigt matrix ``[n, n]`` (``L[a, b] = T_ijkl R_b``) of one of :attr:`TENSORS`."""
        if name not in self.TENSORS:
            raise ValueError(f"name must be one of {self.TENSORS}, got {name!r}")
        return tensor_to_voigt_matrix(getattr(self, name), self.dim)

    def isotropic(self, name: str = "stress_response") -> IsotropicModuli:
        """:class:`IsotropicModuli` of one of :attr:`TENSORS`."""
        if name not in self.TENSORS:
            raise ValueError(f"name must be one of {self.TENSORS}, got {name!r}")
        return IsotropicModuli(getattr(self, name))
