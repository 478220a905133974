"""Error budget of the fitted moduli K and nu at one state in 2D and one in 3D.

    python benchmarks/bench_budget.py [--quick] [--workers 2] [--readme] [--from-json]

Every number comes from scenes run by :func:`vctg_sim.scene.run.run_scene` (scene TOMLs written
into ``benchmarks/work/budget[_quick]/``) with ``systematics = ["q_max", "protocol"]``, so the
per-scene part of the budget is the scene's own (:mod:`vctg_sim.scene.budget`): the
statistical error over packings, the shift when the selected class is refitted at 0.7 and
0.85 q_max, and the shift on the other correlation protocol of the same packings (scenes
measure the force-balanced field; the other is the paper's mean-subtracted field with its
leak modelled).  This script adds the sources a single scene cannot see:

* **system size**: a finite-size series at fixed nominal phi (2D phi = 0.88, 3D phi = 0.69;
  full: N = 512, 1024, 2048, 4096; 2D N = 8192 only where a jammed ensemble is already cached
  under ``benchmarks/work`` or with ``--with-8192``).  ``q_max`` is held at a fixed multiple of
  the grain size (``q_max = q_default(N_ref) (N/N_ref)^(1/d)``, so ``q_max d_small`` is the same
  at every N): the series then changes the box in grain units and nothing else, and the
  cut-off dependence stays in the q_max entry.  The dimensionless ``k = K N / P^2`` (P the
  virial pressure in eps/L^d; K and P both grow ~N at fixed phi) and nu are fitted linearly in
  1/N (weighted least squares; errors scaled by sqrt(chi^2/dof) when that exceeds 1); the
  finite-size systematic is ``|y(N_max) - y(1/N -> 0)|`` (for K: that fraction of K).
* **response force**: F = 0.5e-3, 1e-3, 2e-3 x the packing's mean contact force (the linear
  regime) at N_ref; the spread is the largest shift from F = 1e-3.
* **number of centres**: the response averaged over 4 vs 8 disc centres per packing
  (quick: 2 vs 4) at N_ref.  A variant that would use the same centres in every packing
  (3D: fewer grains than that within r0 of the box centre) is not run, and is said so.

The budget is reported at the largest N of the series; the force and centres spreads are
measured at N_ref and carried over relatively for K and absolutely for nu (stated).  A
spread measured on the same packings contains part of the statistical noise of what was
varied (other q shells, other centres), so it is an upper scale, not a pure bias.  The total
systematic is the quadrature sum of the sources (a scale, not a confidence interval).
Estimators: 2D -- correlations jointly with the response (correlations fix K_2D, the
response alone fixes nu); 3D -- correlations alone (they fix K and nu), and jointly with the
response (the response is affordable in 3D at these N).

Ensembles already jammed under ``benchmarks/work`` with identical jamming parameters and
seeds (reproduce_paper.py, bench_screening.py, bench_estimator.py, ...) are copied, not
re-jammed.  Writes ``benchmarks/results/bench_budget[_quick].{json,png,md}``; ``--readme``
copies the short paragraph from the JSON into README.md between the ``budget`` markers.
"""

from __future__ import annotations

import json
import math
import os
import platform
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from vctg_sim.benchmarking import (
    benchmark_parser,
    bullet,
    replace_block,
    repo_path,
    save_figure,
    write_result,
)
from vctg_sim.ensemble.jammed_ensemble import MANIFEST_NAME, ensemble_paths, packing_path
from vctg_sim.observables.point_force_response import PointForceResponse
from vctg_sim.packing.jammed import Packing
from vctg_sim.scene.run import ENSEMBLE_SUBDIR, load_scene, parse_scene, run_scene
from vctg_theory.defaults import default_q_max
from vctg_theory.fileio import atomic_write_text, write_json

HERE = Path(__file__).resolve().parent
README = HERE.parent / "README.md"
OUT = HERE / "results"
WORK = HERE / "work"
BASE_FORCE = 1e-3
FORCES = (0.5e-3, 1e-3, 2e-3)
CONFIG = {
    "full": {
        "n_ref": 1024,
        "centres": (4, 8),
        "workers": 2,
        2: {
            "phi": 0.88,
            "sizes": {512: 8, 1024: 8, 2048: 8, 4096: 6},
            "optional": {8192: 4},
            "estimators": ("joint",),
        },
        3: {
            "phi": 0.69,
            "sizes": {512: 8, 1024: 8, 2048: 8, 4096: 6},
            "optional": {},
            "estimators": ("correlations", "joint"),
        },
    },
    "smoke": {
        "n_ref": 128,
        "centres": (1, 2),
        "workers": 1,
        "forces": (1e-3, 2e-3),
        2: {
            "phi": 0.88,
            "sizes": {64: 3, 128: 3},
            "optional": {},
            "estimators": ("joint",),
        },
        3: {
            "phi": 0.69,
            "sizes": {64: 4, 128: 4},
            "optional": {},
            "estimators": ("correlations",),
        },
    },
    "quick": {
        "n_ref": 512,
        "centres": (2, 4),
        "workers": 2,
        2: {
            "phi": 0.88,
            "sizes": {256: 4, 512: 4, 1024: 4},
            "optional": {},
            "estimators": ("joint",),
        },
        3: {
            "phi": 0.69,
            "sizes": {256: 4, 512: 4, 1024: 4},
            "optional": {},
            "estimators": ("correlations", "joint"),
        },
    },
}
EST_LABEL = {
    (2, "joint"): "2D, correlations + response",
    (3, "correlations"): "3D, correlations",
    (3, "joint"): "3D, correlations + response",
}


# ----------------------------------------------------------------------------- scenes
def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    return "[" + ", ".join(toml_value(x) for x in v) + "]"


def write_scene_toml(path: Path, top: dict, tables: dict) -> None:
    lines = ["# written by benchmarks/bench_budget.py"] + [
        f"{k} = {toml_value(v)}" for k, v in top.items()
    ]
    for name, tbl in tables.items():
        lines += ["", f"[{name}]"] + [f"{k} = {toml_value(v)}" for k, v in tbl.items()]
    atomic_write_text(path, "\n".join(lines) + "\n")


def scene_q_max(dim: int, n: int, n_ref: int) -> float:
    """q_max at a fixed multiple of the grain size: the default at n_ref, scaled (n/n_ref)^(1/d)."""
    return default_q_max(n_ref, dim) * (n / n_ref) ** (1.0 / dim)


def scene_name(dim, n, phi, est, force=None, centres=None) -> str:
    tail = "" if est == "correlations" else f"-F{force:g}-c{centres}"
    return f"{dim}d-n{n}-phi{phi:.4f}-{est}{tail}"


def make_scene(tag, dim, n, phi, packings, est, n_ref, workers, force=None, centres=None):
    """Write the scene TOML under benchmarks/work/<tag>/ and load it (validated)."""
    name = scene_name(dim, n, phi, est, force, centres)
    top = {
        "name": name,
        "dim": dim,
        "n": n,
        "phi": phi,
        "packings": packings,
        "seed": 0,
        "measure": ["correlations"] + (["response"] if est == "joint" else []),
        "q_max": scene_q_max(dim, n, n_ref),
        "classes": ["isotropic"],
        "workers": workers,
        "systematics": ["q_max", "protocol"],
    }
    tables = {"correlations": {"protocol": "force_balanced"}}
    if est == "joint":
        tables["response"] = {"force": force, "max_centres": centres}
    path = WORK / tag / f"{name}.toml"
    path.parent.mkdir(parents=True, exist_ok=True)
    write_scene_toml(path, top, tables)
    return load_scene(path), path


# ----------------------------------------------------------------------------- ensembles
def jam_params(scene) -> dict:
    return {
        "A_G": scene.A_G,
        "dim": scene.dim,
        "ftol": scene.ftol,
        "method": scene.method,
        "n": scene.n,
        "phi": scene.phi,
    }


def cached_ensembles(scene, exclude: Path | None = None) -> list:
    """``(folder, packings on disk from k = 0)`` of ensembles under benchmarks/work jammed with
    this scene's parameters and seed, most packings first."""
    want, found = jam_params(scene), []
    for man in WORK.rglob(MANIFEST_NAME):
        if exclude is not None and exclude in man.parents:
            continue
        try:
            m = json.loads(man.read_text())
        except (OSError, ValueError):
            continue
        if m.get("jam_params") != want or m.get("base_seed") != scene.seed:
            continue
        k = 0
        while packing_path(man.parent, k).is_file():
            k += 1
        if k:
            found.append((man.parent, k))
    return sorted(found, key=lambda f: (-f[1], str(f[0])))


def reuse_ensemble(scene, dest: Path) -> dict | None:
    """Copy the first ``packings`` packings of the largest matching cached ensemble into
    ``dest/ensemble`` (if ``dest`` has none yet); returns ``{from, copied}`` or None."""
    ens = dest / ENSEMBLE_SUBDIR
    if ens.exists():
        return None
    found = cached_ensembles(scene, exclude=dest)
    if not found:
        return None
    src, k = found[0]
    m = min(k, scene.packings)
    tmp = dest / (ENSEMBLE_SUBDIR + ".partial")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    for i in range(m):
        shutil.copy2(packing_path(src, i), packing_path(tmp, i))
    man = json.loads((src / MANIFEST_NAME).read_text())
    man["n_packings"] = m
    write_json(tmp / MANIFEST_NAME, man)
    tmp.rename(ens)
    return {"from": repo_path(src), "copied": m}


def centres_used(packings, max_centres) -> list:
    """Disc centres each packing's response would use with ``max_centres``."""
    return [
        len(PointForceResponse(F=1.0, max_centres=max_centres).centres_for(p)) for p in packings
    ]


def not_run_reason(counts, base, variant) -> str:
    return (
        f"each packing offers at most {max(counts)} disc centre(s) (non-rattler grains within r0 "
        "of the box "
        f"centre, else the nearest one; per packing: {counts}), so {variant} centres would repeat "
        "the "
        f"{base}-centre relaxations"
    )


# ----------------------------------------------------------------------------- one scene
def stat_of(err, ci68) -> dict:
    """The statistical error: the fit's standard error, or (none at a bound) half the 68 %
    interval's width, saying which."""
    if err is not None and math.isfinite(err):
        return {"stat": err, "stat_source": "standard error"}
    if ci68 and None not in ci68:
        return {"stat": (ci68[1] - ci68[0]) / 2, "stat_source": "half width of the 68 % interval"}
    return {"stat": float("nan"), "stat_source": "none"}


def mark_failed_sources(row) -> None:
    """The scene budget leaves a source at 0 when all its refits failed; a failed source is
    no spread: set it to None and say so in ``row["syst_status"]`` (in place)."""
    row["syst_status"] = {}
    for src in ("q_max", "protocol"):
        vs = [v for v in row["budget_variants"] if v["source"] == src]
        bad = [v["label"] for v in vs if "error" in v]
        row["syst_status"][src] = (
            "ok"
            if not bad
            else "failed"
            if len(bad) == len(vs)
            else "partial: " + ", ".join(bad) + " failed"
        )
        if vs and len(bad) == len(vs):
            for m in MODULI:
                row["params"][m]["syst"][src] = None


def run_one(scene, path: Path, tag: str, progress: bool) -> dict:
    dest = WORK / tag / scene.name
    reused = reuse_ensemble(scene, dest)
    t = time.perf_counter()
    row = {
        "name": scene.name,
        "toml": repo_path(path),
        "dim": scene.dim,
        "n": scene.n,
        "phi_nominal": scene.phi,
        "estimator": "joint" if "response" in scene.measure else "correlations",
        "force": scene.response["force"] if "response" in scene.measure else None,
        "centres": scene.response["max_centres"] if "response" in scene.measure else None,
        "q_max": scene.q_max,
        "packings_asked": scene.packings,
        "ensemble_reused": reused,
    }
    try:
        r = run_scene(scene, dest, progress=progress, figures=False)
    except RuntimeError as exc:  # too few jammed packings: recorded, the series goes on
        row["error"] = str(exc)
        return row
    pk = [Packing.load(p) for p in ensemble_paths(dest / ENSEMBLE_SUBDIR)[: scene.packings]]
    d_small = 2 * float(np.min(pk[0].radii))
    e, fit = r["ensemble"], r["fit"]
    row.update(
        packings=r["n_packings"],
        shortfall=r["shortfall"],
        d_small=d_small,
        qd=scene.q_max * d_small,
        pressure=[e["pressure"]["mean"], e["pressure"]["sem"]],
        phi=[e["phi"]["mean"], e["phi"]["sem"]],
        z_minus_ziso=[e["z_minus_ziso"]["mean"], e["z_minus_ziso"]["sem"]],
        jammed_now=len(r["ensemble_jammed_now"]),
        timings_s=r["timings_s"],
        warnings=r["ensemble_warnings"] + r["measurement_warnings"],
        wall_s=time.perf_counter() - t,
    )
    if "error" in fit:
        row["error"] = f"fit: {fit['error']['type']}: {fit['error']['message']}"
        return row
    b = fit["budget"]
    par = fit["fits"][fit["selected"]]["params"]
    row["params"] = {
        m: {
            "value": b["params"][m]["value"],
            **stat_of(b["params"][m]["stat"], par[m].get("ci68")),
            "syst": b["params"][m]["syst"],
            "ci68": par[m].get("ci68"),
            "at_bound": par[m].get("at_bound"),
        }
        for m in MODULI
    }
    row["budget_variants"], row["budget_failed"] = b["variants"], b["failed"]
    mark_failed_sources(row)
    K, sK = row["params"]["K"]["value"], row["params"]["K"]["stat"]
    P, sP = row["pressure"]
    k = K * scene.n / P**2
    row["k"] = [k, k * math.hypot(sK / K, 2 * sP / P)]
    if row["estimator"] == "joint":
        with np.load(dest / "data.npz") as z:
            row["response"] = {
                "relaxations": int(z["resp_relaxations"]),
                "unconverged": int(z["resp_unconverged"]),
                "contacts_broken": int(z["resp_contacts_broken"]),
                "packings_used": int(z["resp_packings_used"]),
                "centres_per_packing": centres_used(pk, scene.response["max_centres"]),
            }
    return row


# ----------------------------------------------------------------------------- budget
def extrapolate(n, y, s) -> dict:
    """Weighted least squares ``y = a + b / N`` -> ``a`` (the 1/N -> 0 value) with its error."""
    n, y, s = (np.asarray(v, float) for v in (n, y, s))
    A = np.column_stack([np.ones_like(n), 1 / n])
    W = 1 / s**2
    cov = np.linalg.inv(A.T @ (A * W[:, None]))
    beta = cov @ (A.T @ (W * y))
    chi2 = float(np.sum(W * (y - A @ beta) ** 2))
    dof = len(n) - 2
    scale = max(1.0, chi2 / dof) if dof > 0 else 1.0
    return {
        "value": float(beta[0]),
        "err": float(np.sqrt(cov[0, 0] * scale)),
        "slope": float(beta[1]),
        "slope_err": float(np.sqrt(cov[1, 1] * scale)),
        "chi2": chi2,
        "dof": dof,
        "err_scale": float(np.sqrt(scale)),
        "n": n.tolist(),
    }


def assemble(rows, dim, est, cfg) -> dict:
    """The budget of one estimator: the series, the extrapolations, the variants, the table."""
    mine = [r for r in rows if r["dim"] == dim and r["estimator"] == est and "error" not in r]
    base_c = cfg["centres"][0]
    is_base = (
        (lambda r: True)
        if est == "correlations"
        else (lambda r: r["force"] == BASE_FORCE and r["centres"] == base_c)
    )
    series = sorted((r for r in mine if is_base(r)), key=lambda r: r["n"])
    out = {
        "dim": dim,
        "estimator": est,
        "label": EST_LABEL[(dim, est)],
        "failed": [
            {"name": r["name"], "error": r["error"]}
            for r in rows
            if r["dim"] == dim and r["estimator"] == est and "error" in r
        ],
    }
    if len(series) < 2:
        out["error"] = f"{len(series)} size(s) of the series measured: no budget"
        return out
    top = series[-1]
    ns = [r["n"] for r in series]
    ext = {
        "k": extrapolate(ns, [r["k"][0] for r in series], [r["k"][1] for r in series]),
        "nu": extrapolate(
            ns,
            [r["params"]["nu"]["value"] for r in series],
            [r["params"]["nu"]["stat"] for r in series],
        ),
    }
    ref = next((r for r in series if r["n"] == cfg["n_ref"]), None)
    variants = {"force": [], "centres": []}
    if est == "joint" and ref is not None:
        for r in mine:
            if r["n"] != cfg["n_ref"] or is_base(r):
                continue
            src = "force" if r["centres"] == base_c else "centres"
            variants[src].append(
                {
                    "name": r["name"],
                    "force": r["force"],
                    "centres": r["centres"],
                    "K_rel_shift": r["params"]["K"]["value"] / ref["params"]["K"]["value"] - 1,
                    "nu_shift": r["params"]["nu"]["value"] - ref["params"]["nu"]["value"],
                    "K": r["params"]["K"]["value"],
                    "nu": r["params"]["nu"]["value"],
                }
            )
    not_run = [
        c for c in cfg.get("centres_not_run", []) if c["dim"] == dim and c["estimator"] == est
    ]
    status = {**top["syst_status"], "N": f"N = {ns[0]}-{ns[-1]}"}
    for src in ("force", "centres"):
        status[src] = (
            "n/a: correlations only"
            if est != "joint"
            else "not run: " + not_run[0]["reason"]
            if src == "centres" and not_run
            else "not measured (no N_ref scene)"
            if not variants[src]
            else "ok"
        )
    table = {}
    for m in MODULI:
        p = top["params"][m]
        v = p["value"]
        syst = {"q_max": p["syst"].get("q_max"), "protocol": p["syst"].get("protocol")}
        if m == "K":
            k_top = top["k"][0]
            syst["N"] = abs(k_top - ext["k"]["value"]) / k_top * v
        else:
            syst["N"] = abs(p["value"] - ext["nu"]["value"])
        for src in ("force", "centres"):
            vs = variants[src]
            if est != "joint" or not vs:
                syst[src] = None
            elif m == "K":
                syst[src] = max(abs(x["K_rel_shift"]) for x in vs) * v
            else:
                syst[src] = max(abs(x["nu_shift"]) for x in vs)
        total = math.sqrt(sum(x**2 for x in syst.values() if x is not None))
        table[m] = {
            "value": v,
            "stat": p["stat"],
            "stat_source": p["stat_source"],
            "syst": syst,
            "status": status,
            "syst_total": total,
            "ci68": p["ci68"],
            "at_bound": p["at_bound"],
        }
    table["K"]["k_at_N_max"] = top["k"]
    table["K"]["extrapolated_k"] = [ext["k"]["value"], ext["k"]["err"]]
    table["nu"]["extrapolated"] = [ext["nu"]["value"], ext["nu"]["err"]]
    out.update(
        n_max=top["n"],
        packings_at_n_max=top["packings"],
        n_ref=cfg["n_ref"],
        qd=top["qd"],
        series=[r["name"] for r in series],
        extrapolation=ext,
        variants=variants,
        budget=table,
        centres_not_run=not_run,
    )
    return out


def budgets(res) -> list:
    """Every estimator's budget, from the rows and the configuration saved in ``res``."""
    c = res["config"]
    cfg = {
        "n_ref": c["n_ref"],
        "centres": tuple(c["centres"]),
        "centres_not_run": res["centres_not_run"],
    }
    return [assemble(res["rows"], d, est, cfg) for d in (2, 3) for est in c[str(d)]["estimators"]]


# ----------------------------------------------------------------------------- main
def plan(cfg, with_8192: bool) -> list:
    """``(dim, n, packings, estimator, force, centres)`` of every scene, series first."""
    out = []
    for dim in (2, 3):
        c = cfg[dim]
        sizes = dict(c["sizes"])
        for n, p in c["optional"].items():
            if with_8192 or any(
                k >= p for _, k in cached_ensembles(load_probe(dim, n, c["phi"], p))
            ):
                sizes[n] = p
        for n, p in sorted(sizes.items()):
            for est in c["estimators"]:
                out.append((dim, n, p, est, BASE_FORCE, cfg["centres"][0]))
        for est in c["estimators"]:
            if est != "joint":
                continue
            p = sizes[cfg["n_ref"]]
            out += [
                (dim, cfg["n_ref"], p, est, f, cfg["centres"][0])
                for f in cfg.get("forces", FORCES)
                if f != BASE_FORCE
            ]
            out.append((dim, cfg["n_ref"], p, est, BASE_FORCE, cfg["centres"][1]))
    return out


def shifts(p) -> str:
    return ", ".join(
        f"{s} " + ("failed" if p["syst"][s] is None else f"{p['syst'][s]:.2g}")
        for s in ("q_max", "protocol")
    )


def load_probe(dim, n, phi, packings):
    """A scene with the jamming parameters of a state (to look up cached ensembles)."""
    return parse_scene(
        {"dim": dim, "n": n, "phi": phi, "packings": packings}, source="bench_budget"
    )


def main(argv=None) -> int:
    global OUT, WORK
    ap = benchmark_parser(
        __doc__, OUT, WORK, quick="N = 256, 512, 1024 x 4 packings (a few minutes)", readme=README
    )
    ap.add_argument(
        "--workers", type=int, default=None, help="processes for jamming and response (default 2)"
    )
    ap.add_argument(
        "--with-8192", action="store_true", help="2D N = 8192 even without a cached ensemble"
    )
    ap.add_argument("--from-json", action="store_true", help="the same as --replot")
    ap.add_argument("--no-progress", action="store_true")
    a = ap.parse_args(argv)
    OUT, WORK = a.out, a.work
    a.from_json = a.from_json or a.replot
    mode = ("smoke" if a.smoke else "quick") if a.quick else "full"
    tag = "bench_budget" + ("_quick" if a.quick else "")
    work_tag = "budget" + ("_quick" if a.quick else "") + ("_smoke" if a.quick and a.smoke else "")
    files = {k: repo_path(OUT / f"{tag}.{k}") for k in ("json", "png", "md")}
    OUT.mkdir(parents=True, exist_ok=True)
    if a.from_json:
        res = json.loads((OUT / f"{tag}.json").read_text())
        for r in res["rows"]:
            if "params" in r:
                mark_failed_sources(r)
        for c in res["centres_not_run"]:
            c["reason"] = not_run_reason(c["counts"], *res["config"]["centres"])
        res["budgets"] = budgets(res)
        res["verdict"] = verdict(res)
        # recomputed from the saved rows: their provenance is kept
        write_json(OUT / f"{tag}.json", res)
    else:
        cfg = CONFIG[mode]
        workers = a.workers or cfg["workers"]
        t0 = time.perf_counter()
        res = {
            "machine": {
                "platform": platform.platform(),
                "cpus": os.cpu_count(),
                "loadavg": [round(x, 2) for x in os.getloadavg()],
            },
            "quick": a.quick,
            "workers": workers,
            "files": files,
            "config": {
                "n_ref": cfg["n_ref"],
                "centres": list(cfg["centres"]),
                "forces": list(cfg.get("forces", FORCES)),
                "base_force": BASE_FORCE,
                **{
                    str(d): {
                        "phi": cfg[d]["phi"],
                        "sizes": {str(k): v for k, v in cfg[d]["sizes"].items()},
                        "optional": {str(k): v for k, v in cfg[d]["optional"].items()},
                        "estimators": list(cfg[d]["estimators"]),
                    }
                    for d in (2, 3)
                },
            },
            "rules": [
                "stat: the fit's standard error over packings (scene budget)",
                "q_max: largest |shift| refitted at 0.7 and 0.85 q_max (same packings)",
                "protocol: |shift| on the paper's mean-subtracted field with its leak modelled "
                "(same packings)",
                "N: |value at the largest N − linear extrapolation in 1/N| (K via K·N/P², as a "
                "fraction of K)",
                "force: largest |shift| for F = "
                f"{', '.join(f'{f:g}' for f in cfg.get('forces', FORCES) if f != BASE_FORCE)} "
                f"vs {BASE_FORCE:g} × mean contact force at N_ref = {cfg['n_ref']}",
                f"centres: |shift| for {cfg['centres'][1]} vs {cfg['centres'][0]} response centres "
                "at N_ref",
                "force and centres: measured at N_ref, carried to N_max relatively (K) / "
                "absolutely (ν)",
                "syst total: quadrature sum (a scale, not a confidence interval)",
            ],
            "rows": [],
            "centres_not_run": [],
        }
        todo = plan(cfg, a.with_8192)
        print(f"{len(todo)} scenes ({mode}); work dir {repo_path(WORK / work_tag)}", flush=True)
        for i, (dim, n, p, est, force, centres) in enumerate(todo, 1):
            scene, path = make_scene(
                work_tag,
                dim,
                n,
                cfg[dim]["phi"],
                p,
                est,
                cfg["n_ref"],
                workers,
                force if est == "joint" else None,
                centres if est == "joint" else None,
            )
            if est == "joint" and centres != cfg["centres"][0]:
                base = (
                    WORK
                    / work_tag
                    / scene_name(dim, n, cfg[dim]["phi"], est, force, cfg["centres"][0])
                    / ENSEMBLE_SUBDIR
                )
                pk = [Packing.load(q) for q in ensemble_paths(base)[:p]]
                counts = centres_used(pk, centres)
                if counts == centres_used(pk, cfg["centres"][0]):
                    reason = not_run_reason(counts, cfg["centres"][0], centres)
                    res["centres_not_run"].append(
                        {"dim": dim, "n": n, "estimator": est, "counts": counts, "reason": reason}
                    )
                    print(f"[{i}/{len(todo)}] {scene.name}: not run ({reason})", flush=True)
                    continue
            t = time.perf_counter()
            print(f"[{i}/{len(todo)}] {scene.name} (q_max = {scene.q_max:.4g}) ...", flush=True)
            row = run_one(scene, path, work_tag, not a.no_progress)
            res["rows"].append(row)
            if "error" in row:
                print(f"  failed: {row['error']}", flush=True)
                continue
            pK, pn = row["params"]["K"], row["params"]["nu"]
            print(
                f"  K = {fmt(pK['value'], pK['stat'])} ({shifts(pK)}), K·N/P² = {fmt(*row['k'])}, "
                f"nu = {fmt(pn['value'], pn['stat'])} ({shifts(pn)}); "
                f"{row['packings']} packings, jammed now {row['jammed_now']}"
                + (
                    f", copied {row['ensemble_reused']['copied']} from "
                    f"{row['ensemble_reused']['from']}"
                    if row["ensemble_reused"]
                    else ""
                )
                + f" ({time.perf_counter() - t:.0f} s, "
                f"total {time.perf_counter() - t0:.0f} s)",
                flush=True,
            )
        res["time_s"] = time.perf_counter() - t0
        res["machine"]["loadavg_end"] = [round(x, 2) for x in os.getloadavg()]
        res["failed"] = [
            {"name": r["name"], "error": r["error"]} for r in res["rows"] if "error" in r
        ]
        res["budgets"] = budgets(res)
        res["verdict"] = verdict(res)
        write_result(OUT / f"{tag}.json", res, __file__, a)
        res = json.loads((OUT / f"{tag}.json").read_text())
    write_markdown(res, OUT / f"{tag}.md")
    chart(res, OUT / f"{tag}.png")
    print(readme_paragraph(res))
    if a.readme:
        update_readme(readme_paragraph(res), a.readme_file)
    print(f"wrote {files['json']}, {files['png']}, {files['md']}")
    return 0


# ------------------------------------------------------------------- text and chart
# every number below is copied from the result JSON
MARK_START, MARK_END = "<!-- budget:begin -->", "<!-- budget:end -->"
SCREEN_END = "<!-- bench_screening:end -->"  # the budget paragraph goes after this block
MODULI = ("K", "nu")
SOURCES = ("q_max", "protocol", "N", "force", "centres")


def fmt(v, e=None, nd=3):
    if v is None:
        return "—"
    return f"{v:.{nd}g}" + ("" if e is None else f" ± {e:.2g}")


def size(b, m, x) -> str:
    """An error of modulus ``m``: K in % of K, nu absolute; tiny values as a bound."""
    if m == "K":
        x = 100 * x / b["value"]
        return "< 0.01 %" if x < 0.01 else f"{x:.2g} %"
    return "< 1e-4" if x < 1e-4 else f"{x:.2g}"


def src_cell(b, m, s) -> str:
    x = b["syst"][s]
    if x is not None:
        return size(b, m, x) + ("" if b["status"][s] in ("ok",) or s == "N" else " (partial)")
    st = b["status"][s]
    return (
        "n/a"
        if st.startswith("n/a")
        else "not run"
        if st.startswith("not run")
        else st.split(":")[0]
    )


def largest(b) -> str:
    s = max((s for s in SOURCES if b["syst"][s] is not None), key=lambda s: b["syst"][s])
    return s


def modulus_text(b, m) -> str:
    sym = "K" if m == "K" else "ν"
    big = largest(b)
    return (
        f"{sym} = {b['value']:.3g} ± {size(b, m, b['stat'])} (stat) ± "
        f"{size(b, m, b['syst_total'])} "
        f"(syst; largest {big} {size(b, m, b['syst'][big])}; syst/stat = "
        f"{b['syst_total'] / b['stat']:.1f})"
    )


def readme_paragraph(res) -> str:
    cfg = res["config"]
    parts = []
    for e in res["budgets"]:
        if "error" in e:
            parts.append(f"{e['label']}: no budget ({e['error']})")
            continue
        ek, en = e["budget"]["K"], e["budget"]["nu"]
        parts.append(
            f"{e['label']} (φ = {cfg[str(e['dim'])]['phi']}, N = {e['n_max']} × "
            f"{e['packings_at_n_max']}): "
            f"{modulus_text(ek, 'K')}, {modulus_text(en, 'nu')}; 1/N → 0: K·N/P² = "
            f"{fmt(*ek['extrapolated_k'])} (at N = {e['n_max']}: {fmt(*ek['k_at_N_max'])}), "
            f"ν = {fmt(*en['extrapolated'])}"
        )
    sizes = sorted({int(n) for d in ("2", "3") for n in cfg[d]["sizes"]})
    return (
        f"**Error budget** (`benchmarks/bench_budget.py`{' --quick' if res['quick'] else ''}; "
        "chart and "
        f"tables `{res['files']['md']}`, `.png`). Stat: the fit's error over packings. Syst, each "
        "the "
        "largest |shift| of the value: q_max (refits at 0.7, 0.85 q_max), protocol (the paper's "
        "mean-subtracted field with its leak modelled), N (largest N against the linear 1/N "
        "extrapolation of "
        f"a series N = {sizes[0]}–{sizes[-1]} at fixed q_max·d_small), response force "
        f"({min(cfg['forces']):g}–{max(cfg['forces']):g} × mean contact force) and centres "
        f"({cfg['centres'][0]} vs {cfg['centres'][1]}) at N = {cfg['n_ref']}; total in quadrature, "
        "a scale "
        "rather than an interval. K errors in % of K, ν absolute. "
        + "; ".join(parts)
        + "."
        + "".join(excess_scatter(e) for e in res["budgets"] if "error" not in e)
    )


def excess_scatter(e) -> str:
    """A sentence when a modulus scatters over the N series beyond its statistical errors."""
    out = ""
    for key, sym in (("k", "K·N/P²"), ("nu", "ν")):
        x = e["extrapolation"][key]
        if x["dof"] > 0 and x["chi2"] / x["dof"] > 3:
            out += (
                f" {e['label']}: {sym} over N scatters beyond its statistical errors (χ²/dof = "
                f"{x['chi2']:.2g}/{x['dof']} about a + b/N; the extrapolation's error is scaled by "
                f"{x['err_scale']:.1f}), so either its stat error is too small by about that "
                f"factor or {sym} "
                "depends on N in a way a + b/N does not follow."
            )
    return out


def verdict(res) -> str:
    """Which source dominates, per estimator and modulus (computed from the budgets)."""
    out = []
    for e in res["budgets"]:
        if "error" in e:
            continue
        for m in MODULI:
            b = e["budget"][m]
            big = largest(b)
            out.append(
                f"{e['label']} {'K' if m == 'K' else 'ν'}: largest systematic {big} "
                f"({b['syst'][big] / b['stat']:.1f}× stat), syst total / stat = "
                f"{b['syst_total'] / b['stat']:.1f}"
            )
    return "Dominant sources: " + "; ".join(out) + "."


def write_markdown(res, path):
    L = [
        f"# Error budget of K and ν ({'quick' if res['quick'] else 'full'})\n",
        f"Every number is in `{res['files']['json']}`. " + readme_paragraph(res) + "\n",
        res["verdict"] + "\n",
        "Rules: " + "; ".join(res["rules"]) + ".\n",
    ]
    for e in res["budgets"]:
        L.append(f"## {e['label']}\n")
        if "error" in e:
            L.append(f"No budget: {e['error']}.\n")
            continue
        L += [
            f"At N = {e['n_max']} × {e['packings_at_n_max']} packings, q_max d_small = "
            f"{e['qd']:.3g}. "
            "K columns in % of K, ν absolute.\n",
            "| modulus | value | stat | " + " | ".join(SOURCES) + " | syst total | 1/N → 0 |",
            "|---" * (len(SOURCES) + 5) + "|",
        ]
        for m in MODULI:
            b = e["budget"][m]
            stat, tot = size(b, m, b["stat"]), size(b, m, b["syst_total"])
            ex = (
                f"K·N/P² = {fmt(*b['extrapolated_k'])} (N_max: {fmt(*b['k_at_N_max'])})"
                if m == "K"
                else fmt(*b["extrapolated"])
            )
            L.append(
                f"| {'K' if m == 'K' else 'ν'} | {b['value']:.4g} | {stat} | "
                + " | ".join(src_cell(b, m, s) for s in SOURCES)
                + f" | {tot} | {ex} |"
            )
        notes = [
            f"{s_}: {b['status'][s_]}"
            for s_ in SOURCES
            if b["status"][s_] not in ("ok",) and s_ != "N"
        ]
        if e["dim"] == 2:
            bn, bk = e["budget"]["nu"]["syst"], e["budget"]["K"]["syst"]
            nu_z = max(bn["q_max"] or 0, bn["protocol"] or 0)
            k_z = max(bk["force"] or 0, bk["centres"] or 0) / e["budget"]["K"]["value"]
            L += [
                "",
                "In 2D the correlations fix K_2D alone and the response ν alone, so ν does not "
                "move with "
                f"q_max or the protocol (largest shift {nu_z:.1g}) and K not with the response "
                "force or centres "
                f"(largest relative shift {k_z:.1g}): zero up to the optimiser's tolerance.",
            ]
        if notes:
            L += ["", "Sources not (fully) measured: " + "; ".join(notes) + "."]
        L += [
            "",
            "Finite-size series (shifts: q_max / protocol, K in %):\n",
            "| N × packings | q_max (1/L) | q_max d_small | P (ε/L^d) | z − z_iso | K | K shifts | "
            "K·N/P² | ν | "
            "ν shifts | refits failed | response: relaxations, centres/packing, unconverged, "
            "contacts broken | wall s |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        byname = {r["name"]: r for r in res["rows"]}
        for nm in e["series"]:
            r = byname[nm]
            p = r["params"]

            def shifts(m, p=p):
                return " / ".join(
                    "failed" if p[m]["syst"][s_] is None else size(p[m], m, p[m]["syst"][s_])
                    for s_ in ("q_max", "protocol")
                )

            rs = r.get("response")
            resp = (
                "—"
                if rs is None
                else (
                    f"{rs['relaxations']}, {np.mean(rs['centres_per_packing']):.2g}, "
                    f"{rs['unconverged']}, {rs['contacts_broken']}"
                )
            )
            L.append(
                f"| {r['n']} × {r['packings']} | {r['q_max']:.4g} | {r['qd']:.3g} | "
                f"{fmt(*r['pressure'], 4)} | "
                f"{fmt(*r['z_minus_ziso'])} | {fmt(p['K']['value'], p['K']['stat'])} | "
                f"{shifts('K')} | "
                f"{fmt(*r['k'])} | {fmt(p['nu']['value'], p['nu']['stat'])} | {shifts('nu')} | "
                f"{', '.join(r['budget_failed']) or '—'} | {resp} | {r['wall_s']:.0f} |"
            )
        x = e["extrapolation"]
        L += [
            "",
            "Extrapolation (weighted least squares in 1/N): K·N/P² → "
            f"{fmt(x['k']['value'], x['k']['err'])} "
            f"(χ²/dof = {x['k']['chi2']:.2g}/{x['k']['dof']}), ν → "
            f"{fmt(x['nu']['value'], x['nu']['err'])} "
            f"(χ²/dof = {x['nu']['chi2']:.2g}/{x['nu']['dof']}).\n",
        ]
        for src in ("force", "centres"):
            for v in e["variants"][src]:
                L.append(
                    f"- {src} variant at N = {e['n_ref']} (F = {v['force']:g} f̄, {v['centres']} "
                    "centres): "
                    f"K {100 * v['K_rel_shift']:+.2g} %, ν {v['nu_shift']:+.2g}"
                )
        for c in e["centres_not_run"]:
            L.append(f"- centres variant not run at N = {c['n']}: {c['reason']}")
        L.append("")
    if res["failed"]:
        L += (
            ["## Scenes that failed\n"]
            + [f"- {f['name']}: {f['error']}" for f in res["failed"]]
            + [""]
        )
    L.append(
        f"Wall time {res['time_s']:.0f} s ({res['workers']} workers); load average "
        f"{res['machine']['loadavg']} → {res['machine']['loadavg_end']}."
    )
    atomic_write_text(path, "\n".join(L) + "\n")


# ----------------------------------------------------------------------------- chart
def chart(res, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    es = [e for e in res["budgets"] if "error" not in e]
    fig, axs = plt.subplots(
        len(es), 4, figsize=(17, 3.6 * len(es)), squeeze=False, layout="constrained"
    )
    cols = {
        "stat": "#000000",
        "q_max": "#0072B2",
        "protocol": "#D55E00",
        "N": "#009E73",
        "force": "#CC79A7",
        "centres": "#E69F00",
        "syst total": "#777777",
    }
    byname = {r["name"]: r for r in res["rows"]}
    for row, e in zip(axs, es, strict=False):
        for ax, m in zip(row[:2], MODULI, strict=False):
            b = e["budget"][m]
            scale = 100 / b["value"] if m == "K" else 1.0
            names = ["stat"] + list(SOURCES) + ["syst total"]
            vals = [b["stat"]] + [b["syst"][s] for s in SOURCES] + [b["syst_total"]]
            for i, (nm, v) in enumerate(zip(names, vals, strict=False)):
                if v is None:
                    ax.text(
                        i,
                        0,
                        src_cell(b, m, nm),
                        ha="center",
                        va="bottom",
                        fontsize=7,
                        color="0.4",
                        rotation=90,
                    )
                    continue
                ax.bar(i, v * scale, color=cols[nm], hatch="//" if nm == "syst total" else None)
                ax.text(
                    i,
                    v * scale,
                    size(b, m, v).replace(" %", ""),
                    ha="center",
                    va="bottom",
                    fontsize=6,
                )
            ax.set_xticks(range(len(names)), names, rotation=30, fontsize=8)
            ax.set_ylabel("% of K" if m == "K" else "absolute (ν)")
            ax.set_title(
                f"{e['label']}: {'K' if m == 'K' else 'ν'} = {b['value']:.4g} (N = {e['n_max']})",
                fontsize=8,
            )
        for ax, key in ((row[2], "k"), (row[3], "nu")):
            rs = [byname[nm] for nm in e["series"]]
            x = np.array([1 / r["n"] for r in rs])
            if key == "k":
                y, s = np.array([r["k"][0] for r in rs]), np.array([r["k"][1] for r in rs])
            else:
                y = np.array([r["params"]["nu"]["value"] for r in rs])
                s = np.array([r["params"]["nu"]["stat"] for r in rs])
            ex = e["extrapolation"][key]
            ax.errorbar(x, y, s, fmt="o", color="#0072B2", capsize=3, label="measured (± stat)")
            xx = np.linspace(0, x.max() * 1.05, 50)
            ax.plot(xx, ex["value"] + ex["slope"] * xx, "--", color="0.4", label="a + b/N")
            ax.errorbar(
                [0],
                [ex["value"]],
                [ex["err"]],
                fmt="s",
                color="#D55E00",
                capsize=3,
                label=f"1/N → 0: {ex['value']:.3g} ± {ex['err']:.2g}"
                + (
                    f" (error × {ex['err_scale']:.1f}: χ²/dof = {ex['chi2']:.2g}/{ex['dof']})"
                    if ex["err_scale"] > 1
                    else ""
                ),
            )
            for r, xi, yi in zip(rs, x, y, strict=False):
                ax.annotate(
                    str(r["n"]), (xi, yi), textcoords="offset points", xytext=(4, 4), fontsize=7
                )
            ax.set_xlabel("1/N")
            ax.set_ylabel("K·N/P²" if key == "k" else "ν")
            ax.set_xlim(left=-0.03 * x.max())
            ax.set_title(
                f"{e['label']}: {'K·N/P²' if key == 'k' else 'ν'} vs 1/N (q_max d_small = "
                f"{e['qd']:.2g})",
                fontsize=8,
            )
            ax.legend(fontsize=7)
    fig.suptitle(
        f"Error budget at φ = {res['config']['2']['phi']} (2D) and {res['config']['3']['phi']} "
        "(3D): "
        "stat vs each systematic; 1/N extrapolation",
        fontsize=10,
    )
    save_figure(fig, path, dpi=100)
    plt.close(fig)


def update_readme(paragraph: str, path) -> None:
    replace_block(path, MARK_START, MARK_END, bullet(paragraph), after=SCREEN_END)


if __name__ == "__main__":
    sys.exit(main())
