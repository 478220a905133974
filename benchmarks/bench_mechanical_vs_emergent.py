"""Benchmark: mechanical (Hessian) moduli beside the emergent moduli over a phi series
, 2D and 3D, on the same packings.

Every state is a scene run through :func:`vctg_sim.scene.run.run_scene` with
``measure = [..., "hessian"]`` -- the one pipeline: the mechanical moduli
(:mod:`vctg_sim.scene.mechanics`, stress-response and energy tensors, the cell-stability
inclusion rule) and the emergent ``K, nu`` of the fit (2D: correlations jointly with the
point-force response, which alone identifies ``nu``; 3D: correlations) come from the same
packings.  The scenes are the paper scenes (``vctg_sim/scenes/paper/``) resized as
``benchmarks/reproduce_paper.py`` does (same nominal ``phi = N A_G``, seeds, protocol), plus
states nearer ``phi_J`` built from the same templates.  An ensemble that
``reproduce_paper.py`` already jammed with identical jamming parameters is copied, not
re-jammed (the packings are deterministic in the seed; ``make_ensemble`` re-checks them).

Compared (dimensionless only; the emergent ``K`` is a stress-fluctuation amplitude in
``eps^2``, the mechanical ``K`` a stiffness in ``eps/L^d``): the paper's ``nu = lam/(2(lam+mu))``
and ``G/B = mu/(lam + 2 mu/d)`` of each, and the phi-dependence of ``K`` normalised at the
densest state, ``K(phi)/K(phi_ref)`` (mechanical: stress-response ``K`` from the Lame
constants; emergent: the fitted ``K``), beside ``P(phi)/P(phi_ref)``.

    python benchmarks/bench_mechanical_vs_emergent.py [--quick] [--workers 2] [--replot]

Writes benchmarks/results/mechanical_vs_emergent[_quick].json, .md and .png.
"""

from __future__ import annotations

import json
import math
import os
import platform
import shutil
import sys
import time
import tomllib
from pathlib import Path

import numpy as np

from vctg_sim.benchmarking import benchmark_parser, repo_path, save_figure, write_result
from vctg_sim.mechanics.moduli_ensemble import INCLUSION_RULE
from vctg_sim.scene.run import ENSEMBLE_SUBDIR, parse_scene, run_scene
from vctg_theory.fileio import atomic_write_text, write_json

HERE = Path(__file__).resolve().parent
OUT = RESULTS = HERE / "results"
WORK = HERE / "work"
PAPER_SCENES = HERE.parent / "vctg_sim" / "scenes" / "paper"
PHI_J = {2: 0.84, 3: 0.64}
#: (template scene, nominal phi): the paper states are N_paper A_G of their rows
STATES = {
    2: [
        ("2d_AG1.07e-4.toml", 0.845),
        ("2d_AG1.04e-4.toml", None),
        ("2d_AG1.05e-4.toml", None),
        ("2d_AG1.06e-4.toml", None),
        ("2d_AG1.07e-4.toml", None),
    ],
    3: [
        ("3d_AG2.44e-5.toml", 0.65),
        ("3d_AG2.44e-5.toml", None),
        ("3d_AG2.56e-5.toml", 0.675),
        ("3d_AG2.56e-5.toml", None),
    ],
}
QUICK_STATES = {
    2: [("2d_AG1.07e-4.toml", 0.85), ("2d_AG1.07e-4.toml", None)],
    3: [("3d_AG2.44e-5.toml", 0.655), ("3d_AG2.56e-5.toml", None)],
}


def state_scene(template: str, phi_nom, n: int, packings: int, centres: int, workers: int):
    """The template paper scene at ``n`` grains (same nominal phi unless ``phi_nom`` is
    given), with ``"hessian"`` (and in 2D ``"response"``) added to ``measure``, ``centres``
    response centres per packing; validated by :func:`parse_scene`."""
    path = PAPER_SCENES / template
    d = tomllib.loads(path.read_text())
    n_tpl = d["n"]
    paper_phi = n_tpl * d["A_G"] if "A_G" in d else d["phi"]
    phi = paper_phi if phi_nom is None else float(phi_nom)
    if "A_G" in d:  # keep the template's variable, so that its ensembles can be reused
        d["A_G"] = phi / n
    else:
        d["phi"] = phi
    extra = (
        ["response"] if d["dim"] == 2 and "response" not in d["measure"] else []
    )  # 2D nu needs it
    d.update(
        n=n,
        packings=packings,
        measure=list(d["measure"]) + extra + ["hessian"],
        workers=workers,
        name=d["name"] if phi_nom is None else f"{d['dim']}d-phi{phi:.4g}",
    )
    d.pop("q_max", None)  # the default rule at this n
    if "response" in d["measure"]:
        d["response"] = {**d.get("response", {}), "max_centres": centres}
    return parse_scene(d, source=str(path)), phi_nom is None


def reuse_ensemble(scene, dest: Path) -> str | None:
    """Copy an ensemble of ``benchmarks/work`` with this scene's jamming parameters into
    ``dest/ensemble`` (if ``dest`` has none); returns the source folder or None."""
    if (dest / ENSEMBLE_SUBDIR).exists():
        return None
    want = {
        "A_G": scene.A_G,
        "dim": scene.dim,
        "ftol": scene.ftol,
        "method": scene.method,
        "n": scene.n,
        "phi": scene.phi,
    }
    for man in sorted(WORK.glob(f"*/{ENSEMBLE_SUBDIR}/manifest.json")):
        if dest in man.parents:
            continue
        m = json.loads(man.read_text())
        if (
            m.get("jam_params") == want
            and m.get("base_seed") == scene.seed
            and m.get("n_packings", 0) >= scene.packings
        ):
            dest.mkdir(parents=True, exist_ok=True)
            shutil.copytree(man.parent, dest / ENSEMBLE_SUBDIR)
            return repo_path(man.parent)
    return None


def _mean_sem(st):
    return None if st is None else [st["mean"], st["sem"]]


def state_row(scene, is_paper, res: dict, reused) -> dict:
    mech = res["mechanics"]
    inc = mech["included"] or {}
    sr, en = inc.get("stress_response", {}), inc.get("energy", {})
    em = mech["emergent"]
    e = res["ensemble"]
    fit = res["fit"]
    return {
        "scene": scene.name,
        "dim": scene.dim,
        "n": scene.n,
        "packings": res["n_packings"],
        "paper_state": is_paper,
        "phi_nominal": scene.phi_nominal,
        "phi": _mean_sem(e["phi"]),
        "z_minus_ziso": _mean_sem(e["z_minus_ziso"]),
        "pressure": _mean_sem(e["pressure"]),
        "measure": list(scene.measure),
        "included": mech["n_included"],
        "excluded": mech["excluded"],
        "mech_stress_response": {
            k: _mean_sem(sr.get(k))
            for k in (
                "nu_paper",
                "shear_over_bulk",
                "poisson_standard",
                "K_paper",
                "K_over_P",
                "bulk",
                "shear",
                "anisotropy",
            )
        },
        "mech_energy": {
            k: _mean_sem(en.get(k)) for k in ("nu_paper", "shear_over_bulk", "K_paper")
        },
        "mech_all_solved_nu": _mean_sem(
            (mech["all_solved"] or {}).get("stress_response", {}).get("nu_paper")
        ),
        "emergent": em,
        "fit_error": fit.get("error"),
        "objective": None if fit.get("error") else fit["fits"][fit["selected"]]["objective"],
        "shortfall": res["shortfall"],
        "ensemble_reused_from": reused,
        "timings_s": res["timings_s"],
    }


def add_ratios(rows: list) -> None:
    """``K/K(ref)`` and ``P/P(ref)`` per dim, ``ref`` the densest state (in place)."""
    for d in (2, 3):
        rs = [r for r in rows if r["dim"] == d]
        if not rs:
            continue
        ref = max(rs, key=lambda r: r["phi_nominal"])
        km0 = ref["mech_stress_response"]["K_paper"]
        ke0 = ref["emergent"]["K"]["value"] if ref["emergent"] else None
        for r in rs:
            km = r["mech_stress_response"]["K_paper"]
            r["K_mech_ratio"] = km[0] / km0[0] if km and km0 else None
            r["K_emergent_ratio"] = (
                r["emergent"]["K"]["value"] / ke0 if r["emergent"] and ke0 else None
            )
            r["P_ratio"] = r["pressure"][0] / ref["pressure"][0]
            r["ref_scene"] = ref["scene"]


def _z(a, ea, b, eb):
    """|a - b| in units of the combined error (None without both errors)."""
    if ea is None or eb is None or not (math.isfinite(ea) and math.isfinite(eb)) or ea + eb == 0:
        return None
    return abs(a - b) / math.hypot(ea, eb)


def verdicts(rows: list) -> list:
    """Plain statements computed from the table: what agrees and what does not."""
    out = []
    for d in (2, 3):
        rs = sorted(
            [r for r in rows if r["dim"] == d and r["emergent"]], key=lambda r: r["phi_nominal"]
        )
        ident = [r for r in rs if r["emergent"]["nu"]["identified"]]
        mnu = [r["mech_stress_response"]["nu_paper"] for r in rs]
        if mnu and all(m is not None for m in mnu):
            out.append(
                f"- {d}D mechanical ν (stress response) runs from {mnu[0][0]:.3f} at φ_nom = "
                f"{rs[0]['phi_nominal']:.4g} to {mnu[-1][0]:.3f} at {rs[-1]['phi_nominal']:.4g}: "
                f"below 1/2 at every state, {'falling' if mnu[-1][0] < mnu[0][0] else 'rising'} "
                "with φ "
                f"(G/B from {rs[0]['mech_stress_response']['shear_over_bulk'][0]:.3f} to "
                f"{rs[-1]['mech_stress_response']['shear_over_bulk'][0]:.3f})."
            )
        n_agree = 0
        for r in ident:
            e, m = r["emergent"]["nu"], r["mech_stress_response"]["nu_paper"]
            if m is None:
                continue
            ci = e.get("ci68")
            z = _z(e["value"], e.get("stderr"), m[0], m[1])
            if ci:
                inside = ci[0] <= m[0] <= ci[1]
                txt = (
                    f"the mechanical {m[0]:.3f} is {'inside' if inside else 'outside'} the "
                    "emergent "
                    f"68 % profile interval [{ci[0]:.3f}, {ci[1]:.3f}]"
                )
                agree = inside
            else:
                txt = f"mechanical {m[0]:.3f} ± {m[1]:.2g}" + (
                    "" if z is None else f" ({z:.1f} σ apart)"
                )
                agree = z is not None and z < 2
                txt += "; consistent within 2σ" if agree else "; not consistent (≥ 2σ)"
            err = "" if e.get("stderr") is None else f" ± {e['stderr']:.2g}"
            n_agree += bool(agree)
            out.append(
                f"- {d}D φ_nom = {r['phi_nominal']:.4g}: emergent ν = {e['value']:.3f}{err}; {txt} "
                "→ "
                f"ν {'agrees' if agree else 'does not agree'}."
            )
        if ident:
            at_bound = sum(
                1 for r in ident if (r["emergent"]["nu"].get("ci68") or [0, 0])[1] >= 0.5
            )
            mech = [r["mech_stress_response"]["nu_paper"][0] for r in ident]
            emer = [r["emergent"]["nu"]["value"] for r in ident]

            def trend(v):
                v = np.round(v, 3)  # the bound 1/2 is reached to ~1e-10
                dv = np.diff(v)
                return (
                    f"stays at {v[0]:.3g}"
                    if np.all(dv == 0)
                    else "falls monotonically"
                    if np.all(dv < 0)
                    else "rises monotonically"
                    if np.all(dv > 0)
                    else "is not monotonic"
                )

            out.append(
                f"- **{d}D ν in sum: agrees at {n_agree} of {len(ident)} states**; the emergent ν "
                "reaches "
                f"the bound 1/2 at {at_bound} of them (G/B = 0). With φ the mechanical ν "
                f"{trend(mech)}, the emergent ν {trend(emer)}."
            )
        if rs and not ident:
            out.append(
                f"- {d}D: the emergent ν is not identified at any state (correlations alone fix K "
                "only in 2D): no ν comparison."
            )
        kr = [
            (r["phi_nominal"], r["K_mech_ratio"], r["K_emergent_ratio"], r["P_ratio"])
            for r in rs
            if r["K_mech_ratio"] is not None and r["K_emergent_ratio"] is not None
        ]
        if len(kr) >= 2:
            phi, km, ke, pr = min(kr)

            def closest(v, pr=pr):
                return min(
                    (("P", pr), ("P²", pr**2), ("P^0.5", pr**0.5)),
                    key=lambda c: abs(math.log(v / c[1])),
                )[0]

            out.append(
                f"- {d}D φ-dependence of K, normalised at the densest state: at φ_nom = {phi:.4g} "
                f"mechanical K/K_ref = {km:.3f}, emergent K/K_ref = {ke:.3f} (P/P_ref = {pr:.3f}, "
                f"P² ratio {pr**2:.3f}). The two K do "
                f"{'not ' if not 0.8 < ke / km < 1.25 else ''}scale alike (emergent/mechanical = "
                f"{ke / km:.2f}); the mechanical K is closest to {closest(km)}, the emergent K to "
                f"{closest(ke)}."
            )
        unst = [
            (r["phi_nominal"], r["excluded"]["cell_unstable"], r["packings"])
            for r in rows
            if r["dim"] == d
        ]
        if unst:
            out.append(
                f"- {d}D packings excluded as cell-unstable (rule of "
                "vctg_sim.mechanics.moduli_ensemble): "
                + ", ".join(f"{u[1]}/{u[2]} at {u[0]:.4g}" for u in unst)
                + "."
            )
    return out


def _fmt(v, nd=3):
    if v is None:
        return "—"
    if isinstance(v, (list, tuple)):
        m, s = v
        if m is None:
            return "—"
        return f"{m:.{nd}g}" + ("" if s is None or not math.isfinite(s) else f" ± {s:.2g}")
    return f"{v:.{nd}g}"


def _fmt_em(e, key):
    if e is None:
        return "—"
    x = e[key]
    if not x.get("identified", True):
        return "n.i."
    v = 0.0 if abs(x["value"]) < 1e-9 else x["value"]  # G/B at nu = 1/2 (clipped)
    t = f"{v:.3g}" + ("" if x.get("stderr") is None else f" ± {x['stderr']:.2g}")
    if x.get("ci68"):
        t += f" [{x['ci68'][0]:.3g}, {x['ci68'][1]:.3g}]"
    return t


def write_markdown(path: Path, res: dict) -> None:
    L = [
        f"# Mechanical vs emergent moduli over a φ series (`{res['tag']}`)\n",
        "`benchmarks/bench_mechanical_vs_emergent.py"
        + (" --quick" if res["quick"] else "")
        + "`: every row "
        'is a scene (`vctg_sim/scenes/paper/` template, resized; `measure` + `"hessian"`) run by '
        "`vctg_sim.scene.run.run_scene`, so the mechanical and the emergent moduli come from the "
        "**same packings**. "
        "Mechanical: the Hessian elastic tensor of each packing's fixed cell, **stress-response "
        "moduli** "
        "(strain, re-minimise, measure the stress), averaged over the packings the stated rule "
        "includes "
        f"({res['rule']}); energy-moduli ν in its own column. Emergent: the isotropic fit "
        "(2D: correlations jointly with the point-force response; 3D: correlations). ν = "
        "λ/(2(λ+μ)) for both "
        "(the paper's variable; not the 2D Poisson ratio); G/B = μ/(λ+2μ/d), emergent from its ν. "
        "K/K_ref: K over its value at the densest state of the same dimension (mechanical K from "
        "the Lamé "
        "constants, emergent K fitted; their units differ, ε/L^d vs ε², so only ratios compare). "
        "n.i.: not identified by the data.\n",
        "| dim | φ_nom | N × packings (incl.) | φ | z − z_iso | P (ε/L^d) | ν mech (stress resp.) "
        "| "
        "ν mech (energy) | ν emergent | G/B mech | G/B emergent | K/K_ref mech | K/K_ref emergent "
        "| "
        "P/P_ref | 2D/3D Poisson mech |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in res["rows"]:
        m = r["mech_stress_response"]
        L.append(
            f"| {r['dim']} | {r['phi_nominal']:.4g}{' (paper)' if r['paper_state'] else ''} | "
            f"{r['n']} × {r['packings']} ({r['included']}) | {_fmt(r['phi'], 4)} | "
            f"{_fmt(r['z_minus_ziso'])} | {_fmt(r['pressure'])} | {_fmt(m['nu_paper'])} | "
            f"{_fmt(r['mech_energy']['nu_paper'])} | {_fmt_em(r['emergent'], 'nu')} | "
            f"{_fmt(m['shear_over_bulk'])} | {_fmt_em(r['emergent'], 'G_over_B')} | "
            f"{_fmt(r['K_mech_ratio'])} | {_fmt(r['K_emergent_ratio'])} | {_fmt(r['P_ratio'])} | "
            f"{_fmt(m['poisson_standard'])} |"
        )
    L += ["", "## What agrees and what does not\n"] + res["verdicts"] + [""]
    if res.get("failed_states"):
        L += ["## States that could not be measured\n"]
        L += [
            f"- {f['dim']}D φ_nom = {f['phi_nominal']:.4g} (N = {f['n']}): {f['error']}"
            for f in res["failed_states"]
        ] + [""]
    if res.get("cross_check"):
        L += ["## Cross-check with bench_mechanics.py (same packings, other route)\n"]
        L += [
            f"- {c['dim']}D φ_nom = {c['phi_nominal']:.4g}: stress-response K here "
            f"{c['K_here']:.6g} "
            f"({c['included_here']} included), bench_mechanics.json {c['K_bench']:.6g} "
            f"({c['included_bench']} included), relative difference {c['rel_diff']:.1e}"
            + (
                ""
                if c["same_packings"]
                else " -- not the same packings: bench_mechanics jammed at φ_nom = "
                f"{c['phi_nominal_bench']!r}, "
                f"the scene at {c['phi_nominal']!r} (A_G vs φ route); jamming is chaotic in its "
                "inputs, "
                "so this difference is packing-to-packing scatter, not a difference of routes"
            )
            for c in res["cross_check"]
        ] + [""]
    L += [
        f"Wall time {res['wall_s_total']:.0f} s with {res['workers']} workers; load average "
        f"{res['machine']['loadavg_start']} → {res['machine']['loadavg_end']}.",
        "",
    ]
    atomic_write_text(path, "\n".join(L) + "\n")


def cross_check(rows: list) -> list:
    """Stress-response K at states that bench_mechanics.py also computed (same N, seeds,
    packings): the scene route against the benchmark's direct MechanicalEnsemble."""
    p = RESULTS / "bench_mechanics.json"
    if not p.is_file():
        return []
    out = []
    for s in json.loads(p.read_text()).get("states", []):
        for r in rows:
            if (
                r["dim"] == s["dim"]
                and r["n"] == s["n"]
                and r["packings"] == s["packings"]
                and math.isclose(r["phi_nominal"], s["phi_nominal"], rel_tol=1e-9)
                and r["mech_stress_response"]["K_paper"]
            ):
                kb = s["mean_rule"]["stress_response_K_paper"][0]
                kh = r["mech_stress_response"]["K_paper"][0]
                # jam() is chaotic in its inputs: a last-bit difference of phi_nom (A_G route vs
                # phi route) gives other packings, so only exactly equal inputs are one ensemble
                out.append(
                    {
                        "dim": r["dim"],
                        "phi_nominal": r["phi_nominal"],
                        "phi_nominal_bench": s["phi_nominal"],
                        "same_packings": r["phi_nominal"] == s["phi_nominal"],
                        "K_here": kh,
                        "K_bench": kb,
                        "rel_diff": abs(kh - kb) / abs(kb),
                        "included_here": r["included"],
                        "included_bench": s["packings"] - sum(s["excluded"].values()),
                    }
                )
    return out


def plot(res: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    dims = [d for d in (2, 3) if any(r["dim"] == d for r in res["rows"])]
    fig, axs = plt.subplots(
        len(dims), 3, figsize=(13, 3.8 * len(dims)), squeeze=False, layout="constrained"
    )
    blue, orange, green, black = "#0072B2", "#D55E00", "#009E73", "#000000"
    for row, d in zip(axs, dims, strict=False):
        rs = sorted([r for r in res["rows"] if r["dim"] == d], key=lambda r: r["phi_nominal"])
        x = np.array([r["phi_nominal"] for r in rs])

        def col(get, rs=rs):
            v = [get(r) for r in rs]
            return (
                np.array([np.nan if a is None else a[0] for a in v]),
                np.array([np.nan if a is None or a[1] is None else a[1] for a in v]),
            )

        def emergent(key, rs=rs):
            m, lo, hi = [], [], []
            for r in rs:
                e = r["emergent"][key] if r["emergent"] else None
                if e is None or not e.get("identified", True):
                    m.append(np.nan), lo.append(np.nan), hi.append(np.nan)
                    continue
                v = e["value"]
                a, b = (
                    e["ci68"] if e.get("ci68") else (v - (e["stderr"] or 0), v + (e["stderr"] or 0))
                )
                m.append(v), lo.append(v - a), hi.append(b - v)
            return np.array(m), np.array([lo, hi])

        for ax, key, ekey, lab in (
            (row[0], "nu_paper", "nu", r"$\nu = \lambda/(2(\lambda+\mu))$"),
            (row[1], "shear_over_bulk", "G_over_B", r"$G/B = \mu/(\lambda+2\mu/d)$"),
        ):
            m, s = col(lambda r, key=key: r["mech_stress_response"][key])
            ax.errorbar(
                x, m, s, fmt="o-", color=blue, capsize=2, label="mechanical, stress response"
            )
            m, s = col(lambda r, key=key: r["mech_energy"][key])
            ax.errorbar(
                x, m, s, fmt="s--", color=orange, mfc="none", capsize=2, label="mechanical, energy"
            )
            m, err = emergent(ekey)
            ax.errorbar(
                x,
                m,
                err,
                fmt="D",
                color=green,
                capsize=3,
                ms=6,
                label="emergent (fit; 68 % interval)",
            )
            if key == "nu_paper":
                ax.axhline(0.5, color=black, lw=0.8, ls=":", label=r"$\nu = 1/2$")
            ax.set_ylabel(lab)
        km = np.array([np.nan if r["K_mech_ratio"] is None else r["K_mech_ratio"] for r in rs])
        ke = np.array(
            [np.nan if r["K_emergent_ratio"] is None else r["K_emergent_ratio"] for r in rs]
        )
        pr = np.array([r["P_ratio"] for r in rs])
        row[2].plot(x, km, "o-", color=blue, label="mechanical K (stress response)")
        row[2].plot(x, ke, "D-", color=green, label="emergent K (fit)")
        row[2].plot(x, pr, ":", color=black, label="P")
        row[2].plot(x, pr**2, "--", color="0.5", label=r"$P^2$")
        row[2].set_yscale("log")
        row[2].set_ylabel(f"value / value at φ_nom = {x.max():.4g}")
        for ax in row:
            ax.axvline(PHI_J[d], color="0.6", lw=0.8)
            ax.set_xlabel(
                rf"nominal $\phi$ ({d}D, N = {rs[0]['n']}; grey line: $\phi_J \approx$ {PHI_J[d]})"
            )
            ax.tick_params(labelsize=7)
            ax.legend(fontsize=7)
    fig.suptitle(
        "Mechanical (Hessian) vs emergent moduli on the same packings "
        f"({res['tag']}; mean ± s.e. over included packings)",
        fontsize=10,
    )
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    global OUT, WORK
    ap = benchmark_parser(
        __doc__, OUT, WORK, quick="N = 512, 4 (2D) / 3 (3D) packings, 2 states per dim"
    )
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--only", choices=("2d", "3d"), default=None)
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    OUT, WORK = args.out, args.work
    tag = "mechanical_vs_emergent" + ("_quick" if args.quick else "")
    jpath, ppath, mpath = OUT / f"{tag}.json", OUT / f"{tag}.png", OUT / f"{tag}.md"
    if args.replot:
        res = json.loads(jpath.read_text())
        res["verdicts"] = verdicts(res["rows"])
        res["cross_check"] = cross_check(res["rows"])
        # recomputed from the saved rows: their provenance is kept
        write_json(jpath, res)
        plot(res, ppath)
        write_markdown(mpath, res)
        return 0
    n, packs, centres = (512, {2: 4, 3: 3}, 2) if args.quick else (1024, {2: 6, 3: 6}, 2)
    if args.quick and args.smoke:
        n, packs, centres = 128, {2: 3, 3: 4}, 1
    states = QUICK_STATES if args.quick else STATES
    t0 = time.perf_counter()
    res = {
        "tag": tag,
        "quick": args.quick,
        "workers": args.workers,
        "machine": {
            "platform": platform.platform(),
            "python": platform.python_version(),
            "cpus": os.cpu_count(),
            "loadavg_start": [round(x, 2) for x in os.getloadavg()],
        },
        "rule": INCLUSION_RULE,
        "rows": [],
        "failed_states": [],
    }
    for d in (2, 3):
        if args.only and args.only != f"{d}d":
            continue
        for template, phi in states[d]:
            scene, is_paper = state_scene(template, phi, n, packs[d], centres, args.workers)
            dest = WORK / tag / scene.name
            reused = reuse_ensemble(scene, dest)
            print(
                f"{scene.name}: {d}D N = {n} x {scene.packings}, phi_nom = "
                f"{scene.phi_nominal:.4g}, "
                f"measure {list(scene.measure)}"
                + (f" (ensemble copied from {reused})" if reused else ""),
                flush=True,
            )
            try:
                r = run_scene(scene, dest, progress=not args.no_progress, figures=False)
            except RuntimeError as exc:  # too few jammed packings: recorded, the series goes on
                res["failed_states"].append(
                    {
                        "scene": scene.name,
                        "dim": d,
                        "n": n,
                        "phi_nominal": scene.phi_nominal,
                        "error": str(exc),
                    }
                )
                print(f"  failed: {exc}", flush=True)
                continue
            res["rows"].append(state_row(scene, is_paper, r, reused))
            row = res["rows"][-1]
            print(
                f"  nu mech {_fmt(row['mech_stress_response']['nu_paper'])}, emergent "
                f"{_fmt_em(row['emergent'], 'nu')}; G/B mech "
                f"{_fmt(row['mech_stress_response']['shear_over_bulk'])};"
                f" {row['included']}/{row['packings']} included ({r['timings_s']['total']:.0f} s)",
                flush=True,
            )
    add_ratios(res["rows"])
    res["verdicts"] = verdicts(res["rows"])
    res["cross_check"] = cross_check(res["rows"])
    res["wall_s_total"] = time.perf_counter() - t0
    res["machine"]["loadavg_end"] = [round(x, 2) for x in os.getloadavg()]
    write_result(jpath, res, __file__, args)
    res = json.loads(jpath.read_text())
    plot(res, ppath)
    write_markdown(mpath, res)
    print("\n".join(res["verdicts"]))
    print(f"wrote {jpath}, {mpath.name}, {ppath.name} in {res['wall_s_total']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
