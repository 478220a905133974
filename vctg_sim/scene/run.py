"""Run a scene: ensemble -> measurements -> fits -> ``report.md``, ``fit.json``, ``data.npz``,
figures and ``run_log.json`` in one output folder (:func:`run_scene`, ``vctg run``).

The scene keys, their defaults and checks are in :mod:`vctg_sim.scene.schema` (one table;
``vctg scene --template`` prints them as a commented scene file).  The stages:
:mod:`vctg_sim.ensemble.jammed_ensemble` (resumable ensemble in ``DIR/ensemble``),
:mod:`vctg_sim.scene.measure`, :mod:`vctg_sim.scene.fit` (every candidate class through
:func:`vctg_theory.fit.select_class`; a fit that raises is recorded, never substituted, and
the run exits 1), :mod:`vctg_sim.scene.report`.

Reproducible files: ``data.npz``, ``fit.json``, ``report.md`` and the packings depend only on
the scene (and the code), not on how its path was typed or where the output goes; what
varies from run to run (wall times, which packings were jammed or reused, the scene file's
path, the parser's notes) is in ``run_log.json`` -- including the wall times inside the fit
summaries (:func:`split_timings`).

One run at a time per ``DIR`` (:class:`vctg_sim.storage.dirlock.DirectoryLock`).  A run in
which fewer than ``packings`` packings jammed says so (``RuntimeError`` if fewer than two,
else the results are written and ``shortfall`` in ``fit.json`` says what is missing).

Shipped scenes (``vctg_sim/scenes/**.toml``) are run by name: :func:`shipped_scenes`,
:func:`resolve_scene`.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import difflib
import os
import sys
import time
import tomllib
from dataclasses import replace
from importlib import resources
from pathlib import Path
from typing import cast

import numpy as np

from vctg_sim.ensemble.cluster import environment_versions, scheduler_executor
from vctg_sim.ensemble.imported_ensemble import import_ensemble, source_files
from vctg_sim.ensemble.jammed_ensemble import ensemble_paths, load_ensemble, make_ensemble
from vctg_sim.ensemble.sheared_ensemble import shear_ensemble
from vctg_sim.formats.dispatch import read_packings
from vctg_sim.mechanics.fabric import anisotropy, cell_stress, fabric_tensor
from vctg_sim.packing.jammed import Packing, jamming_note
from vctg_sim.scene import figures as plot
from vctg_sim.scene.crystal import crystal_summary
from vctg_sim.scene.figures_shear import fig_stress_strain
from vctg_sim.scene.fit import fit_failure, fit_scene
from vctg_sim.scene.measure import measure_scene
from vctg_sim.scene.mechanics import mechanics_summary
from vctg_sim.scene.report import (
    ensemble_summary,
    fmt_value,
    write_data,
    write_fit_json,
    write_report,
)
from vctg_sim.scene.schema import (
    Scene,
    SceneError,
    load_scene,
    parse_scene,
    scene_reference_markdown,
    scene_template,
    type_diameters,
)
from vctg_sim.storage.dirlock import DirectoryLock, check_output_dir
from vctg_theory.fileio import write_json
from vctg_theory.stats import mean_sem_scalar

__all__ = [
    "Scene",
    "SceneError",
    "load_scene",
    "parse_scene",
    "default_scene_path",
    "shipped_scenes",
    "resolve_scene",
    "scene_listing",
    "run_scene",
    "fit_scene",
    "measure_scene",
    "run_main",
    "demo_main",
    "scenes_main",
    "scene_main",
    "RUN_LOG_NAME",
    "ENSEMBLE_SUBDIR",
]

RUN_LOG_NAME = "run_log.json"
ENSEMBLE_SUBDIR = "ensemble"
SHEAR_SUBDIR = "sheared"


# ============================================================================ shipped scenes
def _scenes_root() -> Path:
    return Path(str(resources.files("vctg_sim") / "scenes"))


def default_scene_path() -> Path:
    """The packaged default scene (``vctg_sim/scenes/default.toml``)."""
    return _scenes_root() / "default.toml"


def shipped_scenes() -> dict:
    """``{name: path}`` of the scenes shipped in ``vctg_sim/scenes/`` (``name``: the path
    below that folder without ``.toml``, e.g. ``"3d_classes"``, ``"paper/2d_AG1.04e-4"``),
    sorted by name."""
    root = _scenes_root()
    return {p.relative_to(root).with_suffix("").as_posix(): p for p in sorted(root.rglob("*.toml"))}


def resolve_scene(arg: Path | str) -> Path:
    """The scene file ``arg`` names: an existing path, else a shipped scene's name (with or
    without ``.toml``).  :class:`SceneError` listing close names otherwise."""
    p = Path(arg)
    if p.is_file():
        return p
    shipped = shipped_scenes()
    name = str(arg).removesuffix(".toml")
    if name in shipped:
        return shipped[name]
    if p.exists():
        raise SceneError(f"{arg}: is not a file; give a scene TOML file or a shipped scene name")
    close = difflib.get_close_matches(name, list(shipped), n=4, cutoff=0.4)
    if not close:
        close = [n for n in shipped if name.lower() in n.lower()][:4]
    hint = f"close names: {', '.join(close)}; " if close else ""
    raise SceneError(
        f"{arg}: no such scene file and no shipped scene of that name ({hint}"
        "'vctg scenes' lists the shipped scenes)"
    )


def _leading_comment(text: str) -> str:
    """The first sentence of a TOML file's leading comment block, on one line."""
    lines = []
    for ln in text.splitlines():
        s = ln.strip()
        if not s.startswith("#"):
            break
        lines.append(s.lstrip("#").strip())
    return " ".join(lines).split(". ", 1)[0].rstrip(".")


def scene_listing() -> list:
    """One row per shipped scene: ``(name, dim, n, packings, what it is for)`` -- from the
    file's ``description`` key, else its leading comment."""
    rows = []
    for name, path in shipped_scenes().items():
        text = path.read_text(encoding="utf-8")
        data = tomllib.loads(text)
        what = data.get("description") or _leading_comment(text)
        n = data.get("n")
        if n is None and "crystal" in data:  # follows from the crystal
            n = load_scene(path).n
        rows.append((name, data.get("dim"), n, data.get("packings"), what))
    return rows


def scenes_main(args) -> int:
    """``vctg scenes``: the shipped scenes, one line each."""
    rows = scene_listing()
    w = max(len(r[0]) for r in rows)
    print(f"{'name':<{w}}  dim      n  packings  what for")
    for name, dim, n, packings, what in rows:
        print(f"{name:<{w}}  {dim}D  {n:>6}  {packings:>8}  {what}")
    print(f"run one with: vctg run NAME --out DIR (files in {_scenes_root()})")
    return 0


def scene_main(args) -> int:
    """``vctg scene``: ``--template`` prints a commented scene with every key at its default
    (``--dim``), ``--reference`` the Markdown table of the keys, a scene file or name is
    checked (one line: what it is, plus the parser's notes)."""
    if args.template:
        sys.stdout.write(scene_template(args.dim))
        return 0
    if args.reference:
        sys.stdout.write(scene_reference_markdown())
        return 0
    if not args.scene:
        raise ValueError("give --template, --reference or a scene file / shipped scene name")
    s = load_scene(resolve_scene(args.scene))
    phi = f"phi = {s.phi:g}" if s.phi is not None else f"A_G = {s.A_G:g}"
    print(
        f"{s.source}: ok: scene {s.name!r}, {s.dim}D, n = {s.n}, {phi}, {s.packings} packings, "
        f"measure {', '.join(s.measure)}, classes {', '.join(cast(tuple, s.classes))}"
    )
    return 0


# ============================================================================ main job
def run_scene(
    scene: Scene,
    out_dir: Path | str = "vctg-out",
    progress: bool = True,
    figures: bool = True,
    executor: cf.Executor | None = None,
) -> dict:
    """Run a scene end to end into ``out_dir`` (locked for the run).

    ``executor``: a ``concurrent.futures.Executor`` (e.g. ``client.get_executor()`` of a dask
    cluster) for the per-packing tasks of the jamming, response and Hessian stages; this
    process still writes every file.  None: local process pools of ``scene.workers``.

    Returns the ``fit.json`` content plus this run's log (``timings_s``,
    ``ensemble_jammed_now``, ``ensemble_reused``: also written to ``run_log.json``)."""
    out = check_output_dir(out_dir, "out_dir")
    check_output_dir(out / ENSEMBLE_SUBDIR, "out_dir/ensemble")
    if scene.shear:
        check_output_dir(out / SHEAR_SUBDIR, "out_dir/sheared")
    with DirectoryLock(out):
        return _run_scene(scene, out, progress, figures, executor)


def _stage(progress: bool, text: str) -> None:
    if progress:
        print(text, file=sys.stderr, flush=True)


def _imported_stage(scene: Scene, ens_dir: Path, progress: bool):
    """The packings of ``[ensemble] files``, saved as native packing files in ``ens_dir``:
    ``(scene, [(packing, path)], warnings)``; the scene's ``phi`` becomes the packings'
    mean nominal packing fraction (read, not asked for)."""
    e = scene.ensemble
    src = Path(scene.source).parent if scene.source and Path(scene.source).is_file() else None
    options = {"relax": e["relax"], "length_scale": e["length_scale"], "unit_box": e["unit_box"]}
    if e["relax"]:
        options["ftol"] = scene.ftol
    diameters = type_diameters(e["type_diameters"])
    if diameters is not None:
        options["diameters_by_type"] = diameters
    imp = import_ensemble(
        e["files"],
        ens_dir,
        dim=scene.dim,
        n=scene.n,
        packings=scene.packings,
        fmt=e["format"],
        base=src,
        max_residual=e["max_residual"],
        reader_options=options,
        progress=progress,
    )
    phi = float(np.mean([p.phi_nominal for p in imp.packings]))
    notes = list(imp.warnings) + [f"{f} frame {k}: left out: {why}" for f, k, why in imp.rejected]
    return replace(scene, phi=phi), list(zip(imp.packings, imp.paths)), notes


def _run_scene(scene: Scene, out: Path, progress: bool, figures: bool, executor) -> dict:
    timings = {}
    t0 = time.perf_counter()
    ens_dir = out / ENSEMBLE_SUBDIR
    if scene.ensemble:
        scene, use, ens_warnings = _imported_stage(scene, ens_dir, progress)
        allp, er = [u[0] for u in use], None
    else:
        er = make_ensemble(
            scene.dim,
            scene.n,
            phi=scene.phi,
            A_G=scene.A_G,
            n_packings=scene.packings,
            base_seed=scene.seed,
            out_dir=ens_dir,
            ftol=scene.ftol,
            progress=progress,
            workers=scene.workers,
            method=scene.method,
            cell=scene.cell,
            executor=executor,
            crystal=scene.crystal_protocol(),
        )
        ens_warnings = list(er.warnings)
        allp = list(load_ensemble(ens_dir))
        use = [
            (pk, pth)
            for pk, pth in zip(allp, ensemble_paths(ens_dir))
            if pk.converged and pk.jammed
        ]
        use = use[: scene.packings]
    timings["ensemble"] = time.perf_counter() - t0
    n_unconv = sum(not pk.converged for pk in allp)
    n_unjammed = sum(pk.converged and not pk.jammed for pk in allp)
    not_conv = len(allp) - len(use)
    shortfall = None
    if len(use) < scene.packings:
        shortfall = (
            f"only {len(use)} of the scene's {scene.packings} packings are jammed "
            f"({n_unconv} not converged, {n_unjammed} converged but not jammed); "
            f"{jamming_note(scene.dim, scene.phi_nominal)}"
        )
        if len(use) < 2:
            raise RuntimeError(
                f"{shortfall}; need >= 2 jammed packings (in {ens_dir}); "
                "raise phi (or A_G) further above phi_J"
            )
    packings, paths = [u[0] for u in use], [u[1] for u in use]
    shear_info = None
    if scene.shear:
        packings, paths, shear_info = _shear_stage(scene, out, ens_dir, paths, progress, executor)
        timings["shear"] = shear_info.pop("wall_s")
        if len(packings) < len(use):
            shortfall = (
                f"{shortfall + '; ' if shortfall else ''}{len(use) - len(packings)} "
                f"packings are not jammed after the shear to gamma = {scene.shear['gamma']}"
            )
        if len(packings) < 2:
            raise RuntimeError(
                f"{shortfall}; need >= 2 jammed sheared packings (in {out / SHEAR_SUBDIR})"
            )
    t1 = time.perf_counter()
    data = measure_scene(scene, packings, paths, progress, executor)
    timings["measure"] = time.perf_counter() - t1
    write_data(out / "data.npz", data)
    t2 = time.perf_counter()
    classes = cast(tuple, scene.classes)  # set by Scene.__post_init__
    _stage(progress, f"fit: {len(classes)} classes ({', '.join(classes)}) ...")
    try:
        fitres = fit_scene(scene, data)
    except Exception as exc:  # noqa: BLE001 - recorded in fit.json / report.md, exit status 1
        fitres = fit_failure(exc)
    fit_timings = split_timings(fitres)  # run_log.json, not fit.json
    timings["fit"] = time.perf_counter() - t2
    summary = {
        "scene": scene.to_dict(),
        "n_packings": len(packings),
        "ensemble": ensemble_summary(data, scene.dim),
        "ensemble_dir": ENSEMBLE_SUBDIR,
        "shortfall": shortfall,
        "ensemble_warnings": ens_warnings,
        "measurement_warnings": list(data["warnings"]),
    }
    if "hessian" in scene.measure:
        summary["mechanics"] = mechanics_summary(data, fitres, scene.dim, scene.n)
    if scene.crystal:
        summary["crystal"] = crystal_summary(scene, fitres, data)
    if shear_info is not None:
        summary["shear"] = {
            k: v for k, v in shear_info.items() if k not in ("computed", "skipped", "curves")
        }
    figs = []
    if figures:
        t3 = time.perf_counter()
        fig_dir = out / "figures"
        if "error" in fitres:  # no fit to compare with: the measured-only figure
            fig_dir.mkdir(exist_ok=True)
            figs = [plot.fig_ensemble(scene, data, fig_dir / "ensemble.png")]
        else:
            figs = plot.scene_figures(
                scene,
                data,
                fitres,
                fig_dir,
                progress=lambda name: _stage(progress, f"figure: {name} ..."),
            )
        if shear_info is not None:
            fig_dir.mkdir(exist_ok=True)
            figs = list(figs) + [
                fig_stress_strain(shear_info["curves"], fig_dir / "stress_strain.png")
            ]
        plot.remove_stale_figures(fig_dir, figs)
        timings["figures"] = time.perf_counter() - t3
    summary["figures"] = [Path(f).name for f in figs]
    timings["total"] = time.perf_counter() - t0
    result = {**summary, "fit": dict(fitres)}
    write_fit_json(out / "fit.json", result)
    run_log = {
        "timings_s": timings,
        "fit_timings_s": fit_timings,
        "ensemble_jammed_now": [] if er is None else er.computed,
        "ensemble_reused": [] if er is None else er.skipped,
        # where this run read and wrote (fit.json and report.md name neither)
        "scene_file": _scene_file(scene.source),
        "out_dir": os.path.abspath(out),
        "scene_notes": list(scene.notes),
        # the packages and the FIRE path this run jammed with (numba's compiled FIRE gives
        # the numpy path's packings only to rounding)
        "environment": environment_versions(),
    }
    if shear_info is not None:
        run_log.update(sheared_now=shear_info["computed"], sheared_reused=shear_info["skipped"])
    write_json(out / RUN_LOG_NAME, run_log)
    ens_info = {"dir": ENSEMBLE_SUBDIR, "not_converged": not_conv}
    write_report(out / "report.md", scene, summary, fitres, data, ens_info)
    return {**result, **run_log}


def _scene_file(source):
    """A scene's source for run_log.json: a file's absolute path, else as given."""
    if source is not None and Path(source).is_file():
        return os.path.abspath(source)
    return source


def _shear_stage(scene, out, ens_dir, paths, progress, executor=None):
    """Shear the scene's jammed packings (``paths``) into ``out/sheared`` (one task per
    packing on ``executor``, else on ``scene.workers`` local processes); returns the
    jammed sheared packings, their paths and a summary (strain, ``tau/P``,
    ``|dev sigma|/P`` and fabric anisotropy as mean +- s.e., ``k`` sheared now / reused,
    ``wall_s``)."""
    t0 = time.perf_counter()
    ks = [int(Path(p).stem.split("_")[1]) for p in paths]
    sr = shear_ensemble(
        ens_dir,
        out / SHEAR_SUBDIR,
        scene.shear["gamma"],
        scene.shear["d_gamma"],
        method=scene.method,
        only=ks,
        executor=executor,
        workers=scene.workers,
        progress=progress,
    )
    done = [(Packing.load(p), p, c) for p, c in zip(sr.paths, sr.curve_paths)]
    sheared = [u for u in done if u[0].jammed]
    sig = [cell_stress(u[0]) for u in sheared]
    info = {
        "gamma": scene.shear["gamma"],
        "d_gamma": scene.shear["d_gamma"],
        "dir": SHEAR_SUBDIR,
        "n_jammed": len(sheared),
        "not_converged": sr.not_converged,
        "computed": sr.computed,
        "skipped": sr.skipped,
        "warnings": list(sr.warnings),
        "curves": [u[2] for u in sheared],
        "wall_s": time.perf_counter() - t0,
    }
    for name, vals in (
        ("stress_ratio", [-s[0, 1] / (np.trace(s) / scene.dim) for s in sig]),
        ("deviatoric_ratio", [anisotropy(s) for s in sig]),
        ("fabric_anisotropy", [anisotropy(fabric_tensor(u[0])) for u in sheared]),
    ):
        m, e = mean_sem_scalar(vals) if vals else (float("nan"), None)
        info[name] = {"mean": m, "sem": e}
    return [u[0] for u in sheared], [u[1] for u in sheared], info


#: keys of the fit summaries that hold wall times (moved from fit.json to run_log.json)
TIMING_KEYS = ("timing_s", "time_s", "fit_time_s")


def split_timings(tree, path: str = "fit") -> dict:
    """Remove every wall-time entry (:data:`TIMING_KEYS`) from the nested dicts/lists of
    ``tree`` in place; returns them as ``{"fit.fits.isotropic.timing_s": value, ...}``."""
    out = {}
    if isinstance(tree, dict):
        for k in [k for k in tree if k in TIMING_KEYS]:
            out[f"{path}.{k}"] = tree.pop(k)
        for k, v in tree.items():
            out.update(split_timings(v, f"{path}.{k}"))
    elif isinstance(tree, list):
        for i, v in enumerate(tree):
            out.update(split_timings(v, f"{path}.{i}"))
    return out


def summary_lines(res, out) -> list[str]:
    """The two lines a run prints about its result (``res``: ``run_scene``'s result or the
    ``fit.json`` it wrote; ``out``: the output folder as named to the user); the selected
    class's line is absent when the fit failed."""
    e = res["ensemble"]
    lines = [
        f"{out}: {res['n_packings']} packings, phi = {e['phi']['mean']:.4f}, "
        f"z - z_iso = {e['z_minus_ziso']['mean']:.4f}, P = {e['pressure']['mean']:.4g}"
    ]
    if not res["fit"].get("error"):
        sel = res["fit"]["selected"]
        f = res["fit"]["fits"][sel]
        vals = ", ".join(
            f"{k} = {fmt_value(p['value'], p['stderr'])}"
            for k, p in f["params"].items()
            if p["vary"]
        )
        lines.append(f"selected class: {sel} ({vals})")
    return lines


def _print_summary(res, out):
    lines = summary_lines(res, out)
    print(lines[0])
    err = res["fit"].get("error")
    if err:
        print(
            f"vctg: fit failed: {err['type']}: {err['message']} (measurements are written; "
            "see report.md)",
            file=sys.stderr,
        )
    else:
        print(lines[1])
    print(
        f"wrote {out}/report.md, fit.json, data.npz, figures/ ({len(res['figures'])} figures) "
        f"in {res['timings_s']['total']:.1f} s"
    )
    if res["shortfall"]:
        print(
            f"vctg: {res['shortfall']}; the results use {res['n_packings']} packings",
            file=sys.stderr,
        )


def _main(scene_path, out, scheduler=None) -> int:
    """Errors propagate (``vctg_sim.cli.main`` prints them in one line).  ``scheduler``: a
    dask scheduler's address; its workers run the per-packing tasks."""
    scene = load_scene(scene_path)
    check_output_dir(out, "--out")
    cluster = contextlib.nullcontext() if scheduler is None else scheduler_executor(scheduler)
    with cluster as executor:
        res = run_scene(scene, out, executor=executor)
    _print_summary(res, out)
    return 1 if (res["fit"].get("error") or res["shortfall"]) else 0


def measure_scene_table(files, fmt="auto", classes=None, measure=("correlations",), **ensemble):
    """The scene table of ``vctg measure``: the files' packings (``dim`` and ``n`` from the
    first frame, every frame counted) with ``[ensemble]`` keys ``ensemble`` (``relax``,
    ``max_residual``, ``type_diameters``, ...)."""
    paths = source_files(list(files), Path.cwd())
    options = {"relax": False}
    if ensemble.get("type_diameters"):
        options["diameters_by_type"] = type_diameters(ensemble["type_diameters"])
    frames = [read_packings(p, fmt, **options) for p in paths]
    first = frames[0][0]
    table = {
        "name": "measure",
        "dim": first.dim,
        "n": first.n,
        "packings": max(2, sum(len(f) for f in frames)),
        "measure": list(measure),
        "ensemble": {"files": [str(p) for p in paths], "format": fmt, **ensemble},
    }
    if classes:
        table["classes"] = list(classes)
    return table


def measure_main(args) -> int:
    """``vctg measure FILES... --format F --out DIR``: measurement, fit, report and figures
    on packings made elsewhere."""
    ensemble: dict[str, bool | float | list[str]] = {
        "relax": bool(args.relax),
        "max_residual": float(args.max_residual),
    }
    if args.type_diameters:
        ensemble["type_diameters"] = [e.strip() for e in args.type_diameters.split(",")]
    table = measure_scene_table(
        args.files,
        args.format,
        classes=[c.strip() for c in args.classes.split(",")] if args.classes else None,
        measure=[m.strip() for m in args.measure.split(",")],
        **ensemble,
    )
    scene = parse_scene(table, source="vctg measure", name="measure")
    check_output_dir(args.out, "--out")
    res = run_scene(scene, args.out)
    _print_summary(res, args.out)
    return 1 if (res["fit"].get("error") or res["shortfall"]) else 0


def run_main(args) -> int:
    """``vctg run [SCENE] --out DIR [--scheduler ADDRESS]``: ``SCENE`` a scene file or a
    shipped scene's name (:func:`resolve_scene`; none: the built-in default scene)."""
    scene = resolve_scene(args.scene) if args.scene else default_scene_path()
    return _main(scene, args.out, getattr(args, "scheduler", None))


def demo_main(args) -> int:
    """``vctg demo --out DIR``: the built-in default scene (the README's main job)."""
    return _main(default_scene_path(), args.out)
