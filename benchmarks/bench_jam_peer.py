"""The jax-md peer of ``bench_jam.py``, run as jax-md's own notebooks run FIRE: float64, a
soft-sphere neighbour-list energy, ``minimize.fire_descent``, the neighbour list allocated
once outside the timed loop and updated inside a jitted ``lax.fori_loop`` chunk.

Timed apart (seconds, wall and CPU): ``import_s`` (jax, jax_md), ``setup_s`` (allocate the
neighbour list, ``init`` the FIRE state), ``compile_s`` (``jit(...).lower().compile()``,
plus recompiles after a neighbour-buffer overflow), ``run_s`` (the chunks only) and
``check_s`` (the host-side residual test between chunks, the same numpy code as vctg's
criterion -- excluded from ``run_s``, reported so that it can be added back).

The residual is vctg's: ``max_g |F_g| / mean contact force`` (``SoftSpheres.contact_stats``
on the peer's positions) every ``check_every`` = 100 steps; a run stops at ``ftol``, at
``max_steps``, or when ``stall_checks`` = 200 checks (20000 steps, vctg's ``stall_window``) pass
without halving the best residual.
"""

from __future__ import annotations

import time
from contextlib import contextmanager

import numpy as np

from vctg_sim.packing.jammed import bidisperse_radii
from vctg_sim.packing.pair_potential import SoftSpheres


class Clock:
    """Accumulated wall and CPU seconds of named phases (``with clock.phase(name): ...``)."""

    def __init__(self):
        self.wall, self.cpu = {}, {}

    @contextmanager
    def phase(self, name):
        t, c = time.perf_counter(), time.process_time()
        try:
            yield
        finally:
            self.wall[name] = self.wall.get(name, 0.0) + time.perf_counter() - t
            self.cpu[name] = self.cpu.get(name, 0.0) + time.process_time() - c


def initial_positions(dim, n, seed):
    """The start both codes use: ``default_rng(seed).random((n, dim))`` (vctg's ``jam``)."""
    return np.random.default_rng(seed).random((n, dim))


def build(dim, n, phi, clock, check_every):
    """jax-md pieces for one (dim, n, phi): ``(jnp, nbr_fn, init_fn, chunk_fn, radii)``."""
    with clock.phase("import"):
        import jax

        jax.config.update("jax_enable_x64", True)
        import jax.numpy as jnp
        from jax_md import energy, minimize, partition, space
    radii = bidisperse_radii(dim, n, phi)
    a_s, a_l = radii.min(), radii.max()
    species = jnp.asarray((radii > a_s * 1.2).astype(np.int32))
    sigma = jnp.array([[2 * a_s, a_s + a_l], [a_s + a_l, 2 * a_l]])
    tau = 2 * a_s
    disp, shift = space.periodic(1.0)
    nbr_fn, e_fn = energy.soft_sphere_neighbor_list(
        disp,
        1.0,
        species=species,
        sigma=sigma,
        epsilon=1.0,
        alpha=2.0,
        dr_threshold=0.2 * 2 * a_s,
        format=partition.OrderedSparse,
    )
    init_fn, apply_fn = minimize.fire_descent(e_fn, shift, dt_start=0.1 * tau, dt_max=0.4 * tau)

    def chunk(state, nbrs):
        def body(_, c):
            st, nb = c
            nb = nb.update(st.position)
            return apply_fn(st, neighbor=nb), nb

        return jax.lax.fori_loop(0, check_every, body, (state, nbrs))

    return jnp, nbr_fn, jax.jit(init_fn), jax.jit(chunk), radii


def relax(x0, pieces, clock, ftol, check_every, max_steps, stall_checks, nbrs=None, compiled=None):
    """FIRE from ``x0 [n, dim]`` to ``ftol``; ``nbrs``/``compiled`` from an earlier packing
    of the same shape are reused (a template list, compiled once).  Returns
    ``(record, nbrs, compiled)``."""
    jnp, nbr_fn, init_fn, chunk_fn, radii = pieces
    ref = SoftSpheres(radii)
    a_s = radii.min()
    with clock.phase("setup"):
        R = jnp.asarray(x0)
        nbrs = nbr_fn.allocate(R) if nbrs is None else nbrs.update(R)
        if bool(nbrs.did_buffer_overflow):
            nbrs, compiled = nbr_fn.allocate(R), None
    if compiled is None:  # the jitted init's first call compiles it
        with clock.phase("compile"):
            init_fn(R, neighbor=nbrs).position.block_until_ready()
    with clock.phase("setup"):
        state = init_fn(R, neighbor=nbrs)
        state.position.block_until_ready()
    steps, best, best_check, checks, reason, res, n_realloc = 0, np.inf, 0, 0, None, np.inf, 0
    while reason is None:
        if compiled is None:
            with clock.phase("compile"):
                compiled = chunk_fn.lower(state, nbrs).compile()
        with clock.phase("run"):
            new_state, new_nbrs = compiled(state, nbrs)
            new_state.position.block_until_ready()
        if bool(new_nbrs.did_buffer_overflow):
            n_realloc += 1
            with clock.phase("setup"):
                nbrs = nbr_fn.allocate(state.position)
            compiled = None  # a new capacity: the compiled shapes are stale
            continue
        state, nbrs = new_state, new_nbrs
        steps += check_every
        checks += 1
        with clock.phase("check"):
            xs, F = np.asarray(state.position), np.asarray(state.force)
            nc, fmean = ref.contact_stats(xs)
            res = float(np.sqrt((F * F).sum(1).max())) / (fmean if nc else 1.0 / (2 * a_s))
        if res <= ftol:
            reason = "converged"
        elif res < 0.5 * best:
            best, best_check = res, checks
        elif checks - best_check > stall_checks:
            reason = "stalled"
        if steps >= max_steps and reason is None:
            reason = "max_iter"
    return (
        {
            "n_iter": steps,
            "converged": reason == "converged",
            "reason": reason,
            "residual": res,
            "n_realloc": n_realloc,
        },
        nbrs,
        compiled,
    )


def run_one(dim, n, phi, seed, ftol, check_every=100, max_steps=400_000, stall_checks=200) -> dict:
    """One packing in this (fresh) process; times by phase (see the module docstring)."""
    clock = Clock()
    pieces = build(dim, n, phi, clock, check_every)
    rec, _, _ = relax(
        initial_positions(dim, n, seed), pieces, clock, ftol, check_every, max_steps, stall_checks
    )
    return {**rec, **_times(clock)}


def run_ensemble(
    dim, n, phi, seeds, ftol, check_every=100, max_steps=400_000, stall_checks=200
) -> dict:
    """``len(seeds)`` packings in one process: the neighbour list is allocated once (a
    template, updated for each new start) and the chunk compiled once per shape."""
    clock = Clock()
    pieces = build(dim, n, phi, clock, check_every)
    nbrs = compiled = None
    recs = []
    for s in seeds:
        rec, nbrs, compiled = relax(
            initial_positions(dim, n, s),
            pieces,
            clock,
            ftol,
            check_every,
            max_steps,
            stall_checks,
            nbrs,
            compiled,
        )
        recs.append(rec)
    return {"packings": recs, **_times(clock)}


def _times(clock) -> dict:
    out = {}
    for k in ("import", "setup", "compile", "run", "check"):
        out[f"{k}_s"] = clock.wall.get(k, 0.0)
        out[f"{k}_cpu_s"] = clock.cpu.get(k, 0.0)
    return out
