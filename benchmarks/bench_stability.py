"""Stability map of the simulator: where the methods fail, how it is detected and reported.

1. phi_J from our own runs: per seed, bisection of the nominal packing fraction between
   0.80 (unjammed) and 0.88 (jammed) on ``Packing.jammed``; phi_J(seed) = lowest jammed phi.
   (``--dim 3``: between 0.60 and 0.68.)
2. Approaching phi_J from above: phi = phi_J + dphi, dphi = 0.1 ... 0.001, both at the
   per-seed phi_J (clean scaling) and at the ensemble mean phi_J (what a user who only
   knows "phi_J ~ 0.84" gets: some packings come out unjammed): iterations, convergence
   failures (reason), z - z_iso, the isostatic count N_c - (d (N' - 1) + 1), pressure
   (stress scale), fraction unjammed.
3. A point force large enough to break contacts: F / fbar = 1e-4 ... 10 (fbar = mean
   contact force), fraction of contacts changed (``PointForceResponse.records``), relax
   convergence, linearity error |R(F)/F - R(F0)/F0| / |R(F0)/F0| (F0 = the smallest F,
   R = the response map).

For each: what fails, how the toolkit detects it, what it reports -- printed as a table and
stored in the JSON (``failure_table``).  Every row also counts the runs that ended
``stalled`` (the stall rate).

``--dim 3``: parts 1 and 2 in 3D (N = 512, ftol = 1e-12, 8 seeds; quick: N = 256, 4 seeds),
where near jamming float64 rounding alone holds the residual above ftol unless the floor
polish (:func:`vctg_sim.packing.minimizers.floor_polish`) takes over.

    python benchmarks/bench_stability.py [--dim 3] [--quick] [--replot] [--out DIR]

Writes benchmarks/results/bench_stability[_3d][_quick].json and .png.
"""

from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from vctg_sim.benchmarking import benchmark_parser, save_figure, write_result
from vctg_sim.observables.point_force_response import PointForceResponse
from vctg_sim.packing.jammed import jam
from vctg_theory.fileio import write_json

OUT = Path(__file__).resolve().parent / "results"
#: the dimension of the run (--dim, set by main)
DIM = 2
#: bisection bracket of phi_J: (unjammed, jammed) per dimension
PHI_BRACKET = {2: (0.80, 0.88), 3: (0.60, 0.68)}
#: force tolerance of the approach per dimension (3D: the tolerance the floor polish reaches)
APPROACH_FTOL = {2: 1e-11, 3: 1e-12}
#: --smoke: the quick code paths at the smallest sizes (set by main)
SMOKE = False


def _timer():
    return time.perf_counter(), time.process_time()


def _nan_if_none(x):
    return float("nan") if x is None else x


def _since(t):
    return time.perf_counter() - t[0], time.process_time() - t[1]


def _row(p, wall, cpu):
    nr = p.n_nonrattlers
    nc = int(p.contacts.shape[0])
    return dict(
        phi=p.phi_nominal,
        seed=p.seed,
        jammed=p.jammed,
        converged=p.converged,
        reason=p.reason,
        n_iter=p.n_iter,
        force_residual=p.force_residual,
        z_minus_ziso=p.z_minus_ziso if nr else None,
        pressure=p.pressure,
        energy_per_grain=p.energy / p.n,
        n_nonrattlers=nr,
        n_contacts=nc,
        isostatic_excess=(nc - (DIM * (nr - 1) + 1)) if nr else None,
        cpu_s=cpu,
        wall_s=wall,
    )


def run(n, phi, seed, ftol):
    t = _timer()
    p = jam(DIM, n, phi=phi, seed=seed, ftol=ftol)
    wall, cpu = _since(t)
    return p, _row(p, wall, cpu)


def phi_j_bisection(n, seed, ftol, steps):
    lo, hi = PHI_BRACKET[DIM]
    trail = []
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        p, r = run(n, mid, seed, ftol)
        trail.append(r)
        # a verified jammed state: jammed flag AND converged.  Near phi_J FIRE often stalls
        # (reason 'stalled', residual 1e-3..0.4) in a slowly decaying, hypostatic state whose
        # energy is still above the unjammed threshold, so the flag alone says jammed=True.
        if p.jammed and p.converged:
            hi = mid
        else:
            lo = mid
    return hi, lo, trail


def part_approach(quick):
    n = 64 if SMOKE else 256 if quick else 512
    n_seeds = 2 if SMOKE else 4 if quick else (12 if DIM == 2 else 8)
    seeds = list(range(200, 200 + n_seeds))
    ftol = APPROACH_FTOL[DIM]
    steps = 4 if SMOKE else 8 if quick else 10
    phij, trails = {}, []
    for s in seeds:
        hi, lo, tr = phi_j_bisection(n, s, ftol, steps)
        phij[s] = hi
        trails += tr
    pj = np.array(list(phij.values()))
    pj_mean = float(pj.mean())
    dphis = [0.1, 0.03, 0.01, 0.003, 0.001]
    rows = []
    for mode in ("per_seed", "ensemble_mean"):
        for d in dphis + ([-0.003] if mode == "ensemble_mean" else []):
            rr = []
            for s in seeds:
                phi = (phij[s] if mode == "per_seed" else pj_mean) + d
                rr.append(run(n, phi, s, ftol)[1])
            jam_r = [r for r in rr if r["jammed"] and r["converged"]]  # verified jammed
            flag_unconv = [r for r in rr if r["jammed"] and not r["converged"]]
            rows.append(
                dict(
                    mode=mode,
                    dphi=d,
                    packings=len(rr),
                    fraction_unjammed=1 - len(jam_r) / len(rr),
                    converged_fraction=sum(r["converged"] for r in rr) / len(rr),
                    stalled_fraction=sum(r["reason"] == "stalled" for r in rr) / len(rr),
                    reasons=sorted({r["reason"] for r in rr}),
                    n_iter_mean=float(np.mean([r["n_iter"] for r in rr])),
                    n_iter_max=int(max(r["n_iter"] for r in rr)),
                    cpu_s_mean=float(np.mean([r["cpu_s"] for r in rr])),
                    z_minus_ziso_mean=(
                        float(np.mean([r["z_minus_ziso"] for r in jam_r])) if jam_r else None
                    ),
                    isostatic_excess_min=(
                        int(min(r["isostatic_excess"] for r in jam_r)) if jam_r else None
                    ),
                    pressure_mean=float(np.mean([r["pressure"] for r in jam_r])) if jam_r else 0.0,
                    force_residual_max=float(max(r["force_residual"] for r in rr)),
                    jammed_and_unconverged=len(flag_unconv),
                    isostatic_excess_min_flag_unconverged=(
                        int(min(r["isostatic_excess"] for r in flag_unconv))
                        if flag_unconv
                        else None
                    ),
                    fraction_jammed_flag=sum(r["jammed"] for r in rr) / len(rr),
                    runs=rr,
                )
            )
    # a too-small iteration budget at the hardest point: must be reported, never silent
    budget = []
    for s in seeds:
        t = _timer()
        p = jam(DIM, n, phi=phij[s] + 0.001, seed=s, ftol=ftol, max_iter=2000)
        budget.append(_row(p, *_since(t)))
    budget_row = dict(
        max_iter=2000,
        dphi=0.001,
        packings=len(budget),
        converged_fraction=sum(r["converged"] for r in budget) / len(budget),
        reasons=sorted({r["reason"] for r in budget}),
        residual_min=float(
            min((r["force_residual"] for r in budget if not r["converged"]), default=float("nan"))
        ),
        jammed_flag_fraction=sum(r["jammed"] for r in budget) / len(budget),
    )
    return dict(
        n=n,
        dim=DIM,
        ftol=ftol,
        seeds=seeds,
        bisection_steps=steps,
        budget=budget_row,
        phi_J_per_seed={str(k): v for k, v in phij.items()},
        phi_J_mean=pj_mean,
        phi_J_std=float(pj.std(ddof=1)),
        phi_J_resolution=(PHI_BRACKET[DIM][1] - PHI_BRACKET[DIM][0]) / 2**steps,
        rows=rows,
        bisection=trails,
    )


def part_response(quick):
    n = 128 if SMOKE else 512
    seeds = [300] if quick else [300, 301]
    ratios = (
        [1e-4, 1e-3, 1e-2, 3e-2, 0.1, 0.3, 1, 3, 10]
        if quick
        else [1e-4, 3e-4, 1e-3, 3e-3, 1e-2, 3e-2, 0.1, 0.3, 1, 3, 10]
    )
    out = []
    for s in seeds:
        p = jam(DIM, n, phi=0.88, seed=s, ftol=1e-12)
        fbar = float(np.linalg.norm(p.contact_forces, axis=1).mean())
        m0 = int(p.contacts.shape[0])
        ref = None
        for r in ratios:
            resp = PointForceResponse(
                F=r * fbar, max_centres=1, n_grid=16, ftol=1e-11, skip_unconverged=False
            )
            t = _timer()
            resp.compute(p)  # relaxation warnings are recorded in rec["warnings"]
            wall, cpu = _since(t)
            rec = resp.records[0]
            R = resp.map / (r * fbar)
            if ref is None:
                ref = R
            lin = float(np.linalg.norm(R - ref) / np.linalg.norm(ref))
            out.append(
                dict(
                    seed=s,
                    F_over_fbar=r,
                    F=r * fbar,
                    fbar=fbar,
                    contacts=m0,
                    contacts_broken=rec["contacts_broken"],
                    contacts_made=rec["contacts_made"],
                    fraction_changed=(rec["contacts_broken"] + rec["contacts_made"]) / m0,
                    rattlers_changed=rec["rattlers_changed"],
                    converged=rec["converged"],
                    reason=rec["reason"],
                    force_residual=rec["force_residual"],
                    n_iter=rec["n_iter"],
                    linearity_error=lin,
                    cpu_s=cpu,
                    wall_s=wall,
                    warnings=rec["warnings"],
                )
            )
    return dict(
        n=n, phi=0.88, relax_method="cg", relax_ftol=1e-11, F0_over_fbar=ratios[0], rows=out
    )


def failure_table(ap, rs):
    """Rows: (regime, what fails, detection, what is reported), with the measured numbers."""
    per = [r for r in ap["rows"] if r["mode"] == "per_seed"]
    ens = [r for r in ap["rows"] if r["mode"] == "ensemble_mean"]
    it_far = per[0]["n_iter_mean"]
    it_near = per[-1]["n_iter_mean"]
    unj = {r["dphi"]: r["fraction_unjammed"] for r in ens}
    fails = sorted({x for r in ap["rows"] for x in r["reasons"]} - {"converged"})
    near = [r for r in ap["rows"] if 0 < r["dphi"] <= 0.003]
    n_runs = sum(r["packings"] for r in near)
    n_stalled = sum(x["reason"] == "stalled" for r in near for x in r["runs"])
    st_res = [
        x["force_residual"] for r in ap["rows"] for x in r["runs"] if x["reason"] == "stalled"
    ]
    n_flag_bad = sum(r["jammed_and_unconverged"] for r in ap["rows"])
    worst_flag = min(
        (
            r["isostatic_excess_min_flag_unconverged"]
            for r in ap["rows"]
            if r.get("isostatic_excess_min_flag_unconverged") is not None
        ),
        default=None,
    )
    min_ok = min(
        (r["isostatic_excess_min"] for r in ap["rows"] if r["isostatic_excess_min"] is not None),
        default=None,
    )
    rows = [
        dict(
            regime="below phi_J (phi < phi_J)",
            fails="no rigid network: the minimum is a zero-energy (unjammed) state",
            detection="energy per grain < 1e-16 after minimisation (UNJAMMED_ENERGY_PER_GRAIN)",
            reports=f"Packing.jammed=False, z=0, pressure=0; at phi_J_mean-0.003 "
            f"{unj.get(-0.003, float('nan')):.0%} of packings unjammed",
        ),
        dict(
            regime=f"phi -> phi_J+ ({ap.get('dim', 2)}D, dphi 0.1 -> 0.001, N={ap['n']})",
            fails=f"iterations grow {it_far:.0f} -> {it_near:.0f} (per-seed phi_J); "
            f"phi_J scatters between seeds (std {ap['phi_J_std']:.2g})"
            + (
                " and is not monotone in phi for one seed (some per-seed phi_J + dphi "
                "runs unjammed)"
                if any(r["fraction_unjammed"] > 0 for r in per)
                else ""
            )
            + f", so at phi_J_mean+0.001 {unj.get(0.001, float('nan')):.0%} "
            f"are not verified jammed; z - z_iso -> "
            f"{_nan_if_none(per[-1]['z_minus_ziso_mean']):.3g}, "
            f"pressure -> {per[-1]['pressure_mean']:.3g} (from {per[0]['pressure_mean']:.3g}); "
            f"minimiser failures: {', '.join(fails) if fails else 'none'} "
            f"({n_stalled} of {n_runs} runs within dphi <= 0.003 stalled, FIRE stall_window "
            f"20000, ftol {ap['ftol']:g}) "
            + (
                f"mostly a slowly decaying, hypostatic state; stalled residuals "
                f"{min(st_res):.2g} ... {max(st_res):.2g}"
                if st_res
                else ""
            ),
            detection="relative force criterion max|F|/<|f_c|> (scales with the vanishing "
            "stress); stall detection; rattler removal; energy threshold; with "
            f"max_iter=2000 at dphi=0.001 {1 - ap['budget']['converged_fraction']:.0%} "
            f"unconverged, reasons {ap['budget']['reasons']}, unconverged residual >= "
            f"{_nan_if_none(ap['budget']['residual_min']):.2g}",
            reports="Packing.converged=False + reason ('stalled'|'max_iter'|'nonfinite') + "
            "force_residual; jammed, z_minus_ziso, pressure.  CAVEAT: jammed is set from "
            "the energy alone, so a stalled run can be flagged jammed=True: "
            + (
                f"{n_flag_bad} such runs here, N_c - (d(N'-1)+1) down to {worst_flag} (hypostatic)"
                if n_flag_bad
                else "none in this run (the full N=512 run has some)"
            )
            + " -- require jammed and converged.  Verified (jammed and converged) "
            f"packings: min isostatic excess N_c - (d(N'-1)+1) = {min_ok}",
        ),
    ]
    if rs is None:  # the point-force part runs in 2D only
        return rows
    first_change = next((r["F_over_fbar"] for r in rs["rows"] if r["fraction_changed"] > 0), None)
    first_nonlin = next((r["F_over_fbar"] for r in rs["rows"] if r["linearity_error"] > 1e-2), None)
    uncon = [r["F_over_fbar"] for r in rs["rows"] if not r["converged"]]
    big = rs["rows"][-1]
    return rows + [
        dict(
            regime=f"point force F/fbar = {rs['rows'][0]['F_over_fbar']:g} -> "
            f"{rs['rows'][-1]['F_over_fbar']:g} (N={rs['n']})",
            fails="(fraction changed = (broken + made) / contacts before) "
            f"contacts first change at F/fbar = {first_change}; linearity error > 1e-2 "
            f"from F/fbar = {first_nonlin}; at F/fbar = {big['F_over_fbar']:g} "
            f"{big['fraction_changed']:.1%} of contacts changed, linearity error "
            f"{big['linearity_error']:.2g}; unconverged relaxations at F/fbar = {uncon or 'none'}",
            detection="contact sets before/after each relax compared; relax convergence",
            reports="PointForceResponse.records[i]: contacts_broken, contacts_made, "
            "rattlers_changed, converged, reason, force_residual; summary(); "
            "unconverged relaxations left out with a warning (skip_unconverged)",
        ),
    ]


def plot(res, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rs = res.get("response")
    fig, ax = plt.subplots(1, 4 if rs else 2, figsize=(18 if rs else 10, 4.2))
    ap = res["approach"]
    tw = ax[0].twinx()
    tw.set_ylim(-0.02, 1.02)
    tw.set_ylabel("fraction not (jammed and converged)", color="C3")
    for mode, mk in (("per_seed", "o-"), ("ensemble_mean", "s--")):
        v = [r for r in ap["rows"] if r["mode"] == mode and r["dphi"] > 0]
        d = [r["dphi"] for r in v]
        ax[0].loglog(d, [r["n_iter_mean"] for r in v], mk, label=f"iterations ({mode})")
        ax[1].loglog(
            d, [r["z_minus_ziso_mean"] or np.nan for r in v], mk, label=f"z - z_iso ({mode})"
        )
        ax[1].loglog(
            d, [r["pressure_mean"] or np.nan for r in v], mk, alpha=0.6, label=f"pressure ({mode})"
        )
        tw.plot(
            d,
            [r["fraction_unjammed"] for r in v],
            mk,
            color="C3",
            alpha=0.6,
            label=f"not verified jammed ({mode})",
        )
        tw.plot(
            d,
            [r.get("stalled_fraction", np.nan) for r in v],
            mk[0] + ":",
            color="C4",
            alpha=0.8,
            label=f"stalled ({mode})",
        )
    dd = np.array([0.001, 0.1])
    ax[1].loglog(dd, 3 * dd**0.5, ":", color="gray", label="~ dphi^1/2")
    ax[0].set_xlabel("phi - phi_J")
    ax[0].set_ylabel("FIRE iterations")
    ax[0].legend(fontsize=7, loc="upper center")
    tw.legend(fontsize=7, loc="center right")
    ax[0].set_title(
        f"{ap.get('dim', 2)}D approach to phi_J = {ap['phi_J_mean']:.4f} +- "
        f"{ap['phi_J_std']:.3f} (N={ap['n']}, ftol {ap['ftol']:g})",
        fontsize=9,
    )
    ax[1].set_xlabel("phi - phi_J")
    ax[1].legend(fontsize=7)
    ax[1].set_title("z - z_iso, pressure")
    if rs is None:
        fig.tight_layout()
        save_figure(fig, path, dpi=110)
        return
    for s in sorted({r["seed"] for r in rs["rows"]}):
        v = [r for r in rs["rows"] if r["seed"] == s]
        F = [r["F_over_fbar"] for r in v]
        ax[2].loglog(F, [max(r["fraction_changed"], 1e-5) for r in v], "o-", label=f"seed {s}")
        ax[3].loglog(
            F[1:], [max(r["linearity_error"], 1e-12) for r in v[1:]], "o-", label=f"seed {s}"
        )
        bad = [r for r in v if not r["converged"]]
        ax[3].loglog(
            [r["F_over_fbar"] for r in bad],
            [max(r["linearity_error"], 1e-12) for r in bad],
            "rx",
            ms=10,
            label="relax unconverged" if s == v[0]["seed"] else None,
        )
    ax[2].set_xlabel("F / fbar")
    ax[2].set_ylabel("fraction of contacts changed (floor 1e-5)")
    ax[2].set_title("point force: contacts changed")
    ax[2].legend(fontsize=7)
    ax[3].set_xlabel("F / fbar")
    ax[3].set_ylabel("|R(F)/F - R(F0)/F0| / |R(F0)/F0|")
    ax[3].axhline(1e-2, color="gray", lw=0.5)
    ax[3].set_title("linearity error")
    ax[3].legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)


def report(res):
    ap = res["approach"]
    print(
        f"phi_J ({ap.get('dim', 2)}D N={ap['n']}, bisection {ap['bisection_steps']} steps, "
        f"resolution {ap['phi_J_resolution']:.1g}): mean {ap['phi_J_mean']:.4f}, std "
        f"{ap['phi_J_std']:.4f} over {len(ap['seeds'])} seeds "
        f"(O'Hern: {0.84 if ap.get('dim', 2) == 2 else 0.64})"
    )
    print(
        "unjam = fraction not verified jammed (jammed and converged); Jflag!conv = flagged "
        "jammed but unconverged; z-ziso, Nc-iso (min N_c - d(N'-1) - 1), pressure over verified"
    )
    print(
        f"{'mode':>13} {'dphi':>7} {'unjam':>5} {'Jflag!conv':>10} {'conv':>5} {'stall':>5} "
        f"{'iter':>7} "
        f"{'itmax':>7} {'cpu s':>6} "
        f"{'z-ziso':>7} {'Nc-iso':>6} {'pressure':>9} {'resid max':>9} reasons"
    )
    for r in ap["rows"]:
        z = r["z_minus_ziso_mean"]
        print(
            f"{r['mode']:>13} {r['dphi']:7.3f} {r['fraction_unjammed']:5.2f} "
            f"{r.get('jammed_and_unconverged', 0):10d} "
            f"{r['converged_fraction']:5.2f} {r.get('stalled_fraction', float('nan')):5.2f} "
            f"{r['n_iter_mean']:7.0f} {r['n_iter_max']:7d} "
            f"{r['cpu_s_mean']:6.2f} {(z if z is not None else float('nan')):7.3f} "
            f"{str(r['isostatic_excess_min']):>6} {r['pressure_mean']:9.3g} "
            f"{r['force_residual_max']:9.2g} {','.join(r['reasons'])}"
        )
    b = ap.get("budget")
    if b:
        print(
            f"max_iter={b['max_iter']} at dphi={b['dphi']}: converged "
            f"{b['converged_fraction']:.2f}, "
            f"reasons {b['reasons']}, min residual {_nan_if_none(b['residual_min']):.2g} "
            "(reported, not silent)"
        )
    rs = res.get("response")
    if rs is None:
        _print_failures(res)
        return
    print(
        f"\npoint force, 2D N={rs['n']} phi=0.88, relax CG ftol {rs['relax_ftol']:g}, F0/fbar = "
        f"{rs['F0_over_fbar']:g}"
    )
    print(
        f"{'seed':>4} {'F/fbar':>7} {'broken':>6} {'made':>5} {'frac chg':>8} {'conv':>5} "
        f"{'resid':>8} {'iter':>6} {'lin err':>8} {'cpu s':>6}"
    )
    for r in rs["rows"]:
        print(
            f"{r['seed']:4d} {r['F_over_fbar']:7.0e} {r['contacts_broken']:6d} "
            f"{r['contacts_made']:5d} "
            f"{r['fraction_changed']:8.4f} {str(r['converged']):>5} {r['force_residual']:8.1e} "
            f"{r['n_iter']:6d} {r['linearity_error']:8.1e} {r['cpu_s']:6.2f}"
        )
    _print_failures(res)


def _print_failures(res):
    print("\nwhat fails | how it is detected | what is reported")
    for t in res["failure_table"]:
        print(
            f"- {t['regime']}\n    fails:    {t['fails']}\n    detected: {t['detection']}"
            f"\n    reported: {t['reports']}"
        )


def main(argv=None):
    global SMOKE, DIM
    ap = benchmark_parser(__doc__, OUT)
    ap.add_argument("--dim", type=int, choices=(2, 3), default=2, help="dimension (default 2)")
    a = ap.parse_args(argv)
    out_dir = a.out
    SMOKE = a.quick and a.smoke
    DIM = a.dim
    suf = ("_3d" if DIM == 3 else "") + ("_quick" if a.quick else "")
    if a.replot:
        with open(os.path.join(out_dir, f"bench_stability{suf}.json")) as fh:
            res = json.load(fh)
        res["failure_table"] = failure_table(res["approach"], res.get("response"))
        report(res)
        # the measured data and their provenance are unchanged: only the table is redrawn
        write_json(os.path.join(out_dir, f"bench_stability{suf}.json"), res)
        plot(res, os.path.join(out_dir, f"bench_stability{suf}.png"))
        return
    t0 = _timer()
    res = {
        "machine": {
            "platform": platform.platform(),
            "python": platform.python_version(),
            "cpus": os.cpu_count(),
            "loadavg": list(os.getloadavg()),
            "note": "shared, loaded 2-core box: compare CPU times and ratios",
        },
        "quick": a.quick,
    }
    res["approach"] = part_approach(a.quick)
    print(f"approach done {_since(t0)[0]:.0f}s", flush=True)
    if DIM == 2:
        res["response"] = part_response(a.quick)
    res["failure_table"] = failure_table(res["approach"], res.get("response"))
    wall, cpu = _since(t0)
    res["machine"]["loadavg_end"] = list(os.getloadavg())
    res["total_wall_s"], res["total_cpu_s"] = wall, cpu
    report(res)
    print(f"\ntotal: wall {wall:.0f} s, CPU {cpu:.0f} s")
    write_result(os.path.join(out_dir, f"bench_stability{suf}.json"), res, __file__, a)
    plot(res, os.path.join(out_dir, f"bench_stability{suf}.png"))


if __name__ == "__main__":
    main()
