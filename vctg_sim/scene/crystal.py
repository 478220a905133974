"""A crystal scene's results (``[crystal]``, :mod:`vctg_sim.packing.crystal`): the expected
class against the selected one, fitted orientations against the crystal's, and the
mechanical (Hessian) tensor beside the fitted ``Lambda^-1``.

* :func:`crystal_summary` -- the ``crystal`` entry of ``fit.json`` (crystal scenes only).
* :func:`crystal_report_lines` -- the "Crystal" section of ``report.md``.

Orientation: a rotated 2D class's ``theta0`` is compared with the crystal's angle
``theta = atan2(R_yx, R_xx)`` modulo the angle that maps the class onto itself (square
``pi/4`` -- the square class is closed under a rotation by ``pi/4`` --, rectangular
``pi/2``); a rotated 3D class by the misorientation angle ``min_g angle(Q_fit^T R g)`` over
the 24 rotations ``g`` of the cube (cubic class; other 3D classes: the angles are listed
without a difference).  Voigt matrices are the project's (``L[a, b] = T_ijkl R_b``; shear
diagonal ``2 C66``); "crystal frame" means rotated back by ``R^T``.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from vctg_sim.packing.crystal import LATTICES, rotation_matrix
from vctg_theory.fit import ClassSpec
from vctg_theory.fit.spec import rotate_compliance, voigt_rotation

__all__ = ["crystal_summary", "crystal_report_lines", "orientation_difference", "CLASS_PERIOD_2D"]

#: rotation (radians) that maps a 2D class's set of tensors onto itself
CLASS_PERIOD_2D = {"square": math.pi / 4, "rectangular": math.pi / 2}


def _cube_rotations() -> list:
    """The 24 proper rotations of the cube (signed permutation matrices with det +1)."""
    out = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            g = np.zeros((3, 3))
            for i, (j, s) in enumerate(zip(perm, signs)):
                g[i, j] = s
            if np.linalg.det(g) > 0:
                out.append(g)
    return out


def orientation_difference(base_class: str, dim: int, Q_fit, R_true) -> float | None:
    """Smallest rotation angle (radians) between a fitted class orientation ``Q_fit [d, d]``
    and the crystal's ``R_true [d, d]`` modulo the class's symmetry (see the module
    docstring); None where no such rule is stated (3D classes other than cubic)."""
    Q, R = np.asarray(Q_fit, float), np.asarray(R_true, float)
    if dim == 2:
        period = CLASS_PERIOD_2D.get(base_class)
        if period is None:
            return None
        t = math.atan2(Q[1, 0], Q[0, 0]) - math.atan2(R[1, 0], R[0, 0])
        t = (t + period / 2) % period - period / 2
        return abs(t)
    if base_class != "cubic":
        return None
    best = math.pi
    for g in _cube_rotations():
        c = (np.trace(Q.T @ R @ g) - 1.0) / 2.0
        best = min(best, math.acos(max(-1.0, min(1.0, c))))
    return best


def _param_point(fit: dict) -> dict:
    """Fit coordinates of a ``fit.json`` fit (a gauge-held parameter at its held value)."""
    return {k: v["held_at"] if "held_at" in v else v["value"] for k, v in fit["params"].items()}


def _fit_voigt(fit: dict, dim: int):
    """``(Lambda^-1 [n, n] in the lab frame, Q [d, d] or None)`` of a ``fit.json`` fit."""
    spec = ClassSpec(fit["base_class"], dim, rotated=fit["rotated"])
    p = _param_point(fit)
    if any(p.get(k) is None for k in spec.class_names + spec.angles):
        return None, None
    return spec.voigt_matrix(p), spec.Q(p)


def _to_crystal_frame(L, R, dim):
    return L if R is None else rotate_compliance(np.asarray(L), voigt_rotation(R.T), dim)


def crystal_summary(scene, fitres: dict, data: dict) -> dict:
    """The ``crystal`` entry of ``fit.json``: the ``[crystal]`` keys, ``n``, the expected and
    the selected class, ``orientation`` (per rotated fit: fitted angles, the crystal's, their
    difference), ``mechanical_voigt`` (mean stress-response Voigt matrix of the included
    packings, lab and crystal frame, when measured) and ``lambda_inv_voigt`` of the selected
    class (lab and crystal frame)."""
    dim = scene.dim
    proto = scene.crystal_protocol()
    rot = proto["rotation"]
    R = None if rot is None else rotation_matrix(rot, dim)
    lat = LATTICES[scene.crystal["lattice"]]
    out = {
        **scene.crystal,
        "n": scene.n,
        "rotation_matrix": None if R is None else R.tolist(),
        "expected_class": lat.expected_class,
        "selected": fitres.get("selected"),
        "selected_base": None,
        "selected_is_expected": None,
        "orientation": [],
        "mechanical_voigt": None,
        "lambda_inv_voigt": None,
    }
    fits = fitres.get("fits") or {}
    sel = fitres.get("selected")
    if sel in fits:
        base = fits[sel]["base_class"]
        out["selected_base"] = base
        out["selected_is_expected"] = base == lat.expected_class
    R_true = np.eye(dim) if R is None else R
    for label, f in fits.items():
        if not f.get("rotated"):
            continue
        _, Q = _fit_voigt(f, dim)
        angles = {k: f["params"][k]["value"] for k in ClassSpec(f["base_class"], dim, True).angles}
        errs = {k: f["params"][k]["stderr"] for k in angles}
        out["orientation"].append(
            {
                "class": label,
                "fitted": angles,
                "stderr": errs,
                "true_angle": math.atan2(R_true[1, 0], R_true[0, 0]) if dim == 2 else None,
                "difference": None
                if Q is None
                else orientation_difference(f["base_class"], dim, Q, R_true),
            }
        )
    if sel in fits:
        L, _ = _fit_voigt(fits[sel], dim)
        if L is not None:
            out["lambda_inv_voigt"] = {
                "lab": L.tolist(),
                "crystal_frame": _to_crystal_frame(L, R, dim).tolist(),
                "gauge_held": [k for k, v in fits[sel]["params"].items() if "held_at" in v],
            }
    key = "hessian_stress_response_voigt"
    if key in data:
        inc = np.asarray(data["hessian_included"], bool)
        if inc.any():
            M = np.asarray(data[key])[inc].mean(axis=0)
            out["mechanical_voigt"] = {
                "lab": M.tolist(),
                "crystal_frame": _to_crystal_frame(M, R, dim).tolist(),
                "n_packings": int(inc.sum()),
            }
    return out


def _matrix(M, nd=4) -> str:
    M = np.asarray(M, float)
    M = np.where(np.abs(M) < 1e-12 * np.abs(M).max(), 0.0, M)  # rounding of a rotation
    rows = ["[" + ", ".join(f"{x:.{nd}g}" for x in row) + "]" for row in M]
    return "[" + ", ".join(rows) + "]"


def crystal_report_lines(c: dict) -> list:
    """Markdown lines of the "Crystal" section of ``report.md`` from :func:`crystal_summary`."""
    if c["rotation_matrix"] is None:
        rot = "none"
    elif c["rotation"] == "random":
        rot = f"random (from the scene seed): R = {_matrix(c['rotation_matrix'])}"
    else:
        rot = f"{c['rotation']} (R = {_matrix(c['rotation_matrix'])})"
    L = [
        "## Crystal\n",
        f"Lattice **{c['lattice']}** ({LATTICES[c['lattice']].description}), cells "
        f"{c['cells']}, N = {c['n']}, δ = {c['delta']:g} (relative s.d. of the radii), "
        f"vacancies {c['vacancies']:g}, displacement {c['displacement']:g} (× nearest-neighbour "
        f"distance), rotation {rot}.\n",
    ]
    if c["selected"] is None:
        L.append(f"Expected class **{c['expected_class']}**; no class selected (the fit failed).\n")
    else:
        verdict = "as expected" if c["selected_is_expected"] else "**not** the expected class"
        L.append(
            f"Expected class **{c['expected_class']}**; selected **{c['selected']}**: {verdict}.\n"
        )
    for o in c["orientation"]:
        fitted = ", ".join(
            f"{k} = {v:.4g}" + (f" ± {o['stderr'][k]:.2g}" if o["stderr"][k] is not None else "")
            for k, v in o["fitted"].items()
        )
        true = "" if o["true_angle"] is None else f"; crystal θ = {o['true_angle']:.4g}"
        diff = (
            ""
            if o["difference"] is None
            else f"; difference modulo the class's symmetry {o['difference']:.3g} rad"
        )
        L.append(f"- orientation of {o['class']}: {fitted} (radians){true}{diff}")
    if c["orientation"]:
        L.append("")
    if c["mechanical_voigt"] is not None or c["lambda_inv_voigt"] is not None:
        L.append("| Voigt matrix | lab frame | crystal frame |\n|---|---|---|")
        m = c["mechanical_voigt"]
        if m is not None:
            L.append(
                f"| mechanical (Hessian stress response, mean of {m['n_packings']} packings, "
                f"ε/L^d) | {_matrix(m['lab'])} | {_matrix(m['crystal_frame'])} |"
            )
        lam = c["lambda_inv_voigt"]
        if lam is not None:
            held = (
                f"; {', '.join(lam['gauge_held'])} at the gauge value" if lam["gauge_held"] else ""
            )
            L.append(
                f"| Λ⁻¹ of {c['selected']} (ε²{held}) | {_matrix(lam['lab'])} | "
                f"{_matrix(lam['crystal_frame'])} |"
            )
        L.append("")
    return L
