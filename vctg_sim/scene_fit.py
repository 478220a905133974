"""The scene's fit: every candidate class through :mod:`vctg_theory.selection` /
:mod:`vctg_theory.fit` (no other fitter), selection of the smallest adequate class, and
the ``fit`` entry of ``fit.json`` (:func:`fit_scene`; :func:`fit_failure` when it raised).
"""
from __future__ import annotations

import time
import warnings

import numpy as np

__all__ = ["fit_scene", "fit_failure"]

#: profile-likelihood interval for nu: "auto" = only for fits whose covariance interval
#: reaches the bound nu = 1/2 (there the covariance is no confidence interval); True: always
_PROFILE = "auto"


def fit_scene(scene, data: dict, progress: bool = True) -> dict:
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


def fit_failure(exc: BaseException) -> dict:
    """The ``fit`` entry of ``fit.json`` when the fit raised: no fits, no selection."""
    return {"backend": "vctg_theory.selection.select_class", "error":
            {"type": type(exc).__name__, "message": str(exc)}, "fits": {}, "selected": None}
