"""Near-crystals at linear order in their size disorder: the stress field and its
correlations predicted by the disorder-perturbation expansion of an athermal crystal,
evaluated exactly on the finite periodic crystal.

Size disorder ``a_i -> a_i (1 + delta u_i)`` (:func:`vctg_sim.packing.crystal.crystal_start`:
``u_i`` independent, mean 0, variance 1) perturbs the perfect crystal's contact forces at
fixed positions by ``F1 = (dF/du) u``; force balance moves the grains by ``u_x`` with
``H u_x = F1`` (``H`` the contact Hessian,
:func:`~vctg_sim.packing.contact_hessian.pair_hessian`), and the grain stresses change by
``delta (dsigma/du) u`` to first order.
The periodic crystal is invariant under its lattice translations, so the response to site
``i`` is the response to the reference site of its site type ``s`` translated by
``x_i - x_ref(s)``; with the Fourier convention of
:class:`~vctg_sim.observables.StressCorrelation` (``f(q) = sum_g w_g e^{+i q x_g}``)

    sigma(q) = delta sum_i u_i e^{+i q (x_i - x_ref(s_i))} T_s(q),
    C(q) = <sigma(q) sigma(q)^H> = delta^2 sum_s N_s T_s(q) T_s(q)^H,

with no free parameter.  ``T_s(q)`` is the field of one unit of ``u`` at the reference
site, by a central difference of step ``h`` through the measurement's own stress field
(grain force moments of :func:`vctg_sim.packing.jammed.grain_stress`); the solve is sparse
LU with a weak pin ``mu = 1e-12 <k>`` on the d translations (the only zero modes of a rigid
crystal; ``F1`` has no net force, so the pin leaves its solution unchanged).  Uniform
radius rescaling (what keeps ``phi`` fixed) changes only ``q = 0``.

Shapes: ``q [nq, d]`` (1/L), fields ``[nq, n]`` complex (Voigt order, force moments),
correlations ``[nq, n, n]``; lengths in units of the cell (unit volume).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sparse
import scipy.sparse.linalg as splinalg
from numpy.typing import ArrayLike

from vctg_sim.observables.grain_stress import StressField
from vctg_sim.observables.stress_correlation import StressCorrelation
from vctg_sim.packing.cell import Cell
from vctg_sim.packing.contact_hessian import ContactNetwork, pair_hessian
from vctg_sim.packing.crystal import Cells, crystal_start
from vctg_sim.packing.jammed import grain_stress
from vctg_sim.packing.pair_potential import SoftSpheres
from vctg_theory.array_types import ComplexArray, FloatArray, IntArray

__all__ = ["LinearDisorderResponse", "linear_disorder_response", "crystal_stress_field"]

#: relative step of the central difference in the site's radius (and displacement)
STEP = 1e-6


def crystal_stress_field(positions: ArrayLike, radii: ArrayLike, cell: Cell) -> StressField:
    """The grain force moments of grains at ``positions [n, d]`` with ``radii [n]`` in the
    periodic ``cell`` under the harmonic contact law (every grain kept: a rigid crystal has
    no rattlers), as a :class:`~vctg_sim.observables.StressField`."""
    x = np.asarray(positions, dtype=np.float64)
    r = np.asarray(radii, dtype=np.float64)
    model = SoftSpheres(r, cell)
    model.nl.build(x)
    c, f, dr, a = model.contacts(x)
    return StressField(positions=x, stresses=grain_stress(x.shape[0], c, f, dr, a, r), box=cell)


@dataclass
class LinearDisorderResponse:
    """The linear-order response of a perfect crystal to size disorder (module docstring).

    ``q [nq, d]``; ``T [S, nq, n]`` complex, the field of one unit of ``u`` at the reference
    grain ``reference[s]`` of each site type ``s``; ``counts [S]`` grains per site type;
    ``site [N]`` site type of every grain; ``positions [N, d]`` of the perfect crystal;
    ``cell``; ``solve_residual``: the largest relative residual of the Hessian solves.
    """

    q: FloatArray
    T: ComplexArray
    counts: IntArray
    reference: IntArray
    site: IntArray
    positions: FloatArray
    cell: Cell
    solve_residual: float

    def correlation(self, delta: float = 1.0) -> ComplexArray:
        """``C(q) = delta^2 sum_s N_s T_s T_s^H`` ``[nq, n, n]`` for disorder of relative
        standard deviation ``delta``."""
        w = np.asarray(self.counts, dtype=np.float64)
        return delta**2 * np.einsum("s,sqa,sqb->qab", w, self.T, np.conj(self.T))

    def field(self, u: ArrayLike, delta: float = 1.0) -> ComplexArray:
        """``sigma(q) [nq, n]`` at linear order for one disorder draw ``u [N]``."""
        u = np.asarray(u, dtype=np.float64)
        if u.shape != (self.site.size,):
            raise ValueError(f"u must have shape ({self.site.size},), got {u.shape}")
        out = np.zeros(self.T.shape[1:], dtype=np.complex128)
        for s, ref in enumerate(self.reference):
            grains = np.flatnonzero(self.site == s)
            shift = self.positions[grains] - self.positions[ref]
            phase = np.exp(1j * (self.q @ shift.T))  # [nq, grains]
            out += (phase @ u[grains])[:, None] * self.T[s]
        return delta * out


def linear_disorder_response(
    lattice: str, cells: Cells, phi: float, q_max: float, step: float = STEP
) -> LinearDisorderResponse:
    """The :class:`LinearDisorderResponse` of the perfect crystal ``lattice`` with
    ``cells`` unit cells at packing fraction ``phi`` (as
    :func:`vctg_sim.packing.crystal.crystal_start` builds it, unrotated), on the lattice of
    ``q`` up to ``q_max`` (rad / L) of :class:`~vctg_sim.observables.StressCorrelation`."""
    st = crystal_start(lattice, cells, phi)
    x0, r0, cell = st.positions, st.radii, st.cell
    n, d = x0.shape
    model = SoftSpheres(r0, cell)
    model.nl.build(x0)
    c, _, dr, a = model.contacts(x0)
    net = ContactNetwork(
        i=c[:, 0], j=c[:, 1], dr=dr, a_ij=a, eps=model.eps, volume=1.0, n=n, grains=np.arange(n)
    )
    mu = 1e-12 * float(np.mean(model.eps / a**2))
    H = (pair_hessian(net) + mu * sparse.identity(n * d)).tocsc()
    lu = splinalg.splu(H)
    sc = StressCorrelation(q_max, d, box=cell)
    types = sorted(set(st.site.tolist()))
    T, counts, refs, worst = [], [], [], 0.0

    def forces(radii: FloatArray) -> FloatArray:
        m = SoftSpheres(radii, cell)
        m.nl.build(x0)
        return m.forces(x0)

    for s in types:
        ref = int(np.flatnonzero(st.site == s)[0])
        dradius = np.zeros(n)
        dradius[ref] = r0[ref]  # d a_i / d u_i at u = 0
        F1 = (forces(r0 + step * dradius) - forces(r0 - step * dradius)) / (2 * step)
        F1 -= F1.mean(axis=0)  # pair forces: no net force but rounding
        ux = lu.solve(F1.ravel()).reshape(n, d)
        worst = max(worst, float(np.abs(F1.ravel() - H @ ux.ravel()).max() / np.abs(F1).max()))
        plus = crystal_stress_field(x0 + step * ux, r0 + step * dradius, cell)
        minus = crystal_stress_field(x0 - step * ux, r0 - step * dradius, cell)
        T.append((sc.field(plus) - sc.field(minus)) / (2 * step))
        counts.append(int(np.sum(st.site == s)))
        refs.append(ref)
    return LinearDisorderResponse(
        q=sc.q,
        T=np.array(T),
        counts=np.array(counts),
        reference=np.array(refs),
        site=np.asarray(st.site),
        positions=x0,
        cell=cell,
        solve_residual=worst,
    )
