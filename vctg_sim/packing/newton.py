"""Newton polish: the last decades of a minimisation by sparse Newton steps.

Near a minimum of the one-sided harmonic energy the contact network no longer changes and
the energy is smooth; FIRE still needs ~25 % of its iterations for the last five decades of
the residual (2D N = 1024: ~600 of ~2800 from 1e-5 to 1e-10), where Newton's method on the
sparse Hessian of the contacts converges quadratically in 2-3 solves (to ~5e-14).

Step: ``H dx = F`` (SuperLU in symmetric mode; the factors are reused while the contacts
stay the same and each such step contracts the residual 10x) with ``H`` the pair Hessian of the
current contacts
(:func:`vctg_sim.packing.contact_hessian.pair_hessian`: normal stiffness and the tension term) plus
``mu = 1e-10 <k>`` on the diagonal, which pins the zero modes (rattlers, which carry no
force and stay put; the global translation, projected out of ``F`` first) and changes the
step by a relative ~1e-10 / lambda_min elsewhere.  Steps are compensated
(:func:`~vctg_sim.packing.vecops.two_sum_add`).

The polish is accepted only if it reaches ``ftol`` within ``max_steps`` solves and every
pair that entered or left the set of contacts on the way is *marginal* at the end
(``|1 - r/a| <= MARGINAL``: a contact being made or broken at round-off level, the kink of
the one-sided law).  Otherwise the positions are restored and the caller goes on as
without it (the reason is returned, never silent).  Measured against FIRE run on to the
same ``ftol`` from the same state: the same contacts but for such marginal pairs, and
positions equal to ~1e-12 of the box without a marginal pair, up to ~1e-7 with one (the
position of a grain held by a contact at the kink is that soft).

Shapes: positions ``x, lo [n, dim]`` (box units), forces ``[n, dim]`` (``eps / L``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import numpy as np
import scipy.sparse as sparse
import scipy.sparse.linalg as splinalg

from vctg_sim.packing.contact_hessian import ContactNetwork, pair_hessian
from vctg_sim.packing.vecops import two_sum_add

__all__ = ["NewtonOutcome", "newton_polish", "NEWTON_BELOW", "SOLVERS", "CG_RTOL"]

#: FIRE hands over to the Newton polish once its residual is below this
NEWTON_BELOW = 1e-5

#: the linear solvers of a Newton step
SOLVERS = ("lu", "cg")

#: relative residual of a conjugate-gradient Newton step
CG_RTOL = 1e-6

#: a pair whose contact status changed during the polish must end within this relative
#: distance of touching, ``|1 - r/a|``
MARGINAL = 1e-6


@dataclass
class NewtonOutcome:
    """``converged``: reached ``ftol`` (positions updated in place); else ``reason``
    (``'contacts changed'``, ``'not converged'``, ``'no contacts'``, ``'singular'``) and the
    positions are as before.  ``steps``: linear solves done;
    ``factorizations``: Hessian factorizations among them; ``residual``: the last one."""

    converged: bool
    reason: str
    steps: int
    residual: float
    factorizations: int = 0


def _factorize(A):
    """SuperLU factors of ``A`` (CSC), None if it is exactly singular."""
    try:
        # symmetric mode (no row pivoting) keeps the fill-reducing symmetric
        # ordering: much less fill than the default on contact Hessians
        return splinalg.splu(
            A, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options=dict(SymmetricMode=True)
        )
    except RuntimeError:
        return None


class _JacobiCG:
    """``solve(F)``: ``A^-1 F`` by conjugate gradients preconditioned by ``diag(A)``, to
    ``CG_RTOL`` relative; NaN where it does not converge (the caller then gives up)."""

    def __init__(self, A):
        self.A = A
        d = A.diagonal()
        self.M = sparse.diags(1.0 / np.where(d > 0.0, d, 1.0))

    def solve(self, F):
        dx, info = splinalg.cg(
            self.A, F, rtol=CG_RTOL, atol=0.0, M=self.M, maxiter=10 * self.A.shape[0]
        )
        return dx if info == 0 else np.full_like(F, np.nan)


def _pair_keys(pairs, n):
    """Scalar keys ``min(i, j) n + max(i, j)`` ``[m]`` of pairs ``[m, 2]``."""
    return np.minimum(pairs[:, 0], pairs[:, 1]) * n + np.maximum(pairs[:, 0], pairs[:, 1])


def _only_marginal_changes(model, x, lo, start) -> bool:
    """Every pair in exactly one of ``start`` (the sorted keys of the initial contacts) and
    the contacts at ``x (+ lo)`` is within ``MARGINAL`` of touching there."""
    pairs, gap = model.pair_gaps(x, lo)
    key = _pair_keys(pairs, model.n)
    changed = np.setxor1d(start, key[gap > 0.0])
    if changed.size == 0:
        return True
    # the gap of each changed pair at x (a pair absent from the evaluated set is far apart)
    order = np.argsort(key)
    at = np.minimum(np.searchsorted(key[order], changed), key.size - 1)
    if not np.array_equal(key[order][at], changed):
        return False
    return bool(np.all(np.abs(gap[order][at]) <= MARGINAL))


def newton_polish(
    model,
    x,
    lo,
    residual,
    ftol: float,
    f_ext=None,
    max_steps: int = 6,
    solver: str = "lu",
    forces=None,
) -> NewtonOutcome:
    """Polish ``x (+ lo)`` in place to ``residual(x, lo) <= ftol`` by sparse Newton steps.

    Parameters
    ----------
    model : a :class:`~vctg_sim.packing.pair_potential.SoftSpheres` (``forces``,
        ``contacts``, ``eps``).
    x, lo : ``[n, dim]`` positions and their compensated low part (both updated in place;
        ``lo`` must be an array, zeros for plain positions).
    residual : ``residual(x, lo) -> float``, the caller's convergence measure.
    f_ext : optional constant external force ``[n, dim]``.
    solver : ``'lu'`` (sparse factorisation, reused across chord steps) or ``'cg'``
        (conjugate gradients preconditioned by the Hessian's diagonal, to ``CG_RTOL`` of the
        force: an inexact Newton step without the factorisation's fill, for large 3D
        packings).
    forces : optional ``forces(x, lo) -> [n, dim]`` net forces including ``f_ext`` (e.g.
        :func:`~vctg_sim.packing.accurate_forces.accurate_net_forces`, whose overlaps are
        resolved below the float64 floor); default the model's own.
    """
    if solver not in SOLVERS:
        raise ValueError(f"solver must be one of {', '.join(SOLVERS)}, got {solver!r}")
    if not (
        isinstance(x, np.ndarray)
        and x.ndim == 2
        and isinstance(lo, np.ndarray)
        and lo.shape == x.shape
    ):
        raise ValueError(
            "x and lo must be [n, dim] arrays of the same shape (lo: zeros for plain"
            f" positions), got {np.shape(x)} and {np.shape(lo)}"
        )
    n, dim = x.shape
    x0, lo0 = x.copy(), lo.copy()
    c, _, dr, a = model.contacts(x, lo)
    if c.shape[0] == 0:
        return NewtonOutcome(False, "no contacts", 0, float("nan"))
    start = np.sort(_pair_keys(c, n))
    res = prev = residual(x, lo)
    lu, lu_keys, factorizations = None, None, 0
    for step in range(1, max_steps + 1):
        if step > 1:
            c, _, dr, a = model.contacts(x, lo)
        if forces is None:
            F = model.forces(x, lo)
            if f_ext is not None:
                F += f_ext
        else:
            F = forces(x, lo)
        touching = np.bincount(c.ravel(), minlength=n) > 0
        F[touching] -= F[touching].mean(axis=0)  # no net translation
        keys = np.sort(_pair_keys(c, n))
        # lu_keys is set whenever lu is
        if lu is not None and not np.array_equal(keys, cast(np.ndarray, lu_keys)):
            lu = None  # a contact made or broken: the old factors miss its stiffness
        if lu is None:
            lu_keys = keys
            net = ContactNetwork(
                i=c[:, 0],
                j=c[:, 1],
                dr=dr,
                a_ij=a,
                eps=model.eps,
                volume=1.0,
                n=n,
                grains=np.arange(n),
            )
            mu = 1e-10 * float(np.mean(model.eps / a**2))
            A = pair_hessian(net) + mu * sparse.identity(n * dim, format="csr")
            lu = _JacobiCG(A.tocsr()) if solver == "cg" else _factorize(A.tocsc())
            if lu is None:  # SuperLU: exactly singular
                x[...], lo[...] = x0, lo0
                return NewtonOutcome(False, "singular", step, res)
            factorizations += 1
        dx = lu.solve(F.reshape(-1))
        if not np.all(np.isfinite(dx)):
            x[...], lo[...] = x0, lo0
            return NewtonOutcome(False, "singular", step, res)
        two_sum_add(x, lo, dx.reshape(n, dim))
        res = residual(x, lo)
        if res <= ftol:
            if not _only_marginal_changes(model, x, lo, start):
                x[...], lo[...] = x0, lo0
                return NewtonOutcome(False, "contacts changed", step, res)
            return NewtonOutcome(True, "converged", step, res, factorizations)
        # a step with the old factors (a chord step) must contract the residual 10x,
        # else the Hessian is refactored at the new positions
        if res > 0.1 * prev:
            lu = None
        prev = res
    x[...], lo[...] = x0, lo0
    return NewtonOutcome(False, "not converged", max_steps, res, factorizations)
