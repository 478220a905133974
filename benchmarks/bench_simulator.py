"""Simulator benchmarks: time against error for every knob, each beside its baseline.

(a) force tolerance ftol = 1e-4 ... 1e-13 -> CPU time per packing and the error it induces
    in z, in the grain stresses (max_g |sigma_g - sigma_g^ref| / mean_g |sigma_g^ref|,
    Frobenius norms, against the ftol = 1e-13 packing from the same seed) and in the fitted
    K_2D (Whittle fit, isotropic class, ensemble of the same seeds);
    2D, N = 512, phi = 0.88.  Baseline: the 1e-13 packing.
(b) FIRE vs CG at the same tolerance: time, iterations, converged fraction.  Baseline FIRE.
(c) Verlet skin (base skin, in small-grain diameters) vs time, with the adaptive skin on
    (default) and off, and the skin the adaptive rule ended with.  Baseline: default 0.2.
(d) measurement cost: number of packings P and N vs CPU time vs the standard error of the
    fitted K (reported by the fit, and the scatter over disjoint groups), the packings a
    1 % standard error costs; and q_max vs the bias of K (relative to the smallest q_max).

Times are CPU times (time.process_time) of this process with the wall time alongside:
the machine is a shared, loaded 2-core box (load average recorded in the JSON).

    python benchmarks/bench_simulator.py [--quick] [--replot] [--out DIR]

Writes benchmarks/results/bench_simulator[_quick].json and .png.
"""

from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from vctg_sim.benchmarking import benchmark_parser, save_figure, write_result
from vctg_sim.observables.stress_correlation import StressCorrelation
from vctg_sim.packing.jammed import bidisperse_radii, jam
from vctg_sim.packing.minimizers import minimize
from vctg_sim.packing.pair_potential import SoftSpheres
from vctg_theory.fit import CorrelationData, fit_correlations

OUT = Path(__file__).resolve().parent / "results"
TWO_PI = 2 * np.pi
PHI = 0.88
#: --smoke: the quick code paths at the smallest sizes (set by main)
SMOKE = False


def _timer():
    return time.perf_counter(), time.process_time()


def _since(t):
    return time.perf_counter() - t[0], time.process_time() - t[1]


def q_max_default(n):
    """Scene default: 2 pi M, M = clip(round(N^(1/2) / 4), 2, 8)."""
    return TWO_PI * max(2, min(8, int(round(n**0.5 / 4))))


def timed_jam(n, seed, ftol, method="fire", skin=None):
    t = _timer()
    p = jam(2, n, phi=PHI, seed=seed, ftol=ftol, method=method, skin=skin)
    wall, cpu = _since(t)
    return p, dict(
        seed=seed,
        ftol=ftol,
        method=method,
        wall_s=wall,
        cpu_s=cpu,
        n_iter=p.n_iter,
        converged=p.converged,
        reason=p.reason,
        residual=p.force_residual,
        z=p.z,
        jammed=p.jammed,
    )


def fields_of(packs, q_max):
    sc = StressCorrelation(q_max, 2)
    f = []
    for p in packs:
        sc.compute(p)
        f.append(sc.last_field)
    return sc.q, np.array(f)


def fit_K(q, fields, q_max):
    t = _timer()
    d = CorrelationData.from_fields(q, fields)
    r = fit_correlations(d, "isotropic", q_max=q_max, profile=False)
    wall, cpu = _since(t)
    return float(r.params["K"]), float(r.stderr["K"]), cpu


def _fnorm(s):
    return np.sqrt((s**2).sum(axis=(1, 2)))


# ----------------------------------------------------------------------------- (a)
def part_tolerance(quick):
    n = 128 if SMOKE else 512
    tols = (
        [1e-4, 1e-6, 1e-8, 1e-10, 1e-12, 1e-13]
        if quick
        else [1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9, 1e-10, 1e-11, 1e-12, 1e-13]
    )
    seeds = list(range(100, 103 if SMOKE else 104 if quick else 110))
    qm = q_max_default(n)
    packs = {t: [] for t in tols}
    rows = {t: [] for t in tols}
    for s in seeds:
        for t in tols:
            p, r = timed_jam(n, s, t)
            packs[t].append(p)
            rows[t].append(r)
    ref = packs[1e-13]
    q, fr = fields_of(ref, qm)
    K_ref, K_ref_se, _ = fit_K(q, fr, qm)
    out = []
    for t in tols:
        dz, ds, netchg = [], [], 0
        for p, p0 in zip(packs[t], ref, strict=False):
            dz.append(abs(p.z - p0.z))
            live = ~p0.rattler
            s0 = p0.grain_stress[live]
            ds.append(float(_fnorm(p.grain_stress[live] - s0).max() / _fnorm(s0).mean()))
            netchg += int(
                p.contacts.shape != p0.contacts.shape or not np.array_equal(p.contacts, p0.contacts)
            )
        _, f = fields_of(packs[t], qm)
        K, K_se, _ = fit_K(q, f, qm)
        rr = rows[t]
        out.append(
            dict(
                ftol=t,
                cpu_s_per_packing=float(np.mean([r["cpu_s"] for r in rr])),
                wall_s_per_packing=float(np.mean([r["wall_s"] for r in rr])),
                n_iter_mean=float(np.mean([r["n_iter"] for r in rr])),
                converged=int(sum(r["converged"] for r in rr)),
                packings=len(rr),
                reasons=sorted({r["reason"] for r in rr}),
                dz_max=float(max(dz)),
                dsigma_rel_max=float(max(ds)),
                dsigma_rel_median=float(np.median(ds)),
                contact_network_changed=netchg,
                K=K,
                K_stderr=K_se,
                dK_rel=abs(K - K_ref) / K_ref,
                K_stderr_rel=K_se / K_ref,
            )
        )
    base = out[-1]["cpu_s_per_packing"]
    for r in out:
        r["cpu_ratio_vs_1e-13"] = r["cpu_s_per_packing"] / base
    return dict(
        n=n, phi=PHI, seeds=seeds, q_max=qm, K_ref=K_ref, K_ref_stderr=K_ref_se, rows=out
    ), rows


# ----------------------------------------------------------------------------- (b)
def part_methods(quick, fire_cache):
    n = 128 if SMOKE else 512
    tols = [1e-8, 1e-12] if quick else [1e-6, 1e-8, 1e-10, 1e-12]
    seeds = list(range(100, 103 if SMOKE else 104 if quick else 110))
    out = []
    for t in tols:
        for m in ("fire", "cg"):
            rr = []
            for s in seeds:
                if m == "fire" and t in fire_cache and s in fire_cache[t]:
                    rr.append(fire_cache[t][s])
                else:
                    rr.append(timed_jam(n, s, t, method=m)[1])
            out.append(
                dict(
                    method=m,
                    ftol=t,
                    packings=len(rr),
                    converged_fraction=sum(r["converged"] for r in rr) / len(rr),
                    reasons=sorted({r["reason"] for r in rr}),
                    cpu_s_per_packing=float(np.mean([r["cpu_s"] for r in rr])),
                    wall_s_per_packing=float(np.mean([r["wall_s"] for r in rr])),
                    n_iter_mean=float(np.mean([r["n_iter"] for r in rr])),
                    z_mean=float(np.mean([r["z"] for r in rr])),
                )
            )
    for r in out:
        f = next(x for x in out if x["method"] == "fire" and x["ftol"] == r["ftol"])
        r["cpu_ratio_vs_fire"] = r["cpu_s_per_packing"] / f["cpu_s_per_packing"]
    return dict(n=n, phi=PHI, seeds=seeds, rows=out)


# ----------------------------------------------------------------------------- (c)
def part_skin(quick):
    n = 128 if SMOKE else 512 if quick else 2048
    skins = [0.05, 0.1, 0.2, 0.4, 0.8]
    seeds = [100, 101] if quick else [100, 101, 102]
    out = []
    for sk in skins:
        for adaptive in (True, False):
            rr = []
            for s in seeds:
                radii = bidisperse_radii(2, n, PHI)
                x0 = np.random.default_rng(s).random((n, 2))
                model = SoftSpheres(radii, 1.0, 1.0, sk * 2 * radii.min())
                model.nl.adaptive = adaptive
                t = _timer()
                res = minimize(model, x0, method="fire", ftol=1e-10)
                wall, cpu = _since(t)
                rr.append(
                    dict(
                        cpu=cpu,
                        wall=wall,
                        it=res.n_iter,
                        conv=res.converged,
                        builds=model.nl.n_builds,
                        final_skin=model.nl.skin / (2 * radii.min()),
                    )
                )
            out.append(
                dict(
                    skin_small_diam=sk,
                    adaptive=adaptive,
                    packings=len(rr),
                    cpu_s_per_packing=float(np.mean([r["cpu"] for r in rr])),
                    wall_s_per_packing=float(np.mean([r["wall"] for r in rr])),
                    n_iter_mean=float(np.mean([r["it"] for r in rr])),
                    builds_mean=float(np.mean([r["builds"] for r in rr])),
                    final_skin_small_diam=[r["final_skin"] for r in rr],
                    converged=int(sum(r["conv"] for r in rr)),
                )
            )
    base = next(r for r in out if r["skin_small_diam"] == 0.2 and r["adaptive"])
    for r in out:
        r["cpu_ratio_vs_default"] = r["cpu_s_per_packing"] / base["cpu_s_per_packing"]
    return dict(n=n, phi=PHI, ftol=1e-10, seeds=seeds, rows=out)


# ----------------------------------------------------------------------------- (d)
def part_measurement(quick):
    if SMOKE:
        pools = {128: 4, 256: 4}
    elif quick:
        pools = {256: 12, 512: 12, 1024: 8}
    else:
        pools = {256: 32, 512: 32, 1024: 24, 2048: 16}
    ftol = 1e-10
    qmax_rows, by_n = [], {}
    for n, P_max in pools.items():
        qm = q_max_default(n)
        m_hi = 12 if n >= 1024 else 10
        packs, cpus = [], []
        for s in range(1000, 1000 + P_max):
            p, r = timed_jam(n, s, ftol)
            if not (p.converged and p.jammed):
                continue
            packs.append(p)
            cpus.append(r["cpu_s"])
        t = _timer()
        q, f = fields_of(packs, TWO_PI * m_hi)
        corr_cpu = _since(t)[1] / len(packs)
        Ps = [P for P in (2, 4, 8, 16, 32) if P <= len(packs)]
        rows = []
        for P in Ps:
            K, se, fit_cpu = fit_K(q, f[:P], qm)
            groups = len(packs) // P
            Kg = (
                [fit_K(q, f[g * P : (g + 1) * P], qm)[0] for g in range(groups)]
                if groups >= 2
                else []
            )
            rows.append(
                dict(
                    P=P,
                    K=K,
                    K_stderr=se,
                    K_stderr_rel=se / K,
                    K_scatter_over_groups=(float(np.std(Kg, ddof=1)) if Kg else None),
                    groups=groups,
                    cpu_s=float(sum(cpus[:P]) + P * corr_cpu + fit_cpu),
                    cpu_s_jam=float(sum(cpus[:P])),
                    cpu_s_fit=fit_cpu,
                )
            )
        last = rows[-1]
        p1 = last["P"] * (last["K_stderr_rel"] / 0.01) ** 2
        by_n[n] = dict(
            packings=len(packs),
            q_max=qm,
            cpu_s_per_packing=float(np.mean(cpus)),
            corr_cpu_s_per_packing=corr_cpu,
            rows=rows,
            packings_for_1pct_stderr=float(p1),
            cpu_s_for_1pct_stderr=float(p1 * (np.mean(cpus) + corr_cpu)),
        )
        # q_max vs bias (all packings of this N)
        ref = None
        for m in range(2, m_hi + 1):
            K, se, _ = fit_K(q, f, TWO_PI * m)
            if ref is None:
                ref = (K, se)
            qmax_rows.append(
                dict(
                    n=n,
                    q_max_over_2pi=m,
                    q_max_times_d_small=TWO_PI * m * 2 * bidisperse_radii(2, n, PHI).min(),
                    K=K,
                    K_stderr=se,
                    bias_rel_vs_qmin=(K - ref[0]) / ref[0],
                    bias_in_stderr=(K - ref[0]) / ref[1],
                )
            )
    return dict(phi=PHI, ftol=ftol, by_n={str(k): v for k, v in by_n.items()}, q_max_bias=qmax_rows)


# ----------------------------------------------------------------------------- report
def plot(res, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 3, figsize=(15, 8.5))
    a = res["tolerance"]["rows"]
    ft = [r["ftol"] for r in a]
    x = ax[0, 0]
    x.loglog(
        ft,
        [max(r["dsigma_rel_max"], 1e-17) for r in a],
        "o-",
        label="max |dsigma_g| / mean |sigma_g|",
    )
    x.loglog(ft, [max(r["dK_rel"], 1e-17) for r in a], "s-", label="|dK| / K (ensemble)")
    x.loglog(ft, [max(r["dz_max"], 1e-17) for r in a], "^-", label="max |dz|")
    x.loglog(ft, [r["K_stderr_rel"] for r in a], "k--", label="stat. s.e.(K)/K (same ensemble)")
    x.loglog(ft, ft, ":", color="gray", label="= ftol")
    x.set_xlabel("ftol")
    x.set_ylabel("error vs ftol=1e-13 packing")
    x.legend(fontsize=7)
    x.set_title("(a) error induced by the force tolerance")
    x = ax[0, 1]
    x.semilogx(ft, [r["cpu_s_per_packing"] for r in a], "o-", label="CPU s / packing")
    x.semilogx(ft, [r["wall_s_per_packing"] for r in a], "o--", label="wall s / packing")
    x.set_xlabel("ftol")
    x.set_ylabel("s")
    x.legend(fontsize=8)
    x.set_title(f"(a) time per packing, 2D N={res['tolerance']['n']}")
    x = ax[0, 2]
    b = res["methods"]["rows"]
    tols = sorted({r["ftol"] for r in b})
    w = 0.35
    for k, m in enumerate(("fire", "cg")):
        v = [next(r for r in b if r["method"] == m and r["ftol"] == t) for t in tols]
        x.bar(
            np.arange(len(tols)) + k * w,
            [r["cpu_s_per_packing"] for r in v],
            w,
            label=f"{m} (conv. " + ",".join(f"{r['converged_fraction']:.2f}" for r in v) + ")",
        )
    x.set_xticks(np.arange(len(tols)) + w / 2, [f"{t:g}" for t in tols])
    x.set_xlabel("ftol")
    x.set_ylabel("CPU s / packing")
    x.legend(fontsize=8)
    x.set_title("(b) FIRE vs CG")
    x = ax[1, 0]
    c = res["skin"]["rows"]
    for ad in (True, False):
        v = [r for r in c if r["adaptive"] == ad]
        x.semilogx(
            [r["skin_small_diam"] for r in v],
            [r["cpu_s_per_packing"] for r in v],
            "o-",
            label=f"adaptive={ad}" + (" (labels: final skin chosen)" if ad else ""),
        )
        if ad:
            for r in v:
                x.annotate(
                    f"{np.mean(r['final_skin_small_diam']):.2g}",
                    (r["skin_small_diam"], r["cpu_s_per_packing"]),
                    fontsize=7,
                    textcoords="offset points",
                    xytext=(3, 4),
                )
    x.set_xlabel("base skin (small diameters)")
    x.set_ylabel("CPU s / packing")
    x.legend(fontsize=8)
    x.set_title(f"(c) skin, N={res['skin']['n']}, ftol=1e-10")
    x = ax[1, 1]
    for n, v in res["measurement"]["by_n"].items():
        x.loglog(
            [r["cpu_s"] for r in v["rows"]],
            [r["K_stderr_rel"] for r in v["rows"]],
            "o-",
            label=f"N={n}",
        )
    x.set_xlabel("CPU s (packings + correlation + fit)")
    x.set_ylabel("s.e.(K) / K")
    x.legend(fontsize=8)
    x.set_title("(d) cost of accuracy (P = 2, 4, 8, ...)")
    x = ax[1, 2]
    for n in res["measurement"]["by_n"]:
        v = [r for r in res["measurement"]["q_max_bias"] if str(r["n"]) == n]
        x.errorbar(
            [r["q_max_times_d_small"] for r in v],
            [r["bias_rel_vs_qmin"] for r in v],
            [r["K_stderr"] / v[0]["K"] for r in v],
            fmt="o-",
            capsize=2,
            label=f"N={n}",
        )
    x.axhline(0, color="gray", lw=0.5)
    x.set_xlabel("q_max d_small (q_max = 2pi*2 ... 2pi*12)")
    x.set_ylabel("(K(q_max) - K(4 pi)) / K(4 pi)")
    x.legend(fontsize=8)
    x.set_title("(d) q_max vs bias of K")
    fig.suptitle(
        f"vctg simulator benchmarks (2D, phi={PHI}); shared loaded 2-core box", fontsize=10
    )
    fig.tight_layout()
    save_figure(fig, path, dpi=110)


def report(res):
    print(
        f"\n(a) force tolerance, 2D N={res['tolerance']['n']:d} phi={PHI:.2f}, "
        f"{len(res['tolerance']['seeds']):d} seeds; K_ref = {res['tolerance']['K_ref']:.4g} +- "
        f"{res['tolerance']['K_ref_stderr']:.2g} (ftol 1e-13)"
    )
    print(
        f"{'ftol':>7} {'cpu s':>7} {'wall s':>7} {'ratio':>6} {'iter':>6} {'conv':>5} "
        f"{'max|dz|':>9} {'dsig max':>9} {'|dK|/K':>9} {'se(K)/K':>8} net"
    )
    for r in res["tolerance"]["rows"]:
        print(
            f"{r['ftol']:7.0e} {r['cpu_s_per_packing']:7.3f} {r['wall_s_per_packing']:7.3f} "
            f"{r['cpu_ratio_vs_1e-13']:6.2f} {r['n_iter_mean']:6.0f} "
            f"{r['converged']:2d}/{r['packings']:<2d} {r['dz_max']:9.2g} "
            f"{r['dsigma_rel_max']:9.2g} "
            f"{r['dK_rel']:9.2g} {r['K_stderr_rel']:8.3f} {r['contact_network_changed']}"
        )
    print("\n(b) FIRE vs CG (2D N=512)")
    print(
        f"{'method':>6} {'ftol':>7} {'cpu s':>7} {'ratio':>6} {'iter':>7} {'conv frac':>9} reasons"
    )
    for r in res["methods"]["rows"]:
        print(
            f"{r['method']:>6} {r['ftol']:7.0e} {r['cpu_s_per_packing']:7.3f} "
            f"{r['cpu_ratio_vs_fire']:6.2f} {r['n_iter_mean']:7.0f} {r['converged_fraction']:9.2f} "
            f"{','.join(r['reasons'])}"
        )
    print(f"\n(c) Verlet skin (2D N={res['skin']['n']}, FIRE, ftol 1e-10)")
    print(
        f"{'skin':>5} {'adapt':>5} {'cpu s':>7} {'ratio':>6} {'iter':>6} {'builds':>7} final skin"
    )
    for r in res["skin"]["rows"]:
        print(
            f"{r['skin_small_diam']:5.2f} {str(r['adaptive']):>5} {r['cpu_s_per_packing']:7.3f} "
            f"{r['cpu_ratio_vs_default']:6.2f} {r['n_iter_mean']:6.0f} {r['builds_mean']:7.1f} "
            + " ".join(f"{s:.3g}" for s in r["final_skin_small_diam"])
        )
    print("\n(d) measurement cost (ftol 1e-10): P packings -> CPU s -> s.e.(K)/K")
    for n, v in res["measurement"]["by_n"].items():
        print(
            f"  N={n}: {v['cpu_s_per_packing']:.2f} CPU s/packing "
            f"(+{v['corr_cpu_s_per_packing']:.3f} "
            f"correlation), q_max={v['q_max'] / TWO_PI:.0f}*2pi; 1% s.e. needs ~"
            f"{v['packings_for_1pct_stderr']:.0f} packings, ~{v['cpu_s_for_1pct_stderr']:.0f} CPU s"
        )
        for r in v["rows"]:
            sc = r["K_scatter_over_groups"]
            print(
                f"     P={r['P']:3d} cpu={r['cpu_s']:7.2f}s K={r['K']:.4g} "
                f"se/K={r['K_stderr_rel']:.3f}"
                + (f" scatter/K={sc / r['K']:.3f} ({r['groups']} groups)" if sc else "")
            )
    print("  q_max vs bias of K (relative to q_max = 4 pi):")
    for r in res["measurement"]["q_max_bias"]:
        print(
            f"     N={r['n']:5d} q_max={r['q_max_over_2pi']:2d}*2pi (q "
            f"d_s={r['q_max_times_d_small']:.2f}) "
            f"K={r['K']:.4g}+-{r['K_stderr']:.2g} bias={r['bias_rel_vs_qmin']:+.3f} "
            f"({r['bias_in_stderr']:+.1f} s.e.)"
        )


def main(argv=None):
    global SMOKE
    a = benchmark_parser(__doc__, OUT).parse_args(argv)
    out_dir = a.out
    SMOKE = a.quick and a.smoke
    if a.replot:
        suf = "_quick" if a.quick else ""
        with open(os.path.join(out_dir, f"bench_simulator{suf}.json")) as fh:
            res = json.load(fh)
        report(res)
        plot(res, os.path.join(out_dir, f"bench_simulator{suf}.png"))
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
    tol, raw = part_tolerance(a.quick)
    res["tolerance"] = tol
    print(f"(a) done {_since(t0)[0]:.0f}s", flush=True)
    # FIRE runs of (a) reused in (b) at the tolerances both use (same seeds, same protocol)
    cache = {t: {r["seed"]: r for r in rr} for t, rr in raw.items()}
    res["methods"] = part_methods(a.quick, cache)
    print(f"(b) done {_since(t0)[0]:.0f}s", flush=True)
    res["skin"] = part_skin(a.quick)
    print(f"(c) done {_since(t0)[0]:.0f}s", flush=True)
    res["measurement"] = part_measurement(a.quick)
    wall, cpu = _since(t0)
    res["machine"]["loadavg_end"] = list(os.getloadavg())
    res["total_wall_s"], res["total_cpu_s"] = wall, cpu
    report(res)
    print(f"\ntotal: wall {wall:.0f} s, CPU {cpu:.0f} s")
    suf = "_quick" if a.quick else ""
    write_result(os.path.join(out_dir, f"bench_simulator{suf}.json"), res, __file__, a)
    plot(res, os.path.join(out_dir, f"bench_simulator{suf}.png"))


if __name__ == "__main__":
    main()
