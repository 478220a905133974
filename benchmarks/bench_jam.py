"""Benchmark: packing generation with vctg_sim.jam vs jax-md (FIRE) on CPU.

    python benchmarks/bench_jam.py            # full: jam 2D N=1024, 8192 (phi=0.88),
                                              # 3D N=4096 (phi=0.69); scaling 512..32768
    python benchmarks/bench_jam.py --quick    # smaller sizes, for CI / a quick look
    python benchmarks/bench_jam.py --no-jax   # skip the jax-md peer
    python benchmarks/bench_jam.py --validate # 2D N=8192 at the paper's A_G vs its table
    python benchmarks/bench_jam.py --replot   # redraw the PNG from the saved JSON

Both codes start from the same initial positions (numpy.random.default_rng(seed)) and
the same radii, and convergence is judged by the same criterion
``max_g |F_g| / mean contact force <= ftol`` evaluated by vctg's numpy code on the peer's
positions every ``check_every`` FIRE steps. jax-md keeps plain float64 positions, so
below ~1e-12 (2D, N >= 4096) it can hit the float64 force floor; then it is reported as
stalled with its best residual. The jax-md set-up follows DESIGN.md section 8
(float64, OrderedSparse neighbour list, skin 0.2 small diameters, dt_start 0.1 tau,
dt_max 0.4 tau); its jit compile time is reported separately.

Results: benchmarks/results/bench_jam[_quick].json and .png
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

from vctg_sim.packing import bidisperse_radii, jam  # noqa: E402
from vctg_theory.fileio import atomic_write_text  # noqa: E402
from vctg_sim.potential import SoftSpheres  # noqa: E402


def _timer():
    return time.perf_counter(), time.process_time()


def _since(t):
    return time.perf_counter() - t[0], time.process_time() - t[1]


# ----------------------------------------------------------------------------- vctg
def run_vctg(dim, n, phi, seed, ftol):
    t = _timer()
    p = jam(dim, n, phi=phi, seed=seed, ftol=ftol)
    wall, cpu = _since(t)
    return dict(code="vctg", dim=dim, n=n, phi=phi, seed=seed, ftol=ftol, wall_s=wall,
                cpu_s=cpu, compile_s=0.0, n_iter=p.n_iter, converged=p.converged,
                reason=p.reason, residual=p.force_residual, z_minus_ziso=p.z_minus_ziso,
                pressure=p.pressure, phi_after_rattlers=p.phi,
                us_per_iter=1e6 * wall / max(p.n_iter, 1)), p


def bare_numpy_forces(x, radii, i, j):
    """A plain numpy pair-force evaluation over the same pair list (row fancy-indexing,
    minimum image by rint, bincount). One vctg force evaluation is the true floor of a
    FIRE iteration; this shows what a straightforward numpy version costs."""
    dr = x[i] - x[j]
    dr -= np.rint(dr)
    r = np.sqrt((dr * dr).sum(1))
    a = radii[i] + radii[j]
    fr = np.maximum(1.0 - r / a, 0.0) / (a * r)
    f = dr * fr[:, None]
    out = np.empty_like(x)
    for k in range(x.shape[1]):
        out[:, k] = np.bincount(i, f[:, k], x.shape[0]) - np.bincount(j, f[:, k], x.shape[0])
    return out


def eval_timings(p, reps=200):
    """Per-evaluation times at the jammed state: vctg SoftSpheres.forces and the bare
    numpy evaluation over the same pair list."""
    s = SoftSpheres(p.radii)
    x = p.positions.copy()
    s.forces(x)
    i, j = s.nl.i, s.nl.j
    out = {}
    for name, fn in (("softspheres_forces", lambda: s.forces(x)),
                     ("bare_numpy_forces", lambda: bare_numpy_forces(x, p.radii, i, j))):
        fn()
        t = time.perf_counter()
        for _ in range(reps):
            fn()
        out[name + "_us"] = 1e6 * (time.perf_counter() - t) / reps
    out["n_pairs"] = int(i.size)
    return out


# ----------------------------------------------------------------------------- jax-md
def jax_available():
    try:
        import jax  # noqa: F401
        import jax_md  # noqa: F401
        return True
    except Exception as e:  # pragma: no cover - depends on the environment
        print(f"jax-md unavailable ({type(e).__name__}: {e}); skipping the peer")
        return False


MILESTONES = (1e-8, 1e-10, 1e-12)


def run_jaxmd(dim, n, phi, seed, ftol, check_every=200, max_steps=400_000,
              stall_checks=40):
    import jax
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    from jax_md import energy, minimize, partition, space

    radii = bidisperse_radii(dim, n, phi)
    x0 = np.random.default_rng(seed).random((n, dim))
    a_s, a_l = radii.min(), radii.max()
    species = jnp.asarray((radii > a_s * 1.2).astype(np.int32))
    sigma = jnp.array([[2 * a_s, a_s + a_l], [a_s + a_l, 2 * a_l]])
    tau = 2 * a_s
    disp, shift = space.periodic(1.0)
    nbr_fn, e_fn = energy.soft_sphere_neighbor_list(
        disp, 1.0, species=species, sigma=sigma, epsilon=1.0, alpha=2.0,
        dr_threshold=0.2 * 2 * a_s, format=partition.OrderedSparse)
    init_fn, apply_fn = minimize.fire_descent(e_fn, shift, dt_start=0.1 * tau,
                                              dt_max=0.4 * tau)
    ref = SoftSpheres(radii)

    def make_chunk():
        def chunk(state, nbrs):
            def body(_, c):
                st, nb = c
                nb = nb.update(st.position)
                st = apply_fn(st, neighbor=nb)
                return st, nb
            return jax.lax.fori_loop(0, check_every, body, (state, nbrs))
        return jax.jit(chunk)

    t = _timer()
    R = jnp.asarray(x0)
    nbrs = nbr_fn.allocate(R)
    state = init_fn(R, neighbor=nbrs)
    compile_s = 0.0
    tc = time.perf_counter()
    chunk = make_chunk().lower(state, nbrs).compile()
    compile_s += time.perf_counter() - tc
    steps, best, best_check, checks, reason, res = 0, np.inf, 0, 0, None, np.inf
    n_realloc = 0
    milestones = {}               # tolerance -> (wall s excl. compile, steps) first reached
    while reason is None:
        new_state, new_nbrs = chunk(state, nbrs)
        if bool(new_nbrs.did_buffer_overflow):
            n_realloc += 1
            tc = time.perf_counter()
            nbrs = nbr_fn.allocate(state.position)
            chunk = make_chunk().lower(state, nbrs).compile()
            compile_s += time.perf_counter() - tc
            continue
        state, nbrs = new_state, new_nbrs
        steps += check_every
        checks += 1
        xs = np.asarray(state.position)
        F = np.asarray(state.force)
        nc, fmean = ref.contact_stats(xs)
        scale = fmean if nc else 1.0 / (2 * a_s)
        res = float(np.sqrt((F * F).sum(1).max())) / scale
        for tol in MILESTONES:
            if res <= tol and str(tol) not in milestones:
                milestones[str(tol)] = (_since(t)[0] - compile_s, steps)
        if res <= ftol:
            reason = "converged"
        elif res < 0.5 * best:
            best, best_check = res, checks
        elif checks - best_check > stall_checks:
            reason = "stalled"
        if steps >= max_steps and reason is None:
            reason = "max_iter"
    wall, cpu = _since(t)
    run_wall = wall - compile_s
    return dict(code="jax-md", dim=dim, n=n, phi=phi, seed=seed, ftol=ftol,
                wall_s=wall, cpu_s=cpu, compile_s=compile_s, run_s=run_wall,
                n_iter=steps, converged=reason == "converged", reason=reason,
                residual=res, best_residual=min(best, res), n_realloc=n_realloc,
                milestones=milestones,
                us_per_iter=1e6 * run_wall / max(steps, 1))


# ----------------------------------------------------------------------------- main
def ensemble_ratios(j, r, packings=20):
    """Per-ensemble ratio: jax-md compiles once per shape, so a ``packings``-packing
    ensemble costs ``compile + packings * run`` against ``packings * vctg`` (from this
    run's per-packing timings; a neighbour-capacity overflow would add recompiles)."""
    return {f"ensemble{packings}_jaxmd_s": j["compile_s"] + packings * j["run_s"],
            f"ensemble{packings}_vctg_s": packings * r["wall_s"],
            f"speedup_vctg_vs_jaxmd_ensemble{packings}": (j["compile_s"] + packings * j["run_s"]) / (packings * r["wall_s"])}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="small sizes only")
    ap.add_argument("--no-jax", action="store_true", help="skip jax-md")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--ftol", type=float, default=1e-12)
    ap.add_argument("--replot", action="store_true", help="redraw the PNG from the JSON")
    ap.add_argument("--validate", action="store_true",
                    help="2D N=8192 packings at the paper's A_G (one seed each) vs "
                         "shared/reference/paper_table2.json -> bench_jam_validation.json")
    args = ap.parse_args(argv)

    if args.quick:
        cases = [(2, 1024, 0.88), (2, 4096, 0.88), (3, 1024, 0.69)]
        scaling = [512, 1024, 2048, 4096]
    else:
        cases = [(2, 1024, 0.88), (2, 8192, 0.88), (3, 4096, 0.69)]
        scaling = [512, 1024, 2048, 4096, 8192, 16384, 32768]
    stem = os.path.join(HERE, "results", "bench_jam" + ("_quick" if args.quick else ""))
    if args.validate:
        validate(os.path.join(HERE, "results", "bench_jam_validation.json"), args.seed)
        return
    if args.replot:
        with open(stem + ".json") as fh:
            _plot(json.load(fh), stem + ".png")
        return
    use_jax = (not args.no_jax) and jax_available()
    out = dict(machine=dict(platform=platform.platform(), python=sys.version.split()[0],
                            cpus=os.cpu_count(), loadavg=os.getloadavg()),
               ftol=args.ftol, seed=args.seed, cases=[], scaling=[])
    try:
        import jax_md  # noqa: F401
        import jax
        out["machine"]["jax"] = jax.__version__
    except Exception:
        pass

    for dim, n, phi in cases:
        r, p = run_vctg(dim, n, phi, args.seed, args.ftol)
        r.update(eval_timings(p))
        # time to the looser milestone tolerance too (separate run, same start)
        r["milestones"] = {str(args.ftol): (r["wall_s"], r["n_iter"])}
        for tol in MILESTONES:
            if tol > args.ftol:
                rr, _ = run_vctg(dim, n, phi, args.seed, tol)
                r["milestones"][str(tol)] = (rr["wall_s"], rr["n_iter"])
        print(_fmt(r), flush=True)
        out["cases"].append(r)
        if use_jax:
            j = run_jaxmd(dim, n, phi, args.seed, args.ftol)
            j["speedup_vctg_vs_jaxmd_total"] = j["wall_s"] / r["wall_s"]
            j["speedup_vctg_vs_jaxmd_excl_compile"] = j["run_s"] / r["wall_s"]
            j.update(ensemble_ratios(j, r))
            j["speedup_at_milestones_incl_compile"] = {
                k: (v[0] + j["compile_s"]) / r["milestones"][k][0]
                for k, v in j["milestones"].items() if k in r["milestones"]}
            print(_fmt(j), flush=True)
            out["cases"].append(j)

    for n in scaling:
        r, p = run_vctg(2, n, 0.88, args.seed, args.ftol)
        r.update(eval_timings(p, reps=50 if n > 8192 else 200))
        print("scaling", _fmt(r), flush=True)
        out["scaling"].append(r)
    out["machine"]["loadavg_end"] = os.getloadavg()

    os.makedirs(os.path.join(HERE, "results"), exist_ok=True)
    stem = os.path.join(HERE, "results", "bench_jam" + ("_quick" if args.quick else ""))
    atomic_write_text(stem + ".json", json.dumps(out, indent=1, default=float))
    _plot(out, stem + ".png")
    print("wrote", stem + ".json", stem + ".png")


PAPER_TABLE = os.path.join(os.path.dirname(os.path.dirname(HERE)), "shared", "reference",
                           "paper_table2.json")


def validate(path, seed, n2d=8192):
    """Packing characteristics at the paper's 2D A_G values (N = 8192, one packing each)."""
    table = PAPER_TABLE if os.path.exists(PAPER_TABLE) else "/work/shared/reference/paper_table2.json"
    with open(table) as fh:
        rows = [r for r in json.load(fh)["rows"] if r["dim"] == 2]
    out = []
    for row in rows:
        t = _timer()
        p = jam(2, n2d, A_G=row["A_G"], seed=seed)
        wall, cpu = _since(t)
        rec = dict(A_G=row["A_G"], n=n2d, seed=seed, phi_nominal=p.phi_nominal,
                   converged=p.converged, reason=p.reason, residual=p.force_residual,
                   z_minus_ziso=p.z_minus_ziso, pressure=p.pressure, phi=p.phi,
                   mean_contact_force=float(np.linalg.norm(p.contact_forces, axis=1).mean()),
                   rattler_fraction=float(p.rattler.mean()), n_iter=p.n_iter, wall_s=wall,
                   cpu_s=cpu, paper=dict(z_minus_ziso=row["z_minus_ziso"], P_G=row["P_G"],
                                         phi=row["phi"]))
        print(json.dumps(rec), flush=True)
        out.append(rec)
    atomic_write_text(path, json.dumps(dict(note="one packing per A_G (vctg jam, FIRE, ftol "
                                                 "1e-12); the paper averages 239 packings at "
                                                 "N=8192", rows=out), indent=1))
    print("wrote", path)


def _fmt(r):
    s = (f"{r['code']:7s} d={r['dim']} N={r['n']:6d} phi={r['phi']}: wall {r['wall_s']:.2f}s"
         f" cpu {r['cpu_s']:.2f}s iters {r['n_iter']} ({r['us_per_iter']:.0f} us/it)"
         f" {r['reason']} res={r['residual']:.2e}")
    if r["code"] == "jax-md":
        s += f" compile {r['compile_s']:.2f}s realloc {r['n_realloc']}"
    if "softspheres_forces_us" in r:
        s += (f" | eval {r['softspheres_forces_us']:.0f} us, bare numpy "
              f"{r['bare_numpy_forces_us']:.0f} us, pairs {r['n_pairs']}")
    if "milestones" in r:
        s += " | to tol: " + ", ".join(f"{k}: {v[0]:.2f}s/{v[1]}it"
                                       for k, v in sorted(r["milestones"].items()))
    if "z_minus_ziso" in r:
        s += f" | z-ziso {r['z_minus_ziso']:.3f} P {r['pressure']:.2f}"
    return s


def _plot(out, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.2))
    labels, ours, peer_run, peer_comp = [], [], [], []
    cases = out["cases"]
    for r in cases:
        if r["code"] != "vctg":
            continue
        labels.append(f"{r['dim']}D N={r['n']}\nphi={r['phi']}")
        ours.append(r["wall_s"])
        j = [c for c in cases if c["code"] == "jax-md" and c["n"] == r["n"]
             and c["dim"] == r["dim"]]
        peer_run.append(j[0]["run_s"] if j else np.nan)
        peer_comp.append(j[0]["compile_s"] if j else np.nan)
    xx = np.arange(len(labels))
    a1.bar(xx - 0.2, ours, 0.4, label="vctg (numpy/scipy)")
    a1.bar(xx + 0.2, peer_run, 0.4, label="jax-md run")
    a1.bar(xx + 0.2, peer_comp, 0.4, bottom=peer_run, label="jax-md compile")
    a1.set_xticks(xx, labels)
    a1.set_ylabel("wall time per packing [s]")
    a1.set_title(f"jam to ftol={out['ftol']:g} (same start)")
    a1.legend()
    sc = out["scaling"]
    if sc:
        n = np.array([r["n"] for r in sc])
        a2.loglog(n, [r["us_per_iter"] for r in sc], "o-", label="vctg FIRE iteration (avg)")
        a2.loglog(n, [r["softspheres_forces_us"] for r in sc], "s-",
                  label="vctg force evaluation")
        a2.loglog(n, [r["bare_numpy_forces_us"] for r in sc], "^--",
                  label="naive numpy pair forces (x[i]-x[j], rint, bincount)")
        jx = [c for c in cases if c["code"] == "jax-md" and c["dim"] == 2]
        if jx:
            a2.loglog([c["n"] for c in jx], [c["us_per_iter"] for c in jx], "kx", ms=9,
                      label="jax-md FIRE iteration")
        a2.set_xlabel("N (2D, phi=0.88)")
        a2.set_ylabel("time [us]")
        a2.legend(fontsize=8)
        a2.set_title("per-iteration cost")
    fig.tight_layout()
    fig.savefig(path, dpi=120)


if __name__ == "__main__":
    main()
