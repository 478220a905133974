"""Reproduce the paper's table 'Emergent elastic moduli': three commands of one script.

    python benchmarks/reproduce_paper.py [shipped] --quick   # 2D N=1024, 3D N=1024, 6 packings
    python benchmarks/reproduce_paper.py                     # the scenes as shipped (2D N=8192)
    python benchmarks/reproduce_paper.py --n2d 2048 --packings 8 --tag n2048
    python benchmarks/reproduce_paper.py matched [--quick]   # at the printed and the matched state
    python benchmarks/reproduce_paper.py readme [--tag n4096-n2048]   # the README section

**shipped** (the default command). Reproduce the paper's table 'Emergent elastic moduli' from the
shipped paper scenes.

    python benchmarks/reproduce_paper.py --quick          # 2D N=1024, 3D N=1024, 6 packings
    python benchmarks/reproduce_paper.py                  # the scenes as shipped (2D N=8192)
    python benchmarks/reproduce_paper.py --n2d 2048 --packings 8 --tag n2048

A thin driver: every table row is a scene in ``vctg_sim/scenes/paper/`` and runs through
:func:`vctg_sim.scene.run.run_scene` -- the same pipeline, rules and defaults as a user's scene
(usable packings, response error floor, q_max rule, significance level, error method).
Overrides keep the row's nominal packing fraction ``phi_nom = N A_G`` when ``N`` changes
(``A_G = phi_nom / N``) and re-apply the default q_max rule.  Each scene's output folder
(``--workdir/<scene>_<tag>/``) is resumable; this script reads their ``fit.json`` and
``data.npz`` and writes ``--out/<tag>.json``, ``.md`` and ``.png``: per row phi, z - z_iso,
the virial pressure P_G and K (scaled to the paper's N: both grow like N at fixed phi, there
is no 1/N in C(q)), nu where the response is measured, and the normalisation-free ratios
K(A_G)/K(1.07e-4), P_G(A_G)/P_G(1.07e-4).  The reference table is
``vctg_sim/scenes/paper/paper_table.json`` (``VCTG_PAPER_TABLE`` overrides).

**matched**. The paper's table at matched state: every row run twice -- at the
printed
A_G and at the nominal packing fraction that matches the row's z - z_iso -- and the candidate
normalisations tested by computation.

    python benchmarks/reproduce_paper.py matched --quick  # 2D N=512, 3D N=512, 4 packings
    python benchmarks/reproduce_paper.py matched                # 2D N=4096 x 6, 3D N=2048 x 10

Protocol (written here so the JSON, the Markdown and the README say the same thing):

1. **Printed state.** Each shipped paper scene (``vctg_sim/scenes/paper/``) is run through
   :func:`vctg_sim.scene.run.run_scene` at ``N`` grains with the row's nominal packing fraction
   ``phi_nom = N_paper A_G`` (so ``A_G = phi_nom / N``), the paper's correlation protocol
   (mean subtracted, leak not modelled -- as the paper fitted) and ``systematics =
   ["protocol"]``, which refits the same packings with the force-balanced field.
2. **Matching variable: z - z_iso** (contacts per non-rattler minus 2d). It is
   normalisation-free -- P_G and K are what is being tested, so matching on them would
   assume the answer.  Per dimension the printed states' z - z_iso(phi_nom) are fitted with
   ``z - z_iso = a (phi_nom - phi_c)^(1/2)`` (weighted least squares; exactly determined by
   the two 3D rows) and each row's matched ``phi_nom = phi_c + (z_paper / a)^2``.
3. **Matched state.** The same scene at that ``phi_nom`` (same seeds, N, packings); the
   achieved z - z_iso is reported against the target in units of its error.
4. **Ratios** K(A_G)/K(1.07e-4) and P_G(A_G)/P_G(1.07e-4) in 2D, K(2.44e-5)/K(2.56e-5) in 3D,
   with the quadrature error of independent ensembles (the rows share seeds, so their
   errors are positively correlated and this overstates the ratio error).  A ratio whose
   statistical error exceeds ``--max-ratio-err`` (5 %) is flagged, with the packings it
   would need.
5. **Normalisation tests** (the analysis below): computed from the rows' JSON only.

Scene folders are resumable (``--workdir/<scene>_<tag>/``); results go to
``--out/matched_<tag>.{json,md,png}``.  2D N = 8192 (the paper's) is in reach
(``--n2d 8192``) but costs ~2.5x; 3D N = 27000 is not, so K is compared at the paper's N by
``K ∝ N`` (no 1/N in C(q)) with the finite-size slope of ``K N / P_G^2`` measured by
``bench_budget.py`` (``benchmarks/results/bench_budget.json``) quoted as the correction.

**The analysis of a matched run** (no simulation). Analysis of ``reproduce_paper.py matched`` from
its rows only (no simulation here): the state
matching in z - z_iso, the normalisation-free ratios, the candidate normalisations tested by
computation, and the Markdown table and figure.  Every number comes from the run's JSON.

Each table row (``reproduce_paper.row_result``) carries ``paper`` (the printed row),
``z_minus_ziso``/``P_G``/``phi`` as ``{mean, sem}`` over packings, ``K`` (the paper's
protocol, as the paper fitted) and ``force_balanced`` (the same packings refitted with the
force-balanced field), and ``scale_to_paper_N`` (K and P_G grow like N at fixed phi).

**readme**. The README's "Reproduction" section, generated: the paper's table
against
ours at the printed and at the matched state, the computed normalisation verdicts, the errata
the derivations found, and the estimator's verdict on 3D nu -- every number copied from
``benchmarks/results/`` and ``derivations/paper_forms.md`` (written by their scripts).

    python benchmarks/reproduce_paper.py readme [--tag n4096-n2048]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import platform
import re
import sys
import time
from pathlib import Path

import numpy as np
from scipy import stats

from vctg_sim.benchmarking import benchmark_parser, replace_block, repo_path, write_result
from vctg_sim.scene.run import Scene, load_scene, run_scene
from vctg_theory.defaults import default_q_max
from vctg_theory.fileio import atomic_write_text

HERE = Path(__file__).resolve().parent
SCENES = HERE.parent / "vctg_sim" / "scenes" / "paper"
REF = Path(os.environ.get("VCTG_PAPER_TABLE", SCENES / "paper_table.json"))
N_PAPER = {2: 8192, 3: 27000}
A_G_REF_2D = 1.07e-4


def recorded_argv(argv: list) -> list:
    """The command line as a result records it: an absolute path argument (``--workdir
    /scratch/w``, ``--out=/scratch/r``) as :func:`repo_path` gives it, the rest as typed."""
    out = []
    for a in argv:
        opt, eq, val = a.partition("=") if a.startswith("--") else ("", "", a)
        if os.path.isabs(val):
            val = repo_path(val)
        out.append(f"{opt}{eq}{val}")
    return out


def paper_row(scene: Scene, rows: list) -> dict:
    """The table row of a paper scene: same dim, nominal phi ``N A_G`` within 1e-3 (invariant
    under :func:`resized`)."""
    phi_nom = scene.phi_nominal
    for r in rows:
        if r["dim"] == scene.dim and abs(N_PAPER[r["dim"]] * r["A_G"] - phi_nom) < 1e-3:
            return r
    raise ValueError(
        f"{scene.source}: no row of {REF} with dim {scene.dim} and phi_nom {phi_nom:.4g}"
    )


def resized(scene: Scene, n=None, packings=None, centres=None) -> Scene:
    """The scene at ``n`` grains (same nominal phi) / ``packings`` / response ``centres``."""
    ch = {}
    if n is not None and n != scene.n:
        ch["n"] = n
        if scene.A_G is not None:
            ch["A_G"] = scene.phi_nominal / n
        ch["q_max"] = default_q_max(n, scene.dim)
    if packings is not None:
        ch["packings"] = packings
    if centres is not None and "response" in scene.measure:
        ch["response"] = {**scene.response, "max_centres": centres}
    return dataclasses.replace(scene, **ch) if ch else scene


def row_result(scene: Scene, res: dict, data_path: Path, ref: dict) -> dict:
    """One table row from a scene's fit.json content and data.npz."""
    e = res["ensemble"]
    fit = res["fit"]
    if fit.get("error"):
        raise RuntimeError(f"{scene.name}: the fit failed: {fit['error']}")
    f = fit["fits"]["isotropic"]
    K, nu = f["derived"]["K"], f["derived"]["nu"]
    with np.load(data_path) as d:
        pq = float(np.mean(d["pressure_corr_mean"]))
    s = N_PAPER[scene.dim] / scene.n
    return {
        "scene": scene.name,
        "dim": scene.dim,
        "N": scene.n,
        "phi_nominal": scene.phi_nominal,
        "packings": res["n_packings"],
        "A_G_paper": ref["A_G"],
        "paper": ref,
        "phi": e["phi"],
        "z_minus_ziso": e["z_minus_ziso"],
        "P_G": e["pressure"],
        "K": {"value": K["value"], "stderr": K.get("stderr"), "method": f["covariance"]["method"]},
        "nu": {
            "value": nu["value"],
            "stderr": nu.get("stderr"),
            "identified": nu["identified"],
            "ci68": nu.get("ci68"),
        },
        "scale_to_paper_N": s,
        "P_G_at_paper_N": e["pressure"]["mean"] * s,
        "K_at_paper_N": K["value"] * s,
        "pressure_corr_qmean": pq,
        "K_N_over_P2": K["value"] * scene.n / e["pressure"]["mean"] ** 2,
        "K_N_over_P2_paper": ref["K"] * N_PAPER[scene.dim] / ref["P_G"] ** 2,
        "objective": f["objective"],
        "q_max": scene.q_max,
        "protocol": scene.estimator,
        "leak": scene.leak,
        "notes": f["notes"],
        "warnings": f["warnings"],
        "timings_s": res["timings_s"],
    }


def ratios(rows: list) -> None:
    """Add K and P_G relative to the 2D A_G = 1.07e-4 row (normalisation-free) in place."""
    ref = [r for r in rows if r["dim"] == 2 and math.isclose(r["A_G_paper"], A_G_REF_2D)]
    if not ref:
        return
    k0, p0 = ref[0]["K"]["value"], ref[0]["P_G"]["mean"]
    pk0, pp0 = ref[0]["paper"]["K"], ref[0]["paper"]["P_G"]
    for r in rows:
        if r["dim"] == 2:
            r["K_ratio"] = [r["paper"]["K"] / pk0, r["K"]["value"] / k0]
            r["P_G_ratio"] = [r["paper"]["P_G"] / pp0, r["P_G"]["mean"] / p0]


def fmt_value(v, e=None, nd=3):
    """``v`` (and ``± e``) to ``nd`` significant figures; None or non-finite -> a dash."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "—"
    return f"{v:.{nd}g}" if e is None else f"{v:.{nd}g} ± {e:.2g}"


def write_markdown(path: Path, res: dict) -> None:
    L = [
        f"# Paper table 'Emergent elastic moduli' vs vctg (`{res['tag']}`)\n",
        f"`benchmarks/reproduce_paper.py {' '.join(res['argv'])}`: every row is a shipped scene "
        "(`vctg_sim/scenes/paper/`) run by `vctg_sim.scene.run.run_scene`. P_G and K are scaled to "
        "the "
        "paper's N (×N_paper/N). Each cell: paper / ours (± s.e. over packings).\n",
        "| dim | A_G | N × packings | φ | z − z_iso | P_G | K | P_G/P_G(ref) | K/K(ref) | ν |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in res["rows"]:
        p, s = r["paper"], r["scale_to_paper_N"]
        nu = r["nu"]
        nus = "not identified"
        if nu["identified"]:
            ci = nu["ci68"]  # the profile-likelihood interval where the covariance one is none
            nus = (
                f"{nu['value']:.3g} [{ci[0]:.3g}, {ci[1]:.3g}]"
                if ci and None not in ci
                else fmt_value(nu["value"], nu["stderr"])
            )
        pnu = (
            "—"
            if p["nu"] is None
            else (f"{p['nu'][0]}–{p['nu'][1]}" if isinstance(p["nu"], list) else f"{p['nu']}")
        )
        rat = (
            f"{r['P_G_ratio'][0]:.3f} / {r['P_G_ratio'][1]:.3f} | {r['K_ratio'][0]:.3f} / "
            f"{r['K_ratio'][1]:.3f}"
            if "K_ratio" in r
            else "— | —"
        )
        L.append(
            f"| {r['dim']} | {p['A_G']:.3g} | {r['N']} × {r['packings']} | {p['phi']:.3f} / "
            f"{fmt_value(r['phi']['mean'], r['phi']['sem'], 4)} | {p['z_minus_ziso']:.3g} / "
            f"{fmt_value(r['z_minus_ziso']['mean'], r['z_minus_ziso']['sem'])} | {p['P_G']:.3g} / "
            f"{fmt_value(r['P_G']['mean'] * s, (r['P_G']['sem'] or 0) * s)} | {p['K']:.3g} / "
            f"{fmt_value(r['K']['value'] * s, (r['K']['stderr'] or 0) * s)} | {rat} | {pnu} / "
            f"{nus} |"
        )
    L += [
        "",
        "Dimensionless K·N/P_G² (no normalisation convention enters): "
        + ", ".join(
            f"{r['scene']}: paper {r['K_N_over_P2_paper']:.3g}, ours {r['K_N_over_P2']:.3g}"
            for r in res["rows"]
        )
        + ".",
        "",
        "Protocol per row: "
        + "; ".join(
            f"{r['scene']}: {r['objective']}, q_max = {r['q_max']:.3g}, "
            f"correlations.protocol = {r['protocol']} (leak {r['leak']})"
            for r in res["rows"]
        )
        + ".",
        "",
        f"Wall time {res['wall_s_total']:.0f} s; load average {res['machine']['loadavg_start']} → "
        f"{res['machine']['loadavg_end']}.",
        "",
    ]
    atomic_write_text(path, "\n".join(L) + "\n")


def make_figure(path: Path, res: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [r for r in res["rows"] if r["dim"] == 2]
    if not rows:
        return
    A = [r["A_G_paper"] for r in rows]
    fig, axs = plt.subplots(1, 3, figsize=(12, 3.6))
    for ax, key, lab in (
        (axs[0], "z_minus_ziso", "z − z_iso"),
        (axs[1], "P_G", "P_G (at paper N)"),
    ):
        s = [r["scale_to_paper_N"] if key == "P_G" else 1.0 for r in rows]
        ax.plot(A, [r["paper"][key] for r in rows], "s-", label="paper")
        ax.errorbar(
            A,
            [r[key]["mean"] * k for r, k in zip(rows, s, strict=False)],
            yerr=[(r[key]["sem"] or 0) * k for r, k in zip(rows, s, strict=False)],
            fmt="o-",
            capsize=2,
            label="vctg",
        )
        ax.set_xlabel("A_G")
        ax.set_ylabel(lab)
    if all("K_ratio" in r for r in rows):
        axs[2].plot(A, [r["K_ratio"][0] for r in rows], "s-", label="paper")
        axs[2].plot(A, [r["K_ratio"][1] for r in rows], "o-", label="vctg")
        axs[2].set_ylabel("K / K(A_G = 1.07e-4)")
        axs[2].set_xlabel("A_G")
    axs[0].legend()
    fig.suptitle(
        f"2D rows of the paper's table vs vctg ({res['tag']}: N = {rows[0]['N']})", fontsize=10
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def shipped_main(argv=None) -> int:
    ap = benchmark_parser(
        __doc__,
        HERE / "results" / "reproduce",
        HERE / "work",
        quick="2D and 3D at N = 1024, 6 packings, 2 response centres",
    )
    ap.add_argument("--workdir", dest="work", type=Path, default=argparse.SUPPRESS, help="--work")
    ap.add_argument("--n2d", type=int, default=None, help="2D grains (default: the scenes' 8192)")
    ap.add_argument("--n3d", type=int, default=None, help="3D grains (default: the scene's 8192)")
    ap.add_argument(
        "--packings", type=int, default=None, help="packings per row (default: the scenes')"
    )
    ap.add_argument("--centres", type=int, default=None, help="response disc centres per packing")
    ap.add_argument("--only", choices=("2d", "3d"), default=None)
    ap.add_argument("--tag", default=None, help="result file stem (default: quick / shipped)")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    if args.quick:
        if args.smoke:
            args.n2d, args.n3d, args.packings, args.centres = 64, 64, 4, 1
        args.n2d, args.n3d = args.n2d or 1024, args.n3d or 1024
        args.packings, args.centres = args.packings or 6, args.centres or 2
    tag = args.tag or ("quick" if args.quick else "shipped")
    if args.replot:
        res = json.loads((args.out / f"{tag}.json").read_text())
        write_markdown(args.out / f"{tag}.md", res)
        make_figure(args.out / f"{tag}.png", res)
        return 0
    try:
        table = json.loads(REF.read_text())["rows"]
    except (OSError, ValueError, KeyError) as exc:
        print(
            f"reproduce_paper: cannot read the paper table {REF} ({exc}); set VCTG_PAPER_TABLE "
            "to its path",
            file=sys.stderr,
        )
        return 2
    scenes = [load_scene(p) for p in sorted(SCENES.glob("*.toml"))]
    scenes = [s for s in scenes if args.only is None or f"{s.dim}d" == args.only]
    out, work = args.out, args.work
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    res = {
        "tag": tag,
        "argv": recorded_argv(sys.argv[1:] if argv is None else list(argv)),
        "reference": repo_path(REF),
        "machine": {
            "platform": platform.platform(),
            "python": platform.python_version(),
            "cpus": os.cpu_count(),
            "loadavg_start": [round(x, 2) for x in os.getloadavg()],
        },
        "rows": [],
    }
    for sc in scenes:
        sc = resized(sc, args.n2d if sc.dim == 2 else args.n3d, args.packings, args.centres)
        ref = paper_row(sc, table)
        d = work / f"{sc.name}_{tag}"
        print(f"{sc.name}: N = {sc.n}, {sc.packings} packings -> {d}", flush=True)
        r = run_scene(sc, d, progress=not args.no_progress)
        res["rows"].append(row_result(sc, r, d / "data.npz", ref))
    ratios(res["rows"])
    res["wall_s_total"] = time.perf_counter() - t0
    res["machine"]["loadavg_end"] = [round(x, 2) for x in os.getloadavg()]
    write_result(out / f"{tag}.json", res, __file__, args)
    write_markdown(out / f"{tag}.md", res)
    make_figure(out / f"{tag}.png", res)
    print(f"wrote {out}/{tag}.json, .md, .png in {res['wall_s_total']:.0f} s")
    return 0


# ------------------------------------------------------------ analysis of a matched run
BUDGET = HERE / "results" / "bench_budget.json"
REF_A_G = {2: 1.07e-4, 3: 2.56e-5}
CANDIDATE_FACTORS = (1.0, 2.0, 4.0)  # same convention; +-q counted twice; P = tr sigma (d^2 in 2D)
PULL_OK = 2.0
P_CONSTANT = 0.01


def key(r) -> str:
    return f"{r['dim']}d-{r['A_G_paper']:.3g}"


# -- matching -------------------------------------------------------------------------------


def fit_sqrt_law(phi, z, z_err):
    """Weighted fit of ``z^2 = A phi + B`` (i.e. ``z = a (phi - phi_c)^(1/2)``, ``a^2 = A``,
    ``phi_c = -B/A``) to points ``phi [k]``, ``z [k] +- z_err [k]``; returns
    ``(A, B, cov [2, 2], chi2, dof)`` with ``cov`` scaled by chi2/dof when that exceeds 1."""
    phi, z, e = (np.asarray(v, float) for v in (phi, z, z_err))
    y, sy = z**2, 2 * z * e
    X = np.stack([phi, np.ones_like(phi)], axis=1)
    W = 1 / sy**2
    cov = np.linalg.inv(X.T @ (W[:, None] * X))
    A, B = cov @ (X.T @ (W * y))
    chi2 = float(np.sum(W * (y - X @ [A, B]) ** 2))
    dof = len(phi) - 2
    if dof > 0 and chi2 / dof > 1:
        cov = cov * chi2 / dof
    return float(A), float(B), cov, chi2, dof


def match_states(rows: list) -> dict:
    """Per dimension, the square-root law through the printed states, and per row the
    ``phi_nom`` at which it reaches the paper's z - z_iso (with its error from the law's
    covariance; ``extrapolated`` when the target is outside the fitted z range)."""
    out = {"dims": {}, "rows": {}}
    for d in (2, 3):
        rs = [r for r in rows if r["dim"] == d]
        if len(rs) < 2:
            continue
        phi = [r["phi_nominal"] for r in rs]
        z = [r["z_minus_ziso"]["mean"] for r in rs]
        ze = [r["z_minus_ziso"]["sem"] or 1e-3 for r in rs]
        A, B, cov, chi2, dof = fit_sqrt_law(phi, z, ze)
        if A <= 0:
            out["dims"][str(d)] = {"error": f"z - z_iso does not grow with phi_nom (A = {A:.3g})"}
            continue
        out["dims"][str(d)] = {
            "a": math.sqrt(A),
            "phi_c": -B / A,
            "A": A,
            "B": B,
            "cov": cov.tolist(),
            "chi2": chi2,
            "dof": dof,
        }
        for r in rs:
            zt = r["paper"]["z_minus_ziso"]
            pm = (zt**2 - B) / A
            jac = np.array([-(zt**2 - B) / A**2, -1 / A])
            out["rows"][key(r)] = {
                "z_target": zt,
                "phi_match": pm,
                "phi_match_err": float(np.sqrt(jac @ cov @ jac)),
                "phi_printed": r["phi_nominal"],
                "extrapolated": not (min(z) <= zt <= max(z)),
            }
    return out


# -- ratios ---------------------------------------------------------------------------------


def _rel(v, e):
    return (e or 0.0) / v if v else float("nan")


def ratio(a, ea, b, eb):
    """``a/b`` and its error for independent ``a +- ea``, ``b +- eb``."""
    r = a / b
    return r, abs(r) * math.hypot(_rel(a, ea), _rel(b, eb))


def add_ratios(res: dict, max_err: float) -> None:
    """In place, per state: K, K (force-balanced) and P_G relative to the dimension's
    reference row (2D A_G = 1.07e-4, 3D 2.56e-5), ours with errors and the paper's; a ratio
    whose relative error exceeds ``max_err`` gets ``ok = False`` and ``packings_needed``."""
    for state in ("printed", "matched"):
        rows = res.get(state, [])
        for d, ag in REF_A_G.items():
            ref = [r for r in rows if r["dim"] == d and math.isclose(r["A_G_paper"], ag)]
            if not ref:
                continue
            f = ref[0]
            for r in rows:
                if r["dim"] != d or r is f:
                    continue
                out = {}
                for name, get in (
                    ("K", lambda x: (x["K"]["value"], x["K"]["stderr"], x["paper"]["K"])),
                    ("P_G", lambda x: (x["P_G"]["mean"], x["P_G"]["sem"], x["paper"]["P_G"])),
                    (
                        "K_force_balanced",
                        lambda x: (
                            x["force_balanced"]["K"]["value"],
                            x["force_balanced"]["K"]["stderr"],
                            x["paper"]["K"],
                        ),
                    ),
                ):
                    try:
                        (a, ea, pa), (b, eb, pb) = get(r), get(f)
                    except (KeyError, TypeError):
                        continue
                    v, e = ratio(a, ea, b, eb)
                    rel = e / abs(v)
                    out[name] = {
                        "ours": v,
                        "err": e,
                        "rel_err": rel,
                        "paper": pa / pb,
                        "pull": (v - pa / pb) / e if e else None,
                        "ok": rel <= max_err,
                        "packings_needed": int(
                            math.ceil(r["packings"] * max(1.0, (rel / max_err) ** 2))
                        ),
                    }
                r["ratios"] = out


# -- normalisation tests -------------------------------------------------------------------


def weighted_constant(v, e) -> dict:
    """Weighted mean of ``v +- e``, its error (scaled by sqrt(chi2/dof) when > 1), chi2, dof
    and the p-value of 'all equal'."""
    v, e = np.asarray(v, float), np.asarray(e, float)
    w = 1 / e**2
    m = float(np.sum(w * v) / np.sum(w))
    chi2 = float(np.sum(w * (v - m) ** 2))
    dof = v.size - 1
    s = float(1 / math.sqrt(np.sum(w)) * (math.sqrt(chi2 / dof) if dof and chi2 > dof else 1.0))
    return {
        "mean": m,
        "err": s,
        "chi2": chi2,
        "dof": dof,
        "p_constant": float(stats.chi2.sf(chi2, dof)) if dof else None,
        "values": v.tolist(),
        "errs": e.tolist(),
    }


def extrapolation_test(res: dict, smaller: dict, against: str) -> dict:
    """``K ∝ N`` (and ``P_G ∝ N``) tested: every row of ``res`` against the same row (dim,
    A_G, state) of ``smaller``, a run of the same protocol at a smaller N.  Per row the ratio
    ``X(N) / (X(N_small) N / N_small)`` with the quadrature error of the two independent
    ensembles; per state and quantity the weighted mean (error scaled by sqrt(chi2/dof) when
    above 1) and its pull from 1.  The printed states share phi_nom at both N, so they are the
    clean test; the matched states are matched at each N separately."""
    out: dict = {"against": against, "rows": [], "summary": {}}
    for state in ("printed", "matched"):
        index = {(r["dim"], r["A_G_paper"]): r for r in smaller.get(state, [])}
        for r in res.get(state, []):
            o = index.get((r["dim"], r["A_G_paper"]))
            if o is None or o["N"] == r["N"] or "value" not in r["K"] or "value" not in o["K"]:
                continue
            scale = r["N"] / o["N"]
            row = {"state": state, "dim": r["dim"], "A_G": r["A_G_paper"], "N": [o["N"], r["N"]]}
            for key, big, small in (
                ("K", (r["K"]["value"], r["K"]["stderr"]), (o["K"]["value"], o["K"]["stderr"])),
                (
                    "P_G",
                    (r["P_G"]["mean"], r["P_G"]["sem"]),
                    (o["P_G"]["mean"], o["P_G"]["sem"]),
                ),
            ):
                ratio = big[0] / (small[0] * scale)
                err = abs(ratio) * math.hypot(big[1] / big[0], small[1] / small[0])
                row[key] = {"ratio": ratio, "err": err}
            out["rows"].append(row)
        for key in ("K", "P_G"):
            rows = [x for x in out["rows"] if x["state"] == state]
            if rows:
                w = weighted_constant(
                    [x[key]["ratio"] for x in rows], [x[key]["err"] for x in rows]
                )
                w["pull_from_1"] = (w["mean"] - 1.0) / w["err"]
                out["summary"][f"{state} {key}"] = w
    return out


def extrapolation_lines(t: dict) -> list:
    """The Markdown section of :func:`extrapolation_test`."""
    if not t["rows"]:
        return []
    n0, n1 = t["rows"][0]["N"]
    L = [
        "",
        f"## K ∝ N tested: N = {n1} against `{t['against']}` (N = {n0})",
        "",
        f"Per row X(N = {n1}) / (X(N = {n0}) × {n1}/{n0}), ± the two ensembles' errors in "
        "quadrature; 1 if X grows like N (the extrapolation to the paper's N used so far). "
        "Printed states share φ_nom at both N; matched states are matched at each N.",
        "",
        "| state | dim | A_G | K ratio | P_G ratio |",
        "|---|---|---|---|---|",
    ]
    for r in t["rows"]:
        L.append(
            f"| {r['state']} | {r['dim']} | {r['A_G']:.3g} | {r['K']['ratio']:.3f} ± "
            f"{r['K']['err']:.3f} | {r['P_G']['ratio']:.3f} ± {r['P_G']['err']:.3f} |"
        )
    L.append("")
    for k, w in t["summary"].items():
        spread = (
            f"; χ² = {w['chi2']:.3g} for {w['dof']} dof, p(constant) = {w['p_constant']:.2g}"
            if w["dof"]
            else ""
        )
        L.append(
            f"- {k}: weighted mean {w['mean']:.3f} ± {w['err']:.3f} ({w['pull_from_1']:+.1f}σ "
            f"from 1{spread})."
        )
    return L


def finite_size_factors() -> dict:
    """``K N / P_G^2`` at the paper's N over its value at our N, from the finite-size series of
    ``bench_budget.json`` (``a + b/N``); ``{}`` where that file or dimension is missing."""
    try:
        budgets = json.loads(BUDGET.read_text())["budgets"]
    except (OSError, ValueError, KeyError):
        return {}
    out = {}
    for b in budgets:
        ex = b.get("extrapolation", {}).get("k")
        if ex and str(b["dim"]) not in out:
            out[str(b["dim"])] = {
                "a": ex["value"],
                "b": ex["slope"],
                "b_err": ex["slope_err"],
                "series": b.get("series"),
                "source": repo_path(BUDGET),
            }
    return out


def _fs(fs, d, n, n_paper):
    """Finite-size factor f(N_paper)/f(N) and its error (slope error only)."""
    if str(d) not in fs:
        return 1.0, None
    a, b, be = fs[str(d)]["a"], fs[str(d)]["b"], fs[str(d)]["b_err"]
    f = (a + b / n_paper) / (a + b / n)
    df = abs((1 / n_paper - 1 / n) / (a + b / n)) * be
    return f, df


def normalisation_tests(res: dict) -> dict:
    """The candidate normalisations, each a computed verdict:

    * ``factor_2d``: K_paper / K_ours (ours at the paper's N) per 2D row -- constant (p >
      0.01)?  Which of ``CANDIDATE_FACTORS`` lies within 2 sigma of the mean?  Also for the
      dimensionless K N / P_G^2, which removes any difference in P_G.
    * ``gap_3d``: K_ours / K_paper per 3D row: direction, size, and whether one factor fits
      both rows.
    * ``pressure``: P_G,paper / P_G,ours per row against the hypotheses 1 and 1/phi (phi the
      paper's column) -- the '3D P_G is virial / phi' observation.
    * ``k_column_3d``: the exponent alpha of K ∝ P_G^alpha between the two 3D rows, paper
      vs ours, and the 2D exponents of both, to test the internal consistency of the
      table's 3D K column.
    """
    fs = finite_size_factors()
    out = {
        "finite_size": fs,
        "rules": {
            "pull_ok": PULL_OK,
            "p_constant": P_CONSTANT,
            "candidate_factors": list(CANDIDATE_FACTORS),
        },
    }
    for state in ("printed", "matched"):
        rows = res.get(state, [])
        t = {}
        r2 = [r for r in rows if r["dim"] == 2]
        if r2:
            c = [r["paper"]["K"] / (r["K"]["value"] * r["scale_to_paper_N"]) for r in r2]
            ce = [
                ci * _rel(r["K"]["value"], r["K"]["stderr"]) for ci, r in zip(c, r2, strict=False)
            ]
            dl = [r["K_N_over_P2_paper"] / r["K_N_over_P2"] for r in r2]
            de = [
                di
                * math.hypot(
                    _rel(r["K"]["value"], r["K"]["stderr"]),
                    2 * _rel(r["P_G"]["mean"], r["P_G"]["sem"]),
                )
                for di, r in zip(dl, r2, strict=False)
            ]
            fsf, fse = _fs(fs, 2, r2[0]["N"], 8192)
            tk, td = weighted_constant(c, ce), weighted_constant(dl, de)
            for tt in (tk, td):
                tt["constant"] = tt["p_constant"] is not None and tt["p_constant"] > P_CONSTANT
                tt["pulls"] = {f"{f:g}": (tt["mean"] - f) / tt["err"] for f in CANDIDATE_FACTORS}
                # a factor can explain the rows only if one factor fits them all
                tt["consistent_factors"] = [
                    f
                    for f in CANDIDATE_FACTORS
                    if tt["constant"] and abs(tt["mean"] - f) / tt["err"] < PULL_OK
                ]
            t["factor_2d"] = {
                "K": tk,
                "K_N_over_P2": td,
                "rows": [key(r) for r in r2],
                "finite_size_factor": [fsf, fse],
            }
        r3 = sorted([r for r in rows if r["dim"] == 3], key=lambda r: r["A_G_paper"])
        if r3:
            g = [r["K"]["value"] * r["scale_to_paper_N"] / r["paper"]["K"] for r in r3]
            ge = [
                gi * _rel(r["K"]["value"], r["K"]["stderr"]) for gi, r in zip(g, r3, strict=False)
            ]
            t["gap_3d"] = {
                "rows": [key(r) for r in r3],
                "ours_over_paper": g,
                "err": ge,
                "direction": ["ours larger" if x > 1 else "ours smaller" for x in g],
                "one_factor": weighted_constant(g, ge) if len(g) > 1 else None,
                "finite_size_factor": list(_fs(fs, 3, r3[0]["N"], 27000)),
            }
            if len(g) > 1:
                t["gap_3d"]["one_factor"]["constant"] = (
                    t["gap_3d"]["one_factor"]["p_constant"] > P_CONSTANT
                )
        pr = {}
        for d in (2, 3):
            rd = [r for r in rows if r["dim"] == d]
            if not rd:
                continue
            rp = [r["paper"]["P_G"] / (r["P_G"]["mean"] * r["scale_to_paper_N"]) for r in rd]
            rpe = [
                x * _rel(r["P_G"]["mean"], r["P_G"]["sem"]) for x, r in zip(rp, rd, strict=False)
            ]
            inv_phi = [1 / r["paper"]["phi"] for r in rd]
            pr[str(d)] = {
                "rows": [key(r) for r in rd],
                "paper_over_ours": rp,
                "err": rpe,
                "pull_same": [(x - 1) / e for x, e in zip(rp, rpe, strict=False)],
                "pull_over_phi": [(x - ip) / e for x, e, ip in zip(rp, rpe, inv_phi, strict=False)],
                "one_over_phi": inv_phi,
            }
            for h in ("same", "over_phi"):
                pr[str(d)][f"holds_{h}"] = all(abs(p) < PULL_OK for p in pr[str(d)][f"pull_{h}"])
        t["pressure"] = pr
        if len(r3) == 2:
            a, b = r3
            lp = math.log(b["P_G"]["mean"] / a["P_G"]["mean"])
            al = math.log(b["K"]["value"] / a["K"]["value"]) / lp
            ale = math.hypot(
                _rel(a["K"]["value"], a["K"]["stderr"]), _rel(b["K"]["value"], b["K"]["stderr"])
            ) / abs(lp)
            alp = math.log(b["paper"]["K"] / a["paper"]["K"]) / math.log(
                b["paper"]["P_G"] / a["paper"]["P_G"]
            )
            col = {
                "alpha_ours": al,
                "alpha_ours_err": ale,
                "alpha_paper": alp,
                "pull_paper_vs_ours": (alp - al) / ale,
                "K_N_over_P2_paper": [r["K_N_over_P2_paper"] for r in r3],
                "K_N_over_P2_ours": [r["K_N_over_P2"] for r in r3],
            }
            if len(r2) >= 2:
                lx = np.log([r["paper"]["P_G"] for r in r2])
                col["alpha_paper_2d"] = float(
                    np.polyfit(lx, np.log([r["paper"]["K"] for r in r2]), 1)[0]
                )
                lo = np.log([r["P_G"]["mean"] for r in r2])
                w = 1 / np.array([_rel(r["K"]["value"], r["K"]["stderr"]) for r in r2])
                col["alpha_ours_2d"] = float(
                    np.polyfit(lo, np.log([r["K"]["value"] for r in r2]), 1, w=w)[0]
                )
            col["consistent"] = abs(col["pull_paper_vs_ours"]) < PULL_OK
            t["k_column_3d"] = col
        out[state] = t
    return out


# -- text and figure -------------------------------------------------------------------------


def _nu(r):
    nu = r["nu"]
    if not nu["identified"]:
        return "not identified"
    ci = nu.get("ci68")
    if nu.get("stderr") is None and ci and None not in ci:
        return f"{nu['value']:.3g} [{ci[0]:.3g}, {ci[1]:.3g}]"
    return fmt_value(nu["value"], nu["stderr"])


def row_line(r, match) -> str:
    p, s = r["paper"], r["scale_to_paper_N"]
    z = r["z_minus_ziso"]
    zpull = (z["mean"] - p["z_minus_ziso"]) / z["sem"] if z["sem"] else float("nan")
    fb = r["force_balanced"]
    kfb = fmt_value(fb["K"]["value"] * s, (fb["K"]["stderr"] or 0) * s) if "K" in fb else "—"
    rk = r.get("ratios", {}).get("K")
    rat = (
        (
            f"{rk['paper']:.3f} / {rk['ours']:.3f} ± {rk['err']:.2g}"
            + ("" if rk["ok"] else " (> 5 %)")
        )
        if rk
        else "ref"
    )
    pnu = (
        "—"
        if p["nu"] is None
        else (f"{p['nu'][0]}–{p['nu'][1]}" if isinstance(p["nu"], list) else f"{p['nu']}")
    )
    return (
        f"| {r['dim']} | {p['A_G']:.3g} | {r['state']} | {r['phi_nominal']:.4f} | {r['N']} × "
        f"{r['packings']} | "
        f"{p['z_minus_ziso']:.3g} / {fmt_value(z['mean'], z['sem'])} ({zpull:+.1f}σ) | "
        f"{p['phi']:.3f} / "
        f"{fmt_value(r['phi']['mean'], r['phi']['sem'], 4)} | {p['P_G']:.3g} / "
        f"{fmt_value(r['P_G']['mean'] * s, (r['P_G']['sem'] or 0) * s)} | "
        f"{p['K']:.3g} / {fmt_value(r['K']['value'] * s, (r['K']['stderr'] or 0) * s)} | {kfb} | "
        f"{rat} | {pnu} / {_nu(r)} |"
    )


def _fs_text(fs, n_paper) -> str:
    f, e = fs
    if e is None:
        return ""
    return (
        " Finite size (bench_budget's K N/P_G² = a + b/N series) moves K from our N to N = "
        f"{n_paper} "
        f"by a factor {f:.3f} ± {e:.2g}."
    )


def verdict_lines(res) -> list:
    L = []
    for state in ("printed", "matched"):
        t = res["normalisation"].get(state, {})
        if "factor_2d" in t:
            fk, fd = t["factor_2d"]["K"], t["factor_2d"]["K_N_over_P2"]
            L.append(
                f"- **2D factor ({state}):** K_paper/K_ours = {fk['mean']:.3g} ± {fk['err']:.2g} "
                f"(per row {', '.join(f'{v:.3g}' for v in fk['values'])}; constant: "
                f"{'yes' if fk['constant'] else 'no'}, p = {fk['p_constant']:.2g}); on K N/P_G² "
                f"{fd['mean']:.3g} ± {fd['err']:.2g} (p = {fd['p_constant']:.2g}). Candidate "
                "factors "
                f"within {PULL_OK:g}σ: K {fk['consistent_factors'] or 'none'}, K N/P_G² "
                f"{fd['consistent_factors'] or 'none'} "
                f"(pulls of K: {', '.join(f'{c} {p:+.1f}σ' for c, p in fk['pulls'].items())}; "
                "statistical errors only)." + _fs_text(t["factor_2d"]["finite_size_factor"], 8192)
            )
        if "gap_3d" in t:
            g = t["gap_3d"]
            of = g["one_factor"]
            L.append(
                f"- **3D gap ({state}):** K_ours/K_paper = "
                + ", ".join(
                    f"{v:.3g} ± {e:.2g} ({k})"
                    for v, e, k in zip(g["ours_over_paper"], g["err"], g["rows"], strict=False)
                )
                + (
                    f"; one factor for both rows: {'yes' if of['constant'] else 'no'} (χ² = "
                    f"{of['chi2']:.3g}, "
                    f"p = {of['p_constant']:.2g})"
                    if of
                    else ""
                )
                + "."
                + _fs_text(g["finite_size_factor"], 27000)
            )
        for d, pr in t.get("pressure", {}).items():
            L.append(
                f"- **P_G normalisation {d}D ({state}):** P_paper/P_ours = "
                + ", ".join(
                    f"{v:.3f} ± {e:.2g}"
                    for v, e in zip(pr["paper_over_ours"], pr["err"], strict=False)
                )
                + f" against 1 (pulls {', '.join(f'{p:+.1f}' for p in pr['pull_same'])}) and "
                "1/φ_paper "
                f"(pulls {', '.join(f'{p:+.1f}' for p in pr['pull_over_phi'])}): P_paper = "
                "P_virial "
                f"{'holds' if pr['holds_same'] else 'fails'}, P_paper = P_virial/φ "
                f"{'holds' if pr['holds_over_phi'] else 'fails'}."
            )
        if "k_column_3d" in t:
            c = t["k_column_3d"]
            L.append(
                f"- **3D K column ({state}):** K ∝ P_G^α between the two 3D rows: paper α = "
                f"{c['alpha_paper']:.3g}, "
                f"ours {c['alpha_ours']:.3g} ± {c['alpha_ours_err']:.2g} "
                f"({c['pull_paper_vs_ours']:+.1f}σ); 2D rows: "
                f"paper {c.get('alpha_paper_2d', float('nan')):.3g}, ours "
                f"{c.get('alpha_ours_2d', float('nan')):.3g}. "
                "The table's 3D K column is "
                f"{'consistent' if c['consistent'] else 'not consistent'} with the "
                f"K–P_G scaling of the same states."
            )
    return L


def write_analysis_markdown(path: Path, res: dict) -> None:
    cfg = res["config"]
    L = [
        f"# The paper's table at printed and at matched state (`{res['tag']}`)\n",
        f"`benchmarks/reproduce_paper.py matched {' '.join(res['argv'])}`. Matching variable: **z "
        "− z_iso** "
        f"(law {cfg['match_law']}, fitted to the printed states per dimension). P_G and K at the "
        "paper's N "
        "(× N_paper/N). Each cell paper / ours (± s.e. over packings); the z cell gives ours − "
        "paper in σ. "
        "K: the paper's protocol (mean subtracted, leak not modelled); K_fb: the same packings, "
        "force-balanced field.\n",
        "| dim | A_G | state | φ_nom | N × packings | z − z_iso | φ | P_G | K | K_fb | K/K(ref) "
        "paper / ours | ν |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in res["printed"] + res["matched"]:
        L.append(row_line(r, res["matching"]))
    L += ["", "## State matching", ""]
    for d, m in res["matching"]["dims"].items():
        if "error" in m:
            L.append(f"- {d}D: {m['error']}")
            continue
        L.append(
            f"- {d}D: a = {m['a']:.4g}, φ_c = {m['phi_c']:.5f} (χ²/dof = "
            f"{m['chi2']:.3g}/{m['dof']})."
        )
    if "frozen_from" in res["matching"]:
        L.append(
            f"- The matched runs use the φ_nom of `{res['matching']['frozen_from']['file']}` (the "
            "first pass; "
            "this pass added packings to the same ensembles), so the φ_nom below can differ from "
            "the ones run "
            "in the 4th decimal."
        )
    for k, m in res["matching"]["rows"].items():
        L.append(
            f"- {k}: target z − z_iso = {m['z_target']:.3g}: φ_nom {m['phi_printed']:.4f} → "
            f"{m['phi_match']:.4f} ± {m['phi_match_err']:.2g}"
            + (" (extrapolated)" if m["extrapolated"] else "")
        )
    L += ["", "## Normalisation tests (computed)", ""] + verdict_lines(res)
    fs = res["normalisation"].get("finite_size", {})
    for d, f in fs.items():
        L.append(
            f"- Finite size ({d}D, {f['source']}): K N/P_G² = {f['a']:.3g} + ({f['b']:.3g} ± "
            f"{f['b_err']:.2g})/N; "
            "the factor to the paper's N is given per test (`finite_size_factor`)."
        )
    if "extrapolation_test" in res:
        L += extrapolation_lines(res["extrapolation_test"])
    bad = [
        (s, k, r)
        for s in ("printed", "matched")
        for r in res.get(s, [])
        for k, v in r.get("ratios", {}).items()
        if k == "K" and not v["ok"]
    ]
    L += [
        "",
        "Ratio errors above the target: "
        + (
            ", ".join(
                f"{k} {r['dim']}D A_G {r['A_G_paper']:.3g} ({s}): "
                f"{100 * r['ratios'][k]['rel_err']:.1f} %, needs "
                f"{r['ratios'][k]['packings_needed']} packings"
                for s, k, r in bad
            )
            if bad
            else "none"
        )
        + ".",
        "",
        f"Wall time {res['wall_s_total']:.0f} s; load average {res['machine']['loadavg_start']} → "
        f"{res['machine']['loadavg_end']}.",
        "",
    ]
    atomic_write_text(path, "\n".join(L) + "\n")


def summary_lines(res) -> list:
    return verdict_lines(res)


def make_analysis_figure(path: Path, res: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(1, 3, figsize=(13.5, 3.8))
    for d, mk in ((2, "o"), (3, "s")):
        m = res["matching"]["dims"].get(str(d))
        for state, fill in (("printed", "none"), ("matched", None)):
            rs = [r for r in res.get(state, []) if r["dim"] == d]
            if rs:
                axs[0].errorbar(
                    [r["phi_nominal"] for r in rs],
                    [r["z_minus_ziso"]["mean"] for r in rs],
                    yerr=[r["z_minus_ziso"]["sem"] or 0 for r in rs],
                    fmt=mk,
                    mfc=fill,
                    capsize=2,
                    label=f"{d}D {state}",
                )
        if m and "error" not in m:
            x = np.linspace(
                m["phi_c"] + 1e-5,
                max(r["phi_nominal"] for r in res["printed"] + res["matched"] if r["dim"] == d)
                + 0.003,
                200,
            )
            axs[0].plot(x, m["a"] * np.sqrt(x - m["phi_c"]), "k-", lw=0.7)
        for r in [r for r in res["printed"] if r["dim"] == d]:
            axs[0].axhline(r["paper"]["z_minus_ziso"], color="C3", lw=0.5, ls=":")
    axs[0].set_xlabel("φ_nom")
    axs[0].set_ylabel("z − z_iso (dotted: paper's rows)")
    axs[0].legend(fontsize=7)
    r2p = sorted([r for r in res["printed"] if r["dim"] == 2], key=lambda r: r["A_G_paper"])
    if r2p:
        A = [r["A_G_paper"] for r in r2p]
        axs[1].plot(
            A,
            [r["ratios"]["K"]["paper"] if "ratios" in r else 1.0 for r in r2p],
            "k*-",
            label="paper",
        )
        for state, mk in (("printed", "o"), ("matched", "D")):
            rs = sorted(
                [r for r in res.get(state, []) if r["dim"] == 2], key=lambda r: r["A_G_paper"]
            )
            axs[1].errorbar(
                [r["A_G_paper"] for r in rs],
                [r["ratios"]["K"]["ours"] if "ratios" in r else 1.0 for r in rs],
                yerr=[r["ratios"]["K"]["err"] if "ratios" in r else 0 for r in rs],
                fmt=mk + "-",
                capsize=2,
                label=f"ours, {state}",
            )
        axs[1].set_yscale("log")
        axs[1].set_xticks(A, [f"{a * 1e4:.2f}" for a in A])
        axs[1].set_xlabel("row A_G (2D, units 1e-4)")
        axs[1].set_ylabel("K / K(A_G = 1.07e-4)")
        axs[1].legend(fontsize=7)
    for i, (state, mk) in enumerate((("printed", "o"), ("matched", "D"))):
        rs = res.get(state, [])
        x = np.arange(len(rs)) + 0.15 * i
        c = [r["paper"]["K"] / (r["K"]["value"] * r["scale_to_paper_N"]) for r in rs]
        ce = [ci * _rel(r["K"]["value"], r["K"]["stderr"]) for ci, r in zip(c, rs, strict=False)]
        axs[2].errorbar(x, c, yerr=ce, fmt=mk, capsize=2, label=state)
        if i == 0:
            axs[2].set_xticks(
                np.arange(len(rs)),
                [f"{r['dim']}D {r['A_G_paper']:.3g}" for r in rs],
                rotation=30,
                fontsize=7,
            )
    for f in CANDIDATE_FACTORS:
        axs[2].axhline(f, color="gray", lw=0.5, ls="--")
    axs[2].set_yscale("log")
    axs[2].set_ylabel("K_paper / K_ours (paper's N)")
    axs[2].legend(fontsize=7)
    fig.suptitle(f"Paper table at printed and matched z − z_iso ({res['tag']})", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ------------------------------------------------------------ matched
def row_with_force_balanced(scene, res, data_path, ref) -> dict:
    """:func:`reproduce_paper.row_result` plus the force-balanced refit of the same packings
    (the budget's protocol variant) and the ensemble's non-rattler phi spread."""
    r = row_result(scene, res, data_path, ref)
    budget = res["fit"].get("budget") or {}
    alt = [v for v in budget.get("variants", []) if v["source"] == "protocol"]
    if alt and "values" in alt[0]:
        v, s = alt[0]["values"], alt[0]["stat"]
        r["force_balanced"] = {
            "label": alt[0]["label"],
            "K": {"value": v["K"], "stderr": s["K"]},
            "nu": {"value": v.get("nu"), "stderr": s.get("nu")},
        }
    else:
        r["force_balanced"] = {
            "error": alt[0].get("error", "no protocol variant") if alt else "no budget"
        }
    r["shortfall"] = res.get("shortfall")
    return r


def run_rows(scenes, table, args, tag, phi_match=None, progress=True) -> list:
    """Run ``scenes`` (at the printed state, or at ``phi_match[scene.name]``) and return rows."""
    rows = []
    for sc in scenes:
        n = args.n2d if sc.dim == 2 else args.n3d
        pk = args.packings_2d if sc.dim == 2 else args.packings_3d
        sc = resized(sc, n, pk, args.centres)
        ref = paper_row(sc, table)
        sc = dataclasses.replace(sc, systematics=("protocol",))
        state = "printed"
        if phi_match is not None:
            sc = dataclasses.replace(
                sc, name=f"{sc.name}-matched", phi=phi_match[ref_key(ref)], A_G=None
            )
            state = "matched"
        d = args.work / f"{sc.name}_{tag}"
        print(
            f"[{state}] {sc.name}: N = {sc.n}, phi_nom = {sc.phi_nominal:.5f}, {sc.packings} "
            "packings "
            f"-> {d}",
            flush=True,
        )
        t = time.perf_counter()
        res = finished_run(sc, d)
        reused = res is not None
        if not reused:
            res = run_scene(sc, d, progress=progress)
        r = row_with_force_balanced(sc, res, d / "data.npz", ref)
        r["state"], r["wall_s"], r["reused"] = state, time.perf_counter() - t, reused
        rows.append(r)
    return rows


SAME_RUN_KEYS = (
    "name",
    "dim",
    "n",
    "phi",
    "A_G",
    "packings",
    "seed",
    "measure",
    "q_max",
    "classes",
    "systematics",
    "correlation_protocol",
    "leak",
)


def finished_run(scene, d: Path):
    """The earlier result in ``d`` (fit.json + run_log.json) when it was made by the same scene
    (the keys of ``SAME_RUN_KEYS`` and the response force/centres), else None: a rerun that
    adds packings to other rows does not re-measure the finished ones."""
    try:
        res = json.loads((d / "fit.json").read_text())
        log = json.loads((d / "run_log.json").read_text())
    except (OSError, ValueError):
        return None
    old, new = res.get("scene", {}), json.loads(json.dumps(scene.to_dict()))
    same = all(old.get(k) == new.get(k) for k in SAME_RUN_KEYS) and all(
        old.get("response", {}).get(k) == new.get("response", {}).get(k)
        for k in ("force", "max_centres")
    )
    return {**res, **log} if same and not res["fit"].get("error") else None


def ref_key(ref: dict) -> str:
    return f"{ref['dim']}d-{ref['A_G']:.3g}"


def matched_main(argv=None) -> int:
    ap = benchmark_parser(
        __doc__,
        HERE / "results" / "reproduce",
        HERE / "work" / "reproduce",
        quick="2D and 3D at N = 512, 4 packings, 2 centres",
    )
    ap.add_argument("--workdir", dest="work", type=Path, default=argparse.SUPPRESS, help="--work")
    ap.add_argument("--n2d", type=int, default=4096)
    ap.add_argument("--n3d", type=int, default=2048)
    ap.add_argument("--packings-2d", type=int, default=6)
    ap.add_argument("--packings-3d", type=int, default=10)
    ap.add_argument("--centres", type=int, default=4, help="response disc centres per packing")
    ap.add_argument("--max-ratio-err", type=float, default=0.05)
    ap.add_argument("--only", choices=("2d", "3d"), default=None)
    ap.add_argument("--tag", default=None)
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument(
        "--extrapolated-from",
        default=None,
        help="a matched result JSON at a smaller N: test K ∝ N (and P_G ∝ N) row by row",
    )
    ap.add_argument(
        "--match-from",
        default=None,
        help="reuse the matched phi_nom of an earlier result JSON (so that a rerun with more "
        "packings extends the same matched ensembles)",
    )
    args = ap.parse_args(argv)
    if args.quick:
        args.n2d, args.n3d, args.packings_2d, args.packings_3d, args.centres = 512, 512, 4, 4, 2
        if args.smoke:
            args.n2d, args.n3d, args.packings_2d, args.packings_3d, args.centres = 64, 64, 3, 4, 1
    tag = args.tag or ("quick" if args.quick else f"n{args.n2d}-n{args.n3d}")
    if args.replot:
        res = json.loads((args.out / f"matched_{tag}.json").read_text())
        write_analysis_markdown(args.out / f"matched_{tag}.md", res)
        make_analysis_figure(args.out / f"matched_{tag}.png", res)
        return 0
    try:
        table = json.loads(REF.read_text())["rows"]
    except (OSError, ValueError, KeyError) as exc:
        print(
            f"reproduce_paper matched: cannot read the paper table {REF} ({exc}); set "
            "VCTG_PAPER_TABLE to its path",
            file=sys.stderr,
        )
        return 2
    # the optional inputs are read before any ensemble is run: a bad file costs nothing
    frozen_phi, smaller = None, None
    if args.match_from:
        try:
            frozen = json.loads(Path(args.match_from).read_text())["matching"]
            # a pass that was itself frozen passes its own source's phi on, so that a chain
            # of passes keeps extending the same matched ensembles
            frozen_phi = (
                dict(frozen["frozen_from"]["phi_match"])
                if "frozen_from" in frozen
                else {k: m["phi_match"] for k, m in frozen["rows"].items() if m.get("phi_match")}
            )
        except (OSError, ValueError, KeyError, TypeError) as exc:
            print(
                f"reproduce_paper matched: cannot read --match-from {args.match_from} ({exc})",
                file=sys.stderr,
            )
            return 2
    if args.extrapolated_from:
        try:
            smaller = json.loads(Path(args.extrapolated_from).read_text())
        except (OSError, ValueError) as exc:
            print(
                f"reproduce_paper matched: cannot read --extrapolated-from "
                f"{args.extrapolated_from} ({exc})",
                file=sys.stderr,
            )
            return 2
    scenes = [load_scene(p) for p in sorted(SCENES.glob("*.toml"))]
    scenes = [s for s in scenes if args.only is None or f"{s.dim}d" == args.only]
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    res = {
        "tag": tag,
        "argv": recorded_argv(sys.argv[1:] if argv is None else list(argv)),
        "reference": repo_path(REF),
        "config": {
            "n": {"2": args.n2d, "3": args.n3d},
            "packings": {"2": args.packings_2d, "3": args.packings_3d},
            "centres": args.centres,
            "max_ratio_err": args.max_ratio_err,
            "matching": "z_minus_ziso",
            "match_law": "z - z_iso = a (phi_nom - phi_c)^(1/2)",
        },
        "machine": {
            "platform": platform.platform(),
            "python": platform.python_version(),
            "cpus": os.cpu_count(),
            "loadavg_start": [round(x, 2) for x in os.getloadavg()],
        },
    }
    progress = not args.no_progress
    printed = run_rows(scenes, table, args, tag, progress=progress)
    res["printed"] = printed
    res["matching"] = match_states(printed)
    phi_match = {
        k: m["phi_match"] for k, m in res["matching"]["rows"].items() if m.get("phi_match")
    }
    if frozen_phi is not None:
        phi_match = frozen_phi
        res["matching"]["frozen_from"] = {
            "file": repo_path(args.match_from),
            "phi_match": phi_match,
        }
    todo = [
        s
        for s in scenes
        if ref_key(paper_row(resized(s, args.n2d if s.dim == 2 else args.n3d), table)) in phi_match
    ]
    res["matched"] = run_rows(todo, table, args, tag, phi_match=phi_match, progress=progress)
    add_ratios(res, args.max_ratio_err)
    res["normalisation"] = normalisation_tests(res)
    if smaller is not None:
        res["extrapolation_test"] = extrapolation_test(
            res, smaller, repo_path(args.extrapolated_from)
        )
    res["wall_s_total"] = time.perf_counter() - t0
    res["machine"]["loadavg_end"] = [round(x, 2) for x in os.getloadavg()]
    stem = out / f"matched_{tag}"
    write_result(stem.with_suffix(".json"), res, __file__, args)
    write_analysis_markdown(stem.with_suffix(".md"), res)
    make_analysis_figure(stem.with_suffix(".png"), res)
    print(f"wrote {stem}.json, .md, .png in {res['wall_s_total']:.0f} s")
    for line in summary_lines(res):
        print(line)
    return 0


# ------------------------------------------------------------ readme
RESULTS = HERE / "results"
FORMS = HERE.parent / "derivations" / "paper_forms.md"
SCREEN = HERE.parent / "derivations" / "screening_forms.md"
START, END = "<!-- reproduction:begin -->", "<!-- reproduction:end -->"
AFTER = None  # the markers sit at the end of README.md


def errata(path: Path = FORMS) -> tuple[list, list]:
    """``(errata, screening)``: the 'Disagreements' bullets of the generated comparison, split
    into the body/supplement errata and the screening appendix's."""
    text = path.read_text()
    block = text.split("Disagreements:", 1)[1].split("\n| section |", 1)[0]
    items = [m.group(1).strip() for m in re.finditer(r"^- (.+)$", block, flags=re.M)]
    screening = [i for i in items if "(Screening" in i]
    return [i for i in items if i not in screening], screening


def _ratio(r):
    x = r.get("ratios", {}).get("K")
    return "1 (ref)" if x is None else f"{x['ours']:.3f} ± {x['err']:.2g}"


def table(res: dict) -> list:
    rows = {(r["dim"], r["A_G_paper"]): {"printed": r} for r in res["printed"]}
    for r in res["matched"]:
        rows[(r["dim"], r["A_G_paper"])]["matched"] = r
    L = [
        "| dim | A_G | paper: z − z_iso / P_G / K / K÷K_ref / ν | ours at printed A_G: z − z_iso / "
        "P_G / K / K÷K_ref "
        "| ours at matched z − z_iso: φ_nom / z − z_iso / P_G / K / K÷K_ref | ν ours (matched): "
        "paper protocol / force-balanced |",
        "|---|---|---|---|---|---|",
    ]
    for (d, ag), st in sorted(rows.items()):
        p = st["printed"]["paper"]
        pk = st["printed"].get("ratios", {}).get("K", {}).get("paper", 1.0)
        pnu = (
            "—"
            if p["nu"] is None
            else (f"{p['nu'][0]}–{p['nu'][1]}" if isinstance(p["nu"], list) else f"{p['nu']}")
        )
        cells = [
            f"{d}",
            f"{ag:.3g}",
            f"{p['z_minus_ziso']:.3g} / {p['P_G']:.3g} / {p['K']:.3g} / {pk:.3f} / {pnu}",
        ]
        for state in ("printed", "matched"):
            r = st.get(state)
            if r is None:
                cells.append("not run")
                continue
            s = r["scale_to_paper_N"]
            c = (
                f"{fmt_value(r['z_minus_ziso']['mean'], r['z_minus_ziso']['sem'])} / "
                f"{r['P_G']['mean'] * s:.3g} / "
                f"{fmt_value(r['K']['value'] * s, r['K']['stderr'] * s)} / {_ratio(r)}"
            )
            cells.append((f"{r['phi_nominal']:.4f} / " if state == "matched" else "") + c)
        m = st.get("matched")
        if m:
            nu, fb = m["nu"], m["force_balanced"].get("nu", {})
            nus = fmt_value(nu["value"], nu.get("stderr")) if nu["identified"] else "not identified"
            fbs = (
                fmt_value(fb.get("value"), fb.get("stderr")) if fb.get("value") is not None else "—"
            )
            cells.append(f"{nus} / {fbs}")
        else:
            cells.append("—")
        L.append("| " + " | ".join(cells) + " |")
    return L


def nu_verdict() -> list:
    """The estimator's verdict on 3D nu from the benchmarks that measured it."""
    L = []
    est = json.loads((RESULTS / "bench_estimator_p3d24.json").read_text())
    v3, st = est["verdict"]["3D"], [s for s in est["states"] if s["dim"] == 3][0]
    nu = v3["nu"]
    L.append(
        f"- Estimator (`bench_estimator_p3d24.json`, 3D N = {st['n']} × {st['n_packings']}, φ = "
        f"{st['phi_nominal']}, "
        f"q_max·d_small = {', '.join(f'{q:g}' for q in est['qd_grid'])}): ν = "
        f"{min(nu['force_balanced']):.3f}–{max(nu['force_balanced']):.3f} from the force-balanced "
        "field, "
        f"{min(nu['paper_leak_modelled']):.3f}–{max(nu['paper_leak_modelled']):.3f} from the "
        "paper's field with its leak "
        f"modelled, and {min(nu['paper_leak_ignored']):.4f}–{max(nu['paper_leak_ignored']):.4f} "
        "(the bound ½) from the "
        f"paper's field as the paper fitted it."
    )
    bud = json.loads((RESULTS / "bench_budget.json").read_text())
    for b in bud["budgets"]:
        if b["dim"] == 3 and b["estimator"] == "correlations" and "budget" in b:
            n = b["budget"]["nu"]
            L.append(
                f"- Budget (`bench_budget.json`, 3D N = {b['n_max']} × {b['packings_at_n_max']}): "
                f"ν = {n['value']:.3f} "
                f"± {n['stat']:.3f} (stat) ± {n['syst_total']:.3f} (syst); N → ∞: "
                f"{n['extrapolated'][0]:.3f} ± "
                f"{n['extrapolated'][1]:.3f}."
            )
    cvr = json.loads((RESULTS / "bench_corr_vs_response.json").read_text())
    for v in cvr["verdicts"]:
        m = re.match(r"- \*\*(.+?)\*\*", v)
        if m and m.group(1).startswith("3D N ="):
            L.append(
                f"- Correlations against response (`bench_corr_vs_response.json`): {m.group(1)}"
            )
    return L


def section(res: dict) -> str:
    cfg = res["config"]
    er, scr = errata()
    L = [
        "",
        "## Reproduction",
        "",
        "`python benchmarks/reproduce_paper.py matched` runs every row of the paper's table twice "
        "through the scene "
        "pipeline: at the printed A_G and at the φ_nom where our z − z_iso equals the row's "
        "(matching variable "
        f"z − z_iso, law `{cfg['match_law']}` through the printed states; normalisation-free, so "
        "P_G and K stay "
        f"free to test). 2D N = {cfg['n']['2']} × {cfg['packings']['2']} packings, 3D N = "
        f"{cfg['n']['3']} × "
        f"{cfg['packings']['3']} (the paper: 8192 and 27000); P_G and K are scaled to the paper's "
        "N (both ∝ N). "
        "K is fitted with the paper's protocol (mean subtracted, leak not modelled) as the paper "
        "did; "
        f"K÷K_ref is relative to 2D A_G = 1.07e-4 / 3D 2.56e-5. From `benchmarks/results/reproduce/"
        f"matched_{res['tag']}.json` (its last pass took {res['wall_s_total'] / 60:.0f} min; "
        "finished rows of "
        f"earlier passes are reused).",
        "",
    ]
    L += table(res)
    errs = [
        (r["state"], r["dim"], r["A_G_paper"], r["ratios"]["K"])
        for st in ("printed", "matched")
        for r in res[st]
        if "K" in r.get("ratios", {})
    ]
    bad = [e for e in errs if not e[3]["ok"]]
    L += [
        "",
        f"Statistical error of the K ratios: {min(e[3]['rel_err'] for e in errs) * 100:.1f}–"
        f"{max(e[3]['rel_err'] for e in errs) * 100:.1f} % (target "
        f"{cfg['max_ratio_err'] * 100:.0f} %)"
        + (
            "; above the target: "
            + ", ".join(
                f"{d}D A_G {a:.3g} ({s}) {x['rel_err'] * 100:.1f} %, would need "
                f"{x['packings_needed']} packings"
                for s, d, a, x in bad
            )
            if bad
            else ""
        )
        + ".",
    ]
    L += [
        "",
        "Normalisations, tested by computation at the matched state (printed state in the JSON):",
        "",
    ]
    L += [v for v in verdict_lines({"normalisation": {"matched": res["normalisation"]["matched"]}})]
    L += [
        "",
        f"Errata the derivations found in the paper's body and supplement ({len(er)}; from "
        "`derivations/paper_forms.md`, generated by `derivations/derive_paper_forms.py`):",
        "",
    ]
    L += [f"- {e}" for e in er]
    L += [
        "",
        f"The screening appendix adds {len(scr)} more disagreements (`derivations/paper_forms.md`, "
        "`derivations/screening_forms.md`).",
        "",
        "The estimator's verdict on 3D ν (the paper's table says ν ≈ 0.40, its text ν ≈ ½): the ½ "
        "is what the "
        "mean-subtracted field gives; the force-balanced field gives ν < ½ with errors:",
        "",
    ]
    L += nu_verdict()
    return "\n".join(L) + "\n"


def readme_main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="the README's Reproduction section")
    ap.add_argument("--tag", default="n4096-n2048")
    ap.add_argument("--out", type=Path, default=RESULTS / "reproduce", help="the matched results")
    ap.add_argument("--readme-file", type=Path, default=HERE.parent / "README.md")
    args = ap.parse_args(argv)
    path = args.out / f"matched_{args.tag}.json"
    try:
        res = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        print(
            f"reproduce_paper readme: cannot read {path} ({exc}); run "
            "benchmarks/reproduce_paper.py matched first",
            file=sys.stderr,
        )
        return 2
    replace_block(args.readme_file, START, END, section(res), after=AFTER)
    print(f"{args.readme_file}: Reproduction section from {path.name}")
    return 0


COMMANDS = {"shipped": shipped_main, "matched": matched_main, "readme": readme_main}


def main(argv=None) -> int:
    """Dispatch on the first argument (``shipped`` when it is not a command)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] in COMMANDS:
        return COMMANDS[argv[0]](argv[1:])
    return shipped_main(argv)


if __name__ == "__main__":
    sys.exit(main())
