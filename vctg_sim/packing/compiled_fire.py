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
  before a step would take any grain past what the model's current pair set covers (a
  running bound first, then the exact displacement from the subset's and the Verlet list's
  reference positions:
  :meth:`~vctg_sim.packing.pair_potential.SoftSpheres.displacement_limits`),
  after the forces of an iteration whose residual may be below a threshold (``max_g |F_g|``
  at or below ``f_stop``), and at ``n_max``.  Its three reductions (``F.v``, ``|v|``,
  ``|F|``) add in four interleaved partial sums rather than in numpy's ``einsum`` order, so
  a compiled run and a reference run from the same start agree to rounding for a while and
  then follow different (equally valid) paths to different minima of the same ensemble;
  both are deterministic.
* Between segments the model evaluates with the same kernels
  (:meth:`~vctg_sim.packing.pair_potential.SoftSpheres.compiled_evaluation`):
  :func:`pair_forces`, :func:`kernel_separations` (residuals, contacts, the Newton polish)
  and :func:`near_pairs` (contact-subset retakes) -- the numpy evaluation's bits -- and in a
  cubic box it builds its Verlet lists with a compiled cell list (:func:`cell_list_pairs`:
  the pairs of the tree search, in cell order).

Shapes: ``x, v, F, lo, f_ext`` ``[n, dim]`` C-contiguous float64 (box units; ``lo`` and
``f_ext`` may be ``[0, dim]``, meaning absent); pair arrays ``[m]`` (``shift [m, dim]``).
"""

from __future__ import annotations

import os
import time
import warnings
from functools import lru_cache

import numpy as np

from vctg_sim.packing.fire_state import (
    S_ALPHA,
    S_DT,
    SEGMENT_STATE,
    STOP_COUNT,
    STOP_NEAR,
    STOP_PENDING,
)

__all__ = [
    "BACKENDS",
    "BACKEND_ENV",
    "compiled_available",
    "compile_status",
    "NEEDS_NUMBA",
    "resolve_backend",
    "backend_from_environment",
    "pair_forces",
    "pair_arrays",
    "fire_segment",
    "force_norm",
    "near_pairs",
    "kernel_separations",
    "cell_list_pairs",
    "cells_per_axis",
    "warm_up",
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


#: :func:`compile_status` where numba does not import (the end of a sentence about asking
#: for the compiled path)
NEEDS_NUMBA = "needs numba: pip install numba (or the 'fast' extra)"
_warned_compile_failure = False


@lru_cache(maxsize=1)
def compile_status() -> str | None:
    """None when the compiled path can be used: numba imports and its kernels compile (or
    load from numba's cache: :func:`warm_up`, once per process); else why not, in one line
    (:data:`NEEDS_NUMBA`, or the error of a numba that imports but cannot compile them --
    one too old or too new for the installed numpy, say)."""
    try:
        import numba
    except Exception:  # noqa: BLE001 -- a broken install is as good as none: use numpy
        return NEEDS_NUMBA
    try:
        warm_up()
    except Exception as exc:  # noqa: BLE001 -- any compile failure: the reference runs
        return (
            f"numba {getattr(numba, '__version__', '?')} imports but the compiled FIRE kernels"
            f" do not compile ({type(exc).__name__}: {exc})"
        )
    return None


def compiled_available() -> bool:
    """Whether the compiled path can be used (:func:`compile_status`).  A numba that imports
    but cannot compile the kernels is reported once per process by a RuntimeWarning naming
    the error, and the numpy reference runs."""
    global _warned_compile_failure
    status = compile_status()
    if status is not None and status != NEEDS_NUMBA and not _warned_compile_failure:
        _warned_compile_failure = True  # first: under -W error the warning raises
        warnings.warn(f"{status}; the numpy reference runs", RuntimeWarning, stacklevel=2)
    return status is None


def backend_from_environment() -> str:
    """The FIRE path ``VCTG_SIM_BACKEND`` asks for (``'auto'`` when unset or empty).
    ValueError naming the variable if it names no path, or asks for ``'compiled'`` without
    numba."""
    value = os.environ.get(BACKEND_ENV, "auto").strip().lower() or "auto"
    if value not in BACKENDS:
        raise ValueError(
            f"environment variable {BACKEND_ENV} must be one of {BACKENDS}, got {value!r}"
        )
    if value == "compiled" and not compiled_available():
        raise ValueError(
            f"environment variable {BACKEND_ENV}=compiled {_unavailable()}, or unset it"
        )
    return value


def _unavailable() -> str:
    """Why the compiled path cannot run, as the end of a sentence about asking for it."""
    status = compile_status()
    return NEEDS_NUMBA if status in (None, NEEDS_NUMBA) else f"cannot run here: {status}"


def resolve_backend(requested: str, model=None) -> str:
    """``'numpy'`` or ``'compiled'`` for a ``fire(..., backend=requested)`` call on ``model``.

    ``'auto'`` (the default) means :func:`backend_from_environment` if the variable is set,
    else compiled when numba imports and ``model`` is a
    :class:`~vctg_sim.packing.pair_potential.SoftSpheres` with its own ``forces`` (the pair law
    the kernels compute), numpy otherwise.  ``'compiled'`` without numba, or for another
    model, is a ValueError."""
    if requested not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {requested!r}")
    if requested == "auto":
        requested = backend_from_environment()
    if requested == "numpy":
        return "numpy"
    # the kernels compute SoftSpheres' own forces (a subclass that overrides them says no)
    supports = getattr(model, "supports_compiled_fire", None)
    suitable = bool(supports()) if callable(supports) else False
    if requested == "compiled":
        if not compiled_available():
            raise ValueError(f"backend='compiled' {_unavailable()}, or use backend='auto'")
        if not suitable:
            raise ValueError(
                f"backend='compiled' computes the SoftSpheres pair law; got a"
                f" {type(model).__name__} model: use backend='numpy'"
            )
        return "compiled"
    return "compiled" if suitable and compiled_available() else "numpy"


def pair_arrays(ps) -> tuple:
    """``(i, j, shift, eps/a, eps/a^2, DR, R)`` of a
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


def kernel_separations(ps, x, lo=None) -> tuple[np.ndarray, np.ndarray]:
    """``(dr [dim, m], r [m])`` of the pairs of ``ps`` at ``x (+ lo)`` (``[n, dim]``, box
    units): :func:`~vctg_sim.packing.pair_potential.flat_separations`' bits (``dr`` a
    component-major view of new ``[m, dim]`` storage)."""
    x = np.ascontiguousarray(x, dtype=np.float64)
    lo_a = _absent(x) if lo is None else np.ascontiguousarray(lo, dtype=np.float64)
    pi, pj, shift = pair_arrays(ps)[:3]
    dr, r = np.empty((pi.size, x.shape[1])), np.empty(pi.size)
    _kernels()[5](x, lo_a, pi, pj, shift, dr, r)
    return dr.T, r


def near_pairs(ps, x, margin: float) -> np.ndarray:
    """Indices ``[k]`` (ascending) of the pairs of ``ps`` closer than ``a + margin`` at
    positions ``x [n, dim]`` (box units): the distances of :func:`pair_forces`, so the pairs
    of ``flat_separations``' ``r < a + margin`` exactly."""
    x = np.ascontiguousarray(x, dtype=np.float64)
    pi, pj, shift, _, _, DR, R = pair_arrays(ps)
    keep = np.empty(pi.size, dtype=np.int64)
    a = np.ascontiguousarray(ps.a, dtype=np.float64)
    k = _kernels()[4](x, _absent(x), pi, pj, shift, a, float(margin), DR, R, keep)
    return keep[:k].copy()


def force_norm(F) -> float:
    """``|F|`` of forces ``F [n, dim]`` (C-contiguous float64) summed as :func:`fire_segment`
    sums it (four interleaved partial sums), so a force evaluation made between segments
    leaves the same state as one made inside."""
    return float(_kernels()[3](F))


def fire_segment(x, v, F, lo, f_ext, ps, st, n_max, limits, f_stop, consts) -> int:
    """Run up to ``n_max`` FIRE iterations in place on ``x, v, F`` (and ``lo``) with the
    pairs of ``ps``; returns why it stopped (``STOP_*``; module docstring).

    ``st`` is the float64 state vector (``SEGMENT_STATE``; ``bound`` and ``evals`` are reset
    here: this segment's running displacement bound since its last exact test, box units,
    and its force evaluations).  ``limits = (budget, subset_ref, subset_half, list_ref,
    list_half)`` (:meth:`~vctg_sim.packing.pair_potential.SoftSpheres.displacement_limits`):
    the displacement the running bound may reach, and the references ``[n, dim]`` (or
    ``[0, dim]``) and half margins (box units) of the exact test made when it would pass it.
    ``f_stop``: stop after the forces once ``max_g |F_g| <= f_stop`` (units ``eps / L``).
    ``consts = (dt_max, dt_min, n_delay, f_inc, f_dec, alpha0, f_alpha, max_step,
    round_allow)``, ``round_allow`` being the bound's allowance per step for the rounding of
    ``x += step`` (box units)."""
    lo_a = _absent(x) if lo is None else lo
    fe_a = _absent(x) if f_ext is None else f_ext
    return int(
        _kernels()[1](x, v, F, lo_a, fe_a, *pair_arrays(ps), st, n_max, *limits, f_stop, *consts)
    )


def warm_up() -> float:
    """Compile (or load from numba's cache) every kernel for 2D and 3D on tiny inputs, so that
    a timed run does not include it; returns the seconds it took.  ImportError without
    numba."""
    t = time.perf_counter()
    forces, segment, search, norm, near, separations = _kernels()
    rng = np.random.default_rng(0)
    for d in (2, 3):
        n = 4**d
        w = rng.random((n, d))
        radii = np.full(n, 0.05)
        order, start, cells = _cell_sort(w, 1.0, 4)
        i = np.empty(n * n, dtype=np.int64)
        j = np.empty(n * n, dtype=np.int64)
        dr = np.empty((n * n, d))
        m = search(w, radii, 0.02, 1.0, 4, order, start, cells, i, j, dr)
        pi, pj = i[:m].copy(), j[:m].copy()
        shift = np.zeros((m, d))
        eia = np.full(m, 10.0)
        arrays = (pi, pj, shift, eia, eia * 10.0, np.empty((m, d)), np.empty(m))
        F, none = np.empty_like(w), np.zeros((0, d))
        forces(w, none, none, *arrays, F)
        st = np.zeros(len(SEGMENT_STATE))
        st[S_DT], st[S_ALPHA] = 1e-3, 0.1
        limits = (0.0, none, np.inf, w.copy(), 0.1)
        consts = (1e-2, 1e-5, 5, 1.1, 0.5, 0.1, 0.99, 1e-2, 1e-13)
        segment(w, np.zeros_like(w), F, none, none, *arrays, st, 1, *limits, 0.0, *consts)
        norm(F)
        near(w, none, pi, pj, shift, np.full(m, 0.1), 0.01, *arrays[5:], np.empty(m, np.int64))
        separations(w, none, pi, pj, shift, *arrays[5:])
    return time.perf_counter() - t


def cell_list_pairs(w, radii, skin: float, box: float):
    """Pairs with minimum-image distance ``< a_ij + skin`` of wrapped positions ``w [n, dim]``
    (in ``[0, box)``, a cubic box of side ``box``), by a compiled cell list: ``(i, j, dr)``
    with ``i < j`` int64 ``[m]`` and ``dr = minimum_image(w_i - w_j)`` ``[m, dim]`` -- the
    pairs, separations and membership decisions of
    :func:`~vctg_sim.packing.neighbors.find_pairs` (the same arithmetic), in cell order
    instead of tree order.  None when the box holds fewer than 3 cells of side ``2 a_max +
    skin`` per axis (the caller's all-pairs search is exact and cheap there)."""
    w = np.ascontiguousarray(w, dtype=np.float64)
    radii = np.ascontiguousarray(radii, dtype=np.float64)
    rmax = 2.0 * float(radii.max()) + float(skin)
    nc = cells_per_axis(box, rmax)
    if nc < 3:
        return None
    search = _kernels()[2]
    order, start, cells = _cell_sort(w, box, nc)
    n, d = w.shape
    # room for 1.5x the pairs of a uniform density within rmax (one pass, as a rule); a denser
    # state is counted in the same pass and searched again with exactly the room it needs
    ball = np.pi * rmax**2 if d == 2 else 4.0 / 3.0 * np.pi * rmax**3
    room = int(1.5 * 0.5 * n * (n / box**d) * ball) + 16
    while True:
        i = np.empty(room, dtype=np.int64)
        j = np.empty(room, dtype=np.int64)
        dr = np.empty((room, d))
        m = search(w, radii, float(skin), float(box), nc, order, start, cells, i, j, dr)
        if m <= room:
            return i[:m].copy(), j[:m].copy(), dr[:m].copy()
        room = m


def cells_per_axis(box: float, width: float) -> int:
    """The most cells per axis of a box of side ``box`` that are no narrower than ``width``
    (box units): ``floor(box / width)``, but one fewer where the quotient lies within a
    relative 1e-9 above an integer -- rounding can put it there from below (``box = 1``,
    ``width = fl(1/17)``: ``1 / width`` is 17.0 in float64, but 17 cells of side 1/17 are
    narrower than ``width``)."""
    return int(np.floor(box / width * (1.0 - 1e-9)))


def _cell_sort(w, box, nc):
    """Grains sorted by cell: ``(order [n], start [nc^d + 1], cell of each grain [n, dim])``."""
    c = np.minimum((w * (nc / box)).astype(np.int64), nc - 1)
    flat = c[:, 0].copy()
    for k in range(1, w.shape[1]):
        flat = flat * nc + c[:, k]
    order = np.argsort(flat, kind="stable")
    start = np.zeros(nc ** w.shape[1] + 1, dtype=np.int64)
    np.cumsum(np.bincount(flat, minlength=nc ** w.shape[1]), out=start[1:])
    return order, start, c


@lru_cache(maxsize=1)
def _kernels():
    """``(forces, segment, search, force_norm, near_pairs, separations)``: the numba kernels of
    :mod:`vctg_sim.packing.fire_kernels`, imported (and compiled, or loaded from numba's
    cache) on first use."""
    import vctg_sim.packing.fire_kernels as kernels

    return (
        kernels.forces,
        kernels.segment,
        kernels.search,
        kernels.force_norm,
        kernels.near_pairs,
        kernels.separations,
    )
