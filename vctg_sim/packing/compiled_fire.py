"""FIRE's hot loop compiled with numba: the pair forces and runs of plain FIRE iterations.

The numpy FIRE of :func:`vctg_sim.packing.minimizers.fire` is the reference; this module is
its optional compiled hot path (``pip install numba``, or the ``fast`` extra), selected
automatically when numba imports (:func:`resolve_backend`) and otherwise absent without
error.  Forcing one path: ``fire(..., backend='numpy' | 'compiled')`` or the environment
variable ``VCTG_SIM_BACKEND`` (read at each call; ``auto`` is the default).

What is compiled, and how it relates to the reference:

* :func:`pair_forces` -- net forces ``[n, dim]`` (units ``eps / L``) of the evaluated pairs
  of a :class:`~vctg_sim.packing.pair_potential.PairSet` at positions ``x [n, dim]`` (plus
  the compensated low part ``lo``, plus ``f_ext``): three passes over the pairs
  (separations, force over distance, scatter) doing the reference's operations in its
  order -- the separation ``x_i - x_j`` with the exact TwoSum correction
  for pairs across the boundary, the low parts' difference added after it, ``r`` from the
  components' squares summed in component order, ``|f|/r = eps/(a r) - eps/a^2`` from the
  pair set's own ``eps/a`` and ``eps/a^2``, and the accumulation of ``+f`` on ``i`` and
  ``-f`` on ``j`` in pair order (the row sums of the sorted incidence matrix).  The forces
  are the reference's bit for bit (tested).
* :func:`fire_segment` -- up to ``n_max`` FIRE 2.0 iterations in place, each the reference's
  elementwise arithmetic operation for operation (the dt/alpha schedule, half step back,
  semi-implicit Euler, mixing, step cap, compensated steps), then the forces.  It returns
  to the caller, which does everything else exactly as the reference does (neighbour-list
  and contact-subset refreshes, residual, stall and convergence tests, Newton polish):
  before a step would take any grain past what the model's current pair set covers
  (``budget``, :meth:`~vctg_sim.packing.pair_potential.SoftSpheres.free_displacement`),
  after the forces of an iteration whose residual may be near a threshold (``|F|`` at or
  below ``fn_stop``), and at ``n_max``.  Its three reductions (``F.v``, ``|v|``, ``|F|``) add
  in loop order rather than in numpy's ``einsum`` order, so a compiled run and a reference
  run from the same start agree to rounding for a while and then follow different
  (equally valid) paths to different minima of the same ensemble; both are deterministic.

Shapes: ``x, v, F, lo, f_ext`` ``[n, dim]`` C-contiguous float64 (box units; ``lo`` and
``f_ext`` may be ``[0, dim]``, meaning absent); pair arrays ``[m]`` (``shift [m, dim]``).
"""

from __future__ import annotations

import math
import os
from functools import lru_cache

import numpy as np

from vctg_sim.packing.pair_potential import SoftSpheres

__all__ = [
    "BACKENDS",
    "BACKEND_ENV",
    "compiled_available",
    "resolve_backend",
    "pair_forces",
    "pair_arrays",
    "fire_segment",
    "SEGMENT_STATE",
    "STOP_COUNT",
    "STOP_PENDING",
    "STOP_NEAR",
]

#: what ``fire(..., backend=...)`` accepts
BACKENDS = ("auto", "numpy", "compiled")
#: environment variable that sets the backend of ``backend='auto'`` (``numpy`` forces the
#: reference everywhere, e.g. to reproduce a run made without numba)
BACKEND_ENV = "VCTG_SIM_BACKEND"

#: the segment's state vector: time step, mixing alpha, P > 0 streak, P <= 0 streak,
#: iterations done, |F|, displacement bound accumulated in this segment, force evaluations
#: in this segment
S_DT, S_ALPHA, S_NPOS, S_NNEG, S_IT, S_FN, S_BOUND, S_EVALS = range(8)
SEGMENT_STATE = ("dt", "alpha", "n_pos", "n_neg", "it", "fn", "bound", "evals")
#: why a segment returned: its iteration count, a step past the budget (the forces at the
#: new positions are not evaluated), or forces small enough that the residual must be tested
STOP_COUNT, STOP_PENDING, STOP_NEAR = 0, 1, 2


@lru_cache(maxsize=1)
def compiled_available() -> bool:
    """Whether numba imports (the compiled path can be used)."""
    try:
        import numba  # noqa: F401
    except Exception:  # noqa: BLE001 -- a broken install is as good as none: use numpy
        return False
    return True


def resolve_backend(requested: str, model=None) -> str:
    """``'numpy'`` or ``'compiled'`` for a ``fire(..., backend=requested)`` call on ``model``.

    ``'auto'`` (the default) means the environment's ``VCTG_SIM_BACKEND`` if set, else
    compiled when numba imports and ``model`` is a
    :class:`~vctg_sim.packing.pair_potential.SoftSpheres` with its own ``forces`` (the pair law
    the kernels compute), numpy otherwise.  ``'compiled'`` without numba, or for another
    model, is a ValueError."""
    if requested not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {requested!r}")
    explicit = requested != "auto"
    if not explicit:
        requested = os.environ.get(BACKEND_ENV, "auto").strip().lower() or "auto"
        if requested not in BACKENDS:
            raise ValueError(
                f"environment variable {BACKEND_ENV} must be one of {BACKENDS}, got {requested!r}"
            )
    if requested == "numpy":
        return "numpy"
    # the kernels compute SoftSpheres' own forces: a subclass that overrides them stays on numpy
    suitable = isinstance(model, SoftSpheres) and type(model).forces is SoftSpheres.forces
    if requested == "compiled":
        if not compiled_available():
            raise ValueError(
                "backend='compiled' needs numba: pip install numba (or the 'fast' extra),"
                " or use backend='auto'"
            )
        if not suitable:
            raise ValueError(
                f"backend='compiled' computes the SoftSpheres pair law; got a"
                f" {type(model).__name__} model: use backend='numpy'"
            )
        return "compiled"
    return "compiled" if suitable and compiled_available() else "numpy"


def pair_arrays(ps) -> tuple:
    """``(i, j, shift, eps/a, eps/a^2, r_finite, DR, R)`` of a
    :class:`~vctg_sim.packing.pair_potential.PairSet`, contiguous as the kernels read them,
    with the force pass's scratch arrays ``DR [m, dim]``, ``R [m]`` (cached on the pair set:
    it changes only when the model takes a new one)."""
    arrays = getattr(ps, "_compiled_arrays", None)
    if arrays is None:
        arrays = (
            np.ascontiguousarray(ps.i, dtype=np.int64),
            np.ascontiguousarray(ps.j, dtype=np.int64),
            np.ascontiguousarray(ps.shift, dtype=np.float64),
            np.ascontiguousarray(ps.eps_inv_a, dtype=np.float64),
            np.ascontiguousarray(ps.eps_inv_a2, dtype=np.float64),
            float(ps.r_finite),
            np.empty((ps.i.size, ps.shift.shape[1])),
            np.empty(ps.i.size),
        )
        ps._compiled_arrays = arrays
    return arrays


def _absent(x: np.ndarray) -> np.ndarray:
    return np.zeros((0, x.shape[1]))


def pair_forces(ps, x, lo=None, f_ext=None, out=None) -> np.ndarray:
    """Net forces ``[n, dim]`` (units ``eps / L``) of the pairs of ``ps`` at ``x (+ lo)``,
    plus ``f_ext`` (module docstring; the reference's bits)."""
    x = np.ascontiguousarray(x, dtype=np.float64)
    F = np.empty_like(x) if out is None else out
    lo_a = _absent(x) if lo is None else np.ascontiguousarray(lo, dtype=np.float64)
    fe_a = _absent(x) if f_ext is None else np.ascontiguousarray(f_ext, dtype=np.float64)
    _kernels()[0](x, lo_a, fe_a, *pair_arrays(ps), F)
    return F


def fire_segment(x, v, F, lo, f_ext, ps, st, n_max, budget, fn_stop, consts) -> int:
    """Run up to ``n_max`` FIRE iterations in place on ``x, v, F`` (and ``lo``) with the
    pairs of ``ps``; returns why it stopped (``STOP_*``; module docstring).

    ``st`` is the float64 state vector (``SEGMENT_STATE``; ``bound`` and ``evals`` are reset
    here and report this segment's displacement bound, box units, and its force
    evaluations); ``consts = (dt_max, dt_min, n_delay, f_inc, f_dec, alpha0, f_alpha,
    max_step, round_allow)``, ``round_allow`` being the displacement bound's allowance per
    step for the rounding of ``x += step`` (box units)."""
    lo_a = _absent(x) if lo is None else lo
    fe_a = _absent(x) if f_ext is None else f_ext
    return int(
        _kernels()[1](x, v, F, lo_a, fe_a, *pair_arrays(ps), st, n_max, budget, fn_stop, *consts)
    )


@lru_cache(maxsize=1)
def _kernels():
    """``(forces, segment)``, compiled on first use (cached on disk by numba)."""
    import numba

    # error_model='numpy': a division by zero is inf (as in numpy), not a raised exception --
    # which also lets the quotient pass vectorise
    jit = numba.njit(cache=True, nogil=True, error_model="numpy")
    inline = numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")

    @inline
    def component(a, b, s):
        # x_i - x_j + shift: across the boundary the rounding of a - b is recovered
        # exactly (TwoSum) and added back after the shift (flat_separations)
        d = a - b
        if s != 0.0:
            bb = d - a
            e = (a - (d - bb)) - (b + bb)
            d += s
            d += e
        return d

    @jit
    def forces(x, lo, f_ext, pi, pj, shift, eia, eia2, r_finite, DR, R, F):
        # three passes: the separations (gathers), |f|/r over contiguous arrays (SIMD square
        # roots and divisions), the scatter in pair order; DR [m, d], R [m] are scratch
        n, d = x.shape
        m = pi.shape[0]
        has_lo = lo.shape[0] == n
        for p in range(m):
            i, j = pi[p], pj[p]
            r2 = 0.0
            for c in range(d):
                dd = component(x[i, c], x[j, c], shift[p, c])
                if has_lo:
                    dd += lo[i, c] - lo[j, c]
                DR[p, c] = dd
                r2 += dd * dd
            R[p] = r2
        for p in range(m):
            # force_over_distance: max(eps/(a r) - eps/a^2, 0); coincident centres (an
            # infinite or undefined quotient) get no force
            fr = eia[p] / math.sqrt(R[p]) - eia2[p]
            R[p] = fr if (fr > 0.0 and fr < np.inf) else 0.0
        F[:, :] = 0.0
        for p in range(m):
            i, j = pi[p], pj[p]
            fr = R[p]
            for c in range(d):
                f = DR[p, c] * fr
                F[i, c] += f
                F[j, c] -= f
        if f_ext.shape[0] == n:
            for i in range(n):
                for c in range(d):
                    F[i, c] += f_ext[i, c]

    @inline
    def compensated_add(h, lk, s):
        # (x, lo) + s in compensated arithmetic: two_sum_add operation for operation
        t = h + s
        bb = t - h
        e = h - (t - bb)
        e += s - bb
        lk = lk + e
        h = t + lk
        return h, lk - (h - t)

    @jit
    def segment(
        x,
        v,
        F,
        lo,
        f_ext,
        pi,
        pj,
        shift,
        eia,
        eia2,
        r_finite,
        DR,
        R,
        st,
        n_max,
        budget,
        fn_stop,
        dt_max,
        dt_min,
        n_delay,
        f_inc,
        f_dec,
        alpha0,
        f_alpha,
        max_step,
        round_allow,
    ):
        n, d = x.shape
        has_lo = lo.shape[0] == n
        xf, vf, Ff = x.reshape(-1), v.reshape(-1), F.reshape(-1)
        lof = lo.reshape(-1)
        nd = xf.shape[0]
        root_dim = math.sqrt(d)
        dtc, alpha = st[S_DT], st[S_ALPHA]
        n_pos, n_neg, it, fn = int(st[S_NPOS]), int(st[S_NNEG]), int(st[S_IT]), st[S_FN]
        bound, evals = 0.0, 0
        stop = STOP_COUNT
        for _ in range(n_max):
            it += 1
            P = 0.0
            for k in range(nd):
                P += Ff[k] * vf[k]
            back_max = 0.0
            if P > 0.0:
                n_pos += 1
                n_neg = 0
                if n_pos > n_delay:
                    dtc = dtc * f_inc if dtc * f_inc < dt_max else dt_max
                    alpha *= f_alpha
                vn2 = 0.0
                for k in range(nd):
                    vk = vf[k] + Ff[k] * dtc
                    vf[k] = vk
                    vn2 += vk * vk
                if fn > 0.0:
                    keep, c = 1.0 - alpha, alpha * math.sqrt(vn2) / fn
                    for k in range(nd):
                        vf[k] = vf[k] * keep + Ff[k] * c
            else:
                n_pos = 0
                n_neg += 1
                if it > n_delay:
                    if dtc * f_dec >= dt_min:
                        dtc *= f_dec
                    alpha = alpha0
                back = -0.5 * dtc
                for k in range(nd):
                    s = back * vf[k]
                    back_max = max(back_max, abs(s))
                    if has_lo:
                        xf[k], lof[k] = compensated_add(xf[k], lof[k], s)
                    else:
                        xf[k] += s
                    vf[k] = 0.0 + Ff[k] * dtc
            vmax = 0.0
            for k in range(nd):
                vmax = max(vmax, abs(vf[k]))
            # max_k |v_k dt| is (max_k |v_k|) dt: rounding is monotonic
            smax = vmax * dtc
            capped = smax > max_step
            scale = max_step / smax if capped else 1.0
            if capped:
                smax = max_step
            if has_lo:
                for k in range(nd):
                    s = (vf[k] * dtc) * scale if capped else vf[k] * dtc
                    xf[k], lof[k] = compensated_add(xf[k], lof[k], s)
            elif capped:
                for k in range(nd):
                    xf[k] += (vf[k] * dtc) * scale
            else:
                for k in range(nd):
                    xf[k] += vf[k] * dtc
            # every grain moved <= sqrt(d) (max |half step back| + max |step|)
            bound += root_dim * (smax + back_max) + round_allow
            if bound > budget:
                stop = STOP_PENDING
                break
            forces(x, lo, f_ext, pi, pj, shift, eia, eia2, r_finite, DR, R, F)
            evals += 1
            fn2 = 0.0
            for k in range(nd):
                fn2 += Ff[k] * Ff[k]
            fn = math.sqrt(fn2)
            # the reference tests the residual here (also for a non-finite |F|)
            if not (fn < np.inf and fn * (1.0 - 1e-12) > fn_stop):
                stop = STOP_NEAR
                break
        st[S_DT], st[S_ALPHA], st[S_NPOS], st[S_NNEG] = dtc, alpha, n_pos, n_neg
        st[S_IT], st[S_FN], st[S_BOUND], st[S_EVALS] = it, fn, bound, evals
        return stop

    return forces, segment
