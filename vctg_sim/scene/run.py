"""Scenes: one small TOML file -> ensemble -> measurements -> fits -> report + figures.

A *scene* says what to simulate and what to report; ``vctg run scene.toml --out DIR``
(or :func:`run_scene`) does the rest and computes only what the scene reports:

1. makes or reuses the ensemble in ``DIR/ensemble`` (:func:`vctg_sim.ensemble.jammed_ensemble.make_ensemble`:
   resumable, progress bar; a rerun jams nothing that is already there);
2. measures what ``measure`` lists: ``"correlations"`` (``C(q)`` on the q lattice up to
   ``q_max``, per-packing angular profiles, real-space maps) and/or ``"response"``
   (point-force response maps and angular response, :mod:`vctg_sim.observables.point_force_response`) and/or
   ``"hessian"`` (mechanical moduli of each packing's cell from the Hessian, beside the
   emergent moduli of the fit: :mod:`vctg_sim.scene.mechanics`);
3. fits every candidate class to the measurements (jointly to correlations and response
   when both are measured), selects the smallest adequate class, and
4. writes ``DIR/data.npz`` (all measured arrays, atomic), ``DIR/fit.json`` (machine-
   readable results), ``DIR/report.md``, ``DIR/figures/*.png`` (figures of an earlier run
   that this one no longer makes are removed) and ``DIR/run_log.json`` (this run's wall
   times and which packings it jammed or reused).

Reproducible files: ``data.npz``, ``fit.json`` and the packings depend only on the scene
(and the code): two runs of one scene write byte-identical files; everything that varies
from run to run (timings, what was reused) is in ``run_log.json`` -- including the wall
times inside the fit summaries (``timing_s`` ..., :func:`split_timings`), so ``fit.json``'s
``fit`` entry is :meth:`SelectionResult.summary` without its timing fields.

One run at a time per ``DIR`` (:class:`vctg_sim.storage.dirlock.DirectoryLock`; a second one
raises :class:`vctg_sim.storage.dirlock.DirectoryBusy` naming the first).  A scene below the
jamming threshold (``phi < PHI_J``) is refused when it is parsed; a run in which fewer
than ``packings`` packings jammed says so (``RuntimeError`` if fewer than two, else the
results are written and ``shortfall`` in ``fit.json`` says what is missing).

Scene keys (unknown keys are rejected, with a suggestion for near misses)::

    name      = "default"        # optional, default: file stem
    dim       = 2                # required, 2 or 3
    n         = 1024             # required, grains per packing (>= 16)
    phi       = 0.88             # exactly one of phi (nominal N A_G / L^d) and A_G
    packings  = 10               # >= 2 (error bars are standard errors over packings)
    aspect    = 1.0              # optional: jam in a rectangular cell of unit volume whose
                                 # x side is aspect x the others (anisotropic compression)
    seed      = 0                # base seed of the ensemble
    measure   = ["correlations", "response"]   # and/or "hessian" (mechanical moduli)
    q_max     = 50.0             # |q| cutoff of correlations and fits (1/L); grain scale excluded
    classes   = ["isotropic", "square", "rectangular"]   # candidate classes (nested, small first)
    ftol      = 1e-12            # jamming force tolerance (optional)
    workers   = 2                # processes (optional)
    method    = "fire"           # jamming minimiser (optional)
    bootstrap = 0                # bootstrap resamples over packings for the selected class
    systematics = []             # error budget of the selected class: "q_max" (refits at
                                 # 0.7 and 0.85 q_max), "protocol" (refit on the other
                                 # correlation protocol of the same packings); stat and syst
                                 # are reported apart (vctg_sim.scene.budget)
    screening = "off"            # grain-scale length ell in C(q) = C_0/(1 + ell^2 q^2): "off",
                                 # "on" (every class with ell) or "auto" (kept only when the
                                 # likelihood-ratio test at SIGNIFICANCE asks for it)

    [correlations]               # optional
    n_theta = 36                 # angular bins (2D over (-pi, pi]; 3D polar over [0, pi])
    n_phi   = 36                 # 3D azimuthal bins
    protocol = "force_balanced"  # the raw lattice sum: divergence free up to grain-scale
                                 # terms, what the theory describes.  "paper": each packing's
                                 # mean grain stress subtracted (DESIGN 5), which adds
                                 # -sigma_bar rho(q), a term that is not divergence free
    leak     = "model"           # protocol "paper" only: "model" adds the leak measured from
                                 # the same packings to the fitted model; "ignore" fits as
                                 # the paper did

    [response]                   # optional (used when measure has "response")
    force       = 1e-3           # F in units of the packing's mean contact force (linear regime)
    max_centres = 8              # disc centres per packing (closest to the box centre)
    n_grid      = 32             # map cells per axis
    n_theta     = 24             # angular sectors on the annulus
    symmetrize  = false          # mirror-average about the y axis
    r0 = 0.05  a = 0.45  annulus = [0.075, 0.3]

    [shear]                      # optional: shear every jammed packing before measuring
    gamma   = 0.1                # quasi-static simple shear (x along y) to this strain ...
    d_gamma = 0.005              # ... in these steps, re-minimised at each
                                 # (DIR/sheared, resumable); classes also fitted rotated

Fitting goes through :func:`fit_scene`, i.e. :func:`vctg_theory.selection.select_class` /
:mod:`vctg_theory.fit` only (Whittle likelihood of the lattice correlations, joint with the
angular response on the annulus when measured; the isotropic class in ``(K, nu)``, reported
in ``(lam, mu)`` too).  In 2D the correlations fix only ``K_2D`` (isotropic) -- ``nu`` is
left undetermined unless the response is measured.  The fit needs the correlations, so
``measure`` must include ``"correlations"``.  If the fit raises, there is no substitute:
the failure (exception type and message) is recorded in ``fit.json`` and ``report.md``,
everything measured is still written, and ``vctg run``/``vctg demo`` exit with status 1.

Modules: this one (the :class:`Scene`, its TOML parsing and validation, :func:`run_scene`
and the CLI entry points); :mod:`vctg_sim.scene.measure` (:func:`measure_scene`);
:mod:`vctg_sim.scene.fit` (:func:`fit_scene`); :mod:`vctg_sim.scene.report` (``data.npz``,
``fit.json``, ``report.md``).
"""

from __future__ import annotations

import difflib
import math
import sys
import time
import tomllib
from dataclasses import asdict, dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from vctg_sim.ensemble.jammed_ensemble import ensemble_paths, load_ensemble, make_ensemble
from vctg_sim.ensemble.sheared_ensemble import shear_ensemble
from vctg_sim.mechanics.fabric import anisotropy, cell_stress, fabric_tensor
from vctg_sim.mechanics.quasistatic import strain_steps
from vctg_sim.packing.cell import aspect_cell
from vctg_sim.packing.jammed import PHI_J, Packing, check_jam_args, jamming_note
from vctg_sim.scene import figures as plot
from vctg_sim.scene.budget import SYSTEMATICS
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
from vctg_sim.storage.dirlock import DirectoryLock, check_output_dir
from vctg_theory.defaults import POINT_FORCE, default_q_max
from vctg_theory.fileio import write_json
from vctg_theory.fit import SCREENING_MODES, check_classes
from vctg_theory.moduli import NESTED_CLASSES
from vctg_theory.pointforce import PointForceProtocol
from vctg_theory.stats import mean_sem_scalar

__all__ = [
    "Scene",
    "SceneError",
    "load_scene",
    "parse_scene",
    "default_scene_path",
    "run_scene",
    "fit_scene",
    "measure_scene",
    "run_main",
    "demo_main",
    "RUN_LOG_NAME",
    "ENSEMBLE_SUBDIR",
]

RUN_LOG_NAME = "run_log.json"
ENSEMBLE_SUBDIR = "ensemble"
SHEAR_SUBDIR = "sheared"

_TWO_PI = 2.0 * np.pi
MEASUREMENTS = ("correlations", "response", "hessian")


# ============================================================================ scene
class SceneError(ValueError):
    """A scene file that cannot be used; the message names the file and the key."""


_TOP_KEYS = {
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
    "ftol",
    "workers",
    "method",
    "bootstrap",
    "screening",
    "systematics",
    "correlations",
    "response",
    "shear",
    "aspect",
}
_SHEAR_KEYS = {"gamma", "d_gamma"}
_CORR_KEYS = {"n_theta", "n_phi", "protocol", "leak"}
CORRELATION_PROTOCOLS = ("force_balanced", "paper")
LEAK_MODES = ("model", "ignore")
_RESP_KEYS = {"force", "max_centres", "n_grid", "n_theta", "symmetrize", "r0", "a", "annulus"}


@dataclass(frozen=True)
class Scene:
    """A validated scene (see the module docstring for the keys)."""

    name: str
    dim: int
    n: int
    phi: float | None
    A_G: float | None
    packings: int
    seed: int = 0
    measure: tuple = ("correlations",)
    q_max: float = 50.0
    classes: tuple = ("isotropic",)
    ftol: float = 1e-12
    workers: int = 2
    method: str = "fire"
    bootstrap: int = 0
    systematics: tuple = ()
    n_theta: int = 36
    n_phi: int | None = None
    correlation_protocol: str = "force_balanced"
    leak: str = "model"
    response: dict = field(default_factory=dict)
    screening: str = "off"
    shear: dict = field(default_factory=dict)
    aspect: float | None = None
    source: str | None = None

    @property
    def protocol(self) -> PointForceProtocol:
        """The point-force protocol of ``[response]`` (geometry only; lengths in units of L)."""
        r = self.response
        return PointForceProtocol(
            r0=r["r0"], a=r["a"], annulus=tuple(r["annulus"]), n_theta=r["n_theta"]
        )

    @property
    def subtract_mean(self) -> bool:
        """Whether the correlations subtract each packing's mean grain stress (protocol
        ``'paper'``)."""
        return self.correlation_protocol == "paper"

    @property
    def models_leak(self) -> bool:
        """Whether the fit adds the measured mean-subtraction leak to the model."""
        return self.subtract_mean and self.leak == "model"

    @property
    def phi_nominal(self) -> float:
        return self.phi if self.phi is not None else self.n * self.A_G

    def to_dict(self) -> dict:
        d = asdict(self)
        d["measure"], d["classes"] = list(self.measure), list(self.classes)
        for k in ("shear", "aspect"):  # a scene without them records what it did before
            if not d[k]:
                del d[k]
        return d

    @property
    def cell(self):
        """The periodic cell the packings are jammed in: None (the unit cube) or the
        :func:`~vctg_sim.packing.cell.aspect_cell` of ``aspect``."""
        return None if self.aspect is None else aspect_cell(self.dim, self.aspect)


def _suggest(key, known):
    m = difflib.get_close_matches(key, sorted(known), n=1, cutoff=0.5)
    if not m:
        m = [k for k in known if k.lower() == key.lower()]
    return f" (did you mean {m[0]!r}?)" if m else ""


def _check_keys(tbl, known, where, src):
    for k in tbl:
        if k not in known:
            raise SceneError(
                f"{src}: unknown key '{where}{k}'{_suggest(k, known)}; "
                f"known keys: {', '.join(sorted(known))}"
            )


def _get(
    tbl, key, kind, src, where="", default=None, required=False, lo=None, hi=None, lo_open=False
):
    """Typed scene value with a clear error naming the key."""
    name = f"{where}{key}"
    if key not in tbl:
        if required:
            raise SceneError(f"{src}: missing required key {name!r}")
        return default
    v = tbl[key]
    if kind is int:
        if isinstance(v, bool) or not isinstance(v, int):
            raise SceneError(f"{src}: key {name!r} must be an integer, got {v!r}")
    elif kind is float:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise SceneError(f"{src}: key {name!r} must be a finite number, got {v!r}")
        v = float(v)
    elif kind is str:
        if not isinstance(v, str) or not v:
            raise SceneError(f"{src}: key {name!r} must be a non-empty string, got {v!r}")
    elif kind is bool:
        if not isinstance(v, bool):
            raise SceneError(f"{src}: key {name!r} must be true or false, got {v!r}")
    if lo is not None and (v <= lo if lo_open else v < lo):
        raise SceneError(f"{src}: key {name!r} must be {'>' if lo_open else '>='} {lo}, got {v!r}")
    if hi is not None and v > hi:
        raise SceneError(f"{src}: key {name!r} must be <= {hi}, got {v!r}")
    return v


def parse_scene(data: dict, source: str = "<scene>", name: str | None = None) -> Scene:
    """Validate a scene table (as read from TOML) and return a :class:`Scene`.

    Raises :class:`SceneError` naming ``source`` and the offending key.
    """
    src = source
    if not isinstance(data, dict):
        raise SceneError(f"{src}: a scene is a TOML table, got {type(data).__name__}")
    _check_keys(data, _TOP_KEYS, "", src)
    dim = _get(data, "dim", int, src, required=True)
    if dim not in (2, 3):
        raise SceneError(f"{src}: key 'dim' must be 2 or 3, got {dim!r}")
    n = _get(data, "n", int, src, required=True, lo=16)
    if ("phi" in data) == ("A_G" in data):
        raise SceneError(f"{src}: give exactly one of the keys 'phi' and 'A_G'")
    phi = _get(data, "phi", float, src, lo=0.0, lo_open=True, hi=1.5)
    A_G = _get(data, "A_G", float, src, lo=0.0, lo_open=True)
    if A_G is not None and not n * A_G <= 1.5:
        raise SceneError(
            f"{src}: key 'A_G' gives a nominal packing fraction n*A_G = {n * A_G:.4g} > 1.5"
        )
    packings = _get(data, "packings", int, src, required=True, lo=2)
    seed = _get(data, "seed", int, src, default=0, lo=0)
    measure = data.get("measure", ["correlations"])
    if isinstance(measure, str):
        measure = [measure]
    if not isinstance(measure, list) or not measure or any(m not in MEASUREMENTS for m in measure):
        raise SceneError(
            f"{src}: key 'measure' must be a non-empty list of {list(MEASUREMENTS)}, "
            f"got {measure!r}"
        )
    measure = tuple(m for m in MEASUREMENTS if m in measure)
    if "correlations" not in measure:
        raise SceneError(
            f"{src}: key 'measure' must include 'correlations' (the fit of the "
            f"moduli needs them), got {list(measure)!r}"
        )
    q_max = _get(data, "q_max", float, src, default=default_q_max(n, dim), lo=_TWO_PI)
    classes = data.get("classes", list(NESTED_CLASSES[dim][:1]))
    if isinstance(classes, str):
        classes = [classes]
    if not isinstance(classes, list) or not classes or not all(isinstance(c, str) for c in classes):
        raise SceneError(
            f"{src}: key 'classes' must be a non-empty list of class names, got {classes!r}"
        )
    try:  # the classes the fitter supports, checked before anything is jammed
        resolved = check_classes(classes, dim)
    except ValueError as exc:
        raise SceneError(f"{src}: key 'classes': {exc}") from None
    ftol = _get(data, "ftol", float, src, default=1e-12, lo=0.0, lo_open=True)
    workers = _get(data, "workers", int, src, default=2, lo=1)
    method = _get(data, "method", str, src, default="fire")
    phi_nom = phi if phi is not None else n * A_G
    if phi_nom < PHI_J[dim]:
        raise SceneError(
            f"{src}: key '{'phi' if phi is not None else 'A_G'}': {jamming_note(dim, phi_nom)}: "
            "the packings would not be jammed (a scene measures jammed solids)"
        )
    aspect = _get(data, "aspect", float, src, lo=0.2, hi=5.0)
    try:  # the jamming arguments, checked as jam will check them (warnings pass through)
        check_jam_args(
            dim,
            n,
            phi,
            A_G,
            seed=seed,
            ftol=ftol,
            method=method,
            cell=None if aspect is None else aspect_cell(dim, aspect),
        )
    except ValueError as exc:
        raise SceneError(f"{src}: {exc}") from None
    bootstrap = _get(data, "bootstrap", int, src, default=0, lo=0)
    systematics = data.get("systematics", [])
    if (
        not isinstance(systematics, list)
        or any(x not in SYSTEMATICS for x in systematics)
        or len(set(systematics)) != len(systematics)
    ):
        raise SceneError(
            f"{src}: key 'systematics' must be a list of distinct values from "
            f"{list(SYSTEMATICS)}, got {systematics!r}"
        )
    screening = _get(data, "screening", str, src, default="off")
    if screening not in SCREENING_MODES:
        raise SceneError(
            f"{src}: key 'screening' must be one of {list(SCREENING_MODES)}, got {screening!r}"
        )

    corr = data.get("correlations", {})
    if not isinstance(corr, dict):
        raise SceneError(f"{src}: 'correlations' must be a table")
    if "subtract_mean" in corr:
        raise SceneError(
            f"{src}: key 'correlations.subtract_mean' was replaced by 'correlations.protocol' "
            f'(one of {list(CORRELATION_PROTOCOLS)}; true was "paper")'
        )
    _check_keys(corr, _CORR_KEYS, "correlations.", src)
    n_theta = _get(corr, "n_theta", int, src, "correlations.", default=36 if dim == 2 else 18, lo=4)
    n_phi = _get(corr, "n_phi", int, src, "correlations.", default=None if dim == 2 else 36, lo=4)
    corr_protocol = _get(corr, "protocol", str, src, "correlations.", default="force_balanced")
    if corr_protocol not in CORRELATION_PROTOCOLS:
        raise SceneError(
            f"{src}: key 'correlations.protocol' must be one of {list(CORRELATION_PROTOCOLS)}, "
            f"got {corr_protocol!r}"
        )
    leak = _get(corr, "leak", str, src, "correlations.", default="model")
    if leak not in LEAK_MODES:
        raise SceneError(
            f"{src}: key 'correlations.leak' must be one of {list(LEAK_MODES)}, got {leak!r}"
        )
    if "leak" in corr and corr_protocol != "paper":
        raise SceneError(
            f"{src}: key 'correlations.leak' is only used with correlations.protocol = \"paper\""
        )
    if dim == 2 and n_phi is not None:
        raise SceneError(f"{src}: key 'correlations.n_phi' is only used in 3D")

    resp_in = data.get("response", {})
    if not isinstance(resp_in, dict):
        raise SceneError(f"{src}: 'response' must be a table")
    _check_keys(resp_in, _RESP_KEYS, "response.", src)
    w = "response."
    resp = {
        "force": _get(
            resp_in, "force", float, src, w, default=POINT_FORCE["force"], lo=0.0, lo_open=True
        ),
        "max_centres": _get(
            resp_in, "max_centres", int, src, w, default=POINT_FORCE["max_centres"], lo=1
        ),
        "n_grid": _get(resp_in, "n_grid", int, src, w, default=POINT_FORCE["n_grid"], lo=4),
        "n_theta": _get(resp_in, "n_theta", int, src, w, default=POINT_FORCE["n_theta"], lo=4),
        "symmetrize": _get(resp_in, "symmetrize", bool, src, w, default=POINT_FORCE["symmetrize"]),
        "r0": _get(resp_in, "r0", float, src, w, default=POINT_FORCE["r0"], lo=0.0, lo_open=True),
        "a": _get(resp_in, "a", float, src, w, default=POINT_FORCE["a"], lo=0.0, lo_open=True),
    }
    ann = resp_in.get("annulus", list(POINT_FORCE["annulus"]))
    if (
        not isinstance(ann, list)
        or len(ann) != 2
        or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in ann)
        or not 0 <= ann[0] < ann[1] <= 0.5
    ):
        raise SceneError(
            f"{src}: key 'response.annulus' must be [r_in, r_out] with "
            f"0 <= r_in < r_out <= 0.5, got {ann!r}"
        )
    resp["annulus"] = [float(ann[0]), float(ann[1])]
    for k in ("n_grid", "n_theta"):
        if resp[k] % 2:
            raise SceneError(f"{src}: key 'response.{k}' must be even, got {resp[k]}")
    if not resp["a"] > resp["r0"]:
        raise SceneError(f"{src}: key 'response.a' must be > response.r0")
    sh = data.get("shear", {})
    if not isinstance(sh, dict):
        raise SceneError(f"{src}: 'shear' must be a table")
    _check_keys(sh, _SHEAR_KEYS, "shear.", src)
    shear = {}
    if sh:
        gamma = _get(
            sh, "gamma", float, src, "shear.", required=True, lo=0.0, lo_open=True, hi=10.0
        )
        d_gamma = _get(
            sh, "d_gamma", float, src, "shear.", default=min(0.005, gamma), lo=0.0, lo_open=True
        )
        try:
            strain_steps(gamma, d_gamma, ("shear.gamma", "shear.d_gamma"))
        except ValueError as exc:
            raise SceneError(f"{src}: key {exc}") from None
        shear = {"gamma": gamma, "d_gamma": d_gamma}
    nm = _get(data, "name", str, src, default=name or "scene")
    return Scene(
        name=nm,
        dim=dim,
        n=n,
        phi=phi,
        A_G=A_G,
        packings=packings,
        seed=seed,
        measure=measure,
        q_max=q_max,
        classes=tuple(resolved),
        ftol=ftol,
        workers=workers,
        method=method,
        bootstrap=bootstrap,
        systematics=tuple(x for x in SYSTEMATICS if x in systematics),
        n_theta=n_theta,
        n_phi=n_phi,
        correlation_protocol=corr_protocol,
        leak=leak,
        response=resp,
        screening=screening,
        shear=shear,
        aspect=aspect,
        source=source,
    )


def load_scene(path) -> Scene:
    """Read and validate a scene TOML file."""
    path = Path(path)
    try:
        text = path.read_bytes()
    except OSError as exc:
        raise SceneError(f"{path}: cannot read scene file ({exc.strerror or exc})") from None
    try:
        data = tomllib.loads(text.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise SceneError(f"{path}: not valid TOML ({exc})") from None
    return parse_scene(data, source=str(path), name=path.stem)


def default_scene_path() -> Path:
    """The packaged default scene (``vctg_sim/scenes/default.toml``)."""
    return Path(str(resources.files("vctg_sim") / "scenes" / "default.toml"))


# ============================================================================ main job
def run_scene(
    scene: Scene, out_dir="vctg-out", progress: bool = True, figures: bool = True
) -> dict:
    """Run a scene end to end into ``out_dir`` (locked for the run).

    Returns the ``fit.json`` content plus this run's log (``timings_s``,
    ``ensemble_jammed_now``, ``ensemble_reused``: also written to ``run_log.json``)."""
    out = check_output_dir(out_dir, "out_dir")
    check_output_dir(out / ENSEMBLE_SUBDIR, "out_dir/ensemble")
    if scene.shear:
        check_output_dir(out / SHEAR_SUBDIR, "out_dir/sheared")
    with DirectoryLock(out):
        return _run_scene(scene, out, progress, figures)


def _stage(progress: bool, text: str) -> None:
    if progress:
        print(text, file=sys.stderr, flush=True)


def _run_scene(scene: Scene, out: Path, progress: bool, figures: bool) -> dict:
    timings = {}
    t0 = time.perf_counter()
    ens_dir = out / ENSEMBLE_SUBDIR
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
    )
    timings["ensemble"] = time.perf_counter() - t0
    allp = list(load_ensemble(ens_dir))
    use = [
        (pk, pth) for pk, pth in zip(allp, ensemble_paths(ens_dir)) if pk.converged and pk.jammed
    ]
    use = use[: scene.packings]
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
        packings, paths, shear_info = _shear_stage(scene, out, ens_dir, paths, progress)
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
    data = measure_scene(scene, packings, paths, progress)
    timings["measure"] = time.perf_counter() - t1
    write_data(out / "data.npz", data)
    t2 = time.perf_counter()
    _stage(progress, f"fit: {len(scene.classes)} classes ({', '.join(scene.classes)}) ...")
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
        "ensemble_warnings": list(er.warnings),
        "measurement_warnings": list(data["warnings"]),
    }
    if "hessian" in scene.measure:
        summary["mechanics"] = mechanics_summary(data, fitres, scene.dim, scene.n)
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
        "ensemble_jammed_now": er.computed,
        "ensemble_reused": er.skipped,
    }
    if shear_info is not None:
        run_log.update(sheared_now=shear_info["computed"], sheared_reused=shear_info["skipped"])
    write_json(out / RUN_LOG_NAME, run_log)
    ens_info = {
        "dir": str(ens_dir),
        "jammed_now": len(er.computed),
        "reused": len(er.skipped),
        "not_converged": not_conv,
    }
    write_report(out / "report.md", scene, summary, fitres, data, timings, ens_info)
    return {**result, **run_log}


def _shear_stage(scene, out, ens_dir, paths, progress):
    """Shear the scene's jammed packings (``paths``) into ``out/sheared``; returns the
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


def _print_summary(res, out):
    e = res["ensemble"]
    print(
        f"{out}: {res['n_packings']} packings, phi = {e['phi']['mean']:.4f}, "
        f"z - z_iso = {e['z_minus_ziso']['mean']:.4f}, P = {e['pressure']['mean']:.4g}"
    )
    err = res["fit"].get("error")
    if err:
        print(
            f"vctg: fit failed: {err['type']}: {err['message']} (measurements are written; "
            "see report.md)",
            file=sys.stderr,
        )
    else:
        sel = res["fit"]["selected"]
        f = res["fit"]["fits"][sel]
        vals = ", ".join(
            f"{k} = {fmt_value(p['value'], p['stderr'])}"
            for k, p in f["params"].items()
            if p["vary"]
        )
        print(f"selected class: {sel} ({vals})")
    print(
        f"wrote {out}/report.md, fit.json, data.npz, figures/ ({len(res['figures'])} figures) "
        f"in {res['timings_s']['total']:.1f} s"
    )
    if res["shortfall"]:
        print(
            f"vctg: {res['shortfall']}; the results use {res['n_packings']} packings",
            file=sys.stderr,
        )


def _main(scene_path, out) -> int:
    """Errors propagate (``vctg_sim.cli.main`` prints them in one line)."""
    scene = load_scene(scene_path)
    check_output_dir(out, "--out")
    res = run_scene(scene, out)
    _print_summary(res, out)
    return 1 if (res["fit"].get("error") or res["shortfall"]) else 0


def run_main(args) -> int:
    """``vctg run [scene.toml] --out DIR`` (no scene: the built-in default scene)."""
    return _main(args.scene or default_scene_path(), args.out)


def demo_main(args) -> int:
    """``vctg demo --out DIR``: the built-in default scene (the README's main job)."""
    return _main(default_scene_path(), args.out)
