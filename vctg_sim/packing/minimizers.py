"""Energy minimisers for packings: FIRE 2.0 and Polak-Ribiere conjugate gradient.

Both minimise ``U(x) - sum_g f_ext_g . x_g`` for a force model: a
:class:`vctg_sim.packing.pair_potential.SoftSpheres`, or any object with the same members
(``forces(x, lo)`` returning ``[n, dim]``, ``energy(x, lo)``, ``energy_forces(x)``,
``contact_stats(x, lo)``, ``radii [n]``, ``eps``, ``n_evals``). ``x`` is ``[n, dim]``
in box units and may be unwrapped; the optional constant external force ``f_ext`` is
``[n, dim]`` (units ``eps/L``).

Convergence (docs/conventions.md: packings): ``max_g |F_g + f_ext_g| / <|f_c|> <= ftol``, with
``<|f_c|>`` the mean contact-force magnitude. With no contacts at all the criterion is
``max_g |F_g + f_ext_g| <= ftol * eps / a_min`` (``eps/a_min`` is the force scale of a
full overlap) - with zero external force a contact-free state is an exact minimum.

A minimiser that stops for any other reason returns ``converged=False`` and a
``reason``: ``'max_iter'``, ``'stalled'`` (over ``stall_window`` iterations neither did the
best residual halve nor did the minimised energy keep falling; typically the float64 floor),
``'nonfinite'``.  The energy test is what tells a stalled run from a slowly relaxing one:
a large packing quenched from a random start coarsens for a long time -- its residual is
set by the few grains rearranging at the moment and does not halve for tens of thousands
of iterations, while its energy falls steadily -- and such a run goes on (until
``max_iter``).  The energy is evaluated only for runs whose residual has not halved for half
a window, and not at all near the float64 floor.
``KeyboardInterrupt`` is never caught.  FIRE evaluates the per-grain residual only where
it can matter (below ``|F| / sqrt(n)``-bound thresholds) and every ``CHECK_EVERY``-th
iteration, so its stall bookkeeping has that granularity.

With numba installed the plain iterations run compiled
(:mod:`vctg_sim.packing.compiled_fire`, ``backend='auto'``): the same forces bit for bit,
the same arithmetic but for the order of three sums, every decision below made here in
both; the numpy loop below is the reference and the fallback.

FIRE hands the last decades to a Newton polish (:mod:`vctg_sim.packing.newton`): once the
residual is below ``newton_below`` (default 1e-5), sparse Newton steps on the contact
Hessian reach ``ftol`` in 2-3 solves, accepted only when no contact but marginal ones
changed on the way (else FIRE goes on from the same state, bit for bit).  Measured in 2D:
20-40 % fewer FIRE iterations, final residuals ~5e-14 instead of just below ``ftol``, the
same minimum as FIRE run on (``tests/test_newton.py``).  Off by default in 3D (the
factorisation costs more than it saves there).

FIRE 2.0: Guenole et al., Comput. Mater. Sci. 175, 109584 (2020): semi-implicit Euler,
half step back when P = F.v <= 0, LAMMPS's dtmax = 10 dt0, dtmin = 0.02 dt0, finc = 1.1,
fdec = 0.5, falpha = 0.99, but Bitzek's (and jax-md's) Ndelay = 5 and alpha0 = 0.1 instead
of LAMMPS's 20 and 0.25: from the same starts they need fewer iterations (LAMMPS's values
sit on a residual plateau at large N), and the packings differ while the ensemble does not
(z, pressure and phi by Welch t; ``benchmarks/bench_fire_variants.py`` measures both).  Unit
mass; the time step is given in units of the contact time ``tau = d_small sqrt(m/eps)``
(as for jax-md, the peer benchmark): ``dt0 = 0.05 tau`` so that ``dtmax = 0.5 tau`` (jax-md's FIRE
is
known to converge with ``dtmax = 0.4 tau`` and to fail at ``1.0 tau``; here 0.5 tau was
fastest, 0.6 tau already fails in 3D and 0.8 tau is ~10x slower in 2D).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize as sp_minimize

from vctg_sim.packing.accurate_forces import accurate_net_forces
from vctg_sim.packing.compiled_fire import (
    fire_segment,
    force_norm,
    pair_forces,
    resolve_backend,
)
from vctg_sim.packing.fire_state import (
    S_ALPHA,
    S_DT,
    S_EVALS,
    S_FN,
    S_IT,
    SEGMENT_STATE,
    STOP_PENDING,
)
from vctg_sim.packing.newton import NEWTON_BELOW, newton_polish
from vctg_sim.packing.pair_potential import SoftSpheres
from vctg_sim.packing.vecops import dot, rownorm2, two_sum_add
from vctg_theory.array_types import ArrayLike, FloatArray

__all__ = [
    "MinimizeResult",
    "accurate_force_residual",
    "floor_polish",
    "residual_of",
    "FLOOR_POLISH_WITHIN",
    "FLOAT64_FLOOR_BELOW",
    "STALL_ENERGY_RTOL",
    "STALL_ENERGY_ATOL",
    "near_float64_floor",
    "fire",
    "conjugate_gradient",
    "lbfgs",
    "force_residual",
    "minimize",
    "METHODS",
    "ConvergenceMonitor",
    "finish_minimization",
    "step_positions",
    "check_minimizer_inputs",
    "PolishSchedule",
]

#: the minimisers :func:`minimize` dispatches to
METHODS = ("fire", "cg", "lbfgs")


#: a stalled run goes to the floor polish only if its float64 residual is within this factor
#: of ftol (near the rounding floor; farther out the state itself is not balanced)
FLOOR_POLISH_WITHIN = 1e3

#: the float64 force floor of a packing (coordinate rounding times the contact stiffness,
#: ~1e-13 -- 1e-11 of the mean contact force) lies far below this residual: above it a run
#: that stops improving has stalled on its own, so neither the floor polish nor the short
#: stall window of a run at the floor applies, whatever ``ftol``
FLOAT64_FLOOR_BELOW = 1e-7

#: over the second half of a stall window the minimised energy must fall by more than this
#: fraction of itself (plus ``STALL_ENERGY_ATOL`` per grain) for a run whose residual does not
#: halve to count as still relaxing: far above the energy's float64 rounding (~1e-16
#: relative), far below what a rearranging packing loses
STALL_ENERGY_RTOL = 1e-9

#: the absolute part of the energy test, per grain (units ``eps``): the energy of overlaps of
#: ~1e-10 of a diameter, so that the vanishing energy of an unjamming state is not progress
STALL_ENERGY_ATOL = 1e-20


def near_float64_floor(res: float, ftol: float) -> bool:
    """Whether residual ``res`` of a run to ``ftol`` can be held up by float64 rounding alone:
    within ``FLOOR_POLISH_WITHIN`` of ``ftol`` and below ``FLOAT64_FLOOR_BELOW``."""
    return res <= min(FLOOR_POLISH_WITHIN * ftol, FLOAT64_FLOOR_BELOW)


@dataclass
class MinimizeResult:
    """Outcome of a minimisation. ``x`` ``[n, dim]`` final (unwrapped) positions."""

    x: np.ndarray
    converged: bool
    reason: str
    n_iter: int
    n_force_evals: int
    residual: float  # max |net force| / mean contact force (see module doc)
    energy: float  # U(x) - sum f_ext . x  (the minimised function)
    history: list = field(default_factory=list)  # (iter, residual) samples
    x_lo: np.ndarray | None = None  # low-order part of compensated positions x + x_lo
    newton: str = "not tried"  # the Newton polish's outcome (vctg_sim.packing.newton)
    newton_steps: int = 0  # its linear solves
    # 'float64', or 'double-double' when the residual is resolved below the float64 floor
    # (vctg_sim.packing.accurate_forces) by the floor polish of a stalled run
    residual_kind: str = "float64"
    # stall windows renewed because the energy still fell while the residual did not halve
    energy_renewals: int = 0
    # the FIRE iterations' implementation: 'numpy' (the reference) or 'compiled'
    # (vctg_sim.packing.compiled_fire)
    backend: str = "numpy"


def _force_scale(
    model: SoftSpheres, x: FloatArray, lo: FloatArray | None = None
) -> tuple[float, int]:
    """Mean contact-force magnitude, or the full-overlap scale if there are no contacts."""
    nc, fmean = model.contact_stats(x, lo)
    if nc == 0 or fmean <= 0.0:
        return model.eps / (2.0 * float(model.radii.min())), nc
    return fmean, nc


def force_residual(
    model: SoftSpheres,
    x: FloatArray,
    f_ext: FloatArray | None = None,
    x_lo: FloatArray | None = None,
) -> float:
    """``max_g |F_g + f_ext_g| / <|f_c|>`` at ``x (+ x_lo)`` (see module docstring)."""
    F = model.forces(x, x_lo)
    if f_ext is not None:
        F = F + f_ext
    scale, _ = _force_scale(model, x, x_lo)
    return float(np.sqrt(rownorm2(F).max())) / scale


def accurate_force_residual(
    model: SoftSpheres,
    x: FloatArray,
    f_ext: FloatArray | None = None,
    x_lo: FloatArray | None = None,
) -> float:
    """:func:`force_residual` with the net forces of
    :func:`~vctg_sim.packing.accurate_forces.accurate_net_forces` (overlaps in double-double:
    resolved below the float64 floor of ~1e-16 / overlap)."""
    F, _, _ = accurate_net_forces(model, x, x_lo, f_ext)
    scale, _ = _force_scale(model, x, x_lo)
    return float(np.sqrt(rownorm2(F).max())) / scale


def residual_of(
    result: MinimizeResult,
) -> Callable[[SoftSpheres, FloatArray, FloatArray | None, FloatArray | None], float]:
    """The residual function a result's convergence was decided with."""
    return accurate_force_residual if result.residual_kind == "double-double" else force_residual


def floor_polish(model, x, lo, f_ext, ftol):
    """Newton steps with double-double forces from a run that stalled: if its float64
    residual sat at the rounding floor, they reach ``ftol`` in one or two solves.

    ``x, lo`` ``[n, dim]`` are updated in place on success (``lo`` must be an array).
    Returns the :class:`~vctg_sim.packing.newton.NewtonOutcome`; 3D uses the
    conjugate-gradient solver (no fill), 2D the factorisation.
    """
    return newton_polish(
        model,
        x,
        lo,
        lambda xx, ll: accurate_force_residual(model, xx, f_ext, ll),
        ftol,
        f_ext,
        max_steps=4,
        solver="lu" if x.shape[1] == 2 else "cg",
        forces=lambda xx, ll: accurate_net_forces(model, xx, ll, f_ext)[0],
    )


def check_minimizer_inputs(x, f_ext):
    x = np.array(x, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] not in (2, 3):
        raise ValueError(f"positions must have shape [n, 2] or [n, 3], got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError("positions contain NaN or inf")
    if f_ext is not None:
        f_ext = np.asarray(f_ext, dtype=np.float64)
        if f_ext.shape != x.shape:
            raise ValueError(f"external_force must have shape {x.shape}, got {f_ext.shape}")
        if not np.all(np.isfinite(f_ext)):
            raise ValueError("external_force contains NaN or inf")
    return x, f_ext


#: FIRE computes its exact residual at least every this many iterations
CHECK_EVERY = 10


class ConvergenceMonitor:
    """Convergence / stall bookkeeping shared by the minimisers (and
    :mod:`vctg_sim.packing.batched_fire`)."""

    def __init__(self, model, ftol, stall_window, check_every):
        self.model, self.ftol = model, ftol
        self.stall_window, self.check_every = stall_window, check_every
        self.best = np.inf
        self.best_iter = 0
        self.scale = None
        self.history = []
        # the energy at the middle of the current stall window (None: not taken)
        self.energy_mark: float | None = None
        #: stall windows renewed because the energy still fell (the residual did not halve)
        self.energy_renewals = 0
        self._energy_atol = STALL_ENERGY_ATOL * len(model.radii) * float(model.eps)

    def residual(self, it, x, F, lo=None):
        """Relative residual for net force ``F`` (already including f_ext)."""
        return self.residual_of_max(it, x, float(np.sqrt(rownorm2(F).max())), lo)

    def residual_if_near(self, it, x, F, fnorm, threshold, lo=None):
        """:meth:`residual`, or None when it is certainly above ``threshold`` (>= ftol):
        ``max_g |F_g| >= |F| / sqrt(n)`` with ``fnorm = |F|`` (the whole array's norm, which
        FIRE has anyway), so the per-grain norms are only needed near the threshold and
        every ``CHECK_EVERY``-th iteration (stall and history bookkeeping)."""
        if (
            it % CHECK_EVERY
            and self.scale is not None
            and math.isfinite(fnorm)
            and fnorm * (1.0 - 1e-12) > threshold * self.scale * math.sqrt(F.shape[0])
        ):
            return None
        return self.residual(it, x, F, lo)

    def residual_of_max(self, it, x, fmax, lo=None):
        """Relative residual from ``fmax = max_g |F_g|`` (units of force)."""
        if self.scale is None or it % self.check_every == 0:
            self.scale, _ = _force_scale(self.model, x, lo)
        res = fmax / self.scale
        if res <= self.ftol:  # confirm with a fresh force scale
            self.scale, _ = _force_scale(self.model, x, lo)
            res = fmax / self.scale
        return res

    def status(self, it, res, energy: Callable[[], float] | None = None):
        """None to continue, else a reason string.  ``energy``: the minimised function at the
        current state (units ``eps``), called only when the stall test needs it (see the module
        docstring); without it a window without halving of the residual is a stall."""
        if not np.isfinite(res):
            return "nonfinite"
        if res <= self.ftol:
            return "converged"
        if it % 100 == 0:
            self.history.append((it, res))
        if res < 0.5 * self.best:
            self.best, self.best_iter = res, it
            self.energy_mark = None
            return None
        if near_float64_floor(self.best, self.ftol):
            # at the float64 floor give up sooner, on the residual alone
            if it - self.best_iter > min(self.stall_window, 2000):
                return "stalled"
            return None
        age = it - self.best_iter
        if energy is not None and self.energy_mark is None and 2 * age > self.stall_window:
            self.energy_mark = float(energy())
        if age > self.stall_window:
            mark = self.energy_mark
            if mark is None or not (
                energy is not None
                and float(energy()) < mark - STALL_ENERGY_RTOL * abs(mark) - self._energy_atol
            ):
                return "stalled"
            # still relaxing: a new window from here
            self.best_iter, self.energy_mark = it, None
            self.energy_renewals += 1
        return None


def fire(
    model,
    x0,
    f_ext=None,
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
    x0_lo=None,
    compensate_below: float = 1e-8,
    newton_below: float | None | str = "auto",
    backend: str = "auto",
) -> MinimizeResult:
    """FIRE 2.0 minimisation (see module docstring).

    Parameters
    ----------
    model : force model (``forces``, ``energy``, ``contact_stats``, ``radii``, ``eps``).
    x0 : ``[n, dim]`` start positions.
    f_ext : ``[n, dim]`` constant external force.
    dt : initial time step in absolute units; default ``0.05 tau`` with
        ``tau = 2 a_min sqrt(1/eps)``.
    max_step : cap on any grain's displacement per step (LAMMPS ``dmax``), default
        ``0.5 * a_min``; protects the first steps from random-overlap blow-ups
        (a smaller cap costs iterations in 3D).
    stall_window : iterations without halving the best residual (and, away from the float64
        floor, without a falling energy: module docstring) before ``'stalled'``.
    x0_lo : optional low-order part of compensated start positions.
    compensate_below : once the residual is below this, positions are carried as
        ``x + x_lo`` in compensated arithmetic (:func:`~vctg_sim.packing.vecops.two_sum_add`),
        which removes the float64 floor (~1e-12 relative at N ~ 4096 in 2D, where the
        stiffness eps/a^2 times the 1e-16 coordinate rounding is a force of order
        1e-12 of the mean contact force).
    newton_below : once the residual is below this (and above ``ftol``), one attempt at
        :func:`~vctg_sim.packing.newton.newton_polish` (sparse Newton steps on the contact
        Hessian, for models with ``contacts``); accepted only if it reaches ``ftol``
        without changing the contacts, else FIRE goes on from the same state.  None: FIRE
        only; ``'auto'`` (default): ``NEWTON_BELOW`` in 2D, None in 3D, where the sparse
        factorisation's fill makes it cost more than the FIRE iterations it saves.
        The outcome is in ``MinimizeResult.newton``.
    backend : ``'auto'`` (default), ``'numpy'`` or ``'compiled'``: who runs the plain
        iterations (:func:`~vctg_sim.packing.compiled_fire.resolve_backend`; ``'auto'`` is
        the compiled loop of :mod:`vctg_sim.packing.compiled_fire` when numba imports and
        ``model`` is a SoftSpheres, else numpy).  The two do the same arithmetic but for the
        order of three sums; the convergence, stall, refresh and polish decisions are this
        function's in both.  Recorded in ``MinimizeResult.backend``.
    """
    backend = resolve_backend(backend, model)
    x, f_ext = check_minimizer_inputs(x0, f_ext)
    lo = None if x0_lo is None else np.array(x0_lo, dtype=np.float64)
    polish = PolishSchedule(model, newton_below, ftol, f_ext, x.shape[1])
    a_min = float(model.radii.min())
    tau = 2.0 * a_min / np.sqrt(model.eps)
    dt0 = 0.05 * tau if dt is None else float(dt)
    dt_max, dt_min = dt_max_factor * dt0, dt_min_factor * dt0
    max_step = 0.5 * a_min if max_step is None else float(max_step)
    mon = ConvergenceMonitor(model, ftol, stall_window, check_every=50)

    v = np.zeros_like(x)
    tmp, step = np.empty_like(x), np.empty_like(x)  # reused: no temporaries per iteration
    work = tuple(np.empty_like(x) for _ in range(3))  # for compensated steps
    F = model.forces(x, lo)
    if f_ext is not None:
        F += f_ext
    fn = math.sqrt(dot(F, F))
    dtc, alpha, n_pos, n_neg = dt0, alpha0, 0, 0
    res = mon.residual(0, x, F, lo)
    reason = mon.status(0, res) if res > ftol else "converged"
    # an optional model member: a bound on the next step's displacements saves the
    # model its own displacement tests (same decisions)
    hint = getattr(model, "displacement_hint", None)
    root_dim = float(np.sqrt(x.shape[1]))

    def energy_now() -> float:  # the minimised function at the current x (+ lo)
        e = model.energy(x, lo)
        return e - float(dot(f_ext, x)) if f_ext is not None else e

    it = 0
    if backend == "compiled":
        consts = (dt_max, dt_min, n_delay, f_inc, f_dec, alpha0, f_alpha, max_step)
        with model.compiled_evaluation():
            x, lo, reason, it = _compiled_iterations(
                model, x, lo, f_ext, F, fn, res, reason, dt0, alpha0, consts, mon, polish,
                ftol, compensate_below, max_iter,
            )  # fmt: skip
    while reason is None:
        if it >= max_iter:
            reason = "max_iter"
            break
        it += 1
        P = float(dot(F, v))
        stepped_back = P <= 0.0
        if P > 0.0:
            n_pos += 1
            n_neg = 0
            if n_pos > n_delay:
                dtc = dtc * f_inc if dtc * f_inc < dt_max else dt_max
                alpha *= f_alpha
        else:
            n_pos = 0
            n_neg += 1
            if it > n_delay:  # initial delay: no dt/alpha changes at the start
                if dtc * f_dec >= dt_min:
                    dtc *= f_dec
                alpha = alpha0
            step_positions(x, lo, -0.5 * dtc * v, work)  # half step back
            v[:] = 0.0
        # semi-implicit Euler with FIRE mixing of the updated velocity
        v += np.multiply(F, dtc, out=tmp)
        if P > 0.0:
            vn = math.sqrt(dot(v, v))
            if fn > 0.0:
                v *= 1.0 - alpha
                v += np.multiply(F, alpha * vn / fn, out=tmp)
        np.multiply(v, dtc, out=step)
        smax = np.abs(step, out=tmp).max()
        if smax > max_step:
            step *= max_step / smax
            smax = max_step
        step_positions(x, lo, step, work)
        if lo is None and res is not None and res < compensate_below:
            lo = np.zeros_like(x)
        if hint is not None and not stepped_back:
            hint(root_dim * float(smax))  # every grain moved <= sqrt(dim) max|step_k|
        F = model.forces(x, lo)
        if f_ext is not None:
            F += f_ext
        fn = math.sqrt(dot(F, F))
        # None: certainly above ftol, above compensate_below while uncompensated and above
        # newton_below while the polish is pending
        res = mon.residual_if_near(
            it,
            x,
            F,
            fn,
            max(ftol if lo is not None else max(ftol, compensate_below), polish.threshold),
            lo,
        )
        reason = None if res is None else mon.status(it, res, energy_now)
        if reason is None and res is not None and polish.due(res):
            lo, reason = polish.run(x, lo)
    result = polish.annotate(
        finish_minimization(model, x, lo, f_ext, reason, it, mon, polish.residual_kind)
    )
    result.backend = backend
    return result


def _compiled_iterations(
    model, x, lo, f_ext, F, fn, res, reason, dt0, alpha0, consts, mon, polish, ftol,
    compensate_below, max_iter,
):  # fmt: skip
    """:func:`fire`'s loop with its plain iterations run by
    :func:`~vctg_sim.packing.compiled_fire.fire_segment`: each segment stops where the
    reference would act on a test (a multiple of ``CHECK_EVERY``, where its stall and history
    bookkeeping runs; a residual below a threshold; a step past what the pair set covers),
    and the test is then made here, as in the reference loop.  Residuals the reference
    evaluates between multiples of ``CHECK_EVERY`` and finds above every threshold change at
    most when a new best residual is recorded (by fewer than ``CHECK_EVERY`` iterations, in a
    stall window of thousands) and are not evaluated.  Returns ``(x, lo, reason, it)``."""
    v = np.zeros_like(x)
    st = np.zeros(len(SEGMENT_STATE))
    st[S_DT], st[S_ALPHA], st[S_FN] = dt0, alpha0, fn
    length = model.box_length
    # the rounding of x += step, |x| up to ~100 box lengths: ~1e-14 L per component
    seg_consts = (*consts, 1e-13 * length)
    lo_arr = lo
    it = 0

    def energy_now() -> float:
        e = model.energy(x, lo_arr)
        return e - float(dot(f_ext, x)) if f_ext is not None else e

    while reason is None:
        if it >= max_iter:
            reason = "max_iter"
            break
        if lo_arr is None and res is not None and res < compensate_below:
            lo_arr = np.zeros_like(x)
        threshold = max(
            ftol if lo_arr is not None else max(ftol, compensate_below), polish.threshold
        )
        n_max = min(CHECK_EVERY - it % CHECK_EVERY, max_iter - it)
        # the tests below may have refreshed the model (the forces stay exact either way)
        ps = model.evaluated_pair_set
        stop = fire_segment(
            x, v, F, lo_arr, f_ext, ps, st, n_max, model.displacement_limits(x),
            threshold * mon.scale, seg_consts,
        )  # fmt: skip
        steps, evals = int(st[S_IT]) - it, int(st[S_EVALS])
        it = int(st[S_IT])
        ps_next = model.account_steps(x, steps, evals)
        if stop == STOP_PENDING or ps_next is not ps:
            pair_forces(ps_next, x, lo_arr, f_ext, out=F)
            model.n_evals += 1
            st[S_FN] = force_norm(F)
        fn = float(st[S_FN])
        res = mon.residual_if_near(it, x, F, fn, threshold, lo_arr)
        reason = None if res is None else mon.status(it, res, energy_now)
        if reason is None and res is not None and polish.due(res):
            lo_arr, reason = polish.run(x, lo_arr)
    return x, lo_arr, reason, it


class PolishSchedule:
    """When and how a minimiser hands over to the Newton polish (one attempt).

    ``'auto'``: in 2D the float64 polish below ``NEWTON_BELOW`` (its factorisation is
    cheap); in 3D the floor polish (:func:`floor_polish`: double-double forces, conjugate
    gradients) once the residual is near the float64 floor (:func:`near_float64_floor`:
    within ``FLOOR_POLISH_WITHIN`` of ``ftol`` and below ``FLOAT64_FLOOR_BELOW``), where
    near jamming float64 rounding alone would hold the residual above ``ftol``.
    """

    def __init__(self, model, newton_below, ftol, f_ext, dim):
        self.model, self.ftol, self.f_ext = model, ftol, f_ext
        self.floor = False
        if isinstance(newton_below, str):
            if newton_below != "auto":
                raise ValueError(
                    f"newton_below must be a float, None or 'auto', got {newton_below!r}"
                )
            self.floor = dim == 3
            newton_below = (
                NEWTON_BELOW if dim == 2 else min(FLOOR_POLISH_WITHIN * ftol, FLOAT64_FLOOR_BELOW)
            )
        usable = newton_below is not None and hasattr(model, "contacts")
        self.pending = usable and newton_below > ftol
        self.threshold = float(newton_below) if self.pending else 0.0
        self.outcome = None
        self.residual_kind = "float64"

    def due(self, res) -> bool:
        return self.pending and res < self.threshold

    def run(self, x, lo):
        """Polish ``x (+ lo)`` in place; returns ``(lo, reason)``: the low part (restored
        to None on failure if it was None) and ``'converged'`` or None (go on)."""
        self.pending, self.threshold = False, 0.0
        plain = lo is None
        work_lo = np.zeros_like(x) if plain else lo
        model, f_ext = self.model, self.f_ext
        if self.floor:
            self.outcome = floor_polish(model, x, work_lo, f_ext, self.ftol)
            if self.outcome.converged:
                self.residual_kind = "double-double"
                return work_lo, "converged"
            return (None if plain else lo), None
        self.outcome = newton_polish(
            model, x, work_lo, lambda xx, ll: force_residual(model, xx, f_ext, ll), self.ftol, f_ext
        )
        if self.outcome.converged:
            return work_lo, "converged"
        return (None if plain else lo), None

    def annotate(self, result: MinimizeResult) -> MinimizeResult:
        if self.outcome is not None:
            if result.newton.startswith("floor polish"):  # both ran: keep both outcomes
                result.newton = f"{self.outcome.reason}; {result.newton}"
                result.newton_steps += self.outcome.steps
            else:
                result.newton = self.outcome.reason
                result.newton_steps = self.outcome.steps
        return result


def step_positions(x, lo, step, work=None):
    """``x (+ lo) += step`` in place (compensated when ``lo`` is given; ``work``: scratch
    arrays for :func:`~vctg_sim.packing.vecops.two_sum_add`)."""
    if lo is None:
        x += step
    else:
        two_sum_add(x, lo, step, work)


def finish_minimization(model, x, lo, f_ext, reason, it, mon, residual_kind="float64"):
    """The :class:`MinimizeResult` of a run that ended for ``reason``; a stalled run near the
    float64 floor gets one :func:`floor_polish` first. ``residual_kind``: how a polish
    before this decided convergence (``'double-double'``: judged with accurate forces)."""
    accurate = residual_kind == "double-double"
    res = (accurate_force_residual if accurate else force_residual)(model, x, f_ext, lo)
    converged = reason == "converged" and res <= mon.ftol
    if reason == "converged" and not converged:
        reason = "stalled"
    kind, floor = residual_kind, None
    if (
        reason == "stalled"
        and not accurate
        and hasattr(model, "contacts")
        and near_float64_floor(res, mon.ftol)
    ):
        work_lo = np.zeros_like(x) if lo is None else lo
        floor = floor_polish(model, x, work_lo, f_ext, mon.ftol)
        if floor.converged:
            lo, kind, reason, converged = work_lo, "double-double", "converged", True
            res = floor.residual
    e = model.energy(x, lo)
    if f_ext is not None:
        e -= float(dot(f_ext, x))
    result = MinimizeResult(
        x=x,
        converged=converged,
        reason=reason,
        n_iter=it,
        n_force_evals=model.n_evals,
        residual=res,
        energy=e,
        history=mon.history,
        x_lo=lo,
        residual_kind=kind,
        energy_renewals=mon.energy_renewals,
    )
    if floor is not None:
        result.newton = f"floor polish: {floor.reason}"
        result.newton_steps = floor.steps
    return result


def _line_search(model, x, xlo, d, g0d, f_ext, s0, max_evals=20, rtol=1e-3):
    """Find s with ``d . grad(x + s d) ~ 0`` (secant/bracketing on the directional
    derivative; exact for the piecewise-quadratic harmonic energy up to contact changes).

    ``g0d = d . grad(x) < 0``. Returns ``(s, F_at_s)`` with F the net force incl. f_ext.
    """

    def dphi(s):
        if xlo is None:
            F = model.forces(x + s * d)
        else:
            xt, lt = x.copy(), xlo.copy()
            two_sum_add(xt, lt, s * d)
            F = model.forces(xt, lt)
        if f_ext is not None:
            F += f_ext
        return -float(dot(F, d)), F

    lo, dlo = 0.0, g0d
    s = s0
    hi = None
    F = None
    best = None
    for _ in range(max_evals):
        ds, F = dphi(s)
        if abs(ds) <= rtol * abs(g0d):
            return s, F
        if best is None or abs(ds) < best[0]:
            best = (abs(ds), s, F)
        if ds < 0.0:
            lo, dlo = s, ds
        else:
            hi, dhi = s, ds
        if hi is None:
            # still descending: secant extrapolation, at most x4
            s_new = lo - dlo * (lo - 0.0) / (dlo - g0d) if dlo != g0d else 2.0 * lo
            s = float(np.clip(s_new, 1.5 * lo, 4.0 * lo)) if lo > 0 else 2.0 * s
        else:
            s_new = lo - dlo * (hi - lo) / (dhi - dlo)
            # safeguard: stay inside the bracket
            if not (lo < s_new < hi):
                s_new = 0.5 * (lo + hi)
            s = s_new
    return best[1], best[2]  # the evaluated point closest to the line minimum


def conjugate_gradient(
    model,
    x0,
    f_ext=None,
    ftol: float = 1e-12,
    max_iter: int = 100_000,
    max_step: float | None = None,
    restart_every: int | None = None,
    stall_window: int = 5_000,
    x0_lo=None,
    compensate_below: float = 1e-8,
) -> MinimizeResult:
    """Polak-Ribiere (PR+) nonlinear conjugate gradient.

    The line search zeroes the directional derivative (forces only, no energies:
    energy differences near the minimum are below float64 resolution while forces are
    not), which suits the piecewise-quadratic harmonic contact energy. ``max_step``
    caps the first trial displacement of any grain (default ``0.1 a_min``). Restarts
    with steepest descent every ``restart_every`` (default ``n*dim``) iterations or
    whenever the direction is not a descent direction. ``x0_lo``, ``compensate_below``:
    compensated positions as in :func:`fire`.
    """
    x, f_ext = check_minimizer_inputs(x0, f_ext)
    lo = None if x0_lo is None else np.array(x0_lo, dtype=np.float64)
    a_min = float(model.radii.min())
    max_step = 0.1 * a_min if max_step is None else float(max_step)
    restart_every = x.size if restart_every is None else int(restart_every)
    mon = ConvergenceMonitor(model, ftol, stall_window, check_every=10)

    F = model.forces(x, lo)
    if f_ext is not None:
        F += f_ext
    d = F.copy()
    gg = float(dot(F, F))
    res = mon.residual(0, x, F, lo)
    reason = mon.status(0, res) if res > ftol else "converged"
    it = 0
    s_prev = None
    k = float(model.eps) / (2.0 * a_min) ** 2  # largest pair stiffness
    while reason is None:
        if it >= max_iter:
            reason = "max_iter"
            break
        it += 1
        g0d = -float(dot(F, d))
        if g0d >= 0.0:  # not a descent direction: restart
            d = F.copy()
            g0d = -gg
        dmax = np.abs(d).max()
        s0 = (-g0d / (4.0 * k * float(dot(d, d)))) if s_prev is None else s_prev
        s0 = min(s0, max_step / dmax) if dmax > 0 else s0
        if not s0 > 0:
            s0 = max_step / dmax
        s, Fn = _line_search(model, x, lo, d, g0d, f_ext, s0)
        step_positions(x, lo, s * d)
        s_prev = s
        ggn = float(dot(Fn, Fn))
        beta = max(0.0, (ggn - float(dot(Fn, F))) / gg) if gg > 0 else 0.0
        if it % restart_every == 0:
            beta = 0.0
        d *= beta
        d += Fn
        F, gg = Fn, ggn
        res = mon.residual(it, x, F, lo)
        reason = mon.status(it, res)
        if lo is None and res < compensate_below:
            lo = np.zeros_like(x)
            F = model.forces(x, lo)
            if f_ext is not None:
                F += f_ext
            d, gg = F.copy(), float(dot(F, F))
    return finish_minimization(model, x, lo, f_ext, reason, it, mon)


def minimize(
    model: SoftSpheres,
    x0: ArrayLike,
    method: str = "fire",
    f_ext: ArrayLike | None = None,
    ftol: float = 1e-12,
    max_iter: int | None = None,
    x0_lo: FloatArray | None = None,
) -> MinimizeResult:
    """Dispatch to :func:`fire`, :func:`conjugate_gradient` (``'cg'``) or
    ``'lbfgs'`` (scipy L-BFGS-B on ``U - f_ext.x``, optional)."""
    if method == "fire":
        return fire(
            model, x0, f_ext, ftol, max_iter=200_000 if max_iter is None else max_iter, x0_lo=x0_lo
        )
    if method == "cg":
        return conjugate_gradient(
            model, x0, f_ext, ftol, max_iter=100_000 if max_iter is None else max_iter, x0_lo=x0_lo
        )
    if method == "lbfgs":
        return lbfgs(model, x0, f_ext, ftol, max_iter=50_000 if max_iter is None else max_iter)
    raise ValueError(f"method must be one of {', '.join(map(repr, METHODS))}, got {method!r}")


def lbfgs(
    model: SoftSpheres,
    x0: ArrayLike,
    f_ext: ArrayLike | None = None,
    ftol: float = 1e-12,
    max_iter: int = 50_000,
) -> MinimizeResult:
    """scipy L-BFGS-B; often stops at the float64 energy resolution before ``ftol``
    (then ``converged=False, reason='stalled'``)."""
    x, f_ext = check_minimizer_inputs(x0, f_ext)
    shape = x.shape

    def fun(z):
        xx = z.reshape(shape)
        e, F = model.energy_forces(xx)
        if f_ext is not None:
            e -= float(dot(f_ext, xx))
            F = F + f_ext
        return e, -F.ravel()

    scale, _ = _force_scale(model, x)
    r = sp_minimize(
        fun,
        x.ravel(),
        jac=True,
        method="L-BFGS-B",
        options=dict(maxiter=max_iter, gtol=ftol * scale * 0.1, ftol=0.0, maxcor=20, maxls=50),
    )
    mon = ConvergenceMonitor(model, ftol, 0, 1)
    reason = "converged" if r.success else ("max_iter" if r.nit >= max_iter else "stalled")
    return finish_minimization(model, r.x.reshape(shape), None, f_ext, reason, int(r.nit), mon)
