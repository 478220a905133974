"""FIRE on many packings at once: one vectorised loop, each packing with its own FIRE state.

At small N a FIRE iteration of :func:`vctg_sim.packing.minimizers.fire` is dominated by per-call
overhead (~60 numpy calls on arrays of a few thousand elements).  :func:`fire_many` advances
an ensemble of independent packings in one loop: the force evaluation and the vector
updates run once on the stacked arrays ``[sum n_p, dim]``; each packing keeps its own time
step, mixing ``alpha``, counters, half step back, step cap, compensated positions, neighbour
list and contact subset, stall detector and convergence test, and leaves the loop when it
stops.  The results are those of the reference ``[fire(m, x0, backend='numpy') for m, x0 in
zip(models, x0s)]`` bit for bit
(tested): every elementwise operation is the same operation on the same numbers, every
per-packing reduction is the same call on the packing's own block, a maximum is exact in
any order, and the scatter of pair forces to grains adds each grain's contributions in the
single code's order (``np.bincount`` over the interleaved ``(i, j)`` indices adds in the
order of the CSC product of :class:`~vctg_sim.packing.pair_potential.SoftSpheres`).

Shapes: ``x0s`` a sequence of ``[n_p, dim]`` start positions (box units); every model a
:class:`~vctg_sim.packing.pair_potential.SoftSpheres` of the same ``dim``.  No external force.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import cast

import numpy as np

from vctg_sim.packing.minimizers import (
    ConvergenceMonitor,
    MinimizeResult,
    PolishSchedule,
    check_minimizer_inputs,
    finish_minimization,
    step_positions,
)
from vctg_sim.packing.pair_potential import SoftSpheres, flat_separations, force_over_distance
from vctg_sim.packing.vecops import SignedIncidence, dot, rownorm2
from vctg_theory.array_types import ArrayLike

__all__ = ["BatchForces", "fire_many"]


class BatchForces:
    """Net forces of several independent packings from one stacked evaluation.

    ``BatchForces(models)``; ``forces(X, LO)`` with ``X [sum n_p, dim]`` (packing ``p`` in
    rows ``offsets[p]:offsets[p+1]``, each block C-contiguous) and the optional compensated
    low part ``LO`` (same shape; rows of packings without compensation are zero, which
    changes no bit) returns ``F [sum n_p, dim]`` (units ``eps / L``).  Each model updates its
    own neighbour list and contact subset on its own block, exactly as in a single run; the
    stacked pairs are held in the flat fields of a :class:`~vctg_sim.packing.pair_potential.PairSet`
    (``G, bpos, bIJ, bshift, eps_inv_a, eps_inv_a2, zeros, r_finite``), so the evaluation is the
    single
    code's (:func:`~vctg_sim.packing.pair_potential.flat_separations`,
    :func:`~vctg_sim.packing.pair_potential.force_over_distance`).
    """

    def __init__(self, models):
        self.models = list(models)
        if not self.models:
            raise ValueError("models must be a non-empty sequence of SoftSpheres")
        for m in self.models:
            if not isinstance(m, SoftSpheres):
                raise ValueError(f"models must be SoftSpheres, got {type(m).__name__}")
        self.sizes = np.array([m.n for m in self.models])
        self.offsets = np.concatenate([[0], np.cumsum(self.sizes)])
        self._sets = [None] * len(self.models)

    def _stack(self, sets, dim):
        """Concatenate the packings' pair sets into one global component-major layout."""
        m = np.array([ps.i.size for ps in sets])
        moff = np.concatenate([[0], np.cumsum(m)])
        M = int(moff[-1])
        goff = self.offsets[:-1] * dim
        self.I = np.concatenate(
            [(ps.I + g).reshape(dim, -1) for ps, g in zip(sets, goff)], axis=1
        ).reshape(-1)
        self.J = np.concatenate(
            [(ps.J + g).reshape(dim, -1) for ps, g in zip(sets, goff)], axis=1
        ).reshape(-1)
        # boundary pairs: local flat position k m_p + c -> global k M + moff_p + c
        bpos = [
            (ps.bpos // max(mp, 1)) * M + moff[p] + ps.bpos % max(mp, 1)
            for p, (ps, mp) in enumerate(zip(sets, m))
        ]
        self.bpos = np.concatenate(bpos).astype(np.int64)
        self.bIJ = np.concatenate(
            [ps.bI + g for ps, g in zip(sets, goff)] + [ps.bJ + g for ps, g in zip(sets, goff)]
        ).astype(np.int64)
        self.bshift = np.concatenate([ps.bshift for ps in sets])
        self.eps_inv_a = np.concatenate([ps.eps_inv_a for ps in sets])
        self.eps_inv_a2 = np.concatenate([ps.eps_inv_a2 for ps in sets])
        self.zeros = np.zeros(M)
        self.r_finite = max(ps.r_finite for ps in sets)
        self._ind = np.empty(2 * dim * M, dtype=np.int64)
        self._ind[0::2] = self.I
        self._ind[1::2] = self.J
        self._w = np.empty(2 * dim * M)
        self.G = SignedIncidence.pairs(self.I, self.J, int(self.offsets[-1]) * dim, transpose=True)

    def forces(self, X, LO=None) -> np.ndarray:
        dim = X.shape[1]
        o = self.offsets
        sets = [m.pair_set(X[o[p] : o[p + 1]]) for p, m in enumerate(self.models)]
        if any(a is not b for a, b in zip(sets, self._sets)):
            self._stack(sets, dim)
            self._sets = sets
        for m in self.models:
            m.n_evals += 1
        dr, r = flat_separations(self, X, LO)
        fr = force_over_distance(self, r)
        dr *= fr
        f = dr.reshape(-1)
        np.copyto(self._w[0::2], f)
        np.negative(f, out=self._w[1::2])
        return np.bincount(self._ind, weights=self._w, minlength=X.size).reshape(X.shape)


class _State:
    """One packing's FIRE state (the locals of :func:`vctg_sim.packing.minimizers.fire`)."""

    polish: PolishSchedule  # set by fire_many once the states exist

    def __init__(
        self, k, model, ftol, stall_window, dt, dt_max_factor, dt_min_factor, alpha0, max_step
    ):
        self.k, self.model = k, model
        a_min = float(model.radii.min())
        tau = 2.0 * a_min / np.sqrt(model.eps)
        self.dt0 = 0.05 * tau if dt is None else float(dt)
        self.dt_max, self.dt_min = dt_max_factor * self.dt0, dt_min_factor * self.dt0
        self.max_step = 0.5 * a_min if max_step is None else float(max_step)
        self.mon = ConvergenceMonitor(model, ftol, stall_window, check_every=50)
        self.dtc, self.alpha, self.n_pos, self.n_neg = self.dt0, alpha0, 0, 0
        self.compensated = False
        self.res = None


def fire_many(
    models: Sequence[SoftSpheres],
    x0s: Sequence[ArrayLike],
    ftol: float = 1e-12,
    max_iter: int = 200_000,
    dt: float | None = None,
    dt_max_factor: float = 10.0,
    dt_min_factor: float = 0.02,
    n_delay: int = 5,
    f_inc: float = 1.1,
    f_dec: float = 0.5,
    alpha0: float = 0.1,
    f_alpha: float = 0.99,
    max_step: float | None = None,
    stall_window: int = 20_000,
    compensate_below: float = 1e-8,
    newton_below: float | None | str = "auto",
) -> list[MinimizeResult]:
    """:func:`vctg_sim.packing.minimizers.fire` for every ``(models[p], x0s[p])`` in one loop.

    Same parameters and defaults as :func:`~vctg_sim.packing.minimizers.fire` (no ``f_ext``, no
    ``x0_lo``); returns the list of :class:`~vctg_sim.packing.minimizers.MinimizeResult` in input
    order, identical to one-at-a-time runs.
    """
    models = list(models)
    xs = [check_minimizer_inputs(x0, None)[0] for x0 in x0s]
    if len(xs) != len(models):
        raise ValueError(
            f"x0s must hold one [n, dim] array per model ({len(models)}), got {len(xs)}"
        )
    for p, (m, x) in enumerate(zip(models, xs)):
        if x.shape[0] != m.n or x.shape[1] != xs[0].shape[1]:
            raise ValueError(f"x0s[{p}] must have shape [{m.n}, {xs[0].shape[1]}], got {x.shape}")
    states = [
        _State(k, m, ftol, stall_window, dt, dt_max_factor, dt_min_factor, alpha0, max_step)
        for k, m in enumerate(models)
    ]
    for s in states:
        s.polish = PolishSchedule(s.model, newton_below, ftol, None, xs[0].shape[1])
    results: list[MinimizeResult | None] = [None] * len(models)
    X = np.concatenate(xs)
    LO = np.zeros_like(X)
    V = np.zeros_like(X)
    bf = BatchForces(models)
    F = bf.forces(X, None)
    it = 0
    live = _check(states, bf, X, LO, F, it, ftol, results, first=True)
    while live:
        if len(live) < len(states):  # somebody stopped: restack the others
            keep = [p for p, s in enumerate(states) if s.k in live]
            o = bf.offsets
            rows = np.concatenate([np.arange(o[p], o[p + 1]) for p in keep])
            X, LO, V, F = X[rows], LO[rows], V[rows], F[rows]
            states = [states[p] for p in keep]
            bf = BatchForces([s.model for s in states])
        if it >= max_iter:
            for p, s in enumerate(states):
                results[s.k] = _finish(s, bf, X, LO, p, "max_iter", it)
            break
        it += 1
        o = bf.offsets
        blocks = [slice(o[p], o[p + 1]) for p in range(len(states))]
        c1 = np.ones(len(states))
        c2 = np.zeros(len(states))
        mixing = []
        for p, s in enumerate(states):
            b = blocks[p]
            P = float(dot(F[b], V[b]))
            if P > 0.0:
                s.n_pos += 1
                s.n_neg = 0
                if s.n_pos > n_delay:
                    s.dtc = min(s.dtc * f_inc, s.dt_max)
                    s.alpha *= f_alpha
                mixing.append(p)
            else:
                s.n_pos = 0
                s.n_neg += 1
                if it > n_delay:
                    if s.dtc * f_dec >= s.dt_min:
                        s.dtc *= f_dec
                    s.alpha = alpha0
                step_positions(X[b], LO[b] if s.compensated else None, -0.5 * s.dtc * V[b])
                V[b] = 0.0
        dtc = np.repeat([s.dtc for s in states], bf.sizes)[:, None]
        V += dtc * F
        for p in mixing:
            b = blocks[p]
            vn = np.sqrt(dot(V[b], V[b]))
            fn = np.sqrt(dot(F[b], F[b]))
            if fn > 0.0:
                c1[p] = 1.0 - states[p].alpha
                c2[p] = states[p].alpha * vn / fn
        if mixing:
            V *= np.repeat(c1, bf.sizes)[:, None]
            V += np.repeat(c2, bf.sizes)[:, None] * F
        step = dtc * V
        smax = np.maximum.reduceat(np.abs(step).reshape(-1), o[:-1] * X.shape[1])
        cap = np.array([s.max_step for s in states])
        over = smax > cap
        if over.any():
            step *= np.repeat(np.where(over, cap / np.where(over, smax, 1.0), 1.0), bf.sizes)[
                :, None
            ]
        if not any(s.compensated for s in states):
            X += step
        else:
            for p, s in enumerate(states):
                b = blocks[p]
                step_positions(X[b], LO[b] if s.compensated else None, step[b])
        for s in states:
            if not s.compensated and s.res < compensate_below:
                s.compensated = True
        F = bf.forces(X, LO if any(s.compensated for s in states) else None)
        live = _check(states, bf, X, LO, F, it, ftol, results)
    # the loop ends when every packing has finished: no slot is left None
    return cast(list[MinimizeResult], results)


def _check(states, bf, X, LO, F, it, ftol, results, first=False):
    """Residuals and stop tests of every packing; finished ones go to ``results``.
    Returns the ``k`` of the packings still running."""
    o = bf.offsets
    fmax = np.sqrt(np.maximum.reduceat(rownorm2(F), o[:-1]))
    live = []
    for p, s in enumerate(states):
        b = slice(o[p], o[p + 1])
        lo = LO[b] if s.compensated else None
        s.res = s.mon.residual_of_max(it, X[b], float(fmax[p]), lo)
        if first:
            reason = s.mon.status(0, s.res) if s.res > ftol else "converged"
        else:
            reason = s.mon.status(it, s.res, lambda m=s.model, xb=X[b], lb=lo: m.energy(xb, lb))
        if reason is None and s.polish.due(s.res):
            # the single run's hand-over, on this packing's rows (views: polished in place)
            new_lo, reason = s.polish.run(X[b], lo)
            if reason is not None:
                LO[b] = new_lo
                s.compensated = True
        if reason is None:
            live.append(s.k)
        else:
            results[s.k] = _finish(s, bf, X, LO, p, reason, it)
    return live


def _finish(s, bf, X, LO, p, reason, it) -> MinimizeResult:
    o = bf.offsets
    x = X[o[p] : o[p + 1]].copy()
    lo = LO[o[p] : o[p + 1]].copy() if s.compensated else None
    return s.polish.annotate(
        finish_minimization(s.model, x, lo, None, reason, it, s.mon, s.polish.residual_kind)
    )
