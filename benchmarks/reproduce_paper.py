"""Reproduce the paper's table 'Emergent elastic moduli' from the shipped paper scenes.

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
``../shared/reference/paper_table2.json`` (``VCTG_PAPER_TABLE`` overrides).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from vctg_sim.scene.run import Scene, load_scene, run_scene
from vctg_theory.defaults import default_q_max
from vctg_theory.fileio import atomic_write_text, write_json

HERE = Path(__file__).resolve().parent
SCENES = HERE.parent / "vctg_sim" / "scenes" / "paper"
REF = Path(
    os.environ.get(
        "VCTG_PAPER_TABLE", HERE.parent.parent / "shared" / "reference" / "paper_table2.json"
    )
)
N_PAPER = {2: 8192, 3: 27000}
A_G_REF_2D = 1.07e-4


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
        "protocol": scene.correlation_protocol,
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
        "(`vctg_sim/scenes/paper/`) run by `vctg_sim.scene.run.run_scene`. P_G and K are scaled to the "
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
            f"{r['P_G_ratio'][0]:.3f} / {r['P_G_ratio'][1]:.3f} | {r['K_ratio'][0]:.3f} / {r['K_ratio'][1]:.3f}"
            if "K_ratio" in r
            else "— | —"
        )
        L.append(
            f"| {r['dim']} | {p['A_G']:.3g} | {r['N']} × {r['packings']} | {p['phi']:.3f} / "
            f"{fmt_value(r['phi']['mean'], r['phi']['sem'], 4)} | {p['z_minus_ziso']:.3g} / "
            f"{fmt_value(r['z_minus_ziso']['mean'], r['z_minus_ziso']['sem'])} | {p['P_G']:.3g} / "
            f"{fmt_value(r['P_G']['mean'] * s, (r['P_G']['sem'] or 0) * s)} | {p['K']:.3g} / "
            f"{fmt_value(r['K']['value'] * s, (r['K']['stderr'] or 0) * s)} | {rat} | {pnu} / {nus} |"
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
            [r[key]["mean"] * k for r, k in zip(rows, s)],
            yerr=[(r[key]["sem"] or 0) * k for r, k in zip(rows, s)],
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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "--quick", action="store_true", help="2D and 3D at N = 1024, 6 packings, 2 response centres"
    )
    ap.add_argument("--n2d", type=int, default=None, help="2D grains (default: the scenes' 8192)")
    ap.add_argument("--n3d", type=int, default=None, help="3D grains (default: the scene's 8192)")
    ap.add_argument(
        "--packings", type=int, default=None, help="packings per row (default: the scenes')"
    )
    ap.add_argument("--centres", type=int, default=None, help="response disc centres per packing")
    ap.add_argument("--only", choices=("2d", "3d"), default=None)
    ap.add_argument("--workdir", default=str(HERE / "work"))
    ap.add_argument("--out", default=str(HERE / "results" / "reproduce"))
    ap.add_argument("--tag", default=None, help="result file stem (default: quick / shipped)")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    if args.quick:
        args.n2d, args.n3d = args.n2d or 1024, args.n3d or 1024
        args.packings, args.centres = args.packings or 6, args.centres or 2
    tag = args.tag or ("quick" if args.quick else "shipped")
    try:
        table = json.loads(REF.read_text())["rows"]
    except (OSError, ValueError, KeyError) as exc:
        print(f"reproduce_paper: cannot read the paper table {REF} ({exc})", file=sys.stderr)
        return 2
    scenes = [load_scene(p) for p in sorted(SCENES.glob("*.toml"))]
    scenes = [s for s in scenes if args.only is None or f"{s.dim}d" == args.only]
    out, work = Path(args.out), Path(args.workdir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    res = {
        "tag": tag,
        "argv": sys.argv[1:] if argv is None else list(argv),
        "reference": str(REF),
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
    write_json(out / f"{tag}.json", res)
    write_markdown(out / f"{tag}.md", res)
    make_figure(out / f"{tag}.png", res)
    print(f"wrote {out}/{tag}.json, .md, .png in {res['wall_s_total']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
