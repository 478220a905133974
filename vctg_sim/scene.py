"""Scenes: one small TOML file -> ensemble -> measurements -> fits -> report + figures.

A *scene* says what to simulate and what to report; ``vctg run scene.toml --out DIR``
(or :func:`run_scene`) does the rest and computes only what the scene reports:

1. makes or reuses the ensemble in ``DIR/ensemble`` (:func:`vctg_sim.ensemble.make_ensemble`:
   resumable, progress bar; a rerun jams nothing that is already there);
2. measures what ``measure`` lists: ``"correlations"`` (``C(q)`` on the q lattice up to
   ``q_max``, per-packing angular profiles, real-space maps) and/or ``"response"``
   (point-force response maps and angular response, :mod:`vctg_sim.response`);
3. fits every candidate class to the measurements (jointly to correlations and response
   when both are measured), selects the smallest adequate class, and
4. writes ``DIR/data.npz`` (all measured arrays, atomic), ``DIR/fit.json`` (machine-
   readable results), ``DIR/report.md`` and ``DIR/figures/*.png``.

Scene keys (unknown keys are rejected, with a suggestion for near misses)::

    name      = "default"        # optional, default: file stem
    dim       = 2                # required, 2 or 3
    n         = 1024             # required, grains per packing (>= 16)
    phi       = 0.88             # exactly one of phi (nominal N A_G / L^d) and A_G
    packings  = 10               # >= 2 (error bars are standard errors over packings)
    seed      = 0                # base seed of the ensemble
    measure   = ["correlations", "response"]
    q_max     = 50.0             # |q| cutoff of correlations and fits (1/L); grain scale excluded
    classes   = ["isotropic", "square", "rectangular"]   # candidate classes (nested, small first)
    ftol      = 1e-12            # jamming force tolerance (optional)
    workers   = 2                # processes (optional)
    method    = "fire"           # jamming minimiser (optional)
    bootstrap = 0                # bootstrap resamples over packings for the selected class

    [correlations]               # optional
    n_theta = 36                 # angular bins (2D over (-pi, pi]; 3D polar over [0, pi])
    n_phi   = 36                 # 3D azimuthal bins

    [response]                   # optional (used when measure has "response")
    force       = 1e-3           # F in units of the packing's mean contact force (linear regime)
    max_centres = 8              # disc centres per packing (closest to the box centre)
    n_grid      = 32             # map cells per axis
    n_theta     = 24             # angular sectors on the annulus
    symmetrize  = false          # mirror-average about the y axis
    r0 = 0.05  a = 0.45  annulus = [0.075, 0.3]

Fitting goes through :func:`fit_scene`, i.e. :func:`vctg_theory.selection.select_class` /
:mod:`vctg_theory.fit` only (Whittle likelihood of the lattice correlations, joint with the
angular response on the annulus when measured; the isotropic class in ``(K, nu)``, reported
in ``(lam, mu)`` too).  In 2D the correlations fix only ``K_2D`` (isotropic) -- ``nu`` is
left undetermined unless the response is measured.  The fit needs the correlations, so
``measure`` must include ``"correlations"``.  If the fit raises, there is no substitute:
the failure (exception type and message) is recorded in ``fit.json`` and ``report.md``,
everything measured is still written, and ``vctg run``/``vctg demo`` exit with status 1.
"""
from __future__ import annotations

import concurrent.futures as cf
import difflib
import json
import math
import os
import sys
import time
import tomllib
import warnings
from dataclasses import asdict, dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

__all__ = ["Scene", "SceneError", "load_scene", "parse_scene", "default_scene_path",
           "run_scene", "fit_scene", "measure_scene", "run_main", "demo_main"]

_TWO_PI = 2.0 * np.pi
MEASUREMENTS = ("correlations", "response")
#: profile-likelihood interval for nu: "auto" = only for fits whose covariance interval
#: reaches the bound nu = 1/2 (there the covariance is no confidence interval); True: always
_PROFILE = "auto"


# ============================================================================ scene
class SceneError(ValueError):
    """A scene file that cannot be used; the message names the file and the key."""


_TOP_KEYS = {"name", "dim", "n", "phi", "A_G", "packings", "seed", "measure", "q_max", "classes",
             "ftol", "workers", "method", "bootstrap", "correlations", "response"}
_CORR_KEYS = {"n_theta", "n_phi"}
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
    n_theta: int = 36
    n_phi: int | None = None
    response: dict = field(default_factory=dict)
    source: str | None = None

    @property
    def phi_nominal(self) -> float:
        return self.phi if self.phi is not None else self.n * self.A_G

    def to_dict(self) -> dict:
        d = asdict(self)
        d["measure"], d["classes"] = list(self.measure), list(self.classes)
        return d


def _suggest(key, known):
    m = difflib.get_close_matches(key, sorted(known), n=1, cutoff=0.5)
    if not m:
        m = [k for k in known if k.lower() == key.lower()]
    return f" (did you mean {m[0]!r}?)" if m else ""


def _check_keys(tbl, known, where, src):
    for k in tbl:
        if k not in known:
            raise SceneError(f"{src}: unknown key '{where}{k}'{_suggest(k, known)}; "
                             f"known keys: {', '.join(sorted(known))}")


def _get(tbl, key, kind, src, where="", default=None, required=False, lo=None, hi=None,
         lo_open=False):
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
    from vctg_theory import moduli, NESTED_CLASSES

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
        raise SceneError(f"{src}: key 'A_G' gives a nominal packing fraction n*A_G = "
                         f"{n * A_G:.4g} > 1.5")
    packings = _get(data, "packings", int, src, required=True, lo=2)
    seed = _get(data, "seed", int, src, default=0, lo=0)
    measure = data.get("measure", ["correlations"])
    if isinstance(measure, str):
        measure = [measure]
    if (not isinstance(measure, list) or not measure
            or any(m not in MEASUREMENTS for m in measure)):
        raise SceneError(f"{src}: key 'measure' must be a non-empty list of {list(MEASUREMENTS)}, "
                         f"got {measure!r}")
    measure = tuple(m for m in MEASUREMENTS if m in measure)
    if "correlations" not in measure:
        raise SceneError(f"{src}: key 'measure' must include 'correlations' (the fit of the "
                         f"moduli needs them), got {list(measure)!r}")
    M_def = max(2, min(8, int(round(n ** (1.0 / dim) / 4))))
    q_max = _get(data, "q_max", float, src, default=_TWO_PI * M_def, lo=_TWO_PI)
    classes = data.get("classes", list(NESTED_CLASSES[dim][:1]))
    if isinstance(classes, str):
        classes = [classes]
    if not isinstance(classes, list) or not classes or not all(isinstance(c, str) for c in classes):
        raise SceneError(f"{src}: key 'classes' must be a non-empty list of class names, got {classes!r}")
    resolved = []
    for c in classes:
        try:
            m = moduli(c, dim)
        except ValueError as exc:
            raise SceneError(f"{src}: key 'classes': {exc}") from None
        if not m.major_symmetric:
            raise SceneError(f"{src}: key 'classes': {c!r} has no major symmetry; the scene fit "
                             "supports major-symmetric classes")
        if m.name in resolved:
            raise SceneError(f"{src}: key 'classes' lists {c!r} twice")
        resolved.append(m.name)
    resolved.sort(key=lambda c: len(moduli(c, dim).params))     # nested: smallest first
    ftol = _get(data, "ftol", float, src, default=1e-12, lo=0.0, lo_open=True)
    workers = _get(data, "workers", int, src, default=2, lo=1)
    method = _get(data, "method", str, src, default="fire")
    bootstrap = _get(data, "bootstrap", int, src, default=0, lo=0)

    corr = data.get("correlations", {})
    if not isinstance(corr, dict):
        raise SceneError(f"{src}: 'correlations' must be a table")
    _check_keys(corr, _CORR_KEYS, "correlations.", src)
    n_theta = _get(corr, "n_theta", int, src, "correlations.", default=36 if dim == 2 else 18, lo=4)
    n_phi = _get(corr, "n_phi", int, src, "correlations.", default=None if dim == 2 else 36, lo=4)
    if dim == 2 and n_phi is not None:
        raise SceneError(f"{src}: key 'correlations.n_phi' is only used in 3D")

    resp_in = data.get("response", {})
    if not isinstance(resp_in, dict):
        raise SceneError(f"{src}: 'response' must be a table")
    _check_keys(resp_in, _RESP_KEYS, "response.", src)
    w = "response."
    resp = {
        "force": _get(resp_in, "force", float, src, w, default=1e-3, lo=0.0, lo_open=True),
        "max_centres": _get(resp_in, "max_centres", int, src, w, default=8, lo=1),
        "n_grid": _get(resp_in, "n_grid", int, src, w, default=32, lo=4),
        "n_theta": _get(resp_in, "n_theta", int, src, w, default=24, lo=4),
        "symmetrize": _get(resp_in, "symmetrize", bool, src, w, default=False),
        "r0": _get(resp_in, "r0", float, src, w, default=0.05, lo=0.0, lo_open=True),
        "a": _get(resp_in, "a", float, src, w, default=0.45, lo=0.0, lo_open=True),
    }
    ann = resp_in.get("annulus", [0.075, 0.3])
    if (not isinstance(ann, list) or len(ann) != 2
            or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in ann)
            or not 0 <= ann[0] < ann[1] <= 0.5):
        raise SceneError(f"{src}: key 'response.annulus' must be [r_in, r_out] with "
                         f"0 <= r_in < r_out <= 0.5, got {ann!r}")
    resp["annulus"] = [float(ann[0]), float(ann[1])]
    for k in ("n_grid", "n_theta"):
        if resp[k] % 2:
            raise SceneError(f"{src}: key 'response.{k}' must be even, got {resp[k]}")
    if not resp["a"] > resp["r0"]:
        raise SceneError(f"{src}: key 'response.a' must be > response.r0")
    nm = _get(data, "name", str, src, default=name or "scene")
    return Scene(name=nm, dim=dim, n=n, phi=phi, A_G=A_G, packings=packings, seed=seed,
                 measure=measure, q_max=q_max, classes=tuple(resolved), ftol=ftol,
                 workers=workers, method=method, bootstrap=bootstrap, n_theta=n_theta,
                 n_phi=n_phi, response=resp, source=source)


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


# ============================================================================ io helpers
def _atomic_write_bytes(path: Path, writer):
    path = Path(path)
    tmp = path.with_name(f".tmp-{os.getpid()}-{path.name}")
    try:
        with open(tmp, "wb") as fh:
            writer(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def _atomic_write_text(path: Path, text: str):
    _atomic_write_bytes(path, lambda fh: fh.write(text.encode("utf-8")))


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(float(x)) else None
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    return x


# ============================================================================ measurement
def _angular_bins(q, dim, n_theta, n_phi):
    """Bin index of each lattice q (2D: theta = atan2(q_y, q_x) over (-pi, pi]; 3D:
    polar angle over [0, pi] x azimuth over (-pi, pi]), number of bins, bin centres."""
    phi = np.arctan2(q[:, 1], q[:, 0])
    te = np.linspace(-np.pi, np.pi, n_theta + 1) if dim == 2 else np.linspace(0, np.pi, n_theta + 1)
    if dim == 2:
        it = np.clip(np.searchsorted(te, phi, side="left") - 1, 0, n_theta - 1)
        return it, n_theta, 0.5 * (te[1:] + te[:-1]), None
    th = np.arccos(np.clip(q[:, 2] / np.linalg.norm(q, axis=1), -1, 1))
    pe = np.linspace(-np.pi, np.pi, n_phi + 1)
    it = np.clip(np.searchsorted(te, th, side="right") - 1, 0, n_theta - 1)
    ip = np.clip(np.searchsorted(pe, phi, side="left") - 1, 0, n_phi - 1)
    return it * n_phi + ip, n_theta * n_phi, 0.5 * (te[1:] + te[:-1]), 0.5 * (pe[1:] + pe[:-1])


def _bin_mean(values, idx, nb):
    """Mean of ``values [nq, ...]`` over lattice points in each bin -> ``[nb, ...]`` (NaN if empty)."""
    flat = values.reshape(values.shape[0], -1)
    cnt = np.bincount(idx, minlength=nb).astype(float)
    out = np.stack([np.bincount(idx, weights=flat[:, k], minlength=nb) for k in range(flat.shape[1])], -1)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = out / cnt[:, None]
    out[cnt == 0] = np.nan
    return out.reshape((nb,) + values.shape[1:])


def _mean_sem(stack):
    stack = np.asarray(stack, dtype=float)
    m = stack.mean(axis=0)
    s = stack.std(axis=0, ddof=1) / np.sqrt(stack.shape[0]) if stack.shape[0] > 1 else np.full_like(m, np.nan)
    return m, s


def _response_task(path, params):
    """Worker: point-force response of one packing (top level for process pools)."""
    from vctg_sim.packing import Packing
    from vctg_sim.response import PointForceResponse
    p = Packing.load(path)
    fbar = float(np.linalg.norm(p.contact_forces, axis=1).mean())
    F = params["force"] * fbar
    r = PointForceResponse(F=F, r0=params["r0"], a=params["a"], n_grid=params["n_grid"],
                           max_centres=params["max_centres"], symmetrize=params["symmetrize"],
                           annulus=tuple(params["annulus"]), n_theta=params["n_theta"])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r.compute(p)
    if r.n_packings == 0:
        return None, r.records, F
    th, ang, _ = r.angular()
    # normalise by F so packings with different mean contact forces average consistently
    return {"map": r.map / F, "ang": ang / F, "bg": r.background, "coords": r.coords,
            "theta": th}, r.records, F


def measure_scene(scene: Scene, packings: list, paths: list, progress: bool = True) -> dict:
    """Measure what the scene asks for; returns a flat dict of arrays/scalars (-> data.npz)."""
    from tqdm.auto import tqdm
    from vctg_sim.correlations import StressCorrelation

    d = scene.dim
    out = {}
    out["packing_seed"] = np.array([p.seed for p in packings])
    out["packing_phi"] = np.array([p.phi for p in packings])
    out["packing_z_minus_ziso"] = np.array([p.z - 2 * d for p in packings])
    out["packing_pressure"] = np.array([p.pressure for p in packings])
    out["packing_rattler_fraction"] = np.array([np.mean(p.rattler) for p in packings])
    out["packing_mean_contact_force"] = np.array(
        [np.linalg.norm(p.contact_forces, axis=1).mean() for p in packings])
    if "correlations" in scene.measure:
        sc = StressCorrelation(scene.q_max, d, n_theta=scene.n_theta, n_phi=scene.n_phi)
        idx, nb, tc, pc = _angular_bins(sc.q, d, scene.n_theta, scene.n_phi)
        prof, fields = [], []
        for p in tqdm(packings, desc="correlations", unit="packing", disable=not progress):
            sc.compute(p)
            F = sc.last_field
            fields.append(F)
            Cp = (F[:, :, None] * np.conj(F[:, None, :])).real
            prof.append(_bin_mean(Cp, idx, nb))
        prof = np.array(prof)                                         # [P, nb, n, n]
        out["q"], out["q_n"] = sc.q, sc.n_vectors
        out["C"], out["C_err"] = sc.C.real, sc.C_err.real
        out["fields"] = np.array(fields)                              # [P, nq, n] complex
        out["ang_bin"] = idx
        out["ang_theta"] = tc
        if pc is not None:
            out["ang_phi"] = pc
        out["ang_per_packing"] = prof
        m, s = _mean_sem(prof)
        out["ang"], out["ang_err"] = m, s
        coords, rs = sc.real_space()
        out["rs_coords"], out["rs_map"] = coords[0], rs
        pm, pe = sc.pressure_correlation_mean()
        out["pressure_corr_mean"], out["pressure_corr_mean_err"] = pm, pe
    if "response" in scene.measure:
        params = dict(scene.response)
        res, recs, forces = [], [], []
        ex = cf.ProcessPoolExecutor(max_workers=scene.workers) if scene.workers > 1 else None
        try:
            it = (ex.map(_response_task, paths, [params] * len(paths)) if ex
                  else (_response_task(pth, params) for pth in paths))
            for r, rec, F in tqdm(it, total=len(paths), desc="response", unit="packing",
                                  disable=not progress):
                recs.extend(rec)
                forces.append(F)
                if r is not None:
                    res.append(r)
        finally:
            if ex:
                ex.shutdown()
        if not res:
            raise RuntimeError("response: no relaxation converged; see the records")
        for k in ("map", "ang"):
            m, s = _mean_sem([r[k] for r in res])
            out[f"resp_{k}"], out[f"resp_{k}_err"] = m, s
        out["resp_ang_per_packing"] = np.array([r["ang"] for r in res])
        out["resp_bg"] = np.mean([r["bg"] for r in res], axis=0)
        out["resp_coords"], out["resp_theta"] = res[0]["coords"], res[0]["theta"]
        out["resp_force"] = np.array(forces)
        out["resp_relaxations"] = len(recs)
        out["resp_unconverged"] = sum(not r["converged"] for r in recs)
        out["resp_contacts_broken"] = sum(r["contacts_broken"] for r in recs)
        out["resp_packings_used"] = len(res)
    return out


# ============================================================================ fit
def _theory_bins(m, values, q, idx, nb, kernel=None):
    from vctg_theory import correlator
    C = (kernel or correlator(m))(q, **values)
    return _bin_mean(C, idx, nb)


def fit_scene(scene: Scene, data: dict, progress: bool = True) -> dict:
    """Fit the scene's candidate classes and select the smallest adequate one, through
    :func:`vctg_theory.selection.select_class` (Whittle likelihood of the lattice
    correlations, joint with the response chi^2 when measured; sandwich/lmfit errors,
    profile-likelihood interval for ``nu`` where the covariance interval reaches 1/2).

    Too few packings for the Whittle likelihood (``< d(d-1)/2``, i.e. 3D with 2 packings):
    the same fit with ``objective='wls'`` (stated in ``objective_note``).  Exceptions of the
    fit propagate: :func:`run_scene` records them (there is no substitute fit).
    """
    from vctg_theory.fit import CorrelationData, ResponseData
    from vctg_theory.selection import select_class

    if "fields" not in data:
        raise ValueError("the scene fit needs correlation data (measure 'correlations')")
    corr = CorrelationData.from_fields(data["q"], data["fields"])
    resp = None
    if "resp_ang" in data:
        rp = scene.response
        # a standard error over few packings can be accidentally ~0 in one sector, which would
        # give that sector all the weight: floor it at half the component's median error
        rerr = np.asarray(data["resp_ang_err"], float)
        rerr = np.maximum(rerr, 0.5 * np.nanmedian(rerr, axis=0, keepdims=True))
        resp = ResponseData(data["resp_theta"], data["resp_ang"], rerr, F=1.0,
                            r0=rp["r0"], a=rp["a"], annulus=tuple(rp["annulus"]), box=1.0,
                            n_packings=int(data["resp_packings_used"]))
    # the Whittle likelihood needs at least d(d-1)/2 packings (rank of the transverse part)
    n_min = scene.dim * (scene.dim - 1) // 2
    objective = "whittle" if corr.n_packings >= n_min else "wls"
    t = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sel = select_class(corr, classes=list(scene.classes), q_max=scene.q_max, response=resp,
                           criterion="lrt", alpha=0.01, profile=_PROFILE is True,
                           objective=objective)
    fits = {}
    for label, f in sel.fits.items():
        if (_PROFILE == "auto" and f.vary.get("nu")
                and f.intervals.get("nu", {}).get("method") != "profile likelihood"):
            e = f.error("nu")
            if e is None or not np.isfinite(e) or f.params["nu"] + 2 * e >= 0.5:
                tp = time.perf_counter()
                f = _refit_with_profile(scene, corr, resp, f)
                f.notes.append(f"nu: covariance interval reaches 1/2; refitted with the profile-likelihood "
                               f"interval ({time.perf_counter() - tp:.1f} s)")
        s = f.summary()
        params = {}
        for k, p in s["params"].items():
            err = f.error(k) if p["vary"] else None
            method = ("sandwich" if (f.stderr_sandwich and f.n_packings >= 10) else "lmfit") if p["vary"] else None
            params[k] = {"value": p["value"], "stderr": None if err is None or not np.isfinite(err) else float(err),
                         "stderr_method": method, "stderr_lmfit": p["stderr_lmfit"],
                         "stderr_sandwich": p["stderr_sandwich"], "ci68": p["ci68"],
                         "ci68_method": p["ci68_method"], "vary": p["vary"], "at_bound": p["at_bound"]}
        fits[label] = {"class": label, "params": params, "values": {k: float(v) for k, v in f.values.items()},
                       "derived": s["derived"], "deviance": s["deviance"], "ndata": s["ndata"],
                       "nvarys": s["nfree"], "aic": s["aic"], "bic": s["bic"], "success": s["success"],
                       "notes": s["notes"], "objective": s["objective"],
                       "lambda_inv_voigt": s["lambda_inv_voigt"]}
    summ = sel.summary()
    evidence = []
    for row in summ["table"]:
        tests = [t for t in summ["lrt"] if t["small"] == row["class"]]
        evidence.append({"class": row["class"], "nvarys": row["nfree"], "deviance": row["deviance"],
                         "aic": row["aic"], "bic": row["bic"], "delta_aic": row["delta_aic"],
                         "delta_bic": row["delta_bic"],
                         "adequate": all(t["p_value"] is None or t["p_value"] >= 0.01 for t in tests
                                         if t["df"] > 0),
                         "lrt": [{"vs": t["large"], "delta_deviance": t["delta_deviance"], "dof": t["df"],
                                  "p_value": t["p_value"]} for t in tests]})
    out = {"backend": "vctg_theory.selection.select_class ("
                      + ("Whittle likelihood" if objective == "whittle" else "weighted least squares")
                      + (" + response chi^2" if resp is not None else "") + ")",
           "objective": objective, "fits": fits, "selected": sel.chosen, "chosen_by": summ["chosen_by"],
           "bic_best": summ["chosen_by"]["bic"],
           "rule": "smallest class that no larger candidate beats in a likelihood-ratio test at "
                   "p < 0.01 (deviance = -2 log L)", "evidence": evidence,
           "report_text": sel.report(), "fit_time_s": time.perf_counter() - t}
    if objective == "wls":
        out["objective_note"] = (f"{corr.n_packings} packings: too few for the Whittle likelihood "
                                 f"(needs >= {n_min} in {scene.dim}D); fitted by weighted least squares "
                                 "through vctg_theory.fit (objective='wls')")
    if scene.bootstrap > 0:
        out["bootstrap"] = _theory_bootstrap(scene, corr, resp, sel)
    return out


def _refit_with_profile(scene, corr, resp, f):
    """Refit ``f``'s class from its optimum with the profile-likelihood interval for nu."""
    from vctg_theory.fit import ClassSpec, fit_correlations, fit_joint
    spec = ClassSpec(f.spec.name, scene.dim, f.spec.rotated)
    init = dict(f.params)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if resp is None:
            return fit_correlations(corr, spec, q_max=scene.q_max, init=init, profile=True,
                                    objective=f.objective.split("+")[0])
        return fit_joint(corr, resp, spec, q_max=scene.q_max, init=init, profile=True,
                         objective=f.objective.split("+")[0])


def _theory_bootstrap(scene, corr, resp, sel):
    from vctg_theory.fit import ClassSpec, fit_correlations, fit_joint
    best = sel.best
    spec = ClassSpec(best.spec.name, scene.dim, best.spec.rotated)
    init = spec.initial(L=best.voigt_matrix)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if resp is None:
            f = fit_correlations(corr, spec, q_max=scene.q_max, init=init, bootstrap=scene.bootstrap,
                                 profile=False)
        else:
            f = fit_joint(corr, resp, spec, q_max=scene.q_max, init=init, bootstrap=scene.bootstrap,
                          profile=False)
    b = f.bootstrap or {}
    stats = {}
    for k, (lo, hi) in (b.get("ci68") or {}).items():
        stats[k] = {"mean": f.params.get(k), "std": (b.get("stderr") or {}).get(k), "p16": lo, "p84": hi}
    return {"class": best.name, "n_resamples": int(b.get("n", 0)), "n_failed": int(b.get("n_failed", 0)),
            "stats": stats, "note": "resamples the correlation packings; the response data are held fixed"}


# ============================================================================ report
def _fmt(v, e=None, nd=4):
    if v is None:
        return "n/a"
    if e is None or not np.isfinite(e):
        return f"{v:.{nd}g}"
    return f"{v:.{nd}g} ± {e:.2g}"


def ensemble_summary(data: dict, dim: int) -> dict:
    out = {}
    for k, key in (("phi", "packing_phi"), ("z_minus_ziso", "packing_z_minus_ziso"),
                   ("pressure", "packing_pressure"), ("rattler_fraction", "packing_rattler_fraction"),
                   ("mean_contact_force", "packing_mean_contact_force")):
        v = np.asarray(data[key], float)
        out[k] = {"mean": float(v.mean()), "sem": float(v.std(ddof=1) / np.sqrt(v.size)) if v.size > 1 else None}
    return out


def _fit_lines(L, scene, fitres):
    """The "Fits" section of report.md (appended to ``L``)."""
    L.append(f"Backend: `{fitres['backend']}`. Candidate classes: {', '.join(scene.classes)}.\n")
    if fitres.get("objective_note"):
        L.append(f"Objective: {fitres['objective_note']}.\n")
    L.append("| class | k | deviance | ΔAIC | ΔBIC | min p vs larger | adequate |\n|---|---|---|---|---|---|---|")
    for ev in fitres["evidence"]:
        ps = [t["p_value"] for t in ev["lrt"] if t["dof"] > 0 and t["p_value"] is not None]
        L.append(f"| {ev['class']} | {ev['nvarys']} | {ev['deviance']:.2f} | {ev['delta_aic']:.2f} | "
                 f"{ev['delta_bic']:.2f} | {min(ps):.3g} | " if ps else
                 f"| {ev['class']} | {ev['nvarys']} | {ev['deviance']:.2f} | {ev['delta_aic']:.2f} | "
                 f"{ev['delta_bic']:.2f} | — | ")
        L[-1] += ("yes" if ev["adequate"] else "no") + " |"
    L.append("")
    sel = fitres["selected"]
    L.append(f"**Selected class: {sel}** — {fitres['rule']}. Lowest BIC: {fitres['bic_best']}.\n")
    for ev in fitres["evidence"]:
        for t in ev["lrt"]:
            p = "n/a" if t["p_value"] is None else f"{t['p_value']:.3g}"
            L.append(f"- {ev['class']} vs {t['vs']}: Δdeviance = {t['delta_deviance']:.2f} on "
                     f"{t['dof']} dof, p = {p}")
    L.append("")
    for cls, f in fitres["fits"].items():
        L.append(f"### {cls}{' (selected)' if cls == sel else ''}\n")
        L.append("| parameter | value ± 1σ | 68 % interval |\n|---|---|---|")
        for k, p in f["params"].items():
            if not p["vary"]:
                L.append(f"| {k} | {_fmt(p['value'])} (held fixed: not identified by these data) | — |")
                continue
            meth = f" ({p['stderr_method']})" if p.get("stderr_method") else ""
            ci = p.get("ci68")
            cis = "—" if not ci or None in ci else f"[{ci[0]:.4g}, {ci[1]:.4g}] ({p.get('ci68_method')})"
            if p.get("at_bound"):
                cis += " — at its bound: one-sided"
            L.append(f"| {k} | {_fmt(p['value'], p['stderr'])}{meth} | {cis} |")
        for k, p in f.get("derived", {}).items():
            if k in f["params"] or not isinstance(p, dict):
                continue
            ident = "" if p.get("identified", True) else " (not identified)"
            L.append(f"| {k} (derived) | {_fmt(p.get('value'), p.get('stderr'))}{ident} | |")
        L.append("")
        for n_ in f.get("notes", []):
            L.append(f"- {n_}")
        if f.get("notes"):
            L.append("")
    if "bootstrap" in fitres:
        b = fitres["bootstrap"]
        L.append(f"### Bootstrap over packings ({b['class']}, {b['n_resamples']} resamples)\n")
        L.append("| parameter | best fit | bootstrap std | 16–84 % |\n|---|---|---|---|")
        for k, st in b["stats"].items():
            L.append(f"| {k} | {_fmt(st['mean'])} | {_fmt(st['std'])} | {_fmt(st['p16'])} – {_fmt(st['p84'])} |")
        if b.get("note"):
            L.append(f"\n{b['note']}.")
        L.append("")


def write_report(path, scene, summary, fitres, data, timings, ens_info):
    L = []
    L.append(f"# vctg scene `{scene.name}`\n")
    L.append(f"{scene.dim}D, N = {scene.n}, nominal φ = N·A_G = {scene.phi_nominal:.4g} "
             f"(A_G = {scene.phi_nominal / scene.n:.4g}), {summary['n_packings']} packings "
             f"(seed {scene.seed}); measured: {', '.join(scene.measure)}; "
             f"q_max = {scene.q_max:.4g} (1/L).\n")
    L.append("## Ensemble\n")
    s = summary["ensemble"]
    L.append("| quantity | mean ± s.e. |\n|---|---|")
    L.append(f"| φ (after rattler removal) | {_fmt(s['phi']['mean'], s['phi']['sem'])} |")
    L.append(f"| z − z_iso | {_fmt(s['z_minus_ziso']['mean'], s['z_minus_ziso']['sem'])} |")
    L.append(f"| pressure P (virial, ε/L^{scene.dim}) | {_fmt(s['pressure']['mean'], s['pressure']['sem'])} |")
    L.append(f"| rattler fraction | {_fmt(s['rattler_fraction']['mean'], s['rattler_fraction']['sem'])} |")
    L.append(f"| mean contact force | {_fmt(s['mean_contact_force']['mean'], s['mean_contact_force']['sem'])} |")
    L.append("")
    L.append(f"Ensemble folder `{ens_info['dir']}`: {ens_info['jammed_now']} packings jammed now, "
             f"{ens_info['reused']} reused; {ens_info['not_converged']} not converged (excluded).\n")
    if "response" in scene.measure:
        L.append(f"Response: F = {scene.response['force']:g} × mean contact force, "
                 f"{int(data['resp_relaxations'])} relaxations ({int(data['resp_unconverged'])} unconverged, "
                 f"{int(data['resp_contacts_broken'])} contacts broken), "
                 f"{int(data['resp_packings_used'])} packings used.\n")
    L.append("## Fits\n")
    if "error" in fitres:
        e = fitres["error"]
        L.append(f"**The fit failed** (`{fitres['backend']}`): `{e['type']}: {e['message']}`. "
                 "No class is selected and no substitute fit was made; the measurements are in "
                 "`data.npz`.\n")
    else:
        _fit_lines(L, scene, fitres)
    L.append("## Files\n")
    L.append("- `data.npz` — measured arrays (per-packing scalars, C(q) on the lattice, angular "
             "profiles, real-space maps, response maps and angular response).")
    L.append("- `fit.json` — scene, ensemble summary, fits of every class, selection evidence.")
    L.append("- `figures/` — " + ", ".join(f"`{f}`" for f in summary.get("figures", [])))
    L.append("")
    L.append("## Wall time\n")
    L.append(" · ".join(f"{k} {v:.1f} s" for k, v in timings.items()))
    L.append("")
    _atomic_write_text(Path(path), "\n".join(L) + "\n")


# ============================================================================ main job
def run_scene(scene: Scene, out_dir="vctg-out", progress: bool = True, figures: bool = True) -> dict:
    """Run a scene end to end into ``out_dir``; returns the ``fit.json`` content (dict)."""
    from vctg_sim.ensemble import load_ensemble, make_ensemble, ensemble_paths

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    timings = {}
    t0 = time.perf_counter()
    ens_dir = out / "ensemble"
    er = make_ensemble(scene.dim, scene.n, phi=scene.phi, A_G=scene.A_G, n_packings=scene.packings,
                       base_seed=scene.seed, out_dir=ens_dir, ftol=scene.ftol, progress=progress,
                       workers=scene.workers, method=scene.method)
    timings["ensemble"] = time.perf_counter() - t0
    paths = [p for p in er.paths if p.exists()]
    allp = list(load_ensemble(ens_dir))
    use = [(pk, pth) for pk, pth in zip(allp, ensemble_paths(ens_dir)) if pk.converged and pk.jammed]
    use = use[: scene.packings]
    not_conv = len(allp) - len(use)
    if len(use) < 2:
        raise RuntimeError(f"only {len(use)} converged, jammed packings in {ens_dir}; need >= 2")
    packings, paths = [u[0] for u in use], [u[1] for u in use]
    t1 = time.perf_counter()
    data = measure_scene(scene, packings, paths, progress)
    timings["measure"] = time.perf_counter() - t1
    np_data = {k: np.asarray(v) for k, v in data.items()}
    _atomic_write_bytes(out / "data.npz", lambda fh: np.savez_compressed(fh, **np_data))
    t2 = time.perf_counter()
    try:
        fitres = fit_scene(scene, data, progress)
    except Exception as exc:  # noqa: BLE001 - recorded in fit.json / report.md, exit status 1
        fitres = fit_failure(exc)
    timings["fit"] = time.perf_counter() - t2
    summary = {"scene": scene.to_dict(), "n_packings": len(packings),
               "ensemble": ensemble_summary(data, scene.dim),
               "ensemble_dir": str(ens_dir),
               "ensemble_jammed_now": er.computed, "ensemble_reused": er.skipped}
    figs = []
    if figures:
        t3 = time.perf_counter()
        from vctg_sim import plot
        if "error" in fitres:        # no fit to compare with: the measured-only figure
            (out / "figures").mkdir(exist_ok=True)
            figs = [plot.fig_ensemble(scene, data, out / "figures" / "ensemble.png")]
        else:
            figs = plot.scene_figures(scene, data, fitres, out / "figures")
        timings["figures"] = time.perf_counter() - t3
    summary["figures"] = [Path(f).name for f in figs]
    timings["total"] = time.perf_counter() - t0
    result = {**summary, "fit": {k: v for k, v in fitres.items()}, "timings_s": timings}
    _atomic_write_text(out / "fit.json", json.dumps(_jsonable(result), indent=2) + "\n")
    ens_info = {"dir": str(ens_dir), "jammed_now": len(er.computed), "reused": len(er.skipped),
                "not_converged": not_conv}
    write_report(out / "report.md", scene, summary, fitres, data, timings, ens_info)
    return result


def fit_failure(exc: BaseException) -> dict:
    """The ``fit`` entry of ``fit.json`` when the fit raised: no fits, no selection."""
    return {"backend": "vctg_theory.selection.select_class", "error":
            {"type": type(exc).__name__, "message": str(exc)}, "fits": {}, "selected": None}


def _print_summary(res, out):
    e = res["ensemble"]
    print(f"{out}: {res['n_packings']} packings, phi = {e['phi']['mean']:.4f}, "
          f"z - z_iso = {e['z_minus_ziso']['mean']:.4f}, P = {e['pressure']['mean']:.4g}")
    err = res["fit"].get("error")
    if err:
        print(f"vctg: fit failed: {err['type']}: {err['message']} (measurements are written; "
              "see report.md)", file=sys.stderr)
    else:
        sel = res["fit"]["selected"]
        f = res["fit"]["fits"][sel]
        vals = ", ".join(f"{k} = {_fmt(p['value'], p['stderr'])}" for k, p in f["params"].items()
                         if p["vary"])
        print(f"selected class: {sel} ({vals})")
    print(f"wrote {out}/report.md, fit.json, data.npz, figures/ ({len(res['figures'])} figures) "
          f"in {res['timings_s']['total']:.1f} s")


def _main(scene_path, out) -> int:
    try:
        scene = load_scene(scene_path)
        res = run_scene(scene, out)
    except (SceneError, ValueError, RuntimeError) as exc:
        print(f"vctg: {exc}", file=sys.stderr)
        return 2
    _print_summary(res, out)
    return 1 if res["fit"].get("error") else 0


def run_main(args) -> int:
    """``vctg run [scene.toml] --out DIR`` (no scene: the built-in default scene)."""
    return _main(args.scene or default_scene_path(), args.out)


def demo_main(args) -> int:
    """``vctg demo --out DIR``: the built-in default scene (the README's main job)."""
    return _main(default_scene_path(), args.out)
