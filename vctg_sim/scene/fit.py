"""The scene's fit: every candidate class through :func:`vctg_theory.fit.select_class` (no
other fitter) and the ``fit`` entry of ``fit.json`` -- which *is*
:meth:`vctg_theory.fit.SelectionResult.summary` (:func:`fit_scene`), or the failure record
when the fit raised (:func:`fit_failure`)."""

from __future__ import annotations

import time

from vctg_sim.observables.stress_correlation import mean_subtraction_leak
from vctg_sim.scene.budget import error_budget
from vctg_sim.scene.schema import Scene
from vctg_theory.defaults import SIGNIFICANCE
from vctg_theory.fit import CorrelationData, ResponseData, select_class

__all__ = ["fit_scene", "fit_failure", "rotated_candidates", "BACKEND"]

BACKEND = "vctg_theory.fit.select_class"


def scene_fit_data(scene, data: dict):
    """``(CorrelationData, ResponseData or None)`` of a scene's measurements (``data.npz``
    arrays): the per-packing Fourier fields, and the angular response per unit force with
    its standard errors floored by :meth:`ResponseData.floored` (the one rule).  With the
    paper estimator and ``leak = "model"`` the correlation data carry the mean-subtraction
    leak of every packing (from its density field and mean stress), which the fit adds to
    the model."""
    if "fields" not in data:
        raise ValueError("the scene fit needs correlation data (measure 'correlations')")
    leak = None
    if scene.models_leak:
        leak = mean_subtraction_leak(data["fields"], data["density_fields"], data["mean_stress"])
    corr = CorrelationData.from_fields(data["q"], data["fields"], leak_samples=leak)
    resp = None
    if "resp_ang" in data:
        resp = ResponseData(
            data["resp_theta"],
            data["resp_ang"],
            data["resp_ang_err"],
            F=1.0,
            protocol=scene.protocol,
            n_packings=int(data["resp_packings_used"]),
            h=data.get("resp_cell"),
        ).floored()
    return corr, resp


def rotated_candidates(scene) -> tuple:
    """The candidate classes also fitted in rotated axes: for a sheared scene every
    anisotropic candidate but ``general`` (rotation invariant) -- simple shear turns the
    principal axes to ``-pi/4``, which an axis-aligned class cannot follow (2D N = 256, 40
    packings at gamma = 0.05: the rotated rectangular class is selected at p = 0.0015, the
    axis-aligned candidates keep isotropic at p = 0.12; benchmarks/bench_selection_shear);
    for a crystal scene with a rotation the same (the crystal's axes are not the lab's); none
    for any other scene, which pays nothing."""
    rotated_crystal = bool(scene.crystal) and scene.crystal["rotation"] != "none"
    if not (scene.shear or rotated_crystal):
        return ()
    return tuple(c for c in scene.classes if c not in ("isotropic", "general"))


def fit_scene(scene: Scene, data: dict) -> dict:
    """Fit the scene's candidate classes and select the smallest adequate one (Whittle
    likelihood of the lattice correlations, joint with the response chi^2 when measured).

    Too few packings for the Whittle likelihood (``< d(d-1)/2``: 3D with 2 packings): the
    same selection with ``objective='wls'``, stated in ``objective_note``.  Exceptions
    propagate: :func:`vctg_sim.scene.run.run_scene` records them (there is no substitute fit)."""
    corr, resp = scene_fit_data(scene, data)
    n_min = scene.dim * (scene.dim - 1) // 2
    objective = "whittle" if corr.n_packings >= n_min else "wls"
    t = time.perf_counter()
    sel = select_class(
        corr,
        classes=list(scene.classes),
        q_max=scene.q_max,
        response=resp,
        criterion="lrt",
        alpha=SIGNIFICANCE,
        objective=objective,
        rotated=rotated_candidates(scene),
        bootstrap=scene.bootstrap,
        seed=scene.seed,
        screening=scene.screening,
    )
    out = sel.summary()
    if scene.systematics:
        t_b = time.perf_counter()
        out["budget"] = error_budget(scene, data, corr, resp, sel.best, objective)
        out["budget"]["time_s"] = time.perf_counter() - t_b
    out["backend"] = BACKEND
    out["report_text"] = sel.report()
    out["fit_time_s"] = time.perf_counter() - t
    if objective == "wls":
        out["objective_note"] = (
            f"{corr.n_packings} packings: too few for the Whittle likelihood "
            f"(needs >= {n_min} in {scene.dim}D); fitted by weighted least squares "
            "(objective='wls')"
        )
    return out


def fit_failure(exc: BaseException) -> dict:
    """The ``fit`` entry of ``fit.json`` when the fit raised: no fits, no selection."""
    return {
        "backend": BACKEND,
        "error": {"type": type(exc).__name__, "message": str(exc)},
        "fits": {},
        "selected": None,
    }
