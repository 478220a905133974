"""Symmetry classes of the emergent modulus tensor Lambda^{-1}.

A class is a Voigt matrix ``L = Lambda^{-1}`` (``[n, n]``, tensor-component Voigt
convention of :mod:`vctg_theory.voigt`) whose entries are linear in named parameters.

What the theory sees
--------------------
The action is ``S = <Sigma| R Lambda |Sigma>`` with ``Lambda = L^{-1}``; only the
symmetric part ``M = sym(R Lambda)`` enters the correlations and the mean response.
Everything downstream is written in terms of the *effective compliance*
``W = M^{-1}`` (symmetric ``[n, n]``):

* for a class with major symmetry (``L R^{-1}`` symmetric, i.e. the rank-4 tensor has
  ``T_ijkl = T_klij``) ``R Lambda`` is already symmetric and ``W = L R^{-1}`` exactly —
  linear in the parameters, so closed forms stay compact;
* for the non-major-symmetric ``general_nonsymmetric`` class (no free energy),
  ``W = (sym(R L^{-1}))^{-1}`` is formed numerically and fed to the general symmetric
  kernels; the antisymmetric part of ``R Lambda`` is invisible to correlations and response.

Parameter names ``Lab`` use 1-based indices in *this* Voigt order (3D: 1=xx 2=yy 3=zz
4=xy 5=xz 6=yz).  For symmetric classes the free entries are the upper triangle of ``L``;
the lower triangle follows from major symmetry, ``L[b, a] = L[a, b] R[a] / R[b]``.
Isotropic classes use ``lam``, ``mu`` (diagonal ``lam + 2 mu``, shear ``2 mu``).
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import sympy as sp

from .array_types import ArrayLike, FloatArray
from .voigt import (
    R_matrix,
    R_weights,
    check_dim,
    tensor_to_voigt_matrix,
    voigt_matrix_to_tensor,
    voigt_size,
)

__all__ = [
    "ModulusClass",
    "moduli",
    "from_matrix",
    "class_names",
    "NESTED_CLASSES",
    "NotPositiveDefinite",
]


def _sym(name: str) -> sp.Symbol:
    return sp.Symbol(name, real=True)


def _from_upper(dim: int, entries: dict[tuple[int, int], sp.Expr]) -> sp.Matrix:
    """Voigt L from upper-triangle entries (1-based), lower by major symmetry."""
    n = voigt_size(dim)
    w = R_weights(dim)
    L = sp.zeros(n, n)
    for (a, b), val in entries.items():
        a0, b0 = a - 1, b - 1
        if a0 > b0:
            raise ValueError("upper-triangle entries only")
        L[a0, b0] = val
        if a0 != b0:
            L[b0, a0] = val * sp.Rational(int(w[a0]), int(w[b0]))
    return L


def _params(*names: str) -> dict[str, sp.Symbol]:
    return {nm: _sym(nm) for nm in names}


def _upper(
    dim: int, spec: dict[tuple[int, int], str | sp.Expr], p: dict[str, sp.Symbol]
) -> sp.Matrix:
    return _from_upper(
        dim, {k: (p[v] if isinstance(v, str) else v.subs(p)) for k, v in spec.items()}
    )


def _isotropic(dim):
    p = _params("lam", "mu")
    lam, mu = p["lam"], p["mu"]
    n = voigt_size(dim)
    L = sp.zeros(n, n)
    for a in range(dim):
        for b in range(dim):
            L[a, b] = lam + 2 * mu if a == b else lam
    for a in range(dim, n):
        L[a, a] = 2 * mu
    return p, L


def _square2d():
    p = _params("L11", "L12", "L33")
    return p, _upper(2, {(1, 1): "L11", (2, 2): "L11", (1, 2): "L12", (3, 3): "L33"}, p)


def _rect2d():
    p = _params("L11", "L12", "L22", "L33")
    return p, _upper(2, {(1, 1): "L11", (2, 2): "L22", (1, 2): "L12", (3, 3): "L33"}, p)


def _general(dim):
    n = voigt_size(dim)
    names = [f"L{a}{b}" for a in range(1, n + 1) for b in range(a, n + 1)]
    p = _params(*names)
    return p, _from_upper(dim, {(int(nm[1]), int(nm[2])): p[nm] for nm in names})


def _general_nonsym(dim):
    n = voigt_size(dim)
    names = [f"L{a}{b}" for a in range(1, n + 1) for b in range(1, n + 1)]
    p = _params(*names)
    return p, sp.Matrix(n, n, lambda a, b: p[f"L{a + 1}{b + 1}"])


def _cubic():
    p = _params("L11", "L12", "L44")
    spec = {
        (1, 1): "L11",
        (2, 2): "L11",
        (3, 3): "L11",
        (1, 2): "L12",
        (1, 3): "L12",
        (2, 3): "L12",
        (4, 4): "L44",
        (5, 5): "L44",
        (6, 6): "L44",
    }
    return p, _upper(3, spec, p)


def _hexagonal():
    # transversely isotropic about z; the xy shear is fixed by in-plane isotropy
    p = _params("L11", "L12", "L13", "L33", "L55")
    spec = {
        (1, 1): "L11",
        (2, 2): "L11",
        (3, 3): "L33",
        (1, 2): "L12",
        (1, 3): "L13",
        (2, 3): "L13",
        (4, 4): p["L11"] - p["L12"],
        (5, 5): "L55",
        (6, 6): "L55",
    }
    return p, _upper(3, spec, p)


def _tetragonal():
    p = _params("L11", "L12", "L13", "L33", "L44", "L55")
    spec = {
        (1, 1): "L11",
        (2, 2): "L11",
        (3, 3): "L33",
        (1, 2): "L12",
        (1, 3): "L13",
        (2, 3): "L13",
        (4, 4): "L44",
        (5, 5): "L55",
        (6, 6): "L55",
    }
    return p, _upper(3, spec, p)


_ORTHO_3D = ("L11", "L12", "L13", "L22", "L23", "L33", "L44", "L55", "L66")


def _orthorhombic():
    p = _params(*_ORTHO_3D)
    return p, _upper(3, {(int(nm[1]), int(nm[2])): nm for nm in _ORTHO_3D}, p)


def _monoclinic():
    # two-fold axis along z: z -> -z flips xz, yz, so normal/xy couple to each other
    # and xz couples to yz only
    names = _ORTHO_3D + ("L14", "L24", "L34", "L56")
    p = _params(*names)
    return p, _upper(3, {(int(nm[1]), int(nm[2])): nm for nm in names}, p)


_REGISTRY = {
    2: {
        "isotropic": lambda: _isotropic(2),
        "square": _square2d,
        "rectangular": _rect2d,
        "general": lambda: _general(2),
        "general_nonsymmetric": lambda: _general_nonsym(2),
    },
    3: {
        "isotropic": lambda: _isotropic(3),
        "cubic": _cubic,
        "hexagonal": _hexagonal,
        "tetragonal": _tetragonal,
        "orthorhombic": _orthorhombic,
        "monoclinic": _monoclinic,
        "general": lambda: _general(3),
        "general_nonsymmetric": lambda: _general_nonsym(3),
    },
}
_ALIASES = {
    "orthotropic": "rectangular",
    "transversely_isotropic": "hexagonal",
    "triclinic": "general",
    "iso": "isotropic",
}

#: Nested chains of symmetry classes, smallest first (for model selection).
NESTED_CLASSES = {
    2: ("isotropic", "square", "rectangular", "general"),
    3: ("isotropic", "cubic", "tetragonal", "orthorhombic", "monoclinic", "general"),
}


def class_names(dim: int) -> tuple[str, ...]:
    """Built-in class names for dimension ``dim``."""
    return tuple(_REGISTRY[check_dim(dim)])


@dataclass(frozen=True, eq=False)
class ModulusClass:
    """A symmetry class of ``Lambda^{-1}``.

    Attributes
    ----------
    name : str
    dim : int
    params : tuple of str
        Parameter names, in a fixed order.
    symbols : tuple of sympy.Symbol
    matrix : sympy.Matrix
        ``[n, n]`` Voigt ``Lambda^{-1}`` (linear in the parameters).
    """

    name: str
    dim: int
    params: tuple[str, ...]
    symbols: tuple[sp.Symbol, ...]
    matrix: sp.Matrix
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def n(self) -> int:
        return voigt_size(self.dim)

    @cached_property
    def major_symmetric(self) -> bool:
        """True when ``L R^{-1}`` is symmetric (tensor with major symmetry)."""
        S = self.matrix * R_matrix(self.dim).inv()
        return bool(sp.simplify(S - S.T) == sp.zeros(self.n, self.n))

    @cached_property
    def compliance(self) -> sp.Matrix:
        """Symbolic effective compliance ``W = sym(R Lambda)^{-1}`` ``[n, n]``.

        Only defined symbolically for major-symmetric classes (``W = L R^{-1}``); for the
        non-symmetric class use :meth:`effective_compliance` numerically.
        """
        if not self.major_symmetric:
            raise ValueError(
                f"class {self.name!r} has no major symmetry: its effective "
                "compliance is formed numerically (effective_compliance)"
            )
        return sp.Matrix(self.matrix * R_matrix(self.dim).inv())

    def _values_vector(self, values: Mapping[str, float]) -> FloatArray:
        missing = [p for p in self.params if p not in values]
        extra = [k for k in values if k not in self.params]
        if missing or extra:
            raise ValueError(
                f"class {self.name!r} ({self.dim}D) takes parameters {self.params}; "
                f"missing {missing}, unexpected {extra}"
            )
        out = []
        for p in self.params:
            v = np.asarray(values[p], dtype=float)
            if v.ndim != 0 or not np.isfinite(v):
                raise ValueError(f"parameter {p!r} must be a finite real scalar, got {values[p]!r}")
            out.append(float(v))
        return np.array(out)

    @cached_property
    def _matrix_fn(self):
        return sp.lambdify(self.symbols, self.matrix, modules="numpy")

    def numeric(self, **values: float) -> FloatArray:
        """Voigt ``Lambda^{-1}`` as a float64 array ``[n, n]`` (no positivity check)."""
        vec = self._values_vector(values)
        return np.array(self._matrix_fn(*vec), dtype=float).reshape(self.n, self.n)

    def effective_compliance(self, **values: float) -> FloatArray:
        """``W = sym(R Lambda)^{-1}`` ``[n, n]``; raises ``ValueError`` unless the action is
        positive definite (``sym(R Lambda)`` has only positive eigenvalues)."""
        L = self.numeric(**values)
        what = f"class {self.name!r} at {values}"
        if self.major_symmetric:
            # exact: W = L R^{-1} (no double inversion, which would cost cond(L) digits)
            W = L / R_weights(self.dim)[None, :]
            W = 0.5 * (W + W.T)
            if not np.all(np.isfinite(W)):
                raise ValueError(f"{what}: Voigt matrix has non-finite entries")
            ev = np.linalg.eigvalsh(W)
            if ev.min() <= 1e-13 * np.abs(ev).max():
                raise NotPositiveDefinite(
                    f"{what}: the action sym(R Lambda) is not positive definite "
                    f"(eigenvalues of W = L R^-1: {np.array2string(ev, precision=4)})"
                )
            return W
        return effective_compliance_of(L, self.dim, what=what)

    def rotated(
        self, rotation: str | sp.Expr | sp.MatrixBase | ArrayLike, name: str | None = None
    ) -> ModulusClass:
        """The class with symmetry axes rotated by ``rotation`` (``[d, d]`` orthogonal,
        numeric or sympy; a scalar angle symbol/str in 2D means a rotation about z).

        Free symbols of ``rotation`` become extra parameters (e.g. a fitted angle).
        """
        Q = _rotation_matrix(rotation, self.dim)
        T = voigt_matrix_to_tensor(self.matrix, self.dim)
        d = self.dim
        Tr = sp.MutableDenseNDimArray.zeros(d, d, d, d)
        for i, j, k, l in itertools.product(range(d), repeat=4):
            s = 0
            for a, b, c, e in itertools.product(range(d), repeat=4):
                if T[a, b, c, e] != 0:
                    s += Q[i, a] * Q[j, b] * Q[k, c] * Q[l, e] * T[a, b, c, e]
            Tr[i, j, k, l] = s
        L = tensor_to_voigt_matrix(Tr, d).applyfunc(sp.expand)
        extra = sorted((s for s in Q.free_symbols if s not in self.symbols), key=lambda s: s.name)
        return ModulusClass(
            name or f"{self.name}_rotated",
            d,
            self.params + tuple(s.name for s in extra),
            self.symbols + tuple(extra),
            L,
        )

    def __repr__(self) -> str:
        return f"ModulusClass({self.name!r}, dim={self.dim}, params={self.params})"


def _rotation_matrix(rotation: str | sp.Expr | sp.MatrixBase | ArrayLike, dim: int) -> sp.Matrix:
    if isinstance(rotation, (str, sp.Symbol)) or (
        np.ndim(rotation) == 0 and not isinstance(rotation, sp.MatrixBase)
    ):
        if dim != 2:
            raise ValueError("a scalar rotation angle is only meaningful in 2D; pass a 3x3 matrix")
        t = _sym(rotation) if isinstance(rotation, str) else sp.sympify(rotation)
        return sp.Matrix([[sp.cos(t), -sp.sin(t)], [sp.sin(t), sp.cos(t)]])
    Q = sp.Matrix(rotation)
    if Q.shape != (dim, dim):
        raise ValueError(f"rotation must be a {dim}x{dim} matrix, got shape {Q.shape}")
    if not Q.free_symbols:
        Qn = np.array(Q, dtype=float)
        if not np.allclose(Qn @ Qn.T, np.eye(dim), atol=1e-10):
            raise ValueError("rotation must be orthogonal (Q Q^T = 1)")
        Q = sp.Matrix(Qn)
    return Q


class NotPositiveDefinite(ValueError):
    """The action ``sym(R Lambda)`` of a modulus tensor is not positive definite: the point
    lies outside the physical region (a ``ValueError``, so callers that check input catch it)."""


def effective_compliance_of(L: np.ndarray, dim: int, what: str = "Lambda^{-1}") -> np.ndarray:
    """Numeric ``W = sym(R L^{-1})^{-1}`` ``[n, n]`` for a Voigt ``L``, with a positivity check."""
    n = voigt_size(check_dim(dim))
    L = np.asarray(L, dtype=float)
    if L.shape != (n, n):
        raise ValueError(f"{what}: Voigt matrix must have shape ({n}, {n}), got {L.shape}")
    if not np.all(np.isfinite(L)):
        raise ValueError(f"{what}: Voigt matrix has non-finite entries")
    with np.errstate(all="ignore"):
        cond = np.linalg.cond(L)
    if not np.isfinite(cond) or cond > 1e14:
        raise ValueError(f"{what}: Lambda^{{-1}} is singular (condition number {cond:.3g})")
    RL = np.diag(R_weights(dim)) @ np.linalg.inv(L)
    M = 0.5 * (RL + RL.T)
    ev = np.linalg.eigvalsh(M)
    if ev.min() <= 1e-13 * np.abs(ev).max():
        raise NotPositiveDefinite(
            f"{what}: the action sym(R Lambda) is not positive definite "
            f"(eigenvalues {np.array2string(ev, precision=4)})"
        )
    W = np.linalg.inv(M)
    return 0.5 * (W + W.T)


def moduli(
    name: str, dim: int, rotation: str | sp.Expr | sp.MatrixBase | ArrayLike | None = None
) -> ModulusClass:
    """Built-in symmetry class ``name`` in ``dim`` dimensions, optionally rotated.

    2D: isotropic, square, rectangular (orthotropic), general, general_nonsymmetric.
    3D: isotropic, cubic, hexagonal (transversely isotropic, axis z), tetragonal,
    orthorhombic, monoclinic (axis z), general (triclinic), general_nonsymmetric.
    """
    dim = check_dim(dim)
    key = _ALIASES.get(name, name) if isinstance(name, str) else name
    if key not in _REGISTRY[dim]:
        raise ValueError(
            f"unknown symmetry class {name!r} in {dim}D; known: {sorted(_REGISTRY[dim])}"
        )
    cache_key = (key, dim)
    if cache_key not in _BUILT:
        p, L = _REGISTRY[dim][key]()
        _BUILT[cache_key] = ModulusClass(key, dim, tuple(p), tuple(p.values()), L)
    m = _BUILT[cache_key]
    return m if rotation is None else m.rotated(rotation)


_BUILT: dict = {}


def from_matrix(matrix: sp.MatrixBase | ArrayLike, dim: int, name: str = "custom") -> ModulusClass:
    """A class from a user sympy Voigt matrix ``[n, n]``; its free symbols are the parameters
    (sorted by name).  Entries must be linear in the symbols for fitting to be meaningful."""
    dim = check_dim(dim)
    n = voigt_size(dim)
    L = sp.Matrix(matrix)
    if L.shape != (n, n):
        raise ValueError(f"matrix must be {n}x{n} in {dim}D, got {L.shape}")
    syms = tuple(sorted(L.free_symbols, key=lambda s: s.name))
    return ModulusClass(name, dim, tuple(s.name for s in syms), syms, L)
