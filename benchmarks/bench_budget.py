"""Error budget of the fitted moduli K and nu at one state in 2D and one in 3D (issue 9, part 3).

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

import argparse
import json
import math
import os
import platform
import shutil
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from bench_budget_report import (
    MODULI,
    chart,
    fmt,
    readme_paragraph,
    update_readme,
    verdict,  # noqa: E402
    write_markdown,
)

from vctg_sim.ensemble.jammed_ensemble import MANIFEST_NAME, ensemble_paths, packing_path  # noqa: E402
from vctg_sim.observables.point_force_response import PointForceResponse  # noqa: E402
from vctg_sim.packing.jammed import Packing  # noqa: E402
from vctg_sim.scene.run import ENSEMBLE_SUBDIR, load_scene, parse_scene, run_scene  # noqa: E402
from vctg_theory.defaults import default_q_max  # noqa: E402
from vctg_theory.fileio import atomic_write_text, write_json  # noqa: E402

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
    return {"from": str(src.relative_to(HERE.parent)), "copied": m}


def centres_used(packings, max_centres) -> list:
    """Disc centres each packing's response would use with ``max_centres``."""
    return [
        len(PointForceResponse(F=1.0, max_centres=max_centres).centres_for(p)) for p in packings
    ]


def not_run_reason(counts, base, variant) -> str:
    return (
        f"each packing offers at most {max(counts)} disc centre(s) (non-rattler grains within r0 of the box "
        f"centre, else the nearest one; per packing: {counts}), so {variant} centres would repeat the "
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
        "toml": str(path.relative_to(HERE.parent)),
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
                (dim, cfg["n_ref"], p, est, f, cfg["centres"][0]) for f in FORCES if f != BASE_FORCE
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


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--quick", action="store_true", help="N = 256, 512, 1024 x 4 packings (a few minutes)"
    )
    ap.add_argument(
        "--workers", type=int, default=None, help="processes for jamming and response (default 2)"
    )
    ap.add_argument(
        "--with-8192", action="store_true", help="2D N = 8192 even without a cached ensemble"
    )
    ap.add_argument(
        "--readme", action="store_true", help="copy the budget paragraph into README.md"
    )
    ap.add_argument(
        "--from-json", action="store_true", help="rewrite md/png/README from the saved JSON only"
    )
    ap.add_argument("--no-progress", action="store_true")
    a = ap.parse_args()
    mode = "quick" if a.quick else "full"
    tag = "bench_budget" + ("_quick" if a.quick else "")
    work_tag = "budget" + ("_quick" if a.quick else "")
    files = {k: f"benchmarks/results/{tag}.{k}" for k in ("json", "png", "md")}
    OUT.mkdir(exist_ok=True)
    if a.from_json:
        res = json.loads((OUT / f"{tag}.json").read_text())
        for r in res["rows"]:
            if "params" in r:
                mark_failed_sources(r)
        for c in res["centres_not_run"]:
            c["reason"] = not_run_reason(c["counts"], *res["config"]["centres"])
        res["budgets"] = budgets(res)
        res["verdict"] = verdict(res)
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
                "forces": list(FORCES),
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
                "protocol: |shift| on the paper's mean-subtracted field with its leak modelled (same packings)",
                "N: |value at the largest N − linear extrapolation in 1/N| (K via K·N/P², as a fraction of K)",
                f"force: largest |shift| for F = {', '.join(f'{f:g}' for f in FORCES if f != BASE_FORCE)} "
                f"vs {BASE_FORCE:g} × mean contact force at N_ref = {cfg['n_ref']}",
                f"centres: |shift| for {cfg['centres'][1]} vs {cfg['centres'][0]} response centres at N_ref",
                "force and centres: measured at N_ref, carried to N_max relatively (K) / absolutely (ν)",
                "syst total: quadrature sum (a scale, not a confidence interval)",
            ],
            "rows": [],
            "centres_not_run": [],
        }
        todo = plan(cfg, a.with_8192)
        print(f"{len(todo)} scenes ({mode}); work dir benchmarks/work/{work_tag}", flush=True)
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
                    f", copied {row['ensemble_reused']['copied']} from {row['ensemble_reused']['from']}"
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
        write_json(OUT / f"{tag}.json", res)
        res = json.loads((OUT / f"{tag}.json").read_text())
    write_markdown(res, OUT / f"{tag}.md")
    chart(res, OUT / f"{tag}.png")
    print(readme_paragraph(res))
    if a.readme:
        update_readme(readme_paragraph(res))
    print(f"wrote {files['json']}, {files['png']}, {files['md']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
