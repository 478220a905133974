"""Theory kernels: cold derivation + generation cost, evaluation speed and accuracy.

Side by side in one run:

1. Cold cost: derive + generate the 3D general (21-parameter) correlator and Green's
   function with an empty kernel cache, and the warm (cached) cost in the same process.
2. Evaluation of all components at 10^6 q-points: generated kernels vs the baseline,
   batched ``numpy.linalg.solve`` on the gauge-free projector (same formula, no codegen).
   The routes run interleaved, one call each per round, ``--repeat`` rounds; the JSON keeps
   the minimum wall and CPU (process) time per route and the load average before/after,
   since the machine is shared: ratios come from the same rounds, never across runs.
3. Time vs error near the coordinate planes and axes (distance 1e-1 ... 1e-12, and on
   them): generated closed form, generated projector, numerical gauge-fixed Morera and
   Maxwell ``B(q)^{-1}``, the numpy projector baseline, against an mpmath (50 digits)
   evaluation of the projector formula.  Error = max_ab |dC_ab| / max_ab |C_ab| per q.

Usage: ``python benchmarks/bench_theory.py [--quick] [--replot] [--readme] [--out DIR]``;
writes ``benchmarks/results/bench_theory[_quick].json`` and ``.png``.
"""

from __future__ import annotations

import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import mpmath as mp
import numpy as np
import sympy as sp

from vctg_sim.benchmarking import benchmark_parser, replace_block, save_figure, write_result
from vctg_theory.stable import divergence_operator

RESULTS = Path(__file__).resolve().parent / "results"
README = RESULTS.parent.parent / "README.md"


def interleaved(fns: dict, repeat: int):
    """Each callable once per round, ``repeat`` rounds, so a change of the machine's load
    hits every route alike: ``(min wall s, min CPU s, last output)`` per route."""
    wall, cpu, out = {k: [] for k in fns}, {k: [] for k in fns}, {}
    for _ in range(repeat):
        for k, f in fns.items():
            t, c = time.perf_counter(), time.process_time()
            out[k] = f()
            cpu[k].append(time.process_time() - c)
            wall[k].append(time.perf_counter() - t)
            out[k] = out[k] if k in KEEP else None
    return {k: min(v) for k, v in wall.items()}, {k: min(v) for k, v in cpu.items()}, out


KEEP = ("correlator kernel", "correlator baseline", "green kernel", "green baseline")


def baseline_projector(q, W):
    """Batched numpy.linalg on C = W - W T^T (T W T^T)^{-1} T W."""
    T = divergence_operator(q)
    V = np.einsum("ab,nlb->nal", W, T)
    K = np.einsum("nla,nam->nlm", T, V)
    X = np.linalg.solve(K, np.swapaxes(V, 1, 2))
    return W - np.einsum("nal,nlb->nab", V, X)


def baseline_green(q, W):
    T = divergence_operator(q)
    V = np.einsum("ab,nlb->nal", W, T)
    K = np.einsum("nla,nam->nlm", T, V)
    return 1j * np.swapaxes(np.linalg.solve(K, np.swapaxes(V, 1, 2)), 1, 2)


def gauge_fixed_numeric(gauge):
    from vctg_theory.potentials import potential_map, q_symbols

    qs = q_symbols(3)
    Asym = potential_map(3, gauge)
    fns = {
        (a, i): sp.lambdify([qs], Asym[a, i], "numpy")
        for a in range(6)
        for i in range(3)
        if Asym[a, i] != 0
    }

    def run(q, W):
        M = np.linalg.inv(W)
        A = np.zeros((q.shape[0], 6, 3))  # [N, 6, 3]
        for (a, i), f in fns.items():
            A[:, a, i] = f(tuple(q.T))
        B = np.einsum("nai,ab,nbj->nij", A, M, A)
        with np.errstate(all="ignore"):
            try:
                Binv = np.linalg.inv(B)
            except np.linalg.LinAlgError:
                Binv = np.full_like(B, np.nan)
        return np.einsum("nai,nij,nbj->nab", A, Binv, A)

    return run


def mp_projector(q, W, dps=50):
    mp.mp.dps = dps
    Wm = mp.matrix(W.tolist())
    out = np.empty((q.shape[0], 6, 6))
    for s, qq in enumerate(q):
        T = mp.matrix(divergence_operator(qq[None])[0].tolist())
        V = Wm * T.T
        C = Wm - V * mp.inverse(T * V) * V.T
        out[s] = np.array(C.tolist(), dtype=float)
    return out


def rel_error(C, ref):
    num = np.nanmax(np.abs(C - ref), axis=(-2, -1))
    num = np.where(np.all(np.isfinite(C), axis=(-2, -1)), num, np.inf)
    return num / np.max(np.abs(ref), axis=(-2, -1))


def near_planes(rng, n, delta):
    """Half the points within ``delta`` of a coordinate plane, half of an axis."""
    u = rng.uniform(0.3, 1.0, size=(n, 3)) * rng.choice([-1, 1], size=(n, 3))
    k = n // 2
    u[:k, 2] = delta * rng.choice([-1, 1], size=k)  # near plane qz = 0
    u[k:, 1:] = delta * rng.choice([-1, 1], size=(n - k, 2))  # near the x axis
    return u


def main(argv=None):
    ap = benchmark_parser(__doc__, RESULTS, quick="fewer points (CI-sized run)", readme=README)
    ap.add_argument(
        "--repeat", type=int, default=5, help="interleaved rounds of the 10^6-point timing"
    )
    args = ap.parse_args(argv)
    stem = args.out / ("bench_theory" + ("_quick" if args.quick else ""))
    if args.readme:
        readme_block(json.loads((args.out / "bench_theory.json").read_text()), args.readme_file)
        return
    if args.replot:
        plot(json.loads(stem.with_suffix(".json").read_text()), stem.with_suffix(".png"))
        return
    n_eval = 10**5 if args.quick else 10**6
    n_acc = 40 if args.quick else 200
    if args.quick and args.smoke:
        n_eval, n_acc, args.repeat = 10**4, 10, 1
    rng = np.random.default_rng(0)
    report = {
        "machine": f"{platform.machine()} {os.cpu_count()} cores, {platform.python_version()}",
        "note": "wall times on a shared 2-core machine; ratios measured in the same run",
        "n_eval": n_eval,
    }

    # 1. cold derivation + generation, then warm
    import vctg_theory.codegen as cg

    with tempfile.TemporaryDirectory() as tmp:
        os.environ["VCTG_CACHE_DIR"] = tmp
        cg._MEMO.clear()
        from vctg_theory import correlator, green, moduli

        m = moduli("general", 3)
        S = np.eye(6) * [1.0, 1.2, 0.9, 0.4, 0.5, 0.45]
        A = rng.normal(size=(6, 6)) * 0.1
        S = S + A @ A.T  # W, symmetric positive definite
        vals = {
            f"L{a + 1}{b + 1}": S[a, b] * (1 if b < 3 else 2) for a in range(6) for b in range(a, 6)
        }
        q3 = rng.normal(size=(3, 3))
        cold = {}
        for what, make in (("correlator", correlator), ("green", green)):
            t = time.perf_counter()
            k = make(m)
            k(q3, **vals)
            cold[what] = time.perf_counter() - t
            cg._MEMO.clear()
            t = time.perf_counter()
            make(m)(q3, **vals)
            cold[what + "_second_use_new_process_equiv"] = time.perf_counter() - t
        report["cold_generation_s"] = cold
        print("cold derive+generate (3D general):", {k: f"{v:.3f}s" for k, v in cold.items()})

        # 2. evaluation at n_eval points
        q = rng.normal(size=(n_eval, 3))
        Ck, Gk = correlator(m), green(m)
        Ck(q3, **vals), Gk(q3, **vals)
        iso = moduli("isotropic", 3)
        Ci = correlator(iso)
        Ci(q3, lam=2.0, mu=1.0)
        S_iso = iso.effective_compliance(lam=2.0, mu=1.0)
        routes = {
            "correlator kernel": lambda: Ck(q, **vals),
            "correlator baseline": lambda: baseline_projector(q, S),
            "green kernel": lambda: Gk(q, **vals),
            "green baseline": lambda: baseline_green(q, S),
            "isotropic closed kernel": lambda: Ci(q, lam=2.0, mu=1.0),
            "isotropic baseline": lambda: baseline_projector(q, S_iso),
        }
        load_before = os.getloadavg()
        wall, cpu, out = interleaved(routes, repeat=args.repeat)
        load_after = os.getloadavg()
        Cout, Cb, Gout, Gb = (out[k] for k in KEEP)
        ev = {
            "repeat": args.repeat,
            "timing": "routes interleaved round by round; min over rounds",
            "load_avg_1_5_15_before": load_before,
            "load_avg_1_5_15_after": load_after,
            "correlator_kernel_s": wall["correlator kernel"],
            "correlator_baseline_s": wall["correlator baseline"],
            "correlator_speedup": wall["correlator baseline"] / wall["correlator kernel"],
            "green_kernel_s": wall["green kernel"],
            "green_baseline_s": wall["green baseline"],
            "green_speedup": wall["green baseline"] / wall["green kernel"],
            "isotropic_closed_kernel_s": wall["isotropic closed kernel"],
            "isotropic_baseline_s": wall["isotropic baseline"],
            "isotropic_speedup": wall["isotropic baseline"] / wall["isotropic closed kernel"],
            "cpu_s": cpu,
            "cpu_speedup": {
                w: cpu[f"{w} baseline"]
                / cpu[f"{w} kernel" if w != "isotropic" else "isotropic closed kernel"]
                for w in ("correlator", "green", "isotropic")
            },
            "max_abs_diff_C": float(np.abs(Cout - Cb).max()),
            "max_abs_diff_G": float(np.abs(Gout - Gb).max()),
            # per q: max_ab |kernel - baseline| / max_ab |baseline|
            "max_rel_diff_C": float(rel_error(Cout, Cb).max()),
            "max_rel_diff_G": float(rel_error(Gout, Gb).max()),
        }
        del Cout, Cb, Gout, Gb, out
        report["evaluation"] = ev
        print(
            f"evaluation at {n_eval} q-points:",
            {k: (f"{v:.3g}" if isinstance(v, float) else v) for k, v in ev.items()},
        )

        # 3. time vs error near coordinate planes/axes
        classes = {
            "isotropic": (iso, dict(lam=2.0, mu=1.0)),
            "cubic": (moduli("cubic", 3), dict(L11=3.0, L12=1.2, L44=1.5)),
            "general": (m, vals),
        }
        deltas = [1e-1, 1e-2, 1e-4, 1e-6, 1e-8, 1e-10, 1e-12, 0.0]
        methods = [
            "generated (auto)",
            "generated projector",
            "numpy projector",
            "Morera B^-1 numeric",
            "Maxwell B^-1 numeric",
        ]
        morera, maxwell = gauge_fixed_numeric("morera"), gauge_fixed_numeric("maxwell")
        acc = {}
        for cname, (mc, v) in classes.items():
            W = mc.effective_compliance(**v)
            auto, proj = correlator(mc), correlator(mc, form="projector")
            auto(q3, **v), proj(q3, **v)
            fns = {
                "generated (auto)": lambda qq, auto=auto, v=v: auto(qq, **v),
                "generated projector": lambda qq, proj=proj, v=v: proj(qq, **v),
                "numpy projector": lambda qq, W=W: baseline_projector(qq, W),
                "Morera B^-1 numeric": lambda qq, W=W: morera(qq, W),
                "Maxwell B^-1 numeric": lambda qq, W=W: maxwell(qq, W),
            }
            qbig = rng.normal(size=(n_eval // 10, 3))
            times = {
                k: t * 10
                for k, t in interleaved(  # per n_eval points
                    {k: (lambda f=f, qbig=qbig: f(qbig)) for k, f in fns.items()}, repeat=2
                )[0].items()
            }
            rows = {}
            for d in deltas:
                qq = near_planes(rng, n_acc, d)
                ref = mp_projector(qq, W)
                rows[repr(d)] = {k: float(np.max(rel_error(f(qq), ref))) for k, f in fns.items()}
            acc[cname] = {
                "time_per_n_eval_s": times,
                "max_rel_error_by_distance": rows,
                "auto_form": auto.form,
            }
            print(f"[{cname}] auto form = {auto.form}")
            for k in methods:
                errs = " ".join(f"{rows[repr(d)][k]:.1e}" for d in deltas)
                print(f"  {k:22s} t={times[k]:.3f}s  err(d={deltas}) = {errs}")
        report["accuracy"] = acc
        report["deltas"] = deltas

        # 4. nu -> 1/2: lambda/mu = 1 ... 1e9 (3D), error vs mpmath per evaluation route
        from vctg_theory.stable import stable_correlator
        from vctg_theory.voigt import R_weights

        ratios = [1e0, 1e2, 1e3, 1e4, 1e6, 1e9]
        nu_rows = {}
        qq = rng.normal(size=(n_acc // 2, 3))
        for r in ratios:
            W = iso.effective_compliance(lam=r, mu=1.0) + 0.05 * np.diag(
                [1, 2, 3, 1, 2, 3]
            )  # not isotropic
            gv = {
                f"L{a + 1}{b + 1}": W[a, b] * R_weights(3)[b] for a in range(6) for b in range(a, 6)
            }
            ref = mp_projector(qq, W, dps=60)
            kg = correlator(m)
            kg._build()
            raw = kg._fn(qq, *[gv[p] for p in m.params])  # generated projector, no hand-over
            auto_out = kg(qq, **gv)
            M = np.linalg.inv(W)
            iso_closed = correlator(iso)(qq, lam=r, mu=1.0)
            iso_ref = mp_projector(qq, iso.effective_compliance(lam=r, mu=1.0), dps=60)
            nu_rows[repr(r)] = {
                "cond_W": float(np.linalg.cond(W)),
                "general: generated projector (no hand-over)": float(np.max(rel_error(raw, ref))),
                "general: stable M-route": float(
                    np.max(rel_error(stable_correlator(qq, 0.5 * (M + M.T)), ref))
                ),
                "general: correlator() as called": float(np.max(rel_error(auto_out, ref))),
                "general: correlator() method": kg.last_method,
                "general: reported error bound": kg.last_error_bound,
                "isotropic: closed form": float(np.max(rel_error(iso_closed, iso_ref))),
            }
        report["nu_to_half"] = nu_rows
        print("nu -> 1/2 (3D), max rel. error vs mpmath:")
        for r, row in nu_rows.items():
            print(
                f"  lam/mu={float(r):.0e}: "
                + ", ".join(
                    f"{k}={v:.1e}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()
                )
            )
        os.environ.pop("VCTG_CACHE_DIR")

    write_result(stem.with_suffix(".json"), report, __file__, args)
    plot(report, stem.with_suffix(".png"))
    print("wrote", stem.with_suffix(".json"), stem.with_suffix(".png"))


def readme_block(report, path) -> None:
    """The README's kernel timing sentence, copied from ``bench_theory.json``, into the
    marked block of ``path``."""
    e, c = report["evaluation"], report["cold_generation_s"]
    la = f"{e['load_avg_1_5_15_before'][0]:.1f}-{e['load_avg_1_5_15_after'][0]:.1f}"
    text = (
        f"{report['n_eval']:.0e} q-points, 3D general 21-parameter class, routes interleaved over "
        f"{e['repeat']} rounds (minimum), load average {la}: the generated correlator and Green's "
        "function "
        f"kernels take {e['correlator_kernel_s']:.2f} s and {e['green_kernel_s']:.2f} s, "
        f"{e['correlator_speedup']:.1f}x and {e['green_speedup']:.1f}x faster than batched numpy "
        "on the "
        f"gauge-free projector (CPU {e['cpu_speedup']['correlator']:.1f}x, "
        f"{e['cpu_speedup']['green']:.1f}x; "
        f"agreeing to {e['max_rel_diff_C']:.1e} / {e['max_rel_diff_G']:.1e} relative); the "
        "isotropic closed "
        f"form {e['isotropic_speedup']:.1f}x. Cold derive + generate: correlator "
        f"{c['correlator']:.2f} s, "
        f"Green's function {c['green']:.2f} s. (From `benchmarks/results/bench_theory.json`.)"
    )
    replace_block(path, "<!-- bench_theory:begin -->", "<!-- bench_theory:end -->", text)
    print(f"{path}: bench_theory block")


def plot(report, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    acc = report["accuracy"]
    fig, axes = plt.subplots(2, len(acc) + 1, figsize=(5 * (len(acc) + 1), 8.5))
    nu = report.get("nu_to_half", {})
    ax = axes[0, -1]
    if nu:
        rs = [float(r) for r in nu]
        for key in next(iter(nu.values())):
            if key.startswith(
                ("general: generated", "general: stable", "general: correlator() as", "isotropic")
            ):
                ax.loglog(rs, [max(nu[r][key], 1e-17) for r in nu], "o-", label=key)
        ax.loglog(
            rs,
            [nu[r]["general: reported error bound"] for r in nu],
            "k--",
            lw=1,
            label="reported bound",
        )
        ax.axhline(1e-12, color="k", ls=":", lw=1)
        ax.set_xlabel("lambda / mu  (nu -> 1/2)")
        ax.set_ylabel("max rel. error vs mpmath")
        ax.set_title("3D: near incompressibility")
        ax.legend(fontsize=7)
    axes[1, -1].axis("off")
    deltas = report["deltas"]
    xs = [d if d > 0 else 1e-14 for d in deltas]
    for col, (cname, res) in enumerate(acc.items()):
        ax = axes[0, col]
        for meth in res["time_per_n_eval_s"]:
            # JSON has no NaN: a failed route's error is null
            errs = [res["max_rel_error_by_distance"][repr(d)][meth] for d in deltas]
            errs = [np.nan if e is None else max(e, 1e-17) for e in errs]
            errs = [min(e, 1e3) for e in errs]
            ax.loglog(xs, errs, "o-", label=meth)
        ax.axhline(1e-12, color="k", ls=":", lw=1)
        ax.set_xlabel("distance from coordinate plane/axis (1e-14 = on it)")
        ax.set_ylabel("max rel. error vs mpmath (clipped at 1e3)")
        ax.set_title(f"3D {cname}: accuracy near degenerate gauges")
        ax.legend(fontsize=7)
        ax = axes[1, col]
        for meth, t in res["time_per_n_eval_s"].items():
            e = [res["max_rel_error_by_distance"][repr(d)][meth] for d in deltas]
            worst = np.nanmax([np.nan if x is None else x for x in e])
            ax.loglog([t], [min(max(worst, 1e-17), 1e3)], "o", ms=9, label=meth)
        ax.axhline(1e-12, color="k", ls=":", lw=1)
        ax.set_xlabel(f"time per {report['n_eval']:.0e} q-points [s]")
        ax.set_ylabel("worst rel. error over all distances")
        ax.set_title("time vs error")
        ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)


if __name__ == "__main__":
    sys.exit(main())
