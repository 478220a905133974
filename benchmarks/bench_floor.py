"""Benchmark: a measured per-iteration floor for vctg's FIRE -- a minimal compiled loop, a
memory-traffic bound and the peak memory, against N.

    python benchmarks/bench_floor.py            # 2D N = 256 ... 131072 (phi 0.88),
                                                # 3D N = 256 ... 100000 (phi 0.69)
    python benchmarks/bench_floor.py --quick    # 2D and 3D N = 256, 4096
    python benchmarks/bench_floor.py --rows 2:1024,3:4096
    python benchmarks/bench_floor.py --replot   # figure and table from the saved JSON

What is measured, per row (dimension d, N grains), each row in its own fresh process:

* **The start.**  ``jam``'s own: :func:`~vctg_sim.packing.jammed.check_jam_args` and
  ``_jam_start`` (``default_rng(seed).random((n, d))``, the bidisperse radii, a default
  ``SoftSpheres``), then the first 300 FIRE iterations untimed (past the
  blow-up of the random overlaps, while the Verlet skin adapts).  Every timed run restarts
  FIRE from that state ``x_w`` with zero velocity and the initial time step (vctg's ``fire``
  has no way to pass a velocity in; the reference loop restarts the same way).
* **(a) vctg.**  ``fire(model, x_w, ftol=1e-12, max_iter=K)`` -- the call ``jam`` makes, with
  its iteration cap at K, so with the compiled FIRE loop when numba imports (recorded as
  ``vctg_backend``; its kernels are loaded before any clock runs) -- on a fresh copy of the
  model as the warm-up left it (Verlet list, adaptive skin, contact subset: every repeat does
  the same work).  Its setup and wrap-up
  (input checks, the first force and residual evaluation, the final residual and energy) are
  subtracted by timing the same call with ``max_iter=0`` beside it:
  ``t_iter = (t(K) - t(0)) / K``.  K is at least 200 (so the work vctg does
  every few tens of iterations -- the force scale every 50, contact-subset retakes, any Verlet
  rebuild -- is in the average; the rebuilds in the window are counted) and large enough
  that a measurement (R calls, summed) takes >= 0.5 s; K is cut where the residual would come
  within 10x of the thresholds at which FIRE changes its arithmetic (the 2D Newton polish
  below 1e-5, compensated positions below 1e-8), so every timed iteration is a plain one.
* **(b) numba.**  :func:`reference_kernels` (this file, not the library): the one-sided
  harmonic pair forces over the model's own Verlet list (``nl.i, nl.j, nl.shift`` and the
  radii, the same periodic convention, boundary pairs with the same exact TwoSum
  separation) and FIRE 2.0 with ``fire``'s arithmetic operation for operation (semi-implicit
  Euler, mixing, half step back on ``P <= 0``, the dt/alpha schedule, the step cap; its
  constants read off ``fire``'s signature).  No convergence test, no compensated arithmetic
  and **no neighbour rebuilds in the timed loop**: the compiled loop runs while its bound on
  the grains' displacement (vctg's own, ``sqrt(d) max |step|`` summed) stays below half the
  skin; then it returns, the list is tested exactly and rebuilt if due by vctg's
  ``NeighborList`` (its skin frozen at the warm-up's value) outside the clock, and the
  pending force evaluation is timed back in.  So the trajectory stays the physical one (a
  list frozen for good goes stale within a few hundred iterations: grains pass half the skin,
  contacts go missing and the work per iteration drops) and the time is
  the compiled iterations alone; ``with_refresh`` adds the refreshes back.  The forces are
  the library's bit for bit (the scatter adds in pair order, like vctg's sorted incidence
  matrix); the trajectories agree to rounding and drift apart slowly because the three
  reductions ``F.v``, ``|F|``, ``|v|`` add in another order than numpy's ``einsum`` (their
  last bits enter the FIRE mixing).  Also timed on a contact subset of the list (the pairs
  closer than ``a_ij + contact_skin``, vctg's base subset margin, retaken between segments
  the same way): ``numba_subset``, the counterpart of the subset vctg evaluates.
  Compilation is timed apart and excluded, and so is the first force evaluation.
* **Interleaved.**  3 rounds of (vctg, numba, numba on the subset), the order reversed every
  other round, each measurement >= 0.5 s (R calls of K iterations, summed); the minimum over
  the rounds is the number.  Wall time (``perf_counter``), one thread (numpy, scipy and numba
  are all single-threaded here), the cyclic garbage collector off while a call runs.
* **(c) The memory floor.**  The bytes one FIRE iteration must move at the least, for the
  reference loop's data layout: per pair ``i, j`` (int64) and ``shift`` (d float64); per grain
  the radius, the positions read by the force pass and the forces it writes, then F, v, x
  read and v, x written by the update: ``(16 + 8 d) m + (8 + 56 d) N`` bytes.  Divided by the
  machine's streaming bandwidth, measured in every row's process (a large numpy copy,
  ``2 x 128 MB`` read + written per pass, best of 5; the floor uses the best over the run).
  While the bytes of an iteration fit in the last-level cache (its size is recorded) the
  data are cache-resident and compiled code can beat this number: it is a floor only for the
  rows beyond it.  A compact layout (int32 indices, no shift array) would need ``8 m`` for the
  pairs; its bytes are recorded too.
* **Peak memory.**  A second fresh process per row runs vctg only (the start, the warm-up and
  one K-iteration ``fire`` call) and reports ``resource.getrusage(RUSAGE_SELF).ru_maxrss``;
  the baselines are an idle interpreter with numpy imported and one with this benchmark's
  imports (vctg's import alone loads scipy and sympy).  Every child is forked by a shell,
  because ``ru_maxrss`` of a process carries the peak of the process that exec'd it.

Growth: the slope of each curve on log-log axes (``np.polyfit``), over all rows and over
N >= 4096, and ns per Verlet-list pair.  Without numba installed (``pip install numba``, or
the ``bench`` extra) the reference loop is skipped, and said so.

Results: ``benchmarks/results/bench_floor[_quick].json`` (every measurement, the load
average around every row, the numba version, vctg / numba per row) and ``.png``.
"""

from __future__ import annotations

import copy
import gc
import importlib.util
import inspect
import json
import math
import os
import platform
import resource
import subprocess
import sys
import time
from contextlib import contextmanager
from functools import lru_cache
from pathlib import Path

import numpy as np

from vctg_sim.packing.compiled_fire import resolve_backend, warm_up
from vctg_sim.packing.jammed import _jam_start, bidisperse_radii, check_jam_args
from vctg_sim.packing.minimizers import fire
from vctg_sim.packing.newton import NEWTON_BELOW
from vctg_sim.packing.pair_potential import SoftSpheres

OUT = Path(__file__).resolve().parent / "results"
SEED = 0
PHI = {2: 0.88, 3: 0.69}
ROWS_FULL = [(2, n) for n in (256, 1024, 4096, 16384, 65536, 131072)] + [
    (3, n) for n in (256, 1024, 4096, 16384, 50000, 100000)
]
ROWS_QUICK = [(2, 256), (2, 4096), (3, 256), (3, 4096)]
ROWS_SMOKE = [(2, 256), (3, 256)]
#: warm-up iterations, iterations per timed call at the least, seconds per measurement at
#: the least, interleaved rounds, the bandwidth arrays' size (MB)
FULL = dict(warmup=300, min_iters=200, min_seconds=0.5, repeats=3, stream_mb=128)
SMOKE = dict(warmup=30, min_iters=20, min_seconds=0.02, repeats=2, stream_mb=8)
#: trajectory cross-check lengths (iterations from the same state)
CHECK_STEPS = (1, 10, 100)
FTOL = 1e-12
#: a pair this much beyond contact (r^2 > a^2 (1 + NEAR)) gets no force in vctg either:
#: eps/(a r) - eps/a^2 < 0 there by far more than the rounding of either term
NEAR = 1e-12


# ------------------------------------------------------------------- the reference loop
def fire_constants(radii, eps: float = 1.0) -> dict:
    """``fire``'s step constants for grains of ``radii`` (its defaults, read off its
    signature, turned into absolute units exactly as ``fire`` does)."""
    p = {
        k: v.default
        for k, v in inspect.signature(fire).parameters.items()
        if v.default is not inspect.Parameter.empty
    }
    a_min = float(np.min(radii))
    tau = 2.0 * a_min / np.sqrt(eps)
    dt0 = 0.05 * tau if p["dt"] is None else float(p["dt"])
    return dict(
        dt0=float(dt0),
        dt_max=float(p["dt_max_factor"] * dt0),
        dt_min=float(p["dt_min_factor"] * dt0),
        n_delay=int(p["n_delay"]),
        f_inc=float(p["f_inc"]),
        f_dec=float(p["f_dec"]),
        alpha0=float(p["alpha0"]),
        f_alpha=float(p["f_alpha"]),
        max_step=float(0.5 * a_min if p["max_step"] is None else p["max_step"]),
    )


@lru_cache(maxsize=1)
def reference_kernels():
    """``(forces, evaluate, advance)``: the numba reference loop (compiled on first call;
    ImportError without numba).

    ``forces(x, radii, i, j, shift, eps, F)`` writes the net forces ``[n, d]`` of the pairs
    ``i, j [m]`` with image shifts ``shift [m, d]`` into ``F``.  ``evaluate(x, v, F, radii, i,
    j, shift, eps, st)`` does that and stores ``|F|`` and ``P = F.v`` in the state vector
    ``st`` (``S_*``); ``advance(x, v, F, radii, i, j, shift, eps, n_iter, st, limit,
    dt_max, dt_min, n_delay, f_inc, f_dec, alpha0, f_alpha, max_step)`` runs up to ``n_iter``
    FIRE iterations in place and returns how many it ran: it stops early, with the forces
    pending, once its bound on the grains' displacement since the last list refresh passes
    ``limit`` (:class:`ReferenceRun` drives it)."""
    import numba

    jit = numba.njit(cache=False, nogil=True)

    @jit
    def component(a, b, s):
        # x_i - x_j + shift as vctg's flat_separations: across the boundary the rounding of
        # a - b is recovered exactly (TwoSum) and added back after the shift
        d = a - b
        if s != 0.0:
            bb = d - a
            e = (a - (d - bb)) - (b + bb)
            d += s
            d += e
        return d

    @jit
    def force_over_r(r2, a, eps):
        # |f|/r = eps/(a r) - eps/a^2 with vctg's roundings (1/a, eps/a, eps/a^2 as in
        # PairSet); 0 for pairs apart or coincident
        if r2 > a * a * (1.0 + NEAR) or r2 == 0.0:
            return 0.0
        inv_a = 1.0 / a
        eia = eps * inv_a
        fr = eia / math.sqrt(r2) - eia * inv_a
        return fr if fr > 0.0 else 0.0

    @jit
    def forces2(x, radii, pi, pj, shift, eps, F):
        F[:, :] = 0.0
        for p in range(pi.shape[0]):
            i, j = pi[p], pj[p]
            dx = component(x[i, 0], x[j, 0], shift[p, 0])
            dy = component(x[i, 1], x[j, 1], shift[p, 1])
            fr = force_over_r(dx * dx + dy * dy, radii[i] + radii[j], eps)
            if fr > 0.0:
                # pair order, +f on i and -f on j: the sums of vctg's sorted incidence matrix
                fx, fy = dx * fr, dy * fr
                F[i, 0] += fx
                F[i, 1] += fy
                F[j, 0] -= fx
                F[j, 1] -= fy

    @jit
    def forces3(x, radii, pi, pj, shift, eps, F):
        F[:, :] = 0.0
        for p in range(pi.shape[0]):
            i, j = pi[p], pj[p]
            dx = component(x[i, 0], x[j, 0], shift[p, 0])
            dy = component(x[i, 1], x[j, 1], shift[p, 1])
            dz = component(x[i, 2], x[j, 2], shift[p, 2])
            fr = force_over_r(dx * dx + dy * dy + dz * dz, radii[i] + radii[j], eps)
            if fr > 0.0:
                fx, fy, fz = dx * fr, dy * fr, dz * fr
                F[i, 0] += fx
                F[i, 1] += fy
                F[i, 2] += fz
                F[j, 0] -= fx
                F[j, 1] -= fy
                F[j, 2] -= fz

    @jit
    def forces(x, radii, pi, pj, shift, eps, F):
        if x.shape[1] == 2:
            forces2(x, radii, pi, pj, shift, eps, F)
        else:
            forces3(x, radii, pi, pj, shift, eps, F)

    @jit
    def evaluate(x, v, F, radii, pi, pj, shift, eps, st):
        # the forces at x and what the next iteration needs of them: |F| and P = F.v
        forces(x, radii, pi, pj, shift, eps, F)
        xf, vf, Ff = x.reshape(-1), v.reshape(-1), F.reshape(-1)
        fn2, P = 0.0, 0.0
        for k in range(xf.shape[0]):
            fn2 += Ff[k] * Ff[k]
            P += Ff[k] * vf[k]
        st[S_P] = P
        st[S_FN] = math.sqrt(fn2)

    @jit
    def advance(
        x,
        v,
        F,
        radii,
        pi,
        pj,
        shift,
        eps,
        n_iter,
        st,
        limit,
        dt_max,
        dt_min,
        n_delay,
        f_inc,
        f_dec,
        alpha0,
        f_alpha,
        max_step,
    ):
        xf, vf, Ff = x.reshape(-1), v.reshape(-1), F.reshape(-1)
        nd = xf.shape[0]
        root_dim = math.sqrt(x.shape[1])
        dtc, alpha, n_pos = st[S_DT], st[S_ALPHA], int(st[S_NPOS])
        it, bound = int(st[S_IT]), st[S_BOUND]
        for q in range(n_iter):
            it += 1
            P, fn = st[S_P], st[S_FN]
            vmax = 0.0
            moved = 0.0  # the half step back's largest component
            if P > 0.0:
                n_pos += 1
                if n_pos > n_delay:
                    dtc = dtc * f_inc if dtc * f_inc < dt_max else dt_max
                    alpha *= f_alpha
                # semi-implicit Euler, then the FIRE mixing with the updated velocity
                vn2 = 0.0
                for k in range(nd):
                    vk = vf[k] + Ff[k] * dtc
                    vf[k] = vk
                    vn2 += vk * vk
                if fn > 0.0:
                    c, keep = alpha * math.sqrt(vn2) / fn, 1.0 - alpha
                    for k in range(nd):
                        vk = vf[k] * keep + Ff[k] * c
                        vf[k] = vk
                        vmax = max(vmax, abs(vk))
                else:
                    for k in range(nd):
                        vmax = max(vmax, abs(vf[k]))
            else:
                n_pos = 0
                if it > n_delay:
                    if dtc * f_dec >= dt_min:
                        dtc *= f_dec
                    alpha = alpha0
                back = -0.5 * dtc  # half step back with the decreased dt, then v = 0
                for k in range(nd):
                    dx = back * vf[k]
                    xf[k] += dx
                    moved = max(moved, abs(dx))
                    vk = 0.0 + Ff[k] * dtc
                    vf[k] = vk
                    vmax = max(vmax, abs(vk))
            # the step cap: max_k |v_k dt| is max_k |v_k| dt (rounding is monotonic)
            smax = vmax * dtc
            if smax > max_step:
                scale = max_step / smax
                for k in range(nd):
                    xf[k] += (vf[k] * dtc) * scale
                smax = max_step
            else:
                for k in range(nd):
                    xf[k] += vf[k] * dtc
            # every grain moved <= sqrt(d) max_k |step_k| (vctg's displacement hint)
            bound += root_dim * (smax + moved)
            if bound > limit:
                # the pair list may be stale: the caller refreshes it, then evaluates
                st[S_DT], st[S_ALPHA], st[S_NPOS] = dtc, alpha, n_pos
                st[S_IT], st[S_BOUND], st[S_PENDING] = it, bound, 1.0
                return q + 1
            evaluate(x, v, F, radii, pi, pj, shift, eps, st)
        st[S_DT], st[S_ALPHA], st[S_NPOS] = dtc, alpha, n_pos
        st[S_IT], st[S_BOUND], st[S_PENDING] = it, bound, 0.0
        return n_iter

    return forces, evaluate, advance


#: the reference loop's state vector: dt, alpha, P > 0 streak, P = F.v, |F|, iterations
#: done, displacement bound since the last list refresh, forces pending (1.0)
S_DT, S_ALPHA, S_NPOS, S_P, S_FN, S_IT, S_BOUND, S_PENDING = range(8)


class ReferenceRun:
    """The numba FIRE from ``x0`` at rest on a copy of the Verlet list ``nl`` (a
    :class:`~vctg_sim.packing.neighbors.NeighborList`, the skin frozen at its current value),
    optionally on a contact subset of margin ``subset_margin`` taken from it.

    :meth:`run` times the compiled iterations only: whenever the grains may have moved past
    half the skin (or half the margin) the kernel returns, the list is tested exactly and
    rebuilt (or the subset retaken) by vctg's own code, outside the clock, and the pending
    force evaluation -- part of the iteration -- is timed back in."""

    def __init__(self, nl, x0, radii, subset_margin=None, eps: float = 1.0):
        self.kernels = reference_kernels()
        self.nl = copy.deepcopy(nl)
        self.nl.adaptive = False  # its call count is not vctg's: keep the warm-up's skin
        self.x = np.array(x0, dtype=np.float64, order="C")
        self.v, self.F = np.zeros_like(self.x), np.empty_like(self.x)
        self.radii = np.ascontiguousarray(radii, dtype=np.float64)
        self.eps, self.margin = float(eps), subset_margin
        c = fire_constants(self.radii, self.eps)
        self.consts = tuple(v for k, v in c.items() if k != "dt0")
        self.st = np.zeros(8)
        self.st[S_DT], self.st[S_ALPHA] = c["dt0"], c["alpha0"]
        self.loop_s = self.refresh_s = 0.0
        self.rebuilds = self.retakes = self.segments = 0
        self._sub_ref = None
        t = time.perf_counter()
        self._refresh()
        self.kernels[1](self.x, self.v, self.F, self.radii, *self.pairs, self.eps, self.st)
        self.setup_s = time.perf_counter() - t

    def _refresh(self):
        nl = self.nl
        rebuilt = nl.update(self.x)
        self.rebuilds += int(rebuilt)
        full = verlet_pairs(self)
        limit = 0.5 * nl.skin - nl.displacement_bound
        if self.margin is not None:
            d_sub = (
                np.inf
                if self._sub_ref is None or rebuilt
                else float(np.sqrt(((self.x - self._sub_ref) ** 2).sum(axis=1).max()))
            )
            if d_sub > 0.5 * self.margin:
                i, j, shift = full
                dr = self.x[i] - self.x[j] + shift
                keep = np.flatnonzero(np.sqrt((dr * dr).sum(axis=1)) < nl.a_ij + self.margin)
                self._sub = tuple(np.ascontiguousarray(a[keep]) for a in full)
                self._sub_ref, d_sub = self.x.copy(), 0.0
                self.retakes += 1
            full = self._sub
            limit = min(limit, 0.5 * self.margin - d_sub)
        self.pairs, self.limit = full, limit
        self.st[S_BOUND] = 0.0

    def run(self, n_iter: int):
        """``n_iter`` more iterations; returns ``(x, v, F)`` (the arrays, not copies)."""
        _, evaluate, advance = self.kernels
        left = int(n_iter)
        while left > 0:
            t = time.perf_counter()
            q = advance(self.x, self.v, self.F, self.radii, *self.pairs, self.eps, left, self.st,
                        self.limit, *self.consts)  # fmt: skip
            self.loop_s += time.perf_counter() - t
            left -= q
            self.segments += 1
            if self.st[S_PENDING]:
                t = time.perf_counter()
                self._refresh()
                self.refresh_s += time.perf_counter() - t
                t = time.perf_counter()
                evaluate(self.x, self.v, self.F, self.radii, *self.pairs, self.eps, self.st)
                self.loop_s += time.perf_counter() - t
                self.st[S_PENDING] = 0.0
        return self.x, self.v, self.F


def verlet_pairs(model):
    """``(i, j, shift)`` of the current Verlet list of ``model`` (anything with an ``nl``),
    contiguous, as the loop reads them."""
    nl = model.nl
    return (
        np.ascontiguousarray(nl.i, dtype=np.int64),
        np.ascontiguousarray(nl.j, dtype=np.int64),
        np.ascontiguousarray(nl.shift, dtype=np.float64),
    )


def reference_forces(x, radii, pairs, eps: float = 1.0) -> np.ndarray:
    """Net forces ``[n, d]`` at ``x`` from the numba loop over ``pairs = (i, j, shift)``."""
    forces = reference_kernels()[0]
    x = np.ascontiguousarray(x, dtype=np.float64)
    F = np.empty_like(x)
    forces(x, np.ascontiguousarray(radii, dtype=np.float64), *pairs, float(eps), F)
    return F


def reference_fire(model, x0, n_iter: int) -> np.ndarray:
    """Positions ``[n, d]`` after ``n_iter`` numba FIRE iterations from ``x0`` at rest, on
    (a copy of) the Verlet list of the SoftSpheres ``model``."""
    return ReferenceRun(model.nl, x0, model.radii, eps=model.eps).run(n_iter)[0].copy()


# ------------------------------------------------------------------- numbers of a row
def floor_bytes(dim: int, n: int, m: int) -> dict:
    """Bytes one FIRE iteration must move at the least (module docstring): the reference
    loop's layout, and a compact one (int32 indices, no shift array)."""
    grains = (8 + 56 * dim) * n
    return {"layout": (16 + 8 * dim) * m + grains, "compact": 8 * m + grains}


def footprint_bytes(dim: int, n: int, m: int) -> int:
    """Bytes the reference loop's arrays hold: x, v, F, radii and the pair list."""
    return (24 * dim + 8) * n + (16 + 8 * dim) * m


def stream_bandwidth(mb: int, reps: int = 5) -> dict:
    """Streaming bandwidth (GB/s, bytes read + written, best of ``reps``) of a numpy copy
    and add of ``mb``-MB arrays."""
    a = np.ones(mb * 10**6 // 8)
    b, c = np.ones_like(a), np.empty_like(a)
    copy_s = add_s = np.inf
    for _ in range(reps):
        t = time.perf_counter()
        np.copyto(c, a)
        copy_s = min(copy_s, time.perf_counter() - t)
        t = time.perf_counter()
        np.add(a, b, out=c)
        add_s = min(add_s, time.perf_counter() - t)
    return {"copy_gbs": 2 * a.nbytes / copy_s / 1e9, "add_gbs": 3 * a.nbytes / add_s / 1e9}


def _fire_regime_guard(dim: int) -> float:
    """A residual 10x above where ``fire`` changes its arithmetic (module docstring)."""
    compensate = inspect.signature(fire).parameters["compensate_below"].default
    return 10.0 * max(compensate, NEWTON_BELOW if dim == 2 else 0.0)


def _start(dim, n, seed, warmup):
    a = check_jam_args(dim, n, PHI[dim], seed=seed, ftol=FTOL)
    _, radii, x0, model = _jam_start(a, seed)
    t = time.perf_counter()
    warm = fire(model, x0, ftol=FTOL, max_iter=warmup)
    return radii, model, np.ascontiguousarray(warm.x), time.perf_counter() - t, warm


def _timed_fire(template, x, k):
    """One ``fire`` call of ``k`` iterations on a fresh copy of ``template``: ``(wall s,
    cpu s, result, model)``."""
    model = copy.deepcopy(template)
    with _no_gc():
        t, c = time.perf_counter(), time.process_time()
        res = fire(model, x, ftol=FTOL, max_iter=k)
        t, c = time.perf_counter() - t, time.process_time() - c
    return t, c, res, model


@contextmanager
def _no_gc():
    """The cyclic garbage collector off for a timed stretch: a collection of the many objects
    numba and sympy leave in the process is slow and would land in one code's time."""
    gc.disable()
    try:
        yield
    finally:
        gc.enable()


def _measure_vctg(template, x, k, calls) -> dict:
    tk = t0 = ck = c0 = 0.0
    builds = subsets = 0
    for _ in range(calls):
        w, c, _, model = _timed_fire(template, x, k)
        tk, ck = tk + w, ck + c
        builds += model.nl.n_builds - template.nl.n_builds
        subsets += model.n_subset_builds - template.n_subset_builds
        w, c, _, _ = _timed_fire(template, x, 0)
        t0, c0 = t0 + w, c0 + c
    return {
        "us_per_iter": 1e6 * (tk - t0) / (calls * k),
        "cpu_us_per_iter": 1e6 * (ck - c0) / (calls * k),
        "t_K_s": tk,
        "t_0_s": t0,
        "verlet_rebuilds_per_call": builds / calls,
        "subset_retakes_per_call": subsets / calls,
    }


def _measure_numba(template, x, k, calls, margin=None) -> dict:
    loop = setup = refresh = 0.0
    for _ in range(calls):
        with _no_gc():
            last = ReferenceRun(template.nl, x, template.radii, margin, template.eps)
            last.run(k)
        loop, setup, refresh = loop + last.loop_s, setup + last.setup_s, refresh + last.refresh_s
    return {
        "us_per_iter": 1e6 * loop / (calls * k),
        # the list refreshes between the timed segments (vctg's NeighborList code) added back
        "with_refresh_us_per_iter": 1e6 * (loop + refresh) / (calls * k),
        "loop_s": loop,
        "setup_s": setup,
        "refresh_s": refresh,
        "rebuilds_per_call": last.rebuilds,
        "retakes_per_call": last.retakes,
        "segments_per_call": last.segments,
        "pairs_at_end": int(last.pairs[0].size),
    }


def child_time(cfg) -> dict:
    """The timing process of one row (module docstring)."""
    dim, n, p = cfg["dim"], cfg["n"], cfg["params"]
    la0 = os.getloadavg()
    # vctg's FIRE as jam runs it: the compiled loop where numba imports (its kernels loaded
    # here, outside every clock), else the numpy reference
    backend = resolve_backend("auto", SoftSpheres(bidisperse_radii(dim, 64, PHI[dim])))
    kernels_s = warm_up() if backend == "compiled" else 0.0
    radii, template, xw, warm_s, warm = _start(dim, n, cfg["seed"], p["warmup"])
    a_min = float(radii.min())
    guard = _fire_regime_guard(dim)
    out = {
        "vctg_backend": backend,
        "vctg_kernels_s": kernels_s,
        "warmup_s": warm_s,
        "warmup_residual": warm.residual,
        "skin_over_base": template.nl.skin / template.nl.base_skin,
    }
    # K: >= min_iters, >= min_seconds per call where possible, cut before the residual
    # nears the thresholds where fire changes its arithmetic
    w, _, _, _ = _timed_fire(template, xw, p["min_iters"])
    w0, _, _, _ = _timed_fire(template, xw, 0)
    est = max(w - w0, 1e-9) / p["min_iters"]
    k = max(p["min_iters"], math.ceil(1.2 * p["min_seconds"] / est))  # est is rough
    k = min(k, 15_000)  # below fire's stall window
    w, _, probe, _ = _timed_fire(template, xw, k)
    plain = [it for it, r in probe.history if r >= guard]
    if probe.reason != "max_iter" or probe.residual < guard:
        k = max(100, max(plain, default=100) - 100)
        out["K_cut_at_residual_guard"] = guard
    calls = max(1, math.ceil(1.2 * p["min_seconds"] / max(k * est, 1e-9)))
    out.update(K=k, calls=calls, probe_residual=probe.residual, probe_reason=probe.reason)
    full = verlet_pairs(template)
    margin = template.contact_skin
    out.update(m_verlet=int(full[0].size), m_evaluated=int(template.pairs[0].size))
    rows = {"vctg": []}
    if cfg["numba"]:
        import numba

        t = time.perf_counter()
        reference_fire(template, xw, 1)
        out["numba_compile_s"] = time.perf_counter() - t
        out["numba_version"] = numba.__version__
        # the cross-checks: forces at x_w, trajectories of a few steps
        ref = copy.deepcopy(template).forces(xw)
        F = reference_forces(xw, radii, full)
        sub = ReferenceRun(template.nl, xw, radii, margin).pairs
        out["m_numba_subset"] = int(sub[0].size)
        out["force_check"] = {
            "max_abs_diff_over_max_force": float(np.abs(F - ref).max() / np.abs(ref).max()),
            "bitwise_equal": bool(np.array_equal(F, ref)),
            "subset_bitwise_equal": bool(np.array_equal(reference_forces(xw, radii, sub), ref)),
        }
        out["trajectory_check"] = [
            {
                "steps": steps,
                "max_abs_dx_over_a_min": float(
                    np.abs(
                        _timed_fire(template, xw, steps)[2].x - reference_fire(template, xw, steps)
                    ).max()
                    / a_min
                ),
            }
            for steps in CHECK_STEPS
        ]
        loop_s = _measure_numba(template, xw, k, 1)["loop_s"]
        out["numba_calls"] = max(1, math.ceil(1.2 * p["min_seconds"] / max(loop_s, 1e-9)))
        rows.update(numba=[], numba_subset=[])
    for rnd in range(p["repeats"]):
        order = list(rows) if rnd % 2 == 0 else list(rows)[::-1]
        for code in order:
            if code == "vctg":
                rec = _measure_vctg(template, xw, k, calls)
            else:
                rec = _measure_numba(
                    template, xw, k, out["numba_calls"], margin if code == "numba_subset" else None
                )
            rec["round"] = rnd
            rec["loadavg"] = os.getloadavg()[0]
            rows[code].append(rec)
    out["runs"] = rows
    out["stream"] = stream_bandwidth(p["stream_mb"])
    out["loadavg_before"], out["loadavg_after"] = la0, os.getloadavg()
    return out


def child_memory(cfg) -> dict:
    """The peak-memory process of one row: vctg only, the start, warm-up and one call."""
    _, model, xw, _, _ = _start(cfg["dim"], cfg["n"], cfg["seed"], cfg["params"]["warmup"])
    fire(model, xw, ftol=FTOL, max_iter=cfg["K"])
    return _rss()


def _rss() -> dict:
    out = {"ru_maxrss_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    out["vmhwm_kb"] = int(line.split()[1])
    except OSError:
        pass
    return out


def child(text) -> int:
    cfg = json.loads(text)
    mode = cfg["mode"]
    out = child_time(cfg) if mode == "time" else child_memory(cfg) if mode == "memory" else _rss()
    print("RESULT " + json.dumps(out, default=float), flush=True)
    return 0


#: an idle interpreter with numpy imported: the peak-memory baseline
NUMPY_ONLY = (
    "import json, resource, numpy; "
    "print('RESULT ' + json.dumps({'ru_maxrss_kb': "
    "resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}))"
)


def spawn(cfg, timeout) -> dict:
    """One child in a fresh process, forked by a shell (module docstring: ``ru_maxrss``)."""
    script = (
        ["-c", NUMPY_ONLY] if cfg["mode"] == "numpy" else [__file__, "--child", json.dumps(cfg)]
    )
    cmd = ["/bin/sh", "-c", '"$0" "$@"; exit $?', sys.executable, *script]
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", NUMBA_NUM_THREADS="1")
    t = time.perf_counter()
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env)
    except subprocess.TimeoutExpired:
        return {"error": f"timeout after {timeout} s"}
    line = [ln for ln in p.stdout.splitlines() if ln.startswith("RESULT ")]
    if p.returncode != 0 or not line:
        return {"error": (p.stderr.strip().splitlines() or ["no output"])[-1]}
    return {**json.loads(line[-1][7:]), "process_s": time.perf_counter() - t}


# ------------------------------------------------------------------- the run (parent)
def _cache_size() -> str | None:
    """The size of the largest CPU cache as the kernel reports it (e.g. ``'32768K'``)."""
    caches = sorted(Path("/sys/devices/system/cpu/cpu0/cache").glob("index*/size"))
    try:
        return caches[-1].read_text().strip() if caches else None
    except OSError:
        return None


def _bytes(size) -> int | None:
    """``'32768K'`` -> bytes (None for None)."""
    if not size:
        return None
    scale = {"K": 2**10, "M": 2**20, "G": 2**30}.get(size[-1].upper(), 1)
    return int(size.rstrip("KkMmGg")) * scale


def parse_rows(text):
    rows = []
    for item in text.split(","):
        try:
            d, n = (int(v) for v in item.split(":"))
        except ValueError:
            d = n = None
        if d not in (2, 3) or n is None or n < 16:
            raise SystemExit(
                f"bench_floor: --rows item {item!r} is not dim:n with dim 2 or 3 and n >= 16 "
                "(e.g. --rows 2:1024,3:4096)"
            )
        rows.append((d, n))
    return rows


def _best(recs, key="us_per_iter"):
    return min(r[key] for r in recs) if recs else None


def slope(ns, ys, n_min=0):
    pts = [(n, y) for n, y in zip(ns, ys) if y and n >= n_min]
    if len(pts) < 2:
        return None
    x, y = np.log([p[0] for p in pts]), np.log([p[1] for p in pts])
    return float(np.polyfit(x, y, 1)[0])


def summarise(out) -> None:
    """Per-row numbers (``out['rows']``) and the growth exponents (``out['slopes']``)."""
    bw = max(r["time"]["stream"]["copy_gbs"] for r in out["raw"] if "stream" in r["time"])
    base_np = out["baseline"]["numpy_kb"]
    base_imp = out["baseline"]["imports_kb"]
    rows = []
    for r in out["raw"]:
        t, mem = r["time"], r["memory"]
        row = {"dim": r["dim"], "n": r["n"], "phi": PHI[r["dim"]]}
        if "error" in t:
            rows.append({**row, "error": t["error"]})
            continue
        m = t["m_verlet"]
        fb = floor_bytes(r["dim"], r["n"], m)
        v = _best(t["runs"]["vctg"])
        nb = _best(t["runs"].get("numba", []))
        nr = _best(t["runs"].get("numba", []), "with_refresh_us_per_iter")
        ns = _best(t["runs"].get("numba_subset", []))
        row.update(
            m_verlet=m,
            m_evaluated=t["m_evaluated"],
            K=t["K"],
            vctg_us=v,
            numba_us=nb,
            numba_subset_us=ns,
            numba_with_refresh_us=nr,
            numba_subset_with_refresh_us=_best(
                t["runs"].get("numba_subset", []), "with_refresh_us_per_iter"
            ),
            floor_us=1e6 * fb["layout"] / (bw * 1e9),
            floor_compact_us=1e6 * fb["compact"] / (bw * 1e9),
            floor_bytes=fb["layout"],
            ratio=v / nb if nb else None,
            ratio_subset=v / ns if ns else None,
            ratio_with_refresh=v / nr if nr else None,
            m_numba_subset=t.get("m_numba_subset"),
            vctg_ns_per_pair=1e3 * v / m,
            numba_ns_per_pair=1e3 * nb / m if nb else None,
            footprint_mb=footprint_bytes(r["dim"], r["n"], m) / 1e6,
            verlet_rebuilds_per_call=t["runs"]["vctg"][0]["verlet_rebuilds_per_call"],
            loadavg=[t["loadavg_before"][0], t["loadavg_after"][0]],
        )
        if "ru_maxrss_kb" in mem:
            row["peak_mb"] = (mem["ru_maxrss_kb"] - base_np) * 1024 / 1e6
            row["peak_over_imports_mb"] = (mem["ru_maxrss_kb"] - base_imp) * 1024 / 1e6
        else:
            row["peak_error"] = mem.get("error")
        rows.append(row)
    out["rows"] = rows
    out["floor_bandwidth_gbs"] = bw
    slopes = {}
    for d in (2, 3):
        rd = [r for r in rows if r["dim"] == d and "error" not in r]
        ns_ = [r["n"] for r in rd]
        for key in (
            "vctg_us",
            "numba_us",
            "numba_subset_us",
            "numba_with_refresh_us",
            "floor_us",
            "peak_mb",
            "peak_over_imports_mb",
            "m_verlet",
        ):
            ys = [r.get(key) for r in rd]
            slopes[f"{d}D {key}"] = {"all": slope(ns_, ys), "n>=4096": slope(ns_, ys, 4096)}
    out["slopes"] = slopes
    # the rows where a compiled hot path would pay the project's threshold, by each measure
    out["rows_at_or_above_1.5x"] = {
        key: [f"{r['dim']}D N={r['n']}" for r in rows if (r.get(key) or 0) >= 1.5]
        for key in ("ratio", "ratio_subset", "ratio_with_refresh")
    }


def table_lines(out) -> list:
    L = [
        "| d | N | pairs | µs/iter vctg | numba | numba, subset | numba + list refresh | "
        "memory floor | vctg / numba | vctg / numba, subset | vctg / (numba + refresh) | "
        "ns/pair vctg / numba | peak MB |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]

    def f(x, fmt="{:.3g}"):
        return "—" if x is None else fmt.format(x)

    for r in out["rows"]:
        if "error" in r:
            L.append(f"| {r['dim']} | {r['n']} | error: {r['error']} |")
            continue
        L.append(
            f"| {r['dim']} | {r['n']} | {r['m_verlet']} | {f(r['vctg_us'])} | "
            f"{f(r['numba_us'])} | {f(r['numba_subset_us'])} | "
            f"{f(r['numba_with_refresh_us'])} | {f(r['floor_us'])} | "
            f"{f(r['ratio'], '{:.2f}')} | {f(r['ratio_subset'], '{:.2f}')} | "
            f"{f(r['ratio_with_refresh'], '{:.2f}')} | "
            f"{f(r['vctg_ns_per_pair'])} / {f(r['numba_ns_per_pair'])} | "
            f"{f(r.get('peak_mb'), '{:.0f}')} |"
        )
    L.append("")
    L.append("growth exponents (log-log slope; all rows / N >= 4096):")
    for k, s in out["slopes"].items():
        if s["all"] is not None:
            L.append(f"  {k}: {s['all']:.2f} / {f(s['n>=4096'], '{:.2f}')}")
    for key, rows in out.get("rows_at_or_above_1.5x", {}).items():
        L.append(f"vctg / numba >= 1.5 by {key}: {', '.join(rows) or 'none'}")
    L.append(
        f"memory floor at {out['floor_bandwidth_gbs']:.1f} GB/s (numpy copy); load average "
        f"{out['machine']['loadavg_start'][0]:.2f} -> {out['machine']['loadavg_end'][0]:.2f}; "
        f"numba {out.get('numba_version') or 'not installed'}"
    )
    return L


def plot(out, path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    from vctg_sim.benchmarking import save_figure

    fig, axes = plt.subplots(2, 2, figsize=(11, 8.5))
    for row_axes, d in zip(axes, (2, 3)):
        rd = [r for r in out["rows"] if r["dim"] == d and "error" not in r]
        a1, a2 = row_axes
        if not rd:
            a1.set_visible(False)
            a2.set_visible(False)
            continue
        n = np.array([r["n"] for r in rd])
        for key, label, marker, ls, color in (
            ("vctg_us", "vctg fire (numpy)", "o", "-", "C0"),
            ("numba_us", "numba loop, Verlet list", "s", "-", "C1"),
            ("numba_subset_us", "numba loop, contact subset", "^", "--", "C1"),
            ("numba_with_refresh_us", "numba loop + list refreshes (numpy)", "v", "-.", "C3"),
            ("floor_us", "memory-traffic floor (bytes / stream bandwidth)", None, ":", "k"),
        ):
            y = [r.get(key) for r in rd]
            if all(v is None for v in y):
                continue
            s = out["slopes"][f"{d}D {key}"]["all"]
            a1.loglog(
                n,
                [np.nan if v is None else v for v in y],
                marker=marker,
                linestyle=ls,
                color=color,
                label=f"{label} (slope {s:.2f})" if s is not None else label,
            )
        llc = _bytes(out["machine"].get("last_level_cache"))
        big = [r["n"] for r in rd if llc and r["floor_bytes"] > llc]
        if big:
            a1.axvline(big[0], color="0.6", lw=0.8)
            a1.text(big[0], a1.get_ylim()[0], "bytes per iteration \n> last-level cache ",
                    fontsize=8, color="0.4", va="bottom", ha="right")  # fmt: skip
        a1.set_xlabel("N (grains)", fontsize=9)
        a1.set_ylabel("µs per FIRE iteration (wall, min of repeats)", fontsize=9)
        a1.set_title(f"{d}D, φ = {PHI[d]}: time per iteration", fontsize=10)
        a1.legend(fontsize=8, loc="upper left")
        a1.grid(True, which="major", alpha=0.3)
        pk = [r.get("peak_mb") for r in rd]
        a2.loglog(n, [np.nan if v is None else v for v in pk], "o-C0",
                  label="vctg peak RSS − idle interpreter with numpy")  # fmt: skip
        a2.loglog(n, [r.get("peak_over_imports_mb", np.nan) for r in rd], "o--C2",
                  label="vctg peak RSS − interpreter with vctg imported")  # fmt: skip
        a2.loglog(n, [r["footprint_mb"] for r in rd], ":k",
                  label="arrays of the reference loop (x, v, F, radii, pairs)")  # fmt: skip
        a2.set_xlabel("N (grains)", fontsize=9)
        a2.set_ylabel("peak memory (MB = 10⁶ bytes)", fontsize=9)
        a2.set_title(f"{d}D: peak memory, one process per N", fontsize=10)
        a2.legend(fontsize=8, loc="lower right")
        a2.grid(True, which="major", alpha=0.3)
        for ax in (a1, a2):
            ax.set_xticks(n, [str(v) for v in n])
            ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
            ax.tick_params(labelsize=8)
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["--child"]:
        return child(argv[1])
    from vctg_sim.benchmarking import benchmark_parser, write_result

    ap = benchmark_parser(__doc__, OUT, quick="2D and 3D N = 256, 4096")
    ap.add_argument("--rows", default=None, help="dim:n,... (default: the rows above)")
    ap.add_argument("--no-numba", action="store_true", help="vctg only")
    ap.add_argument("--timeout", type=float, default=3600.0, help="seconds per child process")
    args = ap.parse_args(argv)
    if args.smoke and not args.quick:
        print("bench_floor: --smoke goes with --quick (the test suite's mode)", file=sys.stderr)
        return 2
    stem = args.out / ("bench_floor_quick" if args.quick else "bench_floor")
    if args.replot:
        if not stem.with_suffix(".json").is_file():
            print(f"bench_floor: --replot needs {stem}.json; run without --replot first",
                  file=sys.stderr)  # fmt: skip
            return 2
        out = json.loads(stem.with_suffix(".json").read_text())
        plot(out, stem.with_suffix(".png"))
        print("\n".join(table_lines(out)))
        return 0
    smoke = args.smoke
    rows = (
        parse_rows(args.rows)
        if args.rows
        else ROWS_SMOKE
        if smoke
        else ROWS_QUICK
        if args.quick
        else ROWS_FULL
    )
    params = SMOKE if smoke else FULL
    use_numba = not args.no_numba and importlib.util.find_spec("numba") is not None
    if not use_numba and not args.no_numba:
        print("numba is not installed: the reference loop is skipped (pip install numba)")
    out = {
        "protocol": __doc__.split("What is measured, per row", 1)[1].split("Results:")[0].strip(),
        "params": {**params, "seed": SEED, "ftol": FTOL, "phi": PHI},
        "machine": {
            "platform": platform.platform(),
            "last_level_cache": _cache_size(),
            "python": sys.version.split()[0],
            "numpy": np.__version__,
            "cpus": os.cpu_count(),
            "loadavg_start": os.getloadavg(),
        },
        "numba_version": None,
        "raw": [],
    }
    if use_numba:
        import numba

        out["numba_version"] = numba.__version__
    base = [spawn({"mode": m}, args.timeout) for m in ("numpy", "imports", "numpy", "imports")]
    out["baseline"] = {
        "numpy_kb": min(b["ru_maxrss_kb"] for b in base[0::2]),
        "imports_kb": min(b["ru_maxrss_kb"] for b in base[1::2]),
        "runs": base,
    }
    t0 = time.perf_counter()
    for d, n in rows:
        cfg = dict(mode="time", dim=d, n=n, seed=SEED, params=params, numba=use_numba)
        t = spawn(cfg, args.timeout)
        mem = (
            spawn({**cfg, "mode": "memory", "K": t["K"]}, args.timeout)
            if "error" not in t
            else {"error": "no timing"}
        )
        out["raw"].append({"dim": d, "n": n, "time": t, "memory": mem})
        brief = {k: t.get(k) for k in ("K", "calls", "m_verlet", "error")}
        if "runs" in t:
            brief.update({c: _best(v) for c, v in t["runs"].items()})
        print(json.dumps({"dim": d, "n": n, **brief, "peak_kb": mem.get("ru_maxrss_kb")}),
              flush=True)  # fmt: skip
    out["wall_s_total"] = time.perf_counter() - t0
    out["machine"]["loadavg_end"] = os.getloadavg()
    if not any("error" not in r["time"] for r in out["raw"]):
        print("bench_floor: every row failed: " + out["raw"][0]["time"]["error"], file=sys.stderr)
        return 1
    summarise(out)
    write_result(stem.with_suffix(".json"), out, __file__, args)
    plot(out, stem.with_suffix(".png"))
    print("\n".join(table_lines(out)))
    print("wrote", stem.with_suffix(".json"), stem.with_suffix(".png"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
