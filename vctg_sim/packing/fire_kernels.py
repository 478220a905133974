"""The numba kernels of :mod:`vctg_sim.packing.compiled_fire` (imported by it on first use,
only when numba is installed): the pair forces, a run of FIRE iterations and the cell-list
pair search.  Module-level functions, so numba caches them on disk.  What each computes,
and how it matches the numpy reference, is in :mod:`vctg_sim.packing.compiled_fire`."""

from __future__ import annotations

import math

import numba
import numpy as np

from vctg_sim.packing.fire_state import (
    S_ALPHA,
    S_BOUND,
    S_DT,
    S_EVALS,
    S_FN,
    S_IT,
    S_NNEG,
    S_NPOS,
    STOP_COUNT,
    STOP_NEAR,
    STOP_PENDING,
)

__all__ = ["forces", "force_norm", "near_pairs", "segment", "search", "separations"]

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


@inline
def squared_separations(x, lo, pi, pj, shift, DR, R):
    # DR [m, d] = x_i - x_j (+ shift, with component's boundary correction, + lo_i - lo_j
    # after it) and R [m] = |DR|^2 summed in component order: flat_separations' arithmetic.
    # Spelt out for d = 2 and 3: numba does not unroll a component loop of run-time length.
    # No array goes to a helper inside the loops: that would cost a reference count per call.
    n, d = x.shape
    has_lo = lo.shape[0] == n
    if d == 2:
        for p in range(pi.shape[0]):
            i, j = pi[p], pj[p]
            d0 = component(x[i, 0], x[j, 0], shift[p, 0])
            d1 = component(x[i, 1], x[j, 1], shift[p, 1])
            if has_lo:
                d0 += lo[i, 0] - lo[j, 0]
                d1 += lo[i, 1] - lo[j, 1]
            DR[p, 0], DR[p, 1] = d0, d1
            R[p] = d0 * d0 + d1 * d1
    elif d == 3:
        for p in range(pi.shape[0]):
            i, j = pi[p], pj[p]
            d0 = component(x[i, 0], x[j, 0], shift[p, 0])
            d1 = component(x[i, 1], x[j, 1], shift[p, 1])
            d2 = component(x[i, 2], x[j, 2], shift[p, 2])
            if has_lo:
                d0 += lo[i, 0] - lo[j, 0]
                d1 += lo[i, 1] - lo[j, 1]
                d2 += lo[i, 2] - lo[j, 2]
            DR[p, 0], DR[p, 1], DR[p, 2] = d0, d1, d2
            R[p] = d0 * d0 + d1 * d1 + d2 * d2
    else:
        for p in range(pi.shape[0]):
            i, j = pi[p], pj[p]
            r2 = 0.0
            for c in range(d):
                dd = component(x[i, c], x[j, c], shift[p, c])
                if has_lo:
                    dd += lo[i, c] - lo[j, c]
                DR[p, c] = dd
                r2 += dd * dd
            R[p] = r2


@inline
def scatter(pi, pj, DR, R, F):
    # F [n, d] = sum over pairs of +-DR_p R_p, in pair order (spelt out for d = 2 and 3 as
    # in squared_separations)
    d = F.shape[1]
    F[:, :] = 0.0
    if d == 2:
        for p in range(pi.shape[0]):
            i, j = pi[p], pj[p]
            fr = R[p]
            f0, f1 = DR[p, 0] * fr, DR[p, 1] * fr
            F[i, 0] += f0
            F[j, 0] -= f0
            F[i, 1] += f1
            F[j, 1] -= f1
    elif d == 3:
        for p in range(pi.shape[0]):
            i, j = pi[p], pj[p]
            fr = R[p]
            f0, f1, f2 = DR[p, 0] * fr, DR[p, 1] * fr, DR[p, 2] * fr
            F[i, 0] += f0
            F[j, 0] -= f0
            F[i, 1] += f1
            F[j, 1] -= f1
            F[i, 2] += f2
            F[j, 2] -= f2
    else:
        for p in range(pi.shape[0]):
            i, j = pi[p], pj[p]
            fr = R[p]
            for c in range(d):
                f = DR[p, c] * fr
                F[i, c] += f
                F[j, c] -= f


@jit
def forces(x, lo, f_ext, pi, pj, shift, eia, eia2, DR, R, F):
    # three passes: the separations (gathers), |f|/r over contiguous arrays (SIMD square
    # roots and divisions), the scatter in pair order; DR [m, d], R [m] are scratch
    n, d = x.shape
    m = pi.shape[0]
    squared_separations(x, lo, pi, pj, shift, DR, R)
    for p in range(m):
        # force_over_distance: max(eps/(a r) - eps/a^2, 0); coincident centres (an
        # infinite or undefined quotient) get no force
        fr = eia[p] / math.sqrt(R[p]) - eia2[p]
        R[p] = fr if (fr > 0.0 and fr < np.inf) else 0.0
    scatter(pi, pj, DR, R, F)
    if f_ext.shape[0] == n:
        for i in range(n):
            for c in range(d):
                F[i, c] += f_ext[i, c]


@jit
def separations(x, lo, pi, pj, shift, DR, R):
    # DR [m, d] and R [m] as flat_separations' dr and r, bit for bit
    squared_separations(x, lo, pi, pj, shift, DR, R)
    for p in range(pi.shape[0]):
        R[p] = math.sqrt(R[p])


@jit
def near_pairs(x, lo, pi, pj, shift, a, margin, DR, R, keep):
    # the pairs closer than a + margin, ascending into keep (returns how many), from the
    # distances of separations; DR [m, d], R [m] are scratch
    squared_separations(x, lo, pi, pj, shift, DR, R)
    k = 0
    for p in range(pi.shape[0]):
        if math.sqrt(R[p]) < a[p] + margin:
            keep[k] = p
            k += 1
    return k


@jit
def max_displacement(x, ref):
    # the largest Euclidean displacement of a grain from ref (NeighborList's exact test)
    n, d = x.shape
    worst = 0.0
    for i in range(n):
        s2 = 0.0
        for c in range(d):
            e = x[i, c] - ref[i, c]
            s2 += e * e
        worst = max(worst, s2)
    return math.sqrt(worst)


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


@inline
def sum_of_products(a, b):
    # sum_k a_k b_k in four interleaved partial sums (a strict left-to-right sum is bound by
    # the latency of one addition per element); deterministic, another order than numpy's
    m = a.shape[0]
    s0 = s1 = s2 = s3 = 0.0
    k = 0
    while k + 4 <= m:
        s0 += a[k] * b[k]
        s1 += a[k + 1] * b[k + 1]
        s2 += a[k + 2] * b[k + 2]
        s3 += a[k + 3] * b[k + 3]
        k += 4
    while k < m:
        s0 += a[k] * b[k]
        k += 1
    return (s0 + s1) + (s2 + s3)


@jit
def force_norm(F):
    # |F| of a C-contiguous [n, d] array, the segment's own reduction
    Ff = F.reshape(-1)
    return math.sqrt(sum_of_products(Ff, Ff))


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
    DR,
    R,
    st,
    n_max,
    budget,
    ref_s,
    half_s,
    ref_v,
    half_v,
    f_stop,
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
        P = sum_of_products(Ff, vf)
        back_max = 0.0
        if P > 0.0:
            n_pos += 1
            n_neg = 0
            if n_pos > n_delay:
                dtc = dtc * f_inc if dtc * f_inc < dt_max else dt_max
                alpha *= f_alpha
            for k in range(nd):
                vf[k] = vf[k] + Ff[k] * dtc
            vn2 = sum_of_products(vf, vf)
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
            # the running bound is used up: test the displacements exactly (as the
            # model's own refresh would) and go on while the pair set still holds
            ds = max_displacement(x, ref_s) if ref_s.shape[0] == n else 0.0
            dv = max_displacement(x, ref_v)
            if not (ds < half_s * (1.0 - 1e-9) and dv < half_v * (1.0 - 1e-9)):
                stop = STOP_PENDING
                break
            budget = (min(half_s - ds, half_v - dv) - 2.0 * round_allow) * (1.0 - 1e-11)
            bound = 0.0
        forces(x, lo, f_ext, pi, pj, shift, eia, eia2, DR, R, F)
        evals += 1
        fmax2 = 0.0
        for i in range(n):
            g2 = 0.0
            for c in range(d):
                g2 += F[i, c] * F[i, c]
            fmax2 = max(fmax2, g2)
        fn = force_norm(F)
        # where the reference's residual could fall below its threshold (or is not
        # finite) it is tested there
        if not (fn < np.inf and math.sqrt(fmax2) * (1.0 - 1e-12) > f_stop):
            stop = STOP_NEAR
            break
    st[S_DT], st[S_ALPHA], st[S_NPOS], st[S_NNEG] = dtc, alpha, n_pos, n_neg
    st[S_IT], st[S_FN], st[S_BOUND], st[S_EVALS] = it, fn, bound, evals
    return stop


@inline
def image(e, box, inv_box):
    # the periodic image of a separation component (minimum_image's arithmetic)
    return e - box * np.rint(e * inv_box)


@jit
def search(w, radii, skin, box, nc, order, start, cells, i_out, j_out, dr_out):
    # cell by cell, every grain against the later grains of its own cell and all grains of
    # half of its 3^d - 1 periodic neighbour cells (the offsets lexicographically > 0: each
    # unordered pair of cells is met once, also for nc = 3); a pair is stored as (i, j) with
    # i < j, its separation and the cut are minimum_image and find_pairs' r2 < (a_i + a_j +
    # skin)^2 of w_i - w_j operation for operation, except that e / box is e * (1 / box):
    # the two round to other integers only at |e| ~ box / 2, far beyond any cut (box / nc
    # with nc >= 3), so the kept pairs and their separations are the same; pairs beyond the
    # room of the outputs are counted, not stored
    n, d = w.shape
    room = i_out.shape[0]
    inv_box = 1.0 / box
    nb = 3**d
    offsets = np.zeros((nb, d), dtype=np.int64)
    nh = 0
    for q in range(nb):
        rest = q
        positive = 0  # the sign of the first non-zero offset component
        for c in range(d):
            offsets[nh, c] = rest % 3 - 1
            rest //= 3
        for c in range(d):
            if positive == 0 and offsets[nh, c] != 0:
                positive = offsets[nh, c]
        if positive > 0:
            nh += 1
    neighbour = np.empty(nh + 1, dtype=np.int64)
    m = 0
    for home in range(nc**d):
        if start[home] == start[home + 1]:
            continue
        ca = order[start[home]]
        neighbour[0] = home
        for h in range(nh):
            cell = 0
            for c in range(d):
                cell = cell * nc + (cells[ca, c] + offsets[h, c] + nc) % nc
            neighbour[h + 1] = cell
        for s in range(start[home], start[home + 1]):
            a = order[s]
            for h in range(nh + 1):
                cell = neighbour[h]
                first = s + 1 if h == 0 else start[cell]
                for t in range(first, start[cell + 1]):
                    b = order[t]
                    i, j = (a, b) if a < b else (b, a)
                    # spelt out for d = 2 and 3 (as squared_separations)
                    e0 = image(w[i, 0] - w[j, 0], box, inv_box)
                    e1 = image(w[i, 1] - w[j, 1], box, inv_box)
                    r2 = e0 * e0 + e1 * e1
                    e2 = 0.0
                    if d == 3:
                        e2 = image(w[i, 2] - w[j, 2], box, inv_box)
                        r2 += e2 * e2
                    elif d > 3:
                        for c in range(2, d):
                            e = image(w[i, c] - w[j, c], box, inv_box)
                            r2 += e * e
                    cut = radii[i] + radii[j] + skin
                    if r2 < cut * cut:
                        if m < room:
                            i_out[m], j_out[m] = i, j
                            dr_out[m, 0], dr_out[m, 1] = e0, e1
                            if d == 3:
                                dr_out[m, 2] = e2
                            elif d > 3:
                                for c in range(2, d):
                                    dr_out[m, c] = image(w[i, c] - w[j, c], box, inv_box)
                        m += 1
    return m
