"""A packing's non-rattler network in a homogeneously deformed periodic cell, re-minimised.

The packing's cell ``h0`` (the unit cube, or its general :class:`~vctg_sim.packing.cell.Cell`) is
deformed to ``h = F h0`` (``F = I + eps``) and handled here through fixed separations: every
candidate pair keeps its reference separation
``r0 = x_i - x_j + shift`` (minimum image in the undeformed cell, from the simulator's
:class:`~vctg_sim.packing.neighbors.NeighborList` with a skin) and in the deformed cell becomes
``F r0 + u_i - u_j``, with ``u`` the non-affine displacements (lab frame). The energy is
the same one-sided harmonic law, re-minimised over ``u`` by Newton's method (sparse solve
with one grain pinned; the piecewise-smooth energy converges in a few steps from the
affine start) to a force residual at the float64 floor. The Cauchy stress is the virial
over the deformed volume ``det F det h0``.

:func:`finite_difference_moduli` uses it for the quasi-static tensors by central
differences: the stress-response tensor ``d tau/d eps`` from the stress, and the energy
tensor ``(1/V) d^2 U/d eps d eps`` from the relaxed energy -- independent of the Hessian
route in :mod:`vctg_sim.mechanics.elastic_moduli` except for sharing the pair law. The step must not
change the contact set (then the response is not linear); the result says whether it did.

Shapes: ``strain [d, d]`` symmetric; positions ``[n, d]``; units box units and ``eps``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vctg_sim.mechanics.elastic_moduli import nonaffine_solve
from vctg_sim.mechanics.hessian import ContactNetwork, pair_hessian, virial_stress
from vctg_sim.packing.jammed import Packing
from vctg_sim.packing.neighbors import NeighborList
from vctg_theory.array_types import ArrayLike
from vctg_theory.voigt import R_weights, voigt_matrix_to_tensor, voigt_pairs

__all__ = ["CellState", "StrainedCell", "FiniteDifferenceModuli", "finite_difference_moduli"]


@dataclass
class CellState:
    """Relaxed state of the deformed cell: ``energy`` (eps), ``stress`` Cauchy
    (tension positive) ``[d, d]``, ``volume``, ``contacts`` (sorted candidate-pair indices
    with overlap > 0), ``residual`` (max net force / mean contact force), ``converged``,
    ``n_newton``, ``displacement`` ``[n, d]`` non-affine part (lab frame)."""

    energy: float
    stress: np.ndarray
    volume: float
    contacts: np.ndarray
    residual: float
    converged: bool
    n_newton: int
    displacement: np.ndarray


class StrainedCell:
    """Non-rattler network of ``packing`` in the cell deformed by ``F = I + strain``.

    Parameters
    ----------
    packing : a jammed :class:`~vctg_sim.packing.jammed.Packing` (its non-rattlers are kept,
        rattlers dropped entirely).
    skin : candidate-pair skin (box units), default 0.2 small diameters; strains must keep
        every grain's displacement below ``skin / 2``.
    eps : energy scale.
    ftol : Newton stops at ``max |net force| / mean contact force <= ftol`` (or when the
        residual stops decreasing below ``1e3 ftol``: the float64 floor).
    max_newton : iteration cap.

    :meth:`relax` ``(strain [d, d])`` returns a :class:`CellState`.
    """

    def __init__(
        self,
        packing: Packing,
        skin: float | None = None,
        eps: float = 1.0,
        ftol: float = 1e-13,
        max_newton: int = 40,
    ):
        if not isinstance(packing, Packing):
            raise ValueError(f"packing must be a Packing, got {type(packing).__name__}")
        keep = np.flatnonzero(~packing.rattler)
        if keep.size < 2:
            raise ValueError("packing has fewer than 2 non-rattlers")
        x = np.asarray(packing.positions, dtype=np.float64)[keep]
        lo = (
            None
            if packing.positions_lo is None
            else np.asarray(packing.positions_lo, dtype=np.float64)[keep]
        )
        radii = np.asarray(packing.radii, dtype=np.float64)[keep]
        nl = NeighborList(radii, packing.space, skin, "brute" if keep.size <= 2000 else "auto")
        nl.build(x)
        r0 = x[nl.i] - x[nl.j] + nl.shift
        if lo is not None:
            r0 += lo[nl.i] - lo[nl.j]
        self.dim = packing.dim
        self.n = keep.size
        self.grains = keep
        self.i, self.j, self.a_ij, self.r0 = nl.i, nl.j, nl.a_ij, r0
        self.skin = nl.skin
        self.eps = float(eps)
        self.volume0 = (
            float(packing.box) ** packing.dim if packing.cell is None else packing.space.volume
        )
        self.ftol = float(ftol)
        self.max_newton = int(max_newton)

    def _network(self, F, u) -> ContactNetwork:
        dr = self.r0 @ F.T + (u[self.i] - u[self.j])
        return ContactNetwork(
            i=self.i,
            j=self.j,
            dr=dr,
            a_ij=self.a_ij,
            eps=self.eps,
            volume=self.volume0 * float(np.linalg.det(F)),
            n=self.n,
            grains=self.grains,
        )

    def relax(self, strain: ArrayLike) -> CellState:
        """Re-minimise the non-affine displacements in the cell ``F = I + strain``."""
        d = self.dim
        e = np.asarray(strain, dtype=np.float64)
        if e.shape != (d, d) or not np.allclose(e, e.T, rtol=0, atol=1e-15):
            raise ValueError(f"strain must be a symmetric ({d}, {d}) array, got {e.shape}")
        F = np.eye(d) + e
        u = np.zeros((self.n, d))
        best, stall, res = np.inf, 0, np.inf
        converged = False
        it = 0
        for it in range(1, self.max_newton + 1):  # noqa: B007 (read after the loop)
            net = self._network(F, u)
            g = -net.net_force().ravel()
            res = net.force_residual()
            if res <= self.ftol:
                converged = True
                break
            if res < 0.5 * best:
                best, stall = res, 0
            else:
                stall += 1
                if best <= 1e3 * self.ftol and stall >= 2:
                    converged = True  # float64 floor reached
                    break
            step, _ = nonaffine_solve(pair_hessian(net), -g[:, None], d)
            u = u + step[:, 0].reshape(self.n, d)
            if np.abs(u).max() > 0.5 * self.skin:
                raise ValueError(
                    "strain too large for the candidate-pair skin "
                    f"(non-affine displacement > skin/2 = {0.5 * self.skin:.3g})"
                )
        net = self._network(F, u)
        ov = np.maximum(1.0 - net.r / self.a_ij, 0.0)
        return CellState(
            energy=0.5 * self.eps * float(ov @ ov),
            stress=virial_stress(net),
            volume=net.volume,
            contacts=np.flatnonzero(ov > 0),
            residual=res,
            converged=converged,
            n_newton=it,
            displacement=u,
        )


@dataclass
class FiniteDifferenceModuli:
    """Quasi-static tensors by central differences (``[d, d, d, d]``, ``eps/L^d``):
    ``stress_response`` (``d tau / d eps``) and ``energy`` (``(1/V0) d^2 U / d eps^2``);
    ``step``; ``contacts_changed`` (some strained state has another contact set than the
    unstrained one: the difference is then not a linear response); ``max_residual``;
    ``all_converged``; ``n_relaxations``."""

    stress_response: np.ndarray
    energy: np.ndarray
    step: float
    contacts_changed: bool
    max_residual: float
    all_converged: bool
    n_relaxations: int


def finite_difference_moduli(
    packing: Packing, step: float = 1e-6, energy: bool = True, cell: StrainedCell | None = None
) -> FiniteDifferenceModuli:
    """Strain the cell by ``+- step`` along each Voigt basis strain (and pairs of them
    for the energy cross terms), re-minimise (:class:`StrainedCell`), difference.

    Stress response: column ``b`` of the Voigt matrix is ``(tau(+h E_b) - tau(-h E_b)) /
    2h`` (``E_b`` the symmetric unit strain of component ``b``). Energy: ``M_ab =
    d^2 (U/V0) / ds_a ds_b`` along ``s_a E_a + s_b E_b`` equals ``R_a L_ab``. ``energy=False``
    skips the ``n(n-1)/2 * 4 + n`` extra relaxations of the energy tensor (NaN then).
    """
    if not step > 0:
        raise ValueError(f"step must be > 0, got {step!r}")
    cell = StrainedCell(packing) if cell is None else cell
    d = cell.dim
    pairs = voigt_pairs(d)
    nv = len(pairs)
    basis = []
    for k, l in pairs:
        E = np.zeros((d, d))
        E[k, l] = E[l, k] = 1.0
        basis.append(E)
    states = []

    def run(strain):
        s = cell.relax(strain)
        states.append(s)
        return s

    ref = run(np.zeros((d, d)))
    h = float(step)
    L = np.zeros((nv, nv))
    plus, minus = [], []
    for b in range(nv):
        sp_, sm_ = run(h * basis[b]), run(-h * basis[b])
        plus.append(sp_)
        minus.append(sm_)
        dtau = (sp_.stress - sm_.stress) / (2 * h)
        L[:, b] = [dtau[i, j] for i, j in pairs]
    if energy:
        M = np.zeros((nv, nv))
        v0 = cell.volume0
        for a in range(nv):
            M[a, a] = (plus[a].energy - 2 * ref.energy + minus[a].energy) / (h * h * v0)
            for b in range(a + 1, nv):
                epp = run(h * (basis[a] + basis[b])).energy
                epm = run(h * (basis[a] - basis[b])).energy
                emp = run(h * (-basis[a] + basis[b])).energy
                emm = run(-h * (basis[a] + basis[b])).energy
                M[a, b] = M[b, a] = (epp - epm - emp + emm) / (4 * h * h * v0)
        C = voigt_matrix_to_tensor(M / R_weights(d)[:, None], d)
    else:
        C = np.full((d,) * 4, np.nan)
    changed = any(
        s.contacts.shape != ref.contacts.shape or np.any(s.contacts != ref.contacts) for s in states
    )
    return FiniteDifferenceModuli(
        stress_response=voigt_matrix_to_tensor(L, d),
        energy=C,
        step=h,
        contacts_changed=bool(changed),
        max_residual=max(s.residual for s in states),
        all_converged=all(s.converged for s in states),
        n_relaxations=len(states),
    )
