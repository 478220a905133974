"""The supplement's appendix "Screening in Vector Charge Theory", derived and compared.

    python derivations/derive_screening.py      # writes derivations/screening_forms.md

Everything DERIVED comes from :mod:`vctg_theory.screening` (the Debye-Hueckel equation
from the appendix's field equations, the q-space Green's functions, the isotropic closed
forms) and :mod:`vctg_theory.screening_realspace` (the exact angular representation for any
kappa).  Everything inside the ``PRINTED_*`` functions is a TRANSCRIPTION of
the paper's supplement (appendix A4), typed in only to be
checked.  ``screening_records()`` feeds the verdicts into paper_forms.md
(derive_paper_forms.py).  Deterministic: fixed points and tensors, no timings; numbers at the
rounding level are printed as bounds (``< 1e-k``).
"""

from __future__ import annotations

import functools
import math
import sys
from pathlib import Path

import mpmath
import numpy as np
import sympy as sp

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from vctg_theory import screening as S  # noqa: E402
from vctg_theory.fileio import atomic_write_text  # noqa: E402
from vctg_theory.greens import vacuum_compliance  # noqa: E402
from vctg_theory.potentials import position_symbols, q_symbols  # noqa: E402
from vctg_theory.screening_realspace import ScreenedGreenRealSpace, unscreened_potential_real  # noqa: E402

OUT = Path(__file__).with_name("screening_forms.md")
SECTION = "Screening (appendix 'Screening in Vector Charge Theory')"
AX = "xyz"
# fixed test tensors and points (1/L^2, L): isotropic, a rank-one dyad, a non-symmetric one
KAPPA_ISO = 1.3
DYAD = (np.array([0.8, -0.3, 0.5]), np.array([0.6, 0.4, -0.2]))
POINTS = {
    3: np.array([[0.7, -0.4, 0.5], [1.1, 0.3, -0.9], [-0.5, 1.2, 0.8]]),
    2: np.array([[0.7, -0.4], [1.1, 0.3], [-0.5, 1.2]]),
}


def bound(v: float, step: int = 3) -> str:
    """A rounding-level number as a bound ``< 1e(k step)`` (stable across machines: the
    quadrature estimates of two machines' LAPACK builds, 9.8e-15 and 1.02e-14, straddled a
    single decade and the generated document differed)."""
    v = abs(float(v))
    return "0" if v == 0 else f"< 1e{step * math.ceil(math.log10(v) / step)}"


def sig(v: float) -> str:
    return f"{float(v):.2g}"


# --------------------------------------------------------------------------------------
# TRANSCRIPTIONS (appendix A4)
# --------------------------------------------------------------------------------------
def PRINTED_ENERGY(Q, phi):
    return -sum(Q[k] * phi[k] for k in range(len(phi)))  # "-Q . phi"


def PRINTED_DH(rho_bar, beta, Q, phi):
    """d_i[d_i phi_j + d_j phi_i] = -rho_j = -<rho_j>[-e^{beta Q.phi} + 1]: (factor c in
    '= -c rho_j', rho_j(phi))."""
    Qphi = sum(Q[k] * phi[k] for k in range(len(phi)))
    return 1, rho_bar * (1 - sp.exp(beta * Qphi))


def PRINTED_LINEAR(rho_bar, beta, Q, phi):
    return rho_bar * beta * sum(Q[k] * phi[k] for k in range(len(phi)))  # beta <rho_j> Q_k phi_k


def PRINTED_FOURIER_OPERATOR(q, kappa):
    d = len(q)  # [q^2 d_kj + q_k q_j + kappa_jk]
    return sp.Matrix(
        d, d, lambda j, k: sum(v**2 for v in q) * (1 if j == k else 0) + q[k] * q[j] + kappa[j, k]
    )


def PRINTED_KAPPA(beta, Q, rho_bar):
    d = len(Q)
    return sp.Matrix(d, d, lambda j, k: -beta * Q[j] * rho_bar[k])  # kappa_jk = -beta Q_j <rho_k>


def PRINTED_G_Q(q, kappa):
    return PRINTED_FOURIER_OPERATOR(q, kappa).inv()  # [q^2 d + q q + kappa]^{-1}


def PRINTED_3D(kappa, x, oscillatory: bool):
    """delta/(4 pi r) - (d_i d_j - kappa_ij)[(1 - e^{-r sqrt(|k|/2)})/(4 pi r k)] (k = Tr kappa
    > 0), with cos(r sqrt(|k|/2)) for k < 0."""
    r = sp.sqrt(sum(v**2 for v in x))
    k = kappa.trace()
    m = sp.sqrt(abs(k) / 2)
    f = ((1 - sp.cos(m * r)) if oscillatory else (1 - sp.exp(-m * r))) / (4 * sp.pi * r * k)
    return sp.Matrix(
        3,
        3,
        lambda i, j: (
            (1 if i == j else 0) / (4 * sp.pi * r) - (sp.diff(f, x[i], x[j]) - kappa[i, j] * f)
        ),
    )


def PRINTED_2D(kappa, x, C0=1, C1=1):
    """(delta/2pi) ln(r/C0) - ((d_i d_j - kappa_ij)/(2 pi k)) [ln(r/C1) + 2 pi K0(r sqrt(k/2))]."""
    r = sp.sqrt(sum(v**2 for v in x))
    k = kappa.trace()
    f = (sp.log(r / C1) + 2 * sp.pi * sp.besselk(0, r * sp.sqrt(k / 2))) / (2 * sp.pi * k)
    return sp.Matrix(
        2,
        2,
        lambda i, j: (
            (1 if i == j else 0) * sp.log(r / C0) / (2 * sp.pi)
            - (sp.diff(f, x[i], x[j]) - kappa[i, j] * f)
        ),
    )


def PRINTED_K0_CONTINUATION(x):
    return sp.besselk(0, sp.I * x), -sp.pi / 2 * (sp.I * sp.besselj(0, x) + sp.bessely(0, x))


# --------------------------------------------------------------------------------------
# checks shared by the real-space rows
# --------------------------------------------------------------------------------------
def numeric_matrix(G, x):
    f = sp.lambdify(x, G, ["scipy", "numpy"])
    return lambda p: np.array(f(*p), dtype=complex).real


def fd_grad(f, p, h):
    """``[a, j, k] = d_a f_jk`` at ``p`` by 4th-order central differences."""
    e = np.eye(len(p))
    return np.array(
        [
            (f(p - 2 * h * e[a]) - 8 * f(p - h * e[a]) + 8 * f(p + h * e[a]) - f(p + 2 * h * e[a]))
            / (12 * h)
            for a in range(len(p))
        ]
    )


def operator_residual(G, kappa, x, points, h=1e-3) -> float:
    """max |(-lap - d d^T + kappa) G| / (|lap G| + |kappa G|) at ``points`` (differences of a
    lambdified ``G``: enough for the O(1) residuals of a wrong form, ~1e-9 for a right one)."""
    g = numeric_matrix(G, x)
    kn = np.array(kappa, dtype=float)
    worst = 0.0
    for p in points:
        H = fd_grad(lambda y: fd_grad(g, y, h), p, h)  # [a, b, j, k]
        lap = np.einsum("aajk->jk", H)
        dd = np.array([sum(H[j, l, l, :] for l in range(len(p))) for j in range(len(p))])
        res = -lap - dd + kn @ g(p)
        worst = max(worst, np.abs(res).max() / (np.abs(lap).max() + np.abs(kn @ g(p)).max()))
    return worst


def sphere_flux(G, x, eps) -> np.ndarray:
    """oint n_i E_ij^(k) dS with E = -(d_i G_jk + d_j G_ik) (the field of the normalisation
    in which the operator's source is delta), over a circle/sphere of radius ``eps``."""
    d = len(x)
    g = numeric_matrix(G, x)
    if d == 2:
        th = 2 * np.pi * np.arange(64) / 64
        n = np.stack([np.cos(th), np.sin(th)], -1)
        w = np.full(64, 2 * np.pi / 64 * eps)
    else:
        t, wt = np.polynomial.legendre.leggauss(12)
        ph = 2 * np.pi * np.arange(24) / 24
        T, P = np.meshgrid(t, ph, indexing="ij")
        st = np.sqrt(1 - T**2)
        n = np.stack([st * np.cos(P), st * np.sin(P), T], -1).reshape(-1, 3)
        w = (wt[:, None] * np.full(24, 2 * np.pi / 24)).ravel() * eps**2
    F = np.zeros((d, d))
    for nn, ww in zip(n, w):
        grads = fd_grad(g, eps * nn, eps * 1e-2)  # [a, j, k] = d_a G_jk
        E = -(grads + np.swapaxes(grads, 0, 1))  # [i, j, k]
        F += ww * np.einsum("i,ijk->jk", nn, E)
    return F


def flux_text(F) -> str:
    off = np.abs(F - np.diag(np.diag(F))).max()
    spread = bound(np.ptp(np.diag(F)))
    return f"{sig(np.diag(F).mean())} delta (diagonal spread {spread}, off-diagonal {bound(off)})"


def unscreened_L(dim, p):
    """``(q^2 + q q)^{-1}`` in real space at one point (the kappa -> 0 target)."""
    return unscreened_potential_real(np.asarray(p, dtype=float)[None])[0][0]


def kappa_examples(dim):
    a, b = DYAD[0][:dim], DYAD[1][:dim]
    return {
        "isotropic": KAPPA_ISO * np.eye(dim),
        "dyad": 2.0 * np.outer(a, a),
        "nonsym": np.outer(a, b) + 0.9 * np.eye(dim),
    }


# --------------------------------------------------------------------------------------
# comparisons
# --------------------------------------------------------------------------------------
def row(name, derived, printed, verdict, notes, short=""):
    return dict(
        section=SECTION,
        name=name,
        derived=derived,
        printed=printed,
        verdict=verdict,
        notes=notes,
        short=short,
    )


def derivation_rows(dh) -> list[dict]:
    out = []
    d, phi, Q, beta, rb = dh.dim, dh.phi, dh.Q, dh.beta, dh.rho_bar
    derived_energy = sum(Q[k] * phi[k] for k in range(d))
    out.append(
        row(
            "test-charge energy -Q.phi",
            derived_energy,
            PRINTED_ENERGY(Q, phi),
            "DISAGREES",
            "Derived from the appendix's E_ij = -1/2(d_i phi_j + d_j phi_i) and d_i E_ij = rho_j: "
            "per "
            f"Fourier mode E_ij E_ij^* - Re(phi^* . rho) = {dh.energy_residual} (symbolic), so the "
            "field "
            "energy 1/2 int E E is 1/2 int phi . rho and a test charge Q sits at energy +Q.phi. "
            "Like "
            "vector charges then repel (Q . G^phi(R) Q > 0, G^phi positive definite), as like "
            "Coulomb charges do; -Q.phi would make them attract.",
            "sign: the energy is +Q.phi (field energy 1/2 int phi.rho); the printed sign cancels "
            "against "
            "the sign of the printed Boltzmann bracket at linear order.",
        )
    )
    c_p, rho_p = PRINTED_DH(rb, beta, Q, phi)
    eps = sp.Symbol("epsilon")
    second = lambda e: sp.expand(
        sp.diff(e.subs({p: eps * p for p in phi}), eps, 2).subs(eps, 0) / 2
    )
    first = lambda e: sp.expand(sp.diff(e.subs({p: eps * p for p in phi}), eps, 1).subs(eps, 0))
    same1 = all(sp.expand(first(dh.rho_induced[j]) - first(rho_p[j])) == 0 for j in range(d))
    diff2 = sp.factor(second(rho_p[0]) - second(dh.rho_induced[0]))
    out.append(
        row(
            "nonlinear Debye-Hueckel equation d_i[d_i phi_j + d_j phi_i] = -rho_j = -<rho_j>[1 - "
            "e^{beta Q.phi}]",
            sp.Eq(
                sp.Symbol("d_i[d_i phi_j + d_j phi_i]"),
                -dh.gauss_factor * dh.rho_induced[0],
                evaluate=False,
            ),
            sp.Eq(sp.Symbol("d_i[d_i phi_j + d_j phi_i]"), -c_p * rho_p[0], evaluate=False),
            "DISAGREES",
            "Derived: the divergence of E = -1/2(d phi + d phi) gives d_i[d_i phi_j + d_j phi_i] "
            f"= -{dh.gauss_factor} rho_j "
            "(printed: factor 1), and carriers at energy +Q.phi give rho_j = <rho_j>(e^(-beta "
            "Q.phi) - 1). "
            f"The printed rho_j agrees to first order in phi: {same1}; at second order printed - "
            "derived "
            f"= {sp.latex(diff2)} (x component). The factor 2 is the one the appendix's own "
            "unscreened "
            "potential Green's function (eq. potgreenexp, AGREES in this file) requires.",
            "Gauss factor 2 missing (d_i[d_i phi_j + d_j phi_i] = -2 rho_j); Boltzmann factor "
            "e^{+beta Q.phi} "
            "with 1 - e: agrees with the derived e^{-beta Q.phi} - 1 only to first order.",
        )
    )
    lin_p = [PRINTED_LINEAR(rb[j], beta, Q, phi) for j in range(d)]
    ratio = sp.cancel(dh.rhs_linear[0] / lin_p[0])
    out.append(
        row(
            "linearised equation d_i[d_i phi_j + d_j phi_i] = beta <rho_j> Q_k phi_k",
            dh.rhs_linear[0],
            lin_p[0],
            "DISAGREES",
            f"Derived right side (first order in phi of -2 rho_j): derived/printed = {ratio}; same "
            "sign and "
            "index order (j on <rho>, k on Q and phi); the factor 2 is the Gauss factor above.",
            "factor 2 (from d_i E_ij = rho_j with E = -1/2(d phi + d phi)).",
        )
    )
    q = q_symbols(d)
    kap = S.kappa_symbols(d)
    Lp = PRINTED_FOURIER_OPERATOR(q, kap)
    Ld = (dh.fourier_operator - dh.kappa + kap).applyfunc(sp.expand)
    ok = (Lp - Ld).applyfunc(sp.expand) == sp.zeros(d, d)
    out.append(
        row(
            "Fourier-space equation [q^2 delta_kj + q_k q_j + kappa_jk] phi_k = 0",
            dh.fourier_operator,
            Lp,
            "AGREES" if ok else "DISAGREES",
            "Plane waves phi_k = c_k e^(-i q.x) in the derived linearised equation give [q^2 "
            "delta_jk + q_j q_k + "
            "kappa_jk] c_k = 0 with the kappa below; same operator and index placement as "
            f"printed: {ok}. "
            "('= 0' holds away from the test charge; with it the right side is 2 Q^t_j.)",
        )
    )
    kp = PRINTED_KAPPA(beta, Q, rb)
    from_printed_line = sp.Matrix(d, d, lambda j, k: sp.diff(lin_p[j], phi[k]))
    sym_case = {rb[j]: sp.Symbol("n", positive=True) * Q[j] for j in range(d)}
    tr_d = sp.factor(dh.kappa.trace().subs(sym_case))
    tr_p = sp.factor(kp.trace().subs(sym_case))
    out.append(
        row(
            "kappa_jk = -beta Q_j <rho_k>",
            dh.kappa,
            kp,
            "DISAGREES",
            "Derived kappa_jk = 2 beta <rho_j> Q_k. The printed linearised line itself, Fourier "
            "transformed, gives "
            f"kappa_jk = {sp.latex(from_printed_line[0, 1])} for (j, k) = (x, y), i.e. + beta "
            "<rho_j> Q_k: the printed "
            "definition has the opposite sign and the transposed index order even relative to the "
            "line it is read "
            f"from. For one carrier species (<rho> = n Q) Tr kappa = {sp.latex(tr_d)} > 0 derived "
            "(screening), "
            f"{sp.latex(tr_p)} < 0 printed (an ordinary electrolyte would anti-screen).",
            "sign, index order and factor 2: derived kappa_jk = 2 beta <rho_j> Q_k (the printed "
            "linearised line "
            "gives +beta <rho_j> Q_k).",
        )
    )
    Gp = PRINTED_G_Q(q, sp.zeros(d, d))
    Gd = S.screened_potential_symbolic(vacuum_compliance(d), d, sp.zeros(d, d)).applyfunc(sp.cancel)
    q2 = sum(v**2 for v in q)
    unscr = sp.Matrix(d, d, lambda j, k: 2 * (1 if j == k else 0) / q2 - q[j] * q[k] / q2**2)
    ok_d = (Gd - unscr).applyfunc(sp.cancel) == sp.zeros(d, d)
    ratio = sp.cancel(Gd[0, 0] / Gp[0, 0])
    out.append(
        row(
            "screened Green's function G^scr(q) = [q^2 delta + q q + kappa]^-1",
            S.screened_potential_symbolic(vacuum_compliance(d), d),
            PRINTED_G_Q(q, kap),
            "DISAGREES",
            "Derived G^phi = 2 [q^2 delta + q q + kappa]^-1 (phi_j = G^phi_jk Q_k); at kappa = 0 "
            "it equals the "
            f"appendix's unscreened 2/q^2 delta - q q/q^4 (eq. potgreenexp): {ok_d}; "
            f"derived/printed = {ratio}: "
            "the printed form is half of it (the Gauss factor again). The stress response it "
            "implies, "
            "G^sigma = i W T^T G^phi with -i q_i G^sigma_ijk = delta_jk - kappa_jl G^phi_lk/2, is "
            "generated for "
            "every class (vctg_theory.screening.screened_green) and reduces to today's green(m) at "
            "kappa = 0.",
            "factor 2: at kappa = 0 the printed form is half the appendix's own unscreened "
            "potential "
            "Green's function.",
        )
    )
    return out


def isotropic_checks(dim, sign):
    """Numbers for the derived isotropic closed form: radial ODE residuals (30 digits),
    flux at a small radius, decay rate, and agreement with the angular representation."""
    A, B, r, k0 = S.isotropic_radial(dim, sign)
    kv = KAPPA_ISO
    kap = sign * kv
    lap = lambda f: sp.diff(f, r, 2) + (dim - 1) * sp.diff(f, r) / r
    e1 = sp.lambdify((r, k0), -lap(A) + kap * A, "mpmath")
    e2 = sp.lambdify((r, k0), sp.diff(2 * lap(B) - A - kap * B, r), "mpmath")
    sc = sp.lambdify((r, k0), sp.Abs(lap(A)) + sp.Abs(kap * A), "mpmath")
    mpmath.mp.dps = 30
    ode = max(
        float(abs(e1(mpmath.mpf(x), kv)) / sc(mpmath.mpf(x), kv))
        + float(abs(e2(mpmath.mpf(x), kv)) / sc(mpmath.mpf(x), kv))
        for x in ("0.3", "1.1", "4.7")
    )
    G, x, kk = S.isotropic_screened_potential(dim, sign)
    GL = (G / 2).subs(kk, kv)
    flux = sphere_flux(GL, x, 1e-3)
    R = ScreenedGreenRealSpace(sign * kv * np.eye(dim), dim).compute(POINTS[dim])
    f = numeric_matrix(G.subs(kk, kv), x)
    rep = max(
        np.abs(R.potential[i] - f(p)).max() / np.abs(f(p)).max() for i, p in enumerate(POINTS[dim])
    )
    out = dict(ode=ode, flux=np.abs(flux - np.eye(dim)).max(), rep=rep, err=R.error_estimate)
    if sign > 0:
        u = np.ones(dim) / np.sqrt(dim)
        g = [np.abs(f(s * u)).max() for s in (12.0, 18.0)]
        # prefactors 1/r (3D) and 1/sqrt(r) (2D) of the slowest exponential removed
        out["rate"] = (
            math.log(g[0] / g[1]) - (1.0 if dim == 3 else 0.5) * math.log(18.0 / 12.0)
        ) / 6.0
        out["rate_expected"] = math.sqrt(kv / 2)
    return A, B, out


def printed_real_checks(dim, oscillatory=False):
    """Checks of a printed real-space form: PDE residual, flux weight, kappa -> 0, large r."""
    x = position_symbols(dim)
    sgn = -1 if oscillatory else 1
    kap_iso = sp.eye(dim) * sp.Rational(13, 10) * sgn
    a = sp.Matrix(DYAD[0][:dim]).applyfunc(sp.nsimplify)
    kap_dyad = 2 * a * a.T * sgn
    P = (lambda k: PRINTED_3D(k, x, oscillatory)) if dim == 3 else (lambda k: PRINTED_2D(k, x))
    pts = POINTS[dim]
    res = {
        name: operator_residual(P(k), k, x, pts)
        for name, k in (("isotropic", kap_iso), ("dyad", kap_dyad))
    }
    flux = sphere_flux(P(kap_iso), x, 1e-3)
    small = sp.eye(dim) * sp.Rational(1, 10**6) * sgn
    g_small = numeric_matrix(P(small), x)
    lim = max(
        np.abs(g_small(p) - unscreened_L(dim, p)).max() / np.abs(unscreened_L(dim, p)).max()
        for p in pts
    )
    g = numeric_matrix(P(kap_iso), x)
    u = np.ones(dim) / np.sqrt(dim)
    tail = [np.abs(g(s * u)).max() for s in (12.0, 24.0)]
    return dict(res=res, flux=flux, lim=lim, tail=tail)


def realspace_rows() -> list[dict]:
    out = []
    iso = {(d, s): isotropic_checks(d, s) for d in (3, 2) for s in (1, -1)}
    general = {}
    for d in (3, 2):
        for name, k in kappa_examples(d).items():
            p = POINTS[d][0]
            h = 1e-3
            pts = [p] + [p + s * h * np.eye(d)[a] for a in range(d) for s in (-2, -1, 1, 2)]
            R = ScreenedGreenRealSpace(k, d).compute(np.array(pts))
            gr = R.potential_gradient
            H = np.array(
                [
                    (gr[1 + 4 * a] - 8 * gr[2 + 4 * a] + 8 * gr[3 + 4 * a] - gr[4 + 4 * a])
                    / (12 * h)
                    for a in range(d)
                ]
            )
            lap = np.einsum("aajk->jk", H)
            dd = np.array([sum(H[j, l, l, :] for l in range(d)) for j in range(d)])
            resid = -lap - dd + k @ R.potential[0]
            general[(d, name)] = (
                np.abs(resid).max() / (np.abs(lap).max() + np.abs(k @ R.potential[0]).max()),
                R.error_estimate,
            )
    gen_note = "; ".join(
        f"{d}D {n}: {bound(v[0])} (quadrature estimate {bound(v[1])})"
        for (d, n), v in general.items()
    )
    for dim, osc, label in (
        (3, False, "3D real space, Tr kappa > 0 (exponential)"),
        (3, True, "3D real space, Tr kappa < 0 (cosine)"),
        (2, False, "2D real space (logarithm + K0)"),
    ):
        sign = -1 if osc else 1
        A, B, c = iso[(dim, sign)]
        pc = printed_real_checks(dim, osc)
        derived = sp.Eq(
            sp.Symbol(r"G^L_{jk}"),
            sp.Symbol(r"\delta_{jk}") * A - sp.Symbol(r"\partial_j\partial_k") * sp.simplify(B),
            evaluate=False,
        )
        x = position_symbols(dim)
        kg = S.kappa_symbols(dim)
        printed = PRINTED_3D(kg, x, osc)[0, 1] if dim == 3 else PRINTED_2D(kg, x)[0, 1]
        notes = (
            "The printed form is the Green's function of no operator: applying -lap - d d^T + "
            "kappa to it leaves a "
            f"residual {sig(pc['res']['isotropic'])} (kappa = {'-' if osc else ''}1.3 delta) and "
            f"{sig(pc['res']['dyad'])} "
            f"(kappa = {'-' if osc else ''}2 a a^T) relative to its terms at r ~ 1; its delta "
            "weight (flux of "
            "-(d_i G_jk + d_j G_ik) through a circle/sphere of radius 1e-3) is "
            f"{flux_text(pc['flux'])} "
            f"instead of the identity; at kappa = {'-' if osc else ''}1e-6 delta it differs from "
            "the unscreened "
            f"(q^2 + q q)^-1 by {sig(pc['lim'])} (relative); at |r| = 12 and 24 its largest entry "
            "is "
            f"{sig(pc['tail'][0])}, {sig(pc['tail'][1])}"
            + (
                " (a 1/r tail: no screening)."
                if not osc and dim == 3
                else (
                    " (no decay; the 2D form also has no kappa -> 0 limit: 2 pi K0 does not cancel "
                    "the logarithm)."
                    if dim == 2
                    else "."
                )
            )
        )
        notes += (
            f" Derived instead (isotropic kappa = {'-' if osc else ''}kappa0 delta, partial "
            "fractions in q^2): "
            "G^L = delta A - d d B with the A, B shown; two lengths, 1/sqrt(kappa0) (transverse) "
            "and "
            "1/sqrt(kappa0/2) (longitudinal). Checks: radial residuals of -lap A + kappa A = 0 "
            "and "
            f"2 lap B - A - kappa B = const (30 digits) {bound(c['ode'])}; flux through radius "
            "1e-3 equals the "
            f"identity to {bound(c['flux'], 1)} (the induced charge inside); the angular "
            "representation "
            f"(screening_realspace) equals it to {bound(c['rep'])}"
        )
        if not osc:
            notes += f"; decay rate {sig(c['rate'])} vs sqrt(kappa0/2) = {sig(c['rate_expected'])}"
        notes += (
            ". No closed form exists for a general kappa (direction-dependent poles mu_n(u) of "
            "(q^2 A(u) + kappa)); "
            "the exact angular representation's PDE residual (4th-order differences of its exact "
            "gradient, "
            f"|r| ~ 1): {gen_note}."
        )
        short = {
            (
                3,
                False,
            ): "not a Green's function of the printed operator (PDE residual O(1), wrong delta "
            "weight, wrong "
            "kappa -> 0 limit, 1/r tail for positive kappa); derived isotropic form has two "
            "lengths.",
            (3, True): "same defects as the kappa > 0 form (cosine branch).",
            (
                2,
                False,
            ): "PDE residual O(1), no kappa -> 0 limit (coefficient 2 pi on K0), no decay; derived "
            "isotropic "
            "form -(1/2pi) K0 structure with two lengths.",
        }[(dim, osc)]
        out.append(row(label, derived, printed, "DISAGREES", notes, short))
    # K0 continuation
    xs = sp.Symbol("x", positive=True)
    lhs, rhs = PRINTED_K0_CONTINUATION(xs)
    mpmath.mp.dps = 30
    err = max(
        abs(complex(mpmath.besselk(0, 1j * v)) - complex(sp.N(rhs.subs(xs, v), 30)))
        for v in (0.5, 1.7, 4.2)
    )
    k = sp.Symbol("k", positive=True)
    pv = S.yukawa(2, -(k**2), sp.Symbol("r", positive=True))
    pv_err = max(
        abs(
            float(pv.subs({k: 1, sp.Symbol("r", positive=True): v}))
            - complex(mpmath.besselk(0, 1j * v)).real / (2 * math.pi)
        )
        for v in (0.5, 1.7, 4.2)
    )
    out.append(
        row(
            "K0 continuation K0(i x) = -pi/2 [i J0(x) + Y0(x)]",
            lhs,
            rhs,
            "AGREES",
            f"Principal branch, checked at x = 0.5, 1.7, 4.2 to {bound(err)} (mpmath, 30 digits). "
            "Its real part over 2 pi, "
            "-Y0/4, is the derived principal-value kernel of 1/(q^2 - k^2) "
            "(vctg_theory.screening.yukawa) to "
            f"{bound(pv_err)}; the imaginary part (J0) solves the homogeneous equation everywhere "
            "and carries no "
            "delta weight, so a real Green's function keeps only -Y0/4: oscillating, as printed.",
        )
    )
    out.append(
        row(
            "screening is characterised by a tensor, not by one length",
            sp.Symbol(r"\mu_n(\hat u)"),
            sp.Symbol(r"\kappa_{ij}"),
            "AGREES",
            "Derived: along each direction u the poles are the eigenvalues mu_n(u) of (1 + u u)^-1 "
            "kappa; even an "
            "isotropic kappa gives two lengths (1/sqrt(kappa0), 1/sqrt(kappa0/2)) and the rank-one "
            "dyad screens one "
            "charge component only (q -> 0: q^2 G^phi -> the Sherman-Morrison projector, tested). "
            "The printed "
            "real-space forms, with the single sqrt(|Tr kappa|/2), do not share this property.",
        )
    )
    return out


@functools.cache
def screening_records() -> tuple:
    return tuple(derivation_rows(S.debye_huckel(3)) + realspace_rows())


# --------------------------------------------------------------------------------------
# document
# --------------------------------------------------------------------------------------
def derivation_text() -> list[str]:
    dh = S.debye_huckel(3)
    d = 3
    L = S.screened_operator(vacuum_compliance(d), d)
    lines = [
        "## Derivation (vctg_theory.screening)",
        "",
        "1. Potential and Gauss's law (appendix): $E_{ij} = -\\tfrac12(\\partial_i\\varphi_j + "
        "\\partial_j\\varphi_i)$, "
        "$\\partial_i E_{ij} = \\rho_j$, hence $\\partial_i[\\partial_i\\varphi_j + "
        "\\partial_j\\varphi_i] = "
        f"-{dh.gauss_factor}\\rho_j$.",
        f"2. Energy: per Fourier mode $E_{{ij}}E_{{ij}}^* - \\mathrm{{Re}}(\\varphi^*\\cdot\\rho) "
        f"= {dh.energy_residual}$, so a "
        "test charge has energy $+\\mathbf Q\\cdot\\boldsymbol\\varphi$.",
        f"3. Boltzmann carriers: $\\rho_x = {sp.latex(dh.rho_induced[0])}$ "
        "(x component; rhobar = <rho>), linearised "
        "$\\partial_i[\\partial_i\\varphi_j+\\partial_j\\varphi_i] = "
        f"{sp.latex(dh.rhs_linear[0])}$.",
        f"4. Plane waves: $[q^2\\delta_{{jk}} + q_jq_k + \\kappa_{{jk}}]\\varphi_k = 2Q^t_j$ with "
        f"$\\kappa = {sp.latex(dh.kappa)}$.",
        "5. Green's functions (any class, $K = TWT^T$, vacuum $2K = q^2 + qq$): "
        "$G^\\varphi = 2(2K + \\kappa)^{-1}$, $G^\\sigma = iWT^TG^\\varphi$, "
        "$-iq_iG^\\sigma_{ijk} = \\delta_{jk} - \\kappa_{jl}G^\\varphi_{lk}/2$; vacuum operator "
        f"$L = {sp.latex(L)}$.",
        "",
        "Real space, isotropic $\\kappa = \\pm\\kappa_0\\delta$: $G^\\varphi/2 = \\delta_{jk}A(r) "
        "- \\partial_j\\partial_k B(r)$:",
        "",
    ]
    for dim in (3, 2):
        for sign in (1, -1):
            A, B, r, k0 = S.isotropic_radial(dim, sign)
            lines.append(
                f"- {dim}D, $\\kappa = {'+' if sign > 0 else '-'}\\kappa_0\\delta$: $A = "
                f"{sp.latex(A)}$, "
                f"$B = {sp.latex(sp.simplify(B))}$"
            )
    lines += [
        "",
        "Any $\\kappa$ (vctg_theory.screening_realspace): along $\\hat u$, $(q^2A + \\kappa)^{-1} "
        "= "
        "\\sum_n R_n/(q^2 + \\mu_n)$, $A = 1 + \\hat u\\hat u$; 3D $G^L = (3\\delta + \\hat r\\hat "
        "r)/(16\\pi r) - "
        "\\frac{1}{16\\pi^2}\\oint \\sum_n R_n\\sqrt{\\mu_n}e^{-\\sqrt{\\mu_n}|r\\cdot\\hat "
        "u|}d\\hat u$; 2D "
        "$G^L = (-3\\ln r\\,\\delta + \\hat r\\hat r)/(8\\pi) + c_0\\delta + "
        "\\frac{1}{4\\pi^2}\\oint\\sum_n R_n "
        "D(\\mu_n, |r\\cdot\\hat u|)d\\theta$ with $D$ the elementary radial integral minus "
        "$-\\gamma - \\ln s$. "
        "Negative $\\mu$: principal value. Checked adaptive quadrature.",
        "",
    ]
    return lines


def write_doc(records, out: Path = OUT):
    dis = [r for r in records if r["verdict"].startswith("DISAGREES")]
    lines = [
        "# Screening in vector charge theory: the appendix regenerated and checked",
        "",
        "Generated by `python derivations/derive_screening.py` (do not edit by hand). Conventions: "
        "docs/conventions.md "
        "(d <-> -i q); appendix A4 of the paper (Tensor Electromagnetism and Emergent Elasticity "
        "in Jammed Solids) transcribed "
        "in the "
        "script's PRINTED_* functions only.",
        "",
        f"{len(records)} comparisons, {len(records) - len(dis)} agree, {len(dis)} disagree.",
        "",
        "| form | verdict | in short |",
        "|---|---|---|",
    ]
    lines += [f"| {r['name']} | {r['verdict']} | {r['short']} |" for r in records]
    lines += [""] + derivation_text()
    lines += ["## Comparisons", ""]
    for r in records:
        lines += [
            f"### {r['name']}: {r['verdict']}",
            "",
            "Derived:",
            "",
            f"$$ {sp.latex(r['derived'])} $$",
            "",
            "Printed (transcription):",
            "",
            f"$$ {sp.latex(r['printed'])} $$",
            "",
            r["notes"],
            "",
        ]
    atomic_write_text(out, "\n".join(lines) + "\n")
    return dis


def main():
    records = list(screening_records())
    dis = write_doc(records)
    print(f"wrote {OUT}: {len(records)} comparisons, {len(dis)} disagreements")
    return 0


if __name__ == "__main__":
    sys.exit(main())
