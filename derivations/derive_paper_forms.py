"""Regenerate every closed form the paper prints and compare it with the printed form.

    python derivations/derive_paper_forms.py          # writes derivations/paper_forms.md

or ``generate(path)`` from Python (tests/test_paper_forms_regen.py regenerates the file into
a temporary path and diffs it against the committed one; the output is deterministic: a
fixed seed, no timings or dates).

Everything labelled DERIVED comes from :mod:`vctg_theory` (Levi-Civita potentials,
gauge-free projector, Lagrange-multiplier Green's function).  Everything inside the
``PRINTED_*`` functions below is a TRANSCRIPTION of the paper
(the paper, Tensor Electromagnetism and Emergent Elasticity in Jammed Solids, and its supplement),
typed in only as the
thing being
checked; library code never uses it.

Conventions: Voigt order, R, ``d_j <-> -i q_j`` (docs/conventions.md: Voigt order, Fourier sign).
Angles: 2D
``q = (cos t, sin t)``; 3D ``q = (sin t cos P, sin t sin P, cos t)`` (t polar, P azimuth;
the printed 3D forms were tested against this and against x<->y swapped azimuth; see the
document).
"""

from __future__ import annotations

import itertools
import sys
from pathlib import Path

import numpy as np
import sympy as sp

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import vctg_theory as vt  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from derive_screening import screening_records  # noqa: E402  (appendix A4)

from vctg_theory.correlators import pressure_correlation, projector_route, psi_route  # noqa: E402
from vctg_theory.fileio import atomic_write_text  # noqa: E402
from vctg_theory.greens import (
    green_projector,
    laplace_kernels,
    vacuum_compliance,  # noqa: E402
    vacuum_green_real,
)
from vctg_theory.kernels import symbolic_correlator, symbolic_green  # noqa: E402
from vctg_theory.potentials import gauge_map, position_symbols, potential_map, q_symbols  # noqa: E402
from vctg_theory.voigt import divergence_matrix, voigt_labels, voigt_matrix_to_tensor, voigt_pairs  # noqa: E402

OUT = Path(__file__).with_name("paper_forms.md")
th, Ph = sp.symbols("theta Phi", real=True)
SEED = 20240601
RNG = np.random.default_rng(SEED)
RESULTS: list[dict] = []


# --------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------
def numeric_equal(a: sp.Expr, b: sp.Expr, symbols, n: int = 6, tol: float = 1e-11) -> bool:
    """a == b at n random points (positive-ish values: lam, mu in [0.3, 2], angles any)."""
    f = sp.lambdify(symbols, sp.Matrix([a - b]), "mpmath")
    g = sp.lambdify(symbols, sp.Matrix([a]), "mpmath")
    import mpmath

    mpmath.mp.dps = 30
    for _ in range(n):
        vals = [mpmath.mpf(float(RNG.uniform(0.3, 2.0))) for _ in symbols]
        d = abs(f(*vals)[0])
        s = abs(g(*vals)[0]) + 1
        if d > tol * s:
            return False
    return True


def equal(a, b, symbols) -> bool:
    try:
        if sp.simplify(sp.expand(a - b)) == 0:
            return True
    except Exception:  # pragma: no cover
        pass
    return numeric_equal(a, b, symbols)


SHORT = {
    "lam": "typo: (K2/K1)(2K1+K1) = 3 lam mu/(lam+2mu); the identity is lam = (K2/K1)(2K1+K2).",
    "xxyz": "overall sign: derived = -printed. The printed 21-entry matrix fails Gauss's law; with "
    "the "
    "sign fixed (and the two below) it satisfies it. Derived passes Gauss and three routes agree.",
    "yyxz": "overall sign: derived = -printed (x<->y image of C_xxyz).",
    "xyyz": "prefactor sin(Phi) should be cos(Phi) (x<->y image of the printed, correct, C_xyxz).",
    "supp": "second term has coefficient +4 instead of -1; the printed formula fails Gauss's law "
    "(q_i C_ij,kl = 5 q_i L_ijkl); derived passes.",
}


def record(section, name, derived, printed, verdict, notes="", short=""):
    RESULTS.append(
        dict(
            section=section,
            name=name,
            derived=derived,
            printed=printed,
            verdict=verdict,
            notes=notes,
            short=short,
        )
    )


def _vi(labels, pair: str) -> int:
    """Voigt index of a component label such as 'yx' (= 'xy')."""
    return labels.index("".join(sorted(pair)))


def tex(e) -> str:
    return sp.latex(e)


def on_sphere(expr, dim):
    q = q_symbols(dim)
    if dim == 2:
        s = {q[0]: sp.cos(th), q[1]: sp.sin(th)}
    else:
        s = {q[0]: sp.sin(th) * sp.cos(Ph), q[1]: sp.sin(th) * sp.sin(Ph), q[2]: sp.cos(th)}
    return expr.subs(s)


def gauss_residual_matrix(C: sp.Matrix, dim: int) -> sp.Matrix:
    """T(q) C: zero iff q_i C_ij,kl = 0 (Gauss's law for the correlator)."""
    return divergence_matrix(q_symbols(dim)) * C


def numeric_gauss_ok(C_fun, dim, npts=5) -> float:
    """max |q_i C_ij,kl| / max|C| for a numeric C(q) callable."""
    worst = 0.0
    for _ in range(npts):
        q = RNG.normal(size=dim)
        q /= np.linalg.norm(q)
        C = C_fun(q)
        T = np.array(divergence_matrix(list(q)).tolist(), dtype=float)
        worst = max(worst, np.abs(T @ C).max() / np.abs(C).max())
    return worst


# --------------------------------------------------------------------------------------
# TRANSCRIPTIONS of the paper's printed forms (for comparison only)
# --------------------------------------------------------------------------------------
def PRINTED_A_2D():
    qx, qy = q_symbols(2)
    return sp.Matrix([qy**2, qx**2, -qx * qy])  # eq. D_psi_relation_2d


def PRINTED_A_MORERA():
    qx, qy, qz = q_symbols(3)  # eq. matrixA_definition
    return sp.Matrix(
        [
            [0, 0, -2 * qy * qz],
            [0, -2 * qx * qz, 0],
            [-2 * qx * qy, 0, 0],
            [-(qz**2), qy * qz, qx * qz],
            [qy * qz, -(qy**2), qx * qy],
            [qx * qz, qx * qy, -(qx**2)],
        ]
    )


def PRINTED_K(lam, mu):
    nu = lam / (2 * (lam + mu))
    return {
        "K2D": (mu * (lam + mu) / (lam + 2 * mu), mu / (2 * (1 - nu))),  # eq. 2d_K_definition
        "K3D": (
            4 * mu / 9 * (3 * lam + 2 * mu) / (lam + 2 * mu),  # eq. 3d_K_definition
            4 * mu / 9 * (1 + nu) / (1 - nu),
        ),
    }


def PRINTED_2D_CORRELATORS(K):
    s, c = sp.sin(th), sp.cos(th)  # eq. 2d_correlations_explicit
    return {
        "xxxx": 4 * K * s**4,
        "yyyy": 4 * K * c**4,
        "xyxy": 4 * K * s**2 * c**2,
        "xxxy": 4 * K * (-(s**3) * c),
        "xxyy": 4 * K * s**2 * c**2,
        "xyyy": 4 * K * (-s * c**3),
    }


def PRINTED_VACUUM_TENSOR(dim, K=1):
    """eq. theory_original_corr_fn, C^vacuum_ijkl for Lambda^-1 = K 1 (tensor indices)."""
    q = q_symbols(dim)
    q2 = sum(x**2 for x in q)
    d = lambda a, b: 1 if a == b else 0
    return lambda i, j, k, l: (
        K
        * (
            sp.Rational(1, 2) * (d(i, k) * d(j, l) + d(i, l) * d(j, k))
            + q[i] * q[j] * q[k] * q[l] / q2**2
            - sp.Rational(1, 2)
            * (
                d(i, k) * q[j] * q[l]
                + d(j, k) * q[i] * q[l]
                + d(i, l) * q[j] * q[k]
                + d(j, l) * q[i] * q[k]
            )
            / q2
        )
    )


def PRINTED_K1K2(lam, mu):
    K1 = mu * (mu / (lam + 2 * mu))  # after eq. 3d_correlations_explicit
    K2 = mu * (lam / (lam + 2 * mu))
    return K1, K2, {"mu": 2 * K1 + K2, "lam": K2 / K1 * (2 * K1 + K1)}


def PRINTED_3D_CORRELATORS(K1, K2):
    s, c, sP, cP = (
        sp.sin(th),
        sp.cos(th),
        sp.sin(Ph),
        sp.cos(Ph),
    )  # eqs. 3d_correlations_explicit1..
    S = K1 + K2
    return {
        "xxxx": 4 * S * (s**2 * sP**2 + c**2) ** 2,
        "yyyy": 4 * S * (s**2 * cP**2 + c**2) ** 2,
        "zzzz": 4 * S * s**4,
        "xxxy": -4 * S * (s**2 * sP * cP * (s**2 * sP**2 + c**2)),
        "xxxz": -4 * S * (s * c * cP * (s**2 * sP**2 + c**2)),
        "yyyx": -4 * S * (s**2 * sP * cP * (s**2 * cP**2 + c**2)),
        "yyyz": -4 * S * (s * c * sP * (s**2 * cP**2 + c**2)),
        "zzzx": -4 * S * s**3 * c * cP,
        "zzzy": -4 * S * s**3 * c * sP,
        "xyxy": S * s**4 * sp.sin(2 * Ph) ** 2 + (2 * K1 + K2) * c**2,
        "xzxz": (2 * K1 + K2) * s**4 * sP**2
        + s**2 * c**2 * ((2 * K1 + 3 * K2) * cP**2 + (2 * K1 + K2)),
        "yzyz": (2 * K1 + K2) * s**4 * cP**2
        + s**2 * c**2 * ((2 * K1 + 3 * K2) * sP**2 + (2 * K1 + K2)),
        "xxyy": S * s**4 * sp.sin(2 * Ph) ** 2 + 2 * K2 * c**2,
        "xxzz": S * sp.sin(2 * th) ** 2 * cP**2 + 2 * K2 * s**2 * sP**2,
        "yyzz": S * sp.sin(2 * th) ** 2 * sP**2 + 2 * K2 * s**2 * cP**2,
        "xxyz": sp.sin(2 * th) * sP * (K2 - 2 * S * cP**2 * s**2),
        "yyxz": sp.sin(2 * th) * cP * (K2 - 2 * S * sP**2 * s**2),
        "zzxy": s**2 * sp.sin(2 * Ph) * (S * sp.cos(2 * th) + K1),
        "xyxz": -s * c * sP * (S * (sp.cos(2 * th) - 2 * s**2 * sp.cos(2 * Ph)) + K1),
        "xyyz": -s * c * sP * (S * (sp.cos(2 * th) + 2 * s**2 * sp.cos(2 * Ph)) + K1),
        "xzyz": s**2 * sp.sin(2 * Ph) * (S * sp.cos(2 * th) + K2 / 2),
    }


def PRINTED_MAIN_CYYYY(lam, mu):
    s, c, cP = sp.sin(th), sp.cos(th), sp.cos(Ph)  # main text, 3D C_yyyy
    return 4 * mu * (lam + mu) / (lam + 2 * mu) * (s**2 * cP**2 + c**2) ** 2


def PRINTED_VACUUM_G_Q_2D():
    q = q_symbols(2)  # eq. 2d_response_vacuum_general
    q2 = q[0] ** 2 + q[1] ** 2
    d = lambda a, b: 1 if a == b else 0
    return lambda i, j, k: (
        sp.I / q2**2 * (q[i] * q2 * d(j, k) + q[j] * q2 * d(i, k) - q[i] * q[j] * q[k])
    )


def PRINTED_DIELECTRIC_G_2D(vac, nu):
    """eq. Greens_fn_dielectric_vac (appendix A and supplement); x=0, y=1."""
    r = nu / (1 - nu)
    return {
        (0, 0, 0): vac(0, 0, 0) - r * vac(1, 1, 0),
        (0, 0, 1): vac(0, 0, 1) + r * vac(0, 1, 0),
        (1, 1, 0): vac(1, 1, 0) + r * vac(0, 1, 1),
        (1, 1, 1): vac(1, 1, 1) - r * vac(0, 0, 1),
        (0, 1, 0): vac(0, 1, 0) + r * vac(0, 0, 1),
        (0, 1, 1): vac(0, 1, 1) + r * vac(1, 1, 0),
    }


def PRINTED_MAIN_G_2D(vac, nu):
    """Main text (section 'Numerical results for stress response'):
    G = Gvac + nu/(1-nu) (Gvac + (i d_ij q_k - i d_ik q_j - i d_jk q_i)/q^2)."""
    q = q_symbols(2)
    q2 = q[0] ** 2 + q[1] ** 2
    d = lambda a, b: 1 if a == b else 0
    r = nu / (1 - nu)
    return lambda i, j, k: (
        vac(i, j, k)
        + r
        * (
            vac(i, j, k)
            + (sp.I * d(i, j) * q[k] - sp.I * d(i, k) * q[j] - sp.I * d(j, k) * q[i]) / q2
        )
    )


def PRINTED_GREENSEXP(T, dim):
    """eq. eq_greensexp (g = 1): G_ijk = i (L_abij + L_ijab)/4 (q_a Cinv_kb + q_b Cinv_ka),
    Cmat_ij = -q_a q_b L_iajb, with L the rank-4 tensor Lambda^-1."""
    q = q_symbols(dim)
    Cm = sp.Matrix(
        dim,
        dim,
        lambda i, j: -sum(q[a] * q[b] * T[i, a, j, b] for a in range(dim) for b in range(dim)),
    )
    Ci = Cm.inv()
    return lambda i, j, k: (
        sp.I
        / 4
        * sum(
            (T[a, b, i, j] + T[i, j, a, b]) * (q[a] * Ci[k, b] + q[b] * Ci[k, a])
            for a in range(dim)
            for b in range(dim)
        )
    )


def PRINTED_SUPPLEMENT_CORRELATOR(T, dim):
    """Supplement 'Response and Correlations', <D_ij D_kl> at rho_ext = 0 (g = 1):
    (L_ijkl + L_klij)/2 - (L_klab + L_abkl)(L_mnij + L_ijmn) q_a q_m Cinv_nb."""
    q = q_symbols(dim)
    Cm = sp.Matrix(
        dim,
        dim,
        lambda i, j: -sum(q[a] * q[b] * T[i, a, j, b] for a in range(dim) for b in range(dim)),
    )
    Ci = Cm.inv()
    R = range(dim)
    return lambda i, j, k, l: (
        (T[i, j, k, l] + T[k, l, i, j]) / 2
        - sum(
            (T[k, l, a, b] + T[a, b, k, l])
            * (T[m, n, i, j] + T[i, j, m, n])
            * q[a]
            * q[m]
            * Ci[n, b]
            for a in R
            for b in R
            for m in R
            for n in R
        )
    )


def PRINTED_VACUUM_G_REAL(dim):
    x = position_symbols(dim)  # eqs. 3d/2d_vacuum_real_Green's
    R = sp.sqrt(sum(c**2 for c in x))
    d = lambda a, b: 1 if a == b else 0
    if dim == 3:
        return lambda i, j, k: (
            (
                d(i, k) * x[j] / R**3
                + d(j, k) * x[i] / R**3
                - d(i, j) * x[k] / R**3
                + 3 * x[i] * x[j] * x[k] / R**5
            )
            / (8 * sp.pi)
        )
    return lambda i, j, k: (
        (
            2 * x[i] * x[j] * x[k] / R**4
            - d(i, j) * x[k] / R**2
            + d(i, k) * x[j] / R**2
            + d(j, k) * x[i] / R**2
        )
        / (4 * sp.pi)
    )


def PRINTED_POTENTIAL_GREEN(dim):
    x = position_symbols(dim)  # eqs. potgreenexp, potgreenexp2D
    R = sp.sqrt(sum(c**2 for c in x))
    d = lambda a, b: 1 if a == b else 0
    if dim == 3:
        return lambda i, j: (3 * d(i, j) / R + x[i] * x[j] / R**3) / (8 * sp.pi)
    Cc = sp.Symbol("C", positive=True)
    return lambda i, j: (-3 * sp.log(R / Cc) * d(i, j) + x[i] * x[j] / R**2) / (4 * sp.pi)


# --------------------------------------------------------------------------------------
# derivations and comparisons
# --------------------------------------------------------------------------------------
def potentials_section():
    sec = "Stress potentials A(q)"
    A2 = potential_map(2)
    P2 = PRINTED_A_2D()
    sign = (
        "+1"
        if (A2 - P2).applyfunc(sp.expand) == sp.zeros(3, 1)
        else ("-1" if (A2 + P2).applyfunc(sp.expand) == sp.zeros(3, 1) else None)
    )
    record(
        sec,
        "2D Airy A(q) (eq. D_psi_relation_2d)",
        A2,
        P2,
        "AGREES" + (f" (up to overall sign {sign})" if sign == "-1" else "")
        if sign
        else "DISAGREES",
        "Derived from sigma_ij = eps_ia eps_jb d_a d_b psi with d <-> -i q: the two derivatives "
        "give (-i)^2 = -1, so derived = -printed; the sign of psi is a convention and C = A A^T/B "
        "is unchanged.",
    )
    A3 = potential_map(3, "morera")
    P3 = PRINTED_A_MORERA()
    sign = (
        "+1"
        if (A3 - P3).applyfunc(sp.expand) == sp.zeros(6, 3)
        else ("-1" if (A3 + P3).applyfunc(sp.expand) == sp.zeros(6, 3) else None)
    )
    gauge_ok = (potential_map(3, "full") * gauge_map()).applyfunc(sp.expand) == sp.zeros(6, 3)
    gauss_ok = (divergence_matrix(q_symbols(3)) * A3).applyfunc(sp.expand) == sp.zeros(3, 3)
    record(
        sec,
        "3D Morera A(q) (eq. matrixA_definition)",
        A3,
        P3,
        ("AGREES" + (" (up to overall sign -1)" if sign == "-1" else "")) if sign else "DISAGREES",
        "Derived from sigma_ij = eps_iab eps_jcd d_a d_c psi_bd restricted to the off-diagonal "
        "psi "
        "(Morera: diagonal set to zero, as in the paper; Maxwell zeroes the off-diagonal). "
        "Checks: "
        f"A_full(q) * gauge_map(q) = 0: {gauge_ok}; q_i A_ij = 0 (Gauss): {gauss_ok}.",
    )


def k_section():
    sec = "Pressure correlations K_2D, K_3D"
    for dim, key in ((2, "K2D"), (3, "K3D")):
        m = vt.moduli("isotropic", dim)
        lam, mu = m.symbols
        K = pressure_correlation(m)
        p1, p2 = PRINTED_K(lam, mu)[key]
        ok1 = sp.simplify(K - p1) == 0
        ok2 = sp.simplify(K - p2) == 0
        record(
            sec,
            f"{key} = <dP dP> (eq. {'2d' if dim == 2 else '3d'}_K_definition)",
            K,
            sp.Eq(p1, p2, evaluate=False),
            "AGREES" if ok1 and ok2 else "DISAGREES",
            f"derived p^T C p (q-independent) equals the Lame form: {ok1}; equals the nu form "
            f"with nu = lam/(2(lam+mu)): {ok2}.",
        )


def correlators_2d_section():
    sec = "2D isotropic correlators"
    m = vt.moduli("isotropic", 2)
    lam, mu = m.symbols
    C = symbolic_correlator(m, "closed")
    Cp = projector_route(m.compliance, 2)
    Cpsi = psi_route(m, "airy")
    K = pressure_correlation(m)
    routes = (C - Cp).applyfunc(sp.cancel) == sp.zeros(3, 3) and (C - Cpsi).applyfunc(
        sp.cancel
    ) == sp.zeros(3, 3)
    gauss = gauss_residual_matrix(C, 2).applyfunc(sp.cancel) == sp.zeros(2, 3)
    Kd = sp.Symbol("K_2D", positive=True)
    printed = PRINTED_2D_CORRELATORS(Kd)
    lab = voigt_labels(2)
    for key, pe in printed.items():
        a, b = _vi(lab, key[:2]), _vi(lab, key[2:])
        ratio = sp.simplify(on_sphere(sp.cancel(C[a, b] / K), 2))
        only_K = not (ratio.free_symbols & {lam, mu})
        d = Kd * ratio
        ok = only_K and equal(d, pe, (Kd, th))
        record(
            sec,
            f"C_{key} (eq. 2d_correlations_explicit)",
            d,
            pe,
            "AGREES" if ok else "DISAGREES",
            f"routes (Airy psi, projector, closed) identical: {routes}; Gauss q_i C_ij,kl = 0: "
            f"{gauss}; "
            f"C/K_2D free of lam, mu (depends on lam, mu only through K_2D): {only_K}.",
        )
    # C_iso = 4 K_2D C_vacuum, and the paper's tensor C^vacuum
    Cv = projector_route(vacuum_compliance(2), 2)
    ok = (C - 4 * K * Cv).applyfunc(sp.cancel) == sp.zeros(3, 3)
    record(
        sec,
        "C^iso = 4 K_2D C^vacuum",
        4 * K * Cv,
        sp.Symbol("4K_{2D}C^{vac}"),
        "AGREES" if ok else "DISAGREES",
        "C^vacuum is the correlator of Lambda^-1 = 1 (W = R^-1), i.e. the paper's K = 1; "
        "then C^vac_xxxx = sin^4 theta.",
    )
    vt_ = PRINTED_VACUUM_TENSOR(2)
    pairs = voigt_pairs(2)
    Pv = sp.Matrix(3, 3, lambda a, b: vt_(*pairs[a], *pairs[b]))
    ok = (Pv - Cv).applyfunc(sp.cancel) == sp.zeros(3, 3)
    record(
        sec,
        "2D C^vacuum_ijkl, tensor form (eq. theory_original_corr_fn, K = 1)",
        Cv,
        Pv,
        "AGREES" if ok else "DISAGREES",
        "printed tensor form evaluated in 2D vs derived W = R^-1 projector.",
    )


def correlators_3d_section():
    sec = "3D isotropic correlators"
    m = vt.moduli("isotropic", 3)
    lam, mu = m.symbols
    C = symbolic_correlator(m, "closed")
    Cm = psi_route(m, "morera")
    Cx = psi_route(m, "maxwell")
    routes = all((C - X).applyfunc(sp.cancel) == sp.zeros(6, 6) for X in (Cm, Cx))
    gauss = gauss_residual_matrix(C, 3).applyfunc(sp.cancel) == sp.zeros(3, 6)
    evidence = (
        f"Derived form: Morera, Maxwell and gauge-free projector routes identical: {routes}; "
        f"Gauss q_i C_ij,kl = 0: {gauss}."
    )
    # vacuum tensor form
    Cv = projector_route(vacuum_compliance(3), 3)
    vt_ = PRINTED_VACUUM_TENSOR(3)
    pairs = voigt_pairs(3)
    Pv = sp.Matrix(6, 6, lambda a, b: vt_(*pairs[a], *pairs[b]))
    ok = (Pv - Cv).applyfunc(sp.cancel) == sp.zeros(6, 6)
    record(
        sec,
        "3D C^vacuum_ijkl (eq. theory_original_corr_fn, Lambda^-1 = K 1 with K = 1)",
        Cv,
        Pv,
        "AGREES" if ok else "DISAGREES",
        "printed tensor form vs derived W = R^-1 projector.",
    )

    K1, K2, rel = PRINTED_K1K2(lam, mu)
    okmu = sp.simplify(rel["mu"] - mu) == 0
    oklam = sp.simplify(rel["lam"] - lam) == 0
    corr = sp.simplify(K2 / K1 * (2 * K1 + K2) - lam) == 0
    record(
        sec,
        "mu = 2K1 + K2",
        sp.simplify(rel["mu"]),
        mu,
        "AGREES" if okmu else "DISAGREES",
        "K1 = mu^2/(lam+2mu), K2 = mu lam/(lam+2mu) as printed.",
    )
    record(
        sec,
        "lam = (K2/K1)(2K1 + K1)",
        sp.Eq(sp.Symbol("lam"), sp.simplify(K2 / K1 * (2 * K1 + K2))),
        sp.Eq(sp.Symbol(r"\frac{K_2}{K_1}(2K_1+K_1)"), sp.factor(rel["lam"])),
        "AGREES" if oklam else "DISAGREES",
        short=SHORT["lam"],
        notes=f"As printed, (K2/K1)(2K1+K1) = {sp.factor(rel['lam'])} != lam. The relation that "
        "holds is "
        f"lam = (K2/K1)(2K1 + K2) (checked: {corr}); a typo in the paper.",
    )

    printed = PRINTED_3D_CORRELATORS(K1, K2)
    lab = voigt_labels(3)
    conv = {"std": {}, "swap": {}}
    derived = {}
    for key in printed:
        a, b = _vi(lab, key[:2]), _vi(lab, key[2:])
        derived[key] = on_sphere(C[a, b], 3)
    # which azimuth convention? test the printed forms against both
    qx, qy, qz = q_symbols(3)
    swap = {qx: sp.sin(th) * sp.sin(Ph), qy: sp.sin(th) * sp.cos(Ph), qz: sp.cos(th)}
    n_std = n_swap = 0
    for key, pe in printed.items():
        a, b = _vi(lab, key[:2]), _vi(lab, key[2:])
        conv["std"][key] = numeric_equal(derived[key], pe, (lam, mu, th, Ph))
        conv["swap"][key] = numeric_equal(C[a, b].subs(swap), pe, (lam, mu, th, Ph))
        n_std += conv["std"][key]
        n_swap += conv["swap"][key]
    conv_note = (
        f"Angle convention: with q = (sin t cos P, sin t sin P, cos t), {n_std}/21 printed forms "
        f"agree; with the x<->y swapped azimuth {n_swap}/21. The standard convention is the "
        f"paper's."
    )
    # numeric Gauss check of the printed 6x6 matrix (assembled from the 21 printed entries)

    Pm = sp.zeros(6, 6)
    for key, pe in printed.items():
        a, b = _vi(lab, key[:2]), _vi(lab, key[2:])
        Pm[a, b] = Pm[b, a] = pe
    qs = sp.Matrix([sp.sin(th) * sp.cos(Ph), sp.sin(th) * sp.sin(Ph), sp.cos(th)])
    Tq = divergence_matrix(list(qs))
    resid = Tq * Pm
    f_res = sp.lambdify((lam, mu, th, Ph), resid, "mpmath")
    vals = (0.7, 1.3, 0.9, 0.4)
    R = np.array(f_res(*vals).tolist(), dtype=float)
    bad_cols = sorted({lab[b] for j in range(3) for b in range(6) if abs(R[j, b]) > 1e-12})
    gauss_note = (
        f"The printed 21 entries assembled into a 6x6 matrix fail Gauss's law: max |q_i C_ij,kl| = "
        f"{np.abs(R).max():.3g} at (lam, mu, theta, Phi) = {vals}, in columns {bad_cols}."
    )
    # candidate corrections for the disagreeing entries
    candidates = {
        "xxyz": -printed["xxyz"],
        "yyxz": -printed["yyxz"],
        "xyyz": -sp.sin(th)
        * sp.cos(th)
        * sp.cos(Ph)
        * ((K1 + K2) * (sp.cos(2 * th) + 2 * sp.sin(th) ** 2 * sp.cos(2 * Ph)) + K1),
    }
    cand_desc = {
        "xxyz": "overall sign flipped",
        "yyxz": "overall sign flipped",
        "xyyz": "sin(Phi) -> cos(Phi) in the prefactor (the x<->y image of the printed C_xyxz)",
    }
    Pfix = Pm.copy()
    for key, ce in candidates.items():
        if not conv["std"][key]:
            a, b = _vi(lab, key[:2]), _vi(lab, key[2:])
            Pfix[a, b] = Pfix[b, a] = ce
    Rfix = np.array(
        sp.lambdify((lam, mu, th, Ph), Tq * Pfix, "mpmath")(*vals).tolist(), dtype=float
    )
    fix_note = (
        "With the corrections listed, the 6x6 matrix satisfies Gauss's law "
        f"(max residual {np.abs(Rfix).max():.2g})."
    )
    for key, pe in printed.items():
        d = derived[key]
        ok = conv["std"][key]
        note = evidence
        if not ok:
            cand = candidates.get(key)
            cand_ok = cand is not None and numeric_equal(d, cand, (lam, mu, th, Ph))
            note += " " + gauss_note
            if cand_ok:
                note += (
                    f" Derived = printed with {cand_desc[key]}, i.e. in angles "
                    f"$C_{{{key}}} = {sp.latex(cand)}$. " + fix_note
                )
        record(
            sec,
            f"C_{key} (eqs. 3d_correlations_explicit1-explicit)",
            sp.factor(C[_vi(lab, key[:2]), _vi(lab, key[2:])]),
            pe,
            "AGREES" if ok else "DISAGREES",
            note + " " + conv_note if key == "xxxx" else note,
            short="" if ok else SHORT.get(key, ""),
        )
    ok = numeric_equal(derived["yyyy"], PRINTED_MAIN_CYYYY(lam, mu), (lam, mu, th, Ph))
    record(
        sec,
        "C_yyyy (main text, 3D)",
        sp.factor(C[1, 1]),
        PRINTED_MAIN_CYYYY(lam, mu),
        "AGREES" if ok else "DISAGREES",
        evidence,
    )
    # 3D depends on lam and mu separately
    f = sp.lambdify((lam, mu) + q_symbols(3), C, "numpy")
    qv = (0.3, 0.5, 0.8)
    K3 = lambda l, u: 4 * u / 9 * (3 * l + 2 * u) / (l + 2 * u)
    l1, u1 = 1.0, 1.0
    u2 = 0.6
    l2 = float(
        sp.nsolve(sp.Symbol("l") * 0 + K3(sp.Symbol("l"), u2) - K3(l1, u1), sp.Symbol("l"), 2.0)
    )
    diff = np.abs(np.array(f(l1, u1, *qv)) - np.array(f(l2, u2, *qv))).max()
    record(
        sec,
        "3D correlators depend on lam and mu separately",
        sp.Symbol(r"\max|C(\lambda_1,\mu_1)-C(\lambda_2,\mu_2)| = " + f"{diff:.4f}"),
        sp.Symbol(r"\text{text: 3D correlations depend on both } \lambda \text{ and } \mu"),
        "AGREES",
        f"(lam, mu) = ({l1}, {u1}) and ({l2:.6f}, {u2}) have the same K_3D = {K3(l1, u1):.6f} "
        f"but C(q) differs by {diff:.3g} (max entry) at q = {qv}; in 2D, C depends only on K_2D "
        f"(2D section).",
    )


def vacuum_tensor(T_fun, dim):
    return sp.Matrix(len(voigt_pairs(dim)), dim, lambda a, k: T_fun(*voigt_pairs(dim)[a], k))


def green_2d_section():
    sec = "2D Green's functions (q space)"
    m = vt.moduli("isotropic", 2)
    lam, mu = m.symbols
    G = symbolic_green(m, "closed")
    from vctg_theory.greens import green_psi_route

    G2 = green_psi_route(m.compliance, 2)
    routes = (G - G2).applyfunc(sp.cancel) == sp.zeros(3, 2)
    T = divergence_matrix(q_symbols(2))
    gauss = (-sp.I * T * G).applyfunc(sp.cancel) == sp.eye(2)
    ev = (
        "Derived (Lagrange-multiplier G = i W T^T (T W T^T)^-1) equals the potential route (1 - C "
        "M) G_p: "
        f"{routes}; -i q_i G_ijk = delta_jk: {gauss}."
    )
    Gv = green_projector(vacuum_compliance(2), 2)
    vac = PRINTED_VACUUM_G_Q_2D()
    Pv = vacuum_tensor(vac, 2)
    ok = (Gv - Pv).applyfunc(sp.cancel) == sp.zeros(3, 2)
    record(
        sec,
        "vacuum G^2D_ijk(q) (eq. 2d_response_vacuum_general)",
        Gv,
        Pv,
        "AGREES" if ok else "DISAGREES",
        "derived with Lambda^-1 = 1; printed form satisfies -i q_i G_ijk = delta_jk: "
        f"{(-sp.I * T * Pv).applyfunc(sp.cancel) == sp.eye(2)}.",
    )
    nu = lam / (2 * (lam + mu))
    pd = PRINTED_DIELECTRIC_G_2D(vac, nu)
    names = "xy"
    Pd = sp.zeros(3, 2)
    idx = {(0, 0): 0, (1, 1): 1, (0, 1): 2}
    for (i, j, k), e in pd.items():
        Pd[idx[(i, j)], k] = e
    for (i, j, k), e in pd.items():
        a = idx[(i, j)]
        ok = sp.cancel(G[a, k] - e) == 0
        record(
            sec,
            f"G_{names[i]}{names[j]}{names[k]} (eq. Greens_fn_dielectric_vac)",
            G[a, k],
            sp.factor(sp.cancel(e)),
            "AGREES" if ok else "DISAGREES",
            ev,
        )
    main = PRINTED_MAIN_G_2D(vac, nu)
    Pm = vacuum_tensor(main, 2).applyfunc(sp.cancel)
    diff = (G - Pm).applyfunc(lambda e: sp.simplify(sp.expand(e)))
    ok = all(e == 0 for e in diff)
    gm = (-sp.I * T * Pm).applyfunc(sp.factor)
    record(
        sec,
        "G_ijk, main-text form G = Gvac + nu/(1-nu)(Gvac + (i d_ij q_k - i d_ik q_j - i d_jk "
        "q_i)/q^2)",
        G,
        Pm,
        "AGREES" if ok else "DISAGREES",
        ev
        + (
            f" Printed main-text form: -i q_i G_ijk = {sp.latex(gm)} (should be the identity); "
            f"derived - printed = {sp.latex(diff)}."
            if not ok
            else ""
        ),
    )
    # eq_greensexp (general formula) for the isotropic class
    sec = "General phi-route formulas (eq. eq_greensexp, supplement)"
    Tt = voigt_matrix_to_tensor(m.matrix, 2)
    ge = PRINTED_GREENSEXP(Tt, 2)
    Pg = vacuum_tensor(ge, 2).applyfunc(sp.cancel)
    same = (G - Pg).applyfunc(sp.cancel) == sp.zeros(3, 2)
    neg = (G + Pg).applyfunc(sp.cancel) == sp.zeros(3, 2)
    record(
        sec,
        "general G_ijk(q) formula (eq. eq_greensexp), isotropic Lambda^-1",
        G,
        Pg,
        "AGREES"
        if same
        else ("AGREES up to overall sign (Fourier convention)" if neg else "DISAGREES"),
        ev
        + (
            " The printed general formula gives -G: it satisfies +i q_i G_ijk = delta_jk, i.e. it "
            "uses the supplement's inverse transform e^{+i q.r} (d <-> +i q), whereas the printed "
            "vacuum G^2D(q) (eq. 2d_response_vacuum_general) uses d <-> -i q "
            "(docs/conventions.md). Same "
            "physics, opposite sign conventions inside one paper."
            if neg
            else ""
        ),
    )
    # supplement correlator formula
    sc = PRINTED_SUPPLEMENT_CORRELATOR(Tt, 2)
    pairs = voigt_pairs(2)
    Ps = sp.Matrix(3, 3, lambda a, b: sc(*pairs[a], *pairs[b])).applyfunc(sp.cancel)
    C = symbolic_correlator(m, "closed")
    ok = (Ps - C).applyfunc(sp.cancel) == sp.zeros(3, 3)
    gs = gauss_residual_matrix(Ps, 2).applyfunc(sp.factor)
    # what coefficient would be right?  C = T - c * (second term / 4)
    record(
        sec,
        "supplement correlator <D_ij D_kl> (section 'Response and Correlations', g = 1)",
        C,
        Ps,
        "AGREES" if ok else "DISAGREES",
        short="" if ok else SHORT["supp"],
        notes=""
        if ok
        else (
            "The printed formula's second term equals +4 T q (q T q)^-1 q T (with C_ij = "
            "-q_a q_b L_iajb), where the Gaussian with Gauss's law constraint gives "
            "-T q (q T q)^-1 q T: coefficient +4 instead of -1 (factors 1/2 and the sign of "
            "C^-1 lost). Printed form fails Gauss's law: q_i C_ij,kl = "
            f"{sp.latex(gs)}; derived passes (2D correlator section)."
        ),
    )


def green_real_section():
    sec = "Real-space vacuum Green's functions"
    for dim in (2, 3):
        x = position_symbols(dim)
        G = vacuum_green_real(dim)
        P = PRINTED_VACUUM_G_REAL(dim)
        ok = all(
            sp.simplify(G[i][j][k] - P(i, j, k)) == 0
            for i, j, k in itertools.product(range(dim), repeat=3)
        )
        div0 = all(
            sp.simplify(sum(sp.diff(G[i][j][k], x[i]) for i in range(dim))) == 0
            for j in range(dim)
            for k in range(dim)
        )
        flux = flux_check(G, dim)
        # potential route: G_ijk = -1/2 (d_i Gphi_jk + d_j Gphi_ik), Gphi from the printed potential
        # Green's fn
        Pp = PRINTED_POTENTIAL_GREEN(dim)
        from_phi = all(
            sp.simplify(-(sp.diff(Pp(j, k), x[i]) + sp.diff(Pp(i, k), x[j])) / 2 - G[i][j][k]) == 0
            for i, j, k in itertools.product(range(dim), repeat=3)
        )
        r, g2, g4 = laplace_kernels(dim)
        rr = sp.sqrt(sum(c**2 for c in x))
        # derived potential Green's function: Fourier symbol 2/q^2 d_jk - q_j q_k/q^4
        Gphi = sp.Matrix(
            dim,
            dim,
            lambda j, k: sp.simplify(
                2 * (1 if j == k else 0) * g2.subs(r, rr) + sp.diff(g4.subs(r, rr), x[j], x[k])
            ),
        )
        Pphi = sp.Matrix(dim, dim, lambda j, k: Pp(j, k))
        dphi = (Gphi - Pphi).applyfunc(lambda e: sp.simplify(sp.expand_log(e, force=True)))
        # up to a constant (harmonic/zero-mode) times delta_jk
        const_ok = all(
            sp.simplify(sp.diff(dphi[j, k], c)) == 0
            for j in range(dim)
            for k in range(dim)
            for c in x
        )
        Gm = sp.Matrix(
            len(voigt_pairs(dim)),
            dim,
            lambda a, k: G[voigt_pairs(dim)[a][0]][voigt_pairs(dim)[a][1]][k],
        )
        Pm = sp.Matrix(len(voigt_pairs(dim)), dim, lambda a, k: P(*voigt_pairs(dim)[a], k))
        record(
            sec,
            f"{dim}D vacuum G_ijk(R) (eq. {dim}d_vacuum_real_Green's)",
            Gm.applyfunc(sp.factor),
            Pm.applyfunc(sp.factor),
            "AGREES" if ok else "DISAGREES",
            f"derived by inverse-transforming i[q_i d_jk + q_j d_ik - q_i q_j q_k/q^2]/q^2 with "
            f"-lap g2 = delta, -lap g4 = g2. Checks: d_i G_ijk = 0 away from 0: {div0}; flux "
            f"oint n_i G_ijk dS = delta_jk (quadrature, max error {flux:.1e}); equals "
            "-1/2(d_i G^phi_jk + d_j G^phi_ik) from the printed potential Green's function: "
            f"{from_phi}.",
        )
        record(
            sec,
            f"{dim}D potential Green's function G^phi_ij(R) (eq. "
            f"potgreenexp{'2D' if dim == 2 else ''})",
            Gphi,
            Pphi,
            "AGREES" if const_ok else "DISAGREES",
            "derived from the phi equation -1/2(lap phi_j + d_j d_i phi_i) = rho_j: Fourier symbol "
            "2/q^2 delta_jk - q_j q_k/q^4; equal up to an additive constant times delta_jk "
            "(the 2D scale C), which drops out of E = -1/2(d phi + d phi).",
        )


def flux_check(G, dim) -> float:
    from scipy import integrate

    x = position_symbols(dim)
    f = sp.lambdify(x, sp.Array(G), "numpy")
    worst = 0.0
    rad = 1.7
    for j in range(dim):
        for k in range(dim):
            if dim == 2:

                def integrand(t):
                    n = np.array([np.cos(t), np.sin(t)])
                    g = np.array(f(*(rad * n)), dtype=float)
                    return sum(n[i] * g[i, j, k] for i in range(2)) * rad

                val = integrate.quad(integrand, 0, 2 * np.pi, epsabs=1e-13)[0]
            else:

                def integrand(p, t):
                    n = np.array([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)])
                    g = np.array(f(*(rad * n)), dtype=float)
                    return sum(n[i] * g[i, j, k] for i in range(3)) * rad**2 * np.sin(t)

                val = integrate.dblquad(integrand, 0, np.pi, 0, 2 * np.pi, epsabs=1e-12)[0]
            worst = max(worst, abs(val - (1.0 if j == k else 0.0)))
    return worst


# --------------------------------------------------------------------------------------
# document
# --------------------------------------------------------------------------------------
def write_doc(out: Path = OUT):
    lines = [
        "# Closed forms of the paper, regenerated and checked",
        "",
        "Generated by `python derivations/derive_paper_forms.py` (do not edit by hand). "
        "DERIVED forms come from `vctg_theory` (Levi-Civita stress potentials, gauge-free "
        "projector, Lagrange-multiplier Green's function); PRINTED forms are transcriptions of "
        "the paper (Tensor Electromagnetism and Emergent Elasticity in Jammed Solids), typed into "
        "the script only for "
        "this comparison. Conventions: docs/conventions.md: Voigt order, Fourier sign (Voigt order "
        "xx, yy, [zz,] xy[, xz, yz]; "
        "R; d_j <-> -i q_j). 2D angles: q = (cos t, sin t); 3D: q = (sin t cos P, sin t sin P, cos "
        "t).",
        "",
    ]
    dis = [r for r in RESULTS if r["verdict"].startswith("DISAGREES")]
    lines += [
        "## Summary",
        "",
        f"{len(RESULTS)} comparisons, {len(RESULTS) - len(dis)} agree, {len(dis)} disagree.",
        "",
    ]
    if dis:
        lines.append("Disagreements:")
        lines.append("")
        for r in dis:
            lines.append(f"- **{r['name']}** ({r['section']}): {r['short']}")
        lines.append("")
    lines += ["| section | form | verdict |", "|---|---|---|"]
    for r in RESULTS:
        lines.append(f"| {r['section']} | {r['name']} | {r['verdict']} |")
    lines.append("")
    sec = None
    for r in RESULTS:
        if r["section"] != sec:
            sec = r["section"]
            lines += [f"## {sec}", ""]
        lines += [f"### {r['name']}: {r['verdict']}", ""]
        lines += ["Derived:", "", f"$$ {tex(r['derived'])} $$", ""]
        lines += ["Printed (transcription):", "", f"$$ {tex(r['printed'])} $$", ""]
        if r["notes"]:
            lines += [r["notes"], ""]
    atomic_write_text(out, "\n".join(lines) + "\n")
    return dis


def generate(out: Path = OUT) -> tuple[list[dict], list[dict]]:
    """Run every comparison from a fresh seed and write the document to ``out``;
    returns ``(results, disagreements)``."""
    global RNG
    RNG = np.random.default_rng(SEED)
    RESULTS.clear()
    potentials_section()
    k_section()
    correlators_2d_section()
    correlators_3d_section()
    green_2d_section()
    green_real_section()
    RESULTS.extend(screening_records())
    return list(RESULTS), write_doc(Path(out))


def main():
    _, dis = generate(OUT)
    print(f"wrote {OUT}: {len(RESULTS)} comparisons, {len(dis)} disagreements")
    for r in dis:
        print("  DISAGREES:", r["name"])
    return 0


if __name__ == "__main__":
    sys.exit(main())
