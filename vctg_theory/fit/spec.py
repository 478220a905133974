"""Symmetry classes in fit coordinates: pure numpy model functions for the fit layer.

* conversions between the isotropic ``(lam, mu)`` and the fit coordinates ``(K, nu)``
  (``K = K_2D`` or ``K_3D``, ``nu = lam / (2 (lam + mu))`` bounded to ``(-1, 1/2]``);
* rotations of the symmetry axes (2D ``theta0``; 3D z-y-z Euler angles) and the transverse
  basis ``{q_i sigma_ij = 0}``;
* :class:`ClassSpec`: parameters and bounds, the model correlator and Green's function,
  containment between classes (derived from the classes' linear parameter spans, not
  listed), and feasible interior start points;
* screening (``screened=True``): one more fit coordinate ``ell2 = ell^2 >= 0`` (units
  ``L^2``), the grain-scale length of the lowest-order gradient term of the action,
  ``C(q; Lambda^-1, ell) = C(q; Lambda^-1) / (1 + ell^2 q^2)``
  (:func:`vctg_theory.screening.gradient_action_correlator`); the mean response (Green's
  function) does not depend on it.  ``ell^2`` rather than ``ell`` or ``log ell``: the model
  is smooth in ``ell^2`` through 0 (it extends to ``ell^2 < 0`` while ``1 + ell^2 q^2 > 0``),
  so ``ell = 0`` is an ordinary boundary point of a regular parameter -- the likelihood-ratio
  statistic for it is ``1/2 chi^2_0 + 1/2 chi^2_1`` (Self & Liang) and the Fisher information
  there is finite; in ``ell`` the model is even and its information at 0 vanishes, in
  ``log ell`` the nested point is at infinity.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence

import lmfit
import numpy as np

from ..array_types import ArrayLike, ComplexArray, FloatArray
from ..kernels import correlator, green
from ..moduli import class_names, moduli
from ..stable import divergence_operator
from ..voigt import R_weights, check_dim, stress_to_voigt, voigt_size, voigt_to_stress

__all__ = [
    "ClassSpec",
    "as_spec",
    "iso_from_K_nu",
    "K_nu_from_iso",
    "transverse_basis",
    "rotate_compliance",
    "voigt_rotation",
    "fitter_classes",
    "screening_envelope",
    "NU_MIN",
    "NU_MAX",
    "ELL2",
]

NU_MIN, NU_MAX = -0.999, 0.5
NU_EDGE = 1e-3  # free nu starts at least this far inside the bounds
NU_EVAL_MAX = 0.5 - 1e-9  # nu = 1/2 exactly is lam = inf; evaluate just below
NU_START_MAX = 0.45  # start points stay this far inside the incompressible bound
START_MAX_COND = 1e4  # start points: cond(W) at most this (interior, well conditioned)
ELL2 = "ell2"  # the screening fit coordinate ell^2 (units L^2)


# ============================================================================ conversions
def iso_from_K_nu(
    K: float | FloatArray, nu: float | FloatArray, dim: int
) -> tuple[float | FloatArray, float | FloatArray]:
    """``(lam, mu)`` from ``K`` (``K_2D`` or ``K_3D``) and the paper's ``nu``."""
    nu = np.minimum(nu, NU_EVAL_MAX)
    mu = 2 * (1 - nu) * K if dim == 2 else 9 * K * (1 - nu) / (4 * (1 + nu))
    return 2 * nu * mu / (1 - 2 * nu), mu


def K_nu_from_iso(
    lam: float | FloatArray, mu: float | FloatArray, dim: int
) -> tuple[float | FloatArray, float | FloatArray]:
    """``(K, nu)``: ``K_2D = mu(lam+mu)/(lam+2mu)``, ``K_3D = (4mu/9)(3lam+2mu)/(lam+2mu)``."""
    K = (
        mu * (lam + mu) / (lam + 2 * mu)
        if dim == 2
        else (4 * mu / 9) * (3 * lam + 2 * mu) / (lam + 2 * mu)
    )
    return K, lam / (2 * (lam + mu))


def voigt_rotation(Q: FloatArray) -> FloatArray:
    """``Rv [n, n]`` with ``voigt(Q s Q^T) = Rv voigt(s)`` for a rotation ``Q [d, d]``."""
    d = Q.shape[0]
    n = voigt_size(d)
    return np.stack([stress_to_voigt(Q @ voigt_to_stress(e) @ Q.T) for e in np.eye(n)], 1)


def rotate_compliance(L: FloatArray, Rv: FloatArray, dim: int) -> FloatArray:
    """``Lambda^{-1}`` ``L [n, n]`` (Voigt, tensor components) in axes turned by the Voigt
    rotation ``Rv``: rotated through ``W = L R^-1`` as ``W -> Rv W Rv^T``."""
    w = R_weights(dim)
    return (Rv @ (L / w[None, :]) @ Rv.T) * w[None, :]


def _rot2(t: float) -> FloatArray:
    c, s = math.cos(t), math.sin(t)
    return np.array([[c, -s], [s, c]])


def _euler_zyz(a: float, b: float, g: float) -> FloatArray:
    def rz(t: float) -> FloatArray:
        c, s = math.cos(t), math.sin(t)
        return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])

    c, s = math.cos(b), math.sin(b)
    ry = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return rz(a) @ ry @ rz(g)


def screening_envelope(q: FloatArray, ell2: float) -> FloatArray:
    """``1 / (1 + ell2 |q|^2)`` ``[nq]`` for ``q [nq, d]`` (1/L) and ``ell2`` (L^2).  Defined for
    ``ell2 < 0`` as well while ``1 + ell2 |q|^2 > 0`` (the smooth extension the Fisher
    information and finite differences at the boundary ``ell2 = 0`` use); ValueError beyond.
    ``ell2 = 0`` gives exactly 1."""
    ell2 = float(ell2)
    if not np.isfinite(ell2):
        raise ValueError(f"ell2 must be finite, got {ell2!r}")
    den = 1.0 + ell2 * np.einsum("...i,...i->...", q, q)
    if np.any(den <= 0):
        raise ValueError(f"ell2 = {ell2:.4g}: 1 + ell2 q^2 <= 0 at the largest |q| (no correlator)")
    return 1.0 / den


def transverse_basis(q: FloatArray) -> FloatArray:
    """Projector ``E [nq, n, n-d]`` on the transverse stresses ``{s : q_i s_ij = 0}``: for a
    Voigt vector ``s`` of tensor components, ``E^T s`` are the coordinates of its orthogonal
    projection on that subspace in the tensor (Frobenius) metric ``<s, t> = s_ij t_ij``, in
    an orthonormal basis.  ``E = W^(1/2) U`` with ``W`` the Voigt weights (1 normal, 2 shear)
    and ``U`` an orthonormal null basis of ``T W^(-1/2)`` (Mandel coordinates).

    Why the tensor metric: a measured field has a non-transverse (Gauss-residual) part, and
    only a rotation-invariant metric projects it out the same way in every frame, so that a
    packing rotated with its cell gives the same likelihood.  The plain Voigt metric (shear
    components counted once) changed a real packing's Whittle deviance by ~2 % under a rigid
    rotation.  On exactly transverse data the two give the same likelihood (a change of
    basis of the same subspace)."""
    T = divergence_operator(q)
    w = np.sqrt(R_weights(T.shape[-2]))
    _, _, Vh = np.linalg.svd(T / w)
    d = T.shape[-2]
    return w[:, None] * np.swapaxes(Vh[:, d:, :], -1, -2)


def fitter_classes(dim: int) -> tuple[str, ...]:
    """Class names the fitter supports in ``dim`` D: every major-symmetric class (the
    non-symmetric class has no symbolic ``W`` in its parameters)."""
    return tuple(c for c in class_names(check_dim(dim)) if moduli(c, dim).major_symmetric)


# ============================================================================ class specs
class ClassSpec:
    """A symmetry class in fit coordinates.

    ``ClassSpec(name, dim, rotated=False, screened=False)``.  ``fit_names``: fit parameters
    (isotropic: ``K, nu``; others: the class's ``Lab``; rotated: plus ``theta0`` or the z-y-z
    Euler angles ``alpha, beta, gamma`` -- only ``alpha, beta`` for an ``axial`` class, whose axis
    ``Q e_z = (cos a sin b, sin a sin b, cos b)`` is all a rotation changes; screened: plus
    ``ell2``); ``values(p)`` -> class parameter dict;
    ``correlator(q, p)`` ``[nq, n, n]``; ``green(q, p)`` ``[nq, n, d]`` complex (independent
    of ``ell2``); ``voigt_matrix(p)`` the (rotated) ``Lambda^{-1}``.
    """

    def __init__(self, name: str, dim: int, rotated: bool = False, screened: bool = False):
        self.dim = check_dim(dim)
        self.m = moduli(name, self.dim)  # ValueError for unknown classes
        if not self.m.major_symmetric:
            raise ValueError(
                f"class {name!r} has no major symmetry; the fitter supports "
                f"{list(fitter_classes(self.dim))}"
            )
        self.name = self.m.name
        self.iso = self.name == "isotropic"
        if rotated and self.iso:
            raise ValueError("the isotropic class has no axes to rotate (rotated=True)")
        self.rotated = bool(rotated)
        if not isinstance(screened, bool):
            raise ValueError(f"screened must be True or False, got {screened!r}")
        self.screened = screened
        n = voigt_size(self.dim)
        zero = self.m.numeric(**{k: 0.0 for k in self.m.params})
        #: ``[n_params, n, n]``: d L / d(class parameter) -- every class is linear in its parameters
        self.basis = np.stack(
            [
                self.m.numeric(**{k: float(k == j) for k in self.m.params}) - zero
                for j in self.m.params
            ]
        ).reshape(len(self.m.params), n, n)
        #: 3D classes symmetric under every rotation about their z axis (hexagonal: transversely
        #: isotropic): the third Euler angle turns nothing, so a rotated one has only the axis
        #: angles ``alpha, beta`` -- a free ``gamma`` would be a flat direction of every fit and a
        #: dof counted in every likelihood-ratio test that the data cannot see
        self.axial = self.dim == 3 and not self.iso and self._invariant_about_z()
        if not rotated:
            self.angles = []
        else:
            self.angles = (
                ["theta0"]
                if self.dim == 2
                else ["alpha", "beta"] + ([] if self.axial else ["gamma"])
            )
        self.class_names = ["K", "nu"] if self.iso else list(self.m.params)
        self.fit_names = self.class_names + self.angles + ([ELL2] if screened else [])
        self._C, self._G = correlator(self.m), green(self.m)

    def _invariant_about_z(self) -> bool:
        """True when rotations about z by generic angles leave every ``Lambda^{-1}`` of the class
        unchanged (checked on ``basis`` through the same Voigt rotation :meth:`voigt_matrix`
        uses)."""
        for t in (0.37, 1.91):
            Rv = voigt_rotation(_euler_zyz(t, 0.0, 0.0))
            for B in self.basis:
                if not np.allclose(rotate_compliance(B, Rv, 3), B, rtol=0, atol=1e-12):
                    return False
        return True

    @property
    def label(self) -> str:
        return (
            self.name
            + ("_rotated" if self.rotated else "")
            + ("_screened" if self.screened else "")
        )

    def __repr__(self) -> str:
        return (
            f"ClassSpec({self.name!r}, dim={self.dim}, rotated={self.rotated}, "
            f"screened={self.screened})"
        )

    def unscreened(self) -> ClassSpec:
        """The same class without ``ell2`` (itself when not screened)."""
        return ClassSpec(self.name, self.dim, self.rotated) if self.screened else self

    # -- model functions
    def values(self, p: Mapping[str, float]) -> dict[str, float]:
        """Class parameters (``lam, mu`` or ``Lab``) from fit coordinates ``p``."""
        if self.iso:
            lam, mu = iso_from_K_nu(p["K"], p["nu"], self.dim)
            return {"lam": float(lam), "mu": float(mu)}
        return {k: float(p[k]) for k in self.m.params}

    def wrap_angles(self, p: Mapping[str, float]) -> dict[str, float]:
        """``p`` with the angles reduced to one period (the same rotation, so the same model):
        ``theta0`` to ``[-pi/2, pi/2)`` (a 2D rotation by pi is ``-I``, which leaves every
        fourth-rank tensor unchanged), 3D Euler angles to ``[-pi, pi)``."""
        out = dict(p)
        period = math.pi if self.dim == 2 else 2 * math.pi
        for a in self.angles:
            out[a] = float((out[a] + period / 2) % period - period / 2)
        return out

    def Q(self, p: Mapping[str, float]) -> FloatArray | None:
        """Rotation ``[d, d]`` of the symmetry axes, or None for an unrotated class."""
        if not self.rotated:
            return None
        if self.dim == 2:
            return _rot2(p["theta0"])
        return _euler_zyz(p["alpha"], p["beta"], 0.0 if self.axial else p["gamma"])

    def correlator(self, q: FloatArray, p: Mapping[str, float]) -> FloatArray:
        """The class's correlator ``C(q)`` ``[nq, n, n]`` at fit coordinates ``p`` (rotated
        and screened when the spec is)."""
        Q = self.Q(p)
        if Q is None:
            C = self._C(q, **self.values(p))
        else:
            Rv = voigt_rotation(Q)
            C = Rv @ self._C(q @ Q, **self.values(p)) @ Rv.T
        if self.screened:
            C = C * screening_envelope(q, p[ELL2])[..., None, None]
        return C

    def green(self, q: FloatArray, p: Mapping[str, float]) -> ComplexArray:
        """The class's Green's function ``G(q)`` ``[nq, n, d]`` (complex) at fit coordinates
        ``p`` (rotated when the spec is; independent of ``ell2``)."""
        Q = self.Q(p)
        if Q is None:
            return self._G(q, **self.values(p))
        Rv = voigt_rotation(Q)
        return Rv @ self._G(q @ Q, **self.values(p)) @ Q.T

    def green_in_frame(
        self, p: Mapping[str, float]
    ) -> tuple[Callable[[FloatArray], ComplexArray], tuple[FloatArray, FloatArray] | None]:
        """``(green, rotation)``: the Green's function ``q [m, d] -> [m, n, d]`` in the class's
        own axes and ``rotation = (Q, Rv)`` (None unrotated), so that
        :meth:`~vctg_theory.fit.ClassSpec.green` is ``Rv green(q Q) Q^T`` -- for sums over q that
        can apply the rotations once
        (:meth:`vctg_theory.pointforce.PointForceModel.response`)."""
        vals, Q = self.values(p), self.Q(p)
        G = lambda q: self._G(q, **vals)  # noqa: E731
        return G, (None if Q is None else (Q, voigt_rotation(Q)))

    def voigt_matrix(self, p: Mapping[str, float]) -> FloatArray:
        """``Lambda^{-1}`` ``[n, n]`` (Voigt, tensor components) in the lab frame."""
        L = self.m.numeric(**self.values(p))
        Q = self.Q(p)
        if Q is None:
            return L
        return rotate_compliance(L, voigt_rotation(Q), self.dim)

    def feasible(self, p: Mapping[str, float]) -> bool:
        """True when the action ``sym(R Lambda)`` at ``p`` is positive definite and finite."""
        try:
            self.m.effective_compliance(**self.values(p))
        except ValueError:
            return False
        return True

    # -- containment
    def contains(self, other: ClassSpec) -> bool:
        """True when every ``Lambda^{-1}`` of ``other`` is one of this class (and they differ).

        Unrotated classes: the span of ``other.basis`` lies in the span of ``self.basis``
        (rank test).  A rotated class contains the same or a smaller class, rotated or not; an
        unrotated class contains no rotated one; ``general`` (rotation invariant) contains all.
        A screened class contains its own and every contained class, screened or not (``ell2 =
        0``); an unscreened class contains no screened one.
        """
        if self.dim != other.dim or (other.screened and not self.screened):
            return False
        if (self.name, self.rotated) == (other.name, other.rotated):
            return self.screened and not other.screened
        full = len(self.m.params) == voigt_size(self.dim) * (voigt_size(self.dim) + 1) // 2
        if other.rotated and not self.rotated and not full:
            return False
        A = self.basis.reshape(self.basis.shape[0], -1)
        B = np.vstack([A, other.basis.reshape(other.basis.shape[0], -1)])
        return np.linalg.matrix_rank(B, tol=1e-9) == np.linalg.matrix_rank(A, tol=1e-9)

    # -- start points
    def project(self, L: ArrayLike) -> dict[str, float]:
        """Class parameters of the best least-squares fit of ``L [n, n]`` by this class
        (exact when ``L`` is in the class) -> fit coordinates (angles 0)."""
        L = np.asarray(L, float)
        A = self.basis.reshape(self.basis.shape[0], -1).T
        zero = self.m.numeric(**{k: 0.0 for k in self.m.params})
        x, *_ = np.linalg.lstsq(A, (L - zero).ravel(), rcond=None)
        vals = dict(zip(self.m.params, (float(v) for v in x)))
        if self.iso:
            K, nu = K_nu_from_iso(vals["lam"], vals["mu"], self.dim)
            out = {"K": float(K), "nu": float(np.clip(nu, NU_MIN + 1e-3, NU_MAX))}
        else:
            out = vals
        out.update({a: 0.0 for a in self.angles})
        if self.screened:
            out[ELL2] = 0.0
        return out

    def project_rotated(
        self, L: ArrayLike, n_axes: int = 400, k: int = 1, separation: float = 30.0
    ) -> dict[str, float]:
        """:meth:`projections_rotated` with ``k = 1``: the best one (a dict)."""
        return self.projections_rotated(L, n_axes, k, separation)[0]

    def projections_rotated(
        self, L: ArrayLike, n_axes: int = 400, k: int = 3, separation: float = 30.0
    ) -> list[dict[str, float]]:
        """Fit coordinates (angles included) of the best least-squares approximation of a lab
        ``Lambda^{-1}`` ``L [n, n]`` by this rotated class: :meth:`project` in the class frame
        of each of ``n_axes`` axis directions (a Fibonacci sphere; for a class that is not
        axial, with ``gamma`` every 15 degrees at each), the smallest Frobenius residual kept.
        A start for the rotated fit from a fit of a class containing every orientation.
        Returns up to ``k`` of them, best first, with orientations at least ``separation``
        degrees apart (the axis angle, sign-blind, for an axial class; else the angle of
        ``Q1^T Q2``): a sheared packing's ``Lambda^{-1}`` has a good approximation about each
        principal stress direction, each with its own class parameters."""
        L = np.asarray(L, float)
        n = voigt_size(self.dim)
        if L.shape != (n, n) or not np.all(np.isfinite(L)):
            raise ValueError(
                f"L must be a finite ({n}, {n}) Lambda^-1 (Voigt), got shape {L.shape}"
            )
        if int(k) != k or k < 1 or int(n_axes) != n_axes or n_axes < 1:
            raise ValueError(
                f"k and n_axes must be positive integers, got k={k!r}, n_axes={n_axes!r}"
            )
        if not self.rotated:
            return [self.project(L)]
        A = self.basis.reshape(self.basis.shape[0], -1).T
        zero = self.m.numeric(**{nm: 0.0 for nm in self.m.params}).ravel()
        if self.dim == 2:
            angles = [
                {"theta0": t} for t in np.linspace(-np.pi / 2, np.pi / 2, 180, endpoint=False)
            ]
        else:
            angles = []
            for j in range(n_axes):
                b = math.acos(1 - 2 * (j + 0.5) / n_axes)
                a = (j * math.pi * (3 - math.sqrt(5))) % (2 * math.pi) - math.pi
                for g in (0.0,) if self.axial else np.radians(np.arange(0, 180, 15)):
                    angles.append(
                        {"alpha": a, "beta": b} | ({} if self.axial else {"gamma": float(g)})
                    )
        scored = []
        for ang in angles:
            Q = self.Q(ang)
            Lc = rotate_compliance(L, voigt_rotation(Q.T), self.dim).ravel()  # lab -> class frame
            x, *_ = np.linalg.lstsq(A, Lc - zero, rcond=None)
            scored.append((float(np.sum((A @ x + zero - Lc) ** 2)), x, ang, Q))
        scored.sort(key=lambda t: t[0])
        cos_sep = math.cos(math.radians(separation))

        def far(Q1: FloatArray, Q2: FloatArray) -> bool:
            if self.dim == 2:  # orientations mod pi: 2 x the angle between them
                return math.cos(
                    2 * math.atan2(Q1[1, 0], Q1[0, 0]) - 2 * math.atan2(Q2[1, 0], Q2[0, 0])
                ) < math.cos(math.radians(2 * separation))
            if self.axial:  # sign-blind axes
                return abs(float(Q1[:, 2] @ Q2[:, 2])) < cos_sep
            return (np.trace(Q1.T @ Q2) - 1) / 2 < cos_sep  # the angle of Q1^T Q2

        kept = []
        for t in scored:
            if all(far(t[3], u[3]) for u in kept):
                kept.append(t)
                if len(kept) == k:
                    break
        out = []
        for _, x, ang, _ in kept:
            p = dict(zip(self.m.params, (float(v) for v in x))) | {
                a: float(ang[a]) for a in self.angles
            }
            if self.screened:
                p[ELL2] = 0.0
            out.append(p)
        return out

    def isotropic_start(self, K: float, nu: float = 0.25) -> dict[str, float]:
        """The isotropic ``(K, nu)`` point in this class's coordinates (angles 0)."""
        lam, mu = iso_from_K_nu(K, min(nu, NU_START_MAX), self.dim)
        return self.project(moduli("isotropic", self.dim).numeric(lam=lam, mu=mu))

    def interior(self, L: ArrayLike, max_cond: float = START_MAX_COND) -> dict[str, float]:
        """A feasible, well-conditioned start near ``L``: the eigenvalues of ``W = L R^-1`` are
        clipped from above at ``max_cond x w_min`` (a huge bulk eigenvalue,
        e.g. an isotropic fit with ``nu`` at its bound 1/2, would start the larger class on the
        edge of the feasible region), then projected on the class."""
        w = R_weights(self.dim)
        W = np.asarray(L, float) / w[None, :]
        W = 0.5 * (W + W.T)
        ev, U = np.linalg.eigh(W)
        ev = np.clip(ev, None, max_cond * max(ev.min(), 1e-300)) if ev.min() > 0 else ev
        p = self.project(((U * ev) @ U.T) * w[None, :])
        if self.iso:
            p["nu"] = float(min(p["nu"], NU_START_MAX))
        return p

    def starts_from(
        self, L: ArrayLike, K_guess: float | None = None, nu_ref: float = 0.25
    ) -> list[dict[str, float]]:
        """Start points (fit coordinates) from a smaller class's ``Lambda^{-1}`` ``L``: its
        projection when that is feasible and well conditioned, an interior point near it, and
        the isotropic ``(K_guess, nu_ref)`` point; infeasible ones are dropped."""
        cands = []
        p0 = self.project(L)
        if (
            self.feasible(p0)
            and np.linalg.cond(self.m.effective_compliance(**self.values(p0))) <= START_MAX_COND
        ):
            cands.append(p0)
        cands.append(self.interior(L))
        if K_guess is not None:
            cands.append(self.isotropic_start(K_guess, nu_ref))
        out = []
        for c in cands:
            if self.feasible(c) and not any(all(np.isclose(c[k], o[k]) for k in c) for o in out):
                out.append(c)
        return out

    def initial(self, K: float, nu: float = 0.25) -> dict[str, float]:
        """An isotropic guess ``(K, nu)`` in fit coordinates (angles 0, ``ell2 = 0``)."""
        if not self.iso:
            return self.isotropic_start(K, nu)
        return {"K": float(K), "nu": float(nu)} | ({ELL2: 0.0} if self.screened else {})

    def gauge_param(self) -> str | None:
        """2D correlation-only fits: the parameter held fixed (not identified), else None."""
        if self.dim != 2:
            return None
        return "nu" if self.iso else "L12"

    def parameters(self, init: Mapping[str, float], fixed: Sequence[str] = ()) -> lmfit.Parameters:
        """lmfit Parameters at ``init`` (fit coordinates) with the class's bounds."""
        unknown = set(fixed) - set(self.fit_names)
        if unknown:
            raise ValueError(
                f"fixed: {sorted(unknown)} are not parameters of {self.label} ({self.fit_names})"
            )
        P = lmfit.Parameters()
        for nm in self.fit_names:
            if nm not in init:
                raise ValueError(
                    f"init: missing parameter {nm!r} of {self.label} ({self.fit_names})"
                )
            v = float(init[nm])
            vary = nm not in fixed
            if nm == "K":
                P.add(nm, value=v, min=1e-12 * abs(v) if v > 0 else 1e-300, vary=vary)
            elif nm == "nu":
                # a free start on (or within NU_EDGE of) a bound could not leave it: lmfit's
                # bound transform has zero slope there (a refit from an optimum at nu = 1/2)
                lo, hi = (NU_MIN + NU_EDGE, NU_MAX - NU_EDGE) if vary else (NU_MIN, NU_MAX)
                P.add(nm, value=float(np.clip(v, lo, hi)), min=NU_MIN, max=NU_MAX, vary=vary)
            elif nm in self.angles:
                # unbounded: the rotation is periodic in every angle, and a bound (the old
                # beta in [-pi/2, pi/2], theta0 in [-pi/2, pi/2]) is a real orientation where
                # lmfit's bound transform has zero slope -- fits stopped there, on a false
                # optimum with the axis pinned in a plane; :meth:`wrap_angles` reduces after
                P.add(nm, value=v, vary=vary)
            elif nm == ELL2:
                if not v >= 0:
                    raise ValueError(f"init: {ELL2} must be >= 0 (ell^2, units L^2), got {v!r}")
                P.add(nm, value=v, min=0.0, vary=vary)
            else:
                P.add(nm, value=v, vary=vary)
        return P


def as_spec(
    cls: str | ClassSpec, dim: int, rotated: bool = False, screened: bool = False
) -> ClassSpec:
    """``cls`` if it is a :class:`ClassSpec` (of dimension ``dim``), else
    ``ClassSpec(cls, dim, rotated, screened)``."""
    if isinstance(cls, ClassSpec):
        if cls.dim != dim:
            raise ValueError(f"class {cls.label} is {cls.dim}D but the data are {dim}D")
        return cls
    return ClassSpec(cls, dim, rotated, screened)
