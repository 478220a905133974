"""Jammed packings of soft frictionless bidisperse grains (the paper's O'Hern protocol).

:func:`jam` places ``n`` grains (50:50 bidisperse, diameter ratio 1:1.4) uniformly at
random in the periodic unit box (``numpy.random.default_rng(seed)``), sizes them from the
nominal packing fraction ``phi = N A_G / L^d`` and minimises the one-sided harmonic
energy (docs/conventions.md: packings). :func:`relax` re-minimises an existing packing, optionally
under a constant external force field (the response protocol). Both return a
:class:`Packing`: contact network without rattlers, contact forces, grain force-moment
tensors and summary numbers.

Conventions (docs/conventions.md: stress sign): ``sigma_g = - sum_c r_gc (x) f_gc`` with ``f_gc``
the
force on ``g`` and ``r_gc`` the vector from ``g``'s centre to the contact point
(compressive positive); pressure ``P = sum_g tr sigma_g / (d L^d)``. Units: ``L = 1``,
``eps = 1``.
"""

from __future__ import annotations

import json
import math
import os
import time
import warnings
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, ClassVar, TypeGuard, cast

import numpy as np

from vctg_sim.packing.batched_fire import fire_many
from vctg_sim.packing.cell import Cell, as_cell
from vctg_sim.packing.compiled_fire import backend_from_environment
from vctg_sim.packing.minimizers import METHODS, minimize, residual_of
from vctg_sim.packing.pair_potential import SoftSpheres
from vctg_sim.packing.space import wrap_compensated
from vctg_sim.storage.npzfile import write_npz
from vctg_theory.array_types import ArrayLike, BoolArray, FloatArray

__all__ = [
    "Packing",
    "jam",
    "jam_many",
    "relax",
    "bidisperse_radii",
    "grain_volume",
    "remove_rattlers",
    "grain_stress",
    "is_rigid",
    "check_jam_args",
    "PHI_J",
    "check_jammable",
    "DIAMETER_RATIO",
    "MAX_OVERLAP",
    "mean_overlap_estimate",
    "ImplausibleInputWarning",
    "jamming_note",
    "build_packing",
]

#: diameter ratio of the large to the small grains of the bidisperse mixture
DIAMETER_RATIO = 1.4
FORMAT = "vctg.Packing"
FORMAT_VERSION = 1
#: energy per grain (units eps) below which a minimised state counts as unjammed
UNJAMMED_ENERGY_PER_GRAIN = 1e-16
#: jamming threshold of 50:50 bidisperse (1:1.4) frictionless soft grains (O'Hern, Silbert,
#: Liu & Nagel, PRE 68, 011306 (2003); the paper's values): random close packing.  Finite
#: packings jam over a window of ~0.01 around it.
PHI_J = {2: 0.84, 3: 0.64}
#: mean grain overlap (fraction of the contact distance) above which jam warns that the
#: soft-sphere state is far outside the near-jamming regime the theory describes
MAX_OVERLAP = 0.10


class ImplausibleInputWarning(UserWarning):
    """An input that is valid but physically implausible (e.g. phi far above jamming)."""


def mean_overlap_estimate(dim: int, phi: float) -> float:
    """Mean overlap / contact distance of a packing compressed affinely from ``PHI_J[dim]``
    to ``phi``: ``(phi / phi_J)^(1/d) - 1`` (negative below jamming)."""
    return (phi / PHI_J[dim]) ** (1.0 / dim) - 1.0


def jamming_note(dim: int, phi: float) -> str:
    """``phi`` against the jamming threshold, for messages about unjammed packings."""
    return (
        f"phi = {phi:.4g} is {'below' if phi < PHI_J[dim] else 'above'} the jamming threshold "
        f"phi_J ~ {PHI_J[dim]} ({dim}D bidisperse) by {abs(phi - PHI_J[dim]):.3g}"
    )


def check_jammable(dim: int, phi: float) -> None:
    """Refuse a nominal packing fraction ``phi`` below the jamming threshold ``PHI_J[dim]``
    (``ValueError`` with :func:`jamming_note`): the packings would not be jammed.  The one
    rule ``vctg jam`` and a scene both apply before anything is jammed (:func:`jam` itself
    jams any ``phi``)."""
    if phi < PHI_J[dim]:
        raise ValueError(f"{jamming_note(dim, phi)}: the packings would not be jammed")


def grain_volume(radii: ArrayLike, dim: int) -> FloatArray:
    """Area (2D) or volume (3D) of grains of the given radii ``[n]``."""
    radii = np.asarray(radii, dtype=np.float64)
    if dim == 2:
        return np.pi * radii**2
    if dim == 3:
        return (4.0 / 3.0) * np.pi * radii**3
    raise ValueError(f"dim must be 2 or 3, got {dim!r}")


def bidisperse_radii(dim: int, n: int, phi: float, box: float = 1.0) -> FloatArray:
    """Radii ``[n]``: first ``n//2`` small, the rest ``1.4x`` larger, with total grain
    volume ``phi * box**dim``."""
    n_s = n // 2
    n_l = n - n_s
    unit = grain_volume(np.array([1.0]), dim)[0]
    a_s = (phi * box**dim / (unit * (n_s + n_l * DIAMETER_RATIO**dim))) ** (1.0 / dim)
    radii = np.full(n, a_s)
    radii[n_s:] *= DIAMETER_RATIO
    return radii


def remove_rattlers(n: int, contacts: ArrayLike, dim: int) -> BoolArray:
    """Recursive rattler removal: grains with fewer than ``dim + 1`` contacts among
    non-rattlers. ``contacts [m, 2]``. Returns ``rattler [n]`` bool."""
    rattler = np.zeros(n, dtype=bool)
    c = np.asarray(contacts, dtype=np.int64).reshape(-1, 2)
    while True:
        keep = ~(rattler[c[:, 0]] | rattler[c[:, 1]])
        cnt = np.bincount(c[keep].ravel(), minlength=n)
        new = (~rattler) & (cnt < dim + 1)
        if not new.any():
            return rattler
        rattler |= new


def grain_stress(
    n: int,
    contacts: ArrayLike,
    f: FloatArray,
    dr: FloatArray,
    a_ij: FloatArray,
    radii: FloatArray,
) -> FloatArray:
    """Grain force-moment tensors ``[n, dim, dim]`` (compressive positive).

    ``contacts [m, 2]`` = (i, j), ``f [m, dim]`` force on i from j, ``dr = x_i - x_j``.
    Contact point on the line of centres at distance ``a_i r/a_ij`` from i, so
    ``r_ic = -(a_i/a_ij) dr`` and ``sigma_i += (a_i/a_ij) dr (x) f``,
    ``sigma_j += (a_j/a_ij) dr (x) f``; the pair total is ``dr (x) f`` (virial).
    """
    contacts = np.asarray(contacts, dtype=np.int64).reshape(-1, 2)
    dim = f.shape[1] if f.ndim == 2 else 0
    out = np.zeros((n, dim, dim))
    if contacts.shape[0] == 0:
        return out
    i, j = contacts[:, 0], contacts[:, 1]
    outer = dr[:, :, None] * f[:, None, :]  # [m, dim, dim]
    wi = (radii[i] / a_ij)[:, None, None]
    wj = (radii[j] / a_ij)[:, None, None]
    flat = out.reshape(n, dim * dim)
    for k in range(dim * dim):
        a, b = divmod(k, dim)
        flat[:, k] = np.bincount(i, (wi[:, 0, 0] * outer[:, a, b]), n) + np.bincount(
            j, (wj[:, 0, 0] * outer[:, a, b]), n
        )
    return flat.reshape(n, dim, dim)


def _numpy_scalar(o):
    """json ``default`` for Packing metadata: numpy scalars -> Python; anything else is a
    bug in the metadata and raises."""
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"Packing metadata: {type(o).__name__} {o!r} is not JSON serialisable")


def is_rigid(n_contacts: int, n_nonrattlers: int, dim: int) -> bool:
    """Enough contacts for a rigid periodic network: ``N_c >= d (N_nr - 1) + 1``."""
    return bool(n_nonrattlers > 0 and n_contacts >= dim * (n_nonrattlers - 1) + 1)


@dataclass
class Packing:
    """A minimised packing. Shapes: ``n`` grains, ``m`` non-rattler contacts.

    positions ``[n, dim]`` (box units, wrapped into ``[0, box)``), radii ``[n]``,
    rattler ``[n]`` bool, contacts ``[m, 2]`` int (``i < j``, both non-rattlers),
    contact_forces ``[m, dim]`` (force on ``contacts[:,0]`` from ``contacts[:,1]``,
    units ``eps/L``), grain_stress ``[n, dim, dim]`` (zero for rattlers),
    external_force ``[n, dim]`` or None (constant force field the state balances).
    positions_lo ``[n, dim]`` or None: low-order part of the compensated equilibrium
    positions ``positions + positions_lo`` (``|lo| ~ 1e-17``). float64 ``positions`` alone
    carry a force error ~ (eps/a^2) 1e-16, i.e. ~1e-12 of the mean contact force for
    2D N >= 4096; contact_forces/grain_stress/force_residual are computed with it.
    z: mean contacts per non-rattler; pressure: ``sum_g tr sigma_g / (d L^d)``;
    phi: fraction of non-rattlers; phi_nominal: ``N A_G / L^d``; energy: ``U`` (eps);
    force_residual: ``max |net force incl. external| / mean contact force`` over all
    grains; jammed: True only for a converged, mechanically rigid state — energy per
    grain above ~0 (not below phi_J) *and* at least the ``d (N_nr - 1) + 1`` contacts a
    rigid periodic network of ``N_nr`` non-rattlers needs.  A minimiser that stalled or
    hit its cap is never reported jammed (check ``converged`` / ``reason``).
    wall_time: seconds of the call that made it; *not* saved (a file holds results only,
    so identical runs write identical bytes; ensembles keep timings beside the packings).
    cell ``[d, d]`` or None: a general periodic cell ``h`` (columns = cell vectors, box
    units; :class:`vctg_sim.packing.cell.Cell`); positions are then lab-frame, wrapped so that
    their reduced coordinates ``h^-1 x`` lie in ``[0, 1)``, ``box`` is the side of the
    cube of the same volume (``det h = box^d``: phi and pressure use it) and code that
    needs the geometry uses :attr:`space`.  None (the default): the cube of side ``box``.
    crystal: the parameters of a near-crystalline packing
    (:func:`vctg_sim.packing.crystal.jam_crystal`: lattice, cells, delta, rotation,
    vacancies, displacement, expected_class, ...) or None; saved only when set.
    backend: the implementation of the minimiser's iterations, ``'numpy'`` (the reference)
    or ``'compiled'`` (:mod:`vctg_sim.packing.compiled_fire`); the two end in different
    minima of the same ensemble.  ``''`` where it is not known (files written before it
    was recorded, packings read from other codes).
    """

    positions: np.ndarray
    radii: np.ndarray
    box: float
    dim: int
    rattler: np.ndarray
    contacts: np.ndarray
    contact_forces: np.ndarray
    grain_stress: np.ndarray
    z: float
    pressure: float
    phi: float
    phi_nominal: float
    A_G: float
    energy: float
    converged: bool
    reason: str
    force_residual: float
    ftol: float
    #: converged and mechanically rigid (see the class docstring)
    jammed: bool
    seed: int | None
    n_iter: int
    method: str
    wall_time: float = 0.0
    external_force: np.ndarray | None = None
    positions_lo: np.ndarray | None = None
    cell: np.ndarray | None = None
    newton: str = "not tried"  # the minimiser's Newton polish (vctg_sim.packing.newton)
    crystal: dict | None = None
    backend: str = ""

    @property
    def n(self) -> int:
        return int(self.radii.size)

    @property
    def z_minus_ziso(self) -> float:
        return self.z - 2 * self.dim

    @property
    def n_nonrattlers(self) -> int:
        return int((~self.rattler).sum())

    # class constants, not fields (subclasses extend them)
    _ARRAYS: ClassVar[tuple[str, ...]] = (
        "positions",
        "radii",
        "rattler",
        "contacts",
        "contact_forces",
        "grain_stress",
    )
    _OPTIONAL: ClassVar[tuple[str, ...]] = ("external_force", "positions_lo", "cell")
    _NOT_SAVED: ClassVar[tuple[str, ...]] = ("wall_time",)
    #: metadata saved only when set (files without it keep their bytes)
    _META_OPTIONAL: ClassVar[tuple[str, ...]] = ("crystal",)

    @property
    def space(self) -> float | Cell:
        """The periodic geometry: the box side ``box`` (float) for the cube, else the
        :class:`~vctg_sim.packing.cell.Cell` of ``cell`` -- what
        :class:`~vctg_sim.packing.pair_potential.SoftSpheres`
        and the correlation accumulators take as ``box``."""
        return self.box if self.cell is None else Cell(self.cell)

    @property
    def rigid(self) -> bool:
        """At least ``d (N_nr - 1) + 1`` non-rattler contacts: the count a rigid periodic
        network needs (a hypostatic state is not jammed, whatever its energy)."""
        return is_rigid(self.contacts.shape[0], self.n_nonrattlers, self.dim)

    def save(self, path: Path | str) -> None:
        """Write ``path`` (npz: arrays + JSON metadata) atomically (temp file +
        ``os.replace`` in the same directory).  Byte-reproducible: no wall time, fixed zip
        timestamps (:func:`vctg_sim.storage.npzfile.write_npz`)."""
        path = os.fspath(path)
        meta = {
            f.name: getattr(self, f.name)
            for f in fields(self)
            if f.name not in self._ARRAYS + self._OPTIONAL + self._NOT_SAVED
            and not (f.name in self._META_OPTIONAL and getattr(self, f.name) is None)
        }
        meta.update(
            format=FORMAT,
            version=FORMAT_VERSION,
            optional=[k for k in self._OPTIONAL if getattr(self, k) is not None],
        )
        arrays = {k: getattr(self, k) for k in self._ARRAYS}
        for k in meta["optional"]:
            arrays[k] = getattr(self, k)
        # NaN/inf (e.g. a nonfinite residual) stay NaN/inf: JSON's extension round-trips
        arrays["meta"] = np.frombuffer(
            json.dumps(meta, default=_numpy_scalar).encode(), dtype=np.uint8
        )
        write_npz(path, arrays)

    @classmethod
    def load(cls, path: Path | str) -> Packing:
        """Read a file written by :meth:`save`; ValueError naming the file otherwise."""
        path = os.fspath(path)
        try:
            # the file is opened here, not by np.load: np.load leaves its own handle open
            # when the zip directory of a truncated file cannot be read
            with open(path, "rb") as fh, np.load(fh, allow_pickle=False) as z:
                meta = json.loads(bytes(z["meta"]).decode())
                if meta.get("format") != FORMAT:
                    raise ValueError("format tag missing")
                if meta.get("version") != FORMAT_VERSION:
                    raise ValueError(f"unsupported version {meta.get('version')!r}")
                # field name -> array or None: the keyword arguments of the constructor
                arrays: dict[str, Any] = {k: np.array(z[k]) for k in cls._ARRAYS}
                for k in cls._OPTIONAL:
                    arrays[k] = np.array(z[k]) if k in meta["optional"] else None
                n = arrays["radii"].shape[0]
                if arrays["positions"].shape[0] != n:
                    raise ValueError("inconsistent array shapes")
        except FileNotFoundError:
            raise
        except (
            ValueError,
            KeyError,
            OSError,
            EOFError,
            zipfile.BadZipFile,
            json.JSONDecodeError,
            UnicodeDecodeError,
        ) as e:
            raise ValueError(
                f"{path!r} is not a readable vctg Packing file ({e}); delete it (vctg jam or "
                "vctg run on its folder recomputes a missing packing)"
            ) from e
        kw = {
            f.name: meta[f.name]
            for f in fields(cls)
            if f.name not in cls._ARRAYS + cls._OPTIONAL + cls._NOT_SAVED and f.name in meta
        }
        return cls(**arrays, **kw)


def _validate_positions(
    x: ArrayLike, n: int | None = None, dim: int | None = None, name: str = "positions"
) -> FloatArray:
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] not in (2, 3):
        raise ValueError(f"{name} must have shape [n, 2] or [n, 3], got {x.shape}")
    if n is not None and x.shape != (n, dim):
        raise ValueError(f"{name} must have shape ({n}, {dim}), got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{name} contain NaN or inf")
    return x


def _wrap_into(
    space: float | Cell, x: FloatArray, lo: FloatArray | None
) -> tuple[FloatArray, FloatArray | None]:
    """Compensated positions wrapped into the cube of side ``space`` or the Cell ``space``."""
    if isinstance(space, Cell):
        return space.wrap_compensated(x, lo)
    return wrap_compensated(x, lo, space)


def build_packing(
    model,
    x,
    radii,
    box,
    dim,
    res,
    f_ext,
    *,
    phi_nominal,
    A_G,
    ftol,
    seed,
    method,
    wall_time,
    crystal=None,
) -> Packing:
    """The :class:`Packing` of a minimiser's result ``res`` (re-minimised up to three times
    if the wrapped positions miss ``ftol``): rattlers, contacts, forces, stresses, summary
    numbers and the jammed rule.  ``box``: the cube side (float) or a
    :class:`~vctg_sim.packing.cell.Cell`; ``crystal``: the crystal parameters of a
    near-crystalline packing (:mod:`vctg_sim.packing.crystal`), or None."""
    n = radii.size
    cell = box if isinstance(box, Cell) else None
    # Wrap into [0, box) and recompute everything on the stored coordinates. Positions
    # are compensated (x + x_lo, see vecops.two_sum_add) so wrapping is exact.
    xw, lo = _wrap_into(box, res.x, res.x_lo)
    n_iter = int(res.n_iter)
    for _ in range(3):
        if not res.converged or residual_of(res)(model, xw, f_ext, lo) <= ftol:
            break
        res = minimize(model, xw, method=method, f_ext=f_ext, ftol=ftol, max_iter=2000, x0_lo=lo)
        n_iter += int(res.n_iter)
        xw, lo = _wrap_into(box, res.x, res.x_lo)
    res.n_iter = n_iter
    model.nl.build(xw)
    c_all, f_all, dr_all, a_all = model.contacts(xw, lo)
    rattler = remove_rattlers(n, c_all, dim)
    keep = ~(rattler[c_all[:, 0]] | rattler[c_all[:, 1]])
    c, f, dr, a = c_all[keep], f_all[keep], dr_all[keep], a_all[keep]
    sig = grain_stress(n, c, f, dr, a, radii)
    nr = int((~rattler).sum())
    z = 2.0 * c.shape[0] / nr if nr else 0.0
    volume = box**dim if cell is None else cell.volume
    if cell is not None:
        box = cell.side
    pressure = float(np.trace(sig, axis1=1, axis2=2).sum()) / (dim * volume)
    vol = grain_volume(radii, dim)
    phi = float(vol[~rattler].sum()) / volume
    energy = model.energy(xw, lo)
    resid = residual_of(res)(model, xw, f_ext, lo)
    converged = bool(res.converged and resid <= ftol)
    reason = res.reason if res.converged == converged else "stalled"
    # a stalled run near phi_J can keep finite energy while hypostatic (measured: up to
    # 24 contacts short of rigidity at N=512), so energy alone does not mean jammed
    rigid = is_rigid(c.shape[0], nr, dim)
    jammed = bool(converged and energy / n > UNJAMMED_ENERGY_PER_GRAIN and nr > 0 and rigid)
    return Packing(
        positions=xw,
        positions_lo=lo,
        radii=radii.copy(),
        box=float(box),
        dim=int(dim),
        rattler=rattler,
        contacts=c,
        contact_forces=f,
        grain_stress=sig,
        z=float(z),
        pressure=pressure,
        phi=phi,
        phi_nominal=float(phi_nominal),
        A_G=float(A_G),
        energy=float(energy),
        converged=converged,
        reason=reason,
        force_residual=float(resid),
        ftol=float(ftol),
        jammed=jammed,
        seed=seed,
        n_iter=int(res.n_iter),
        method=method,
        wall_time=float(wall_time),
        external_force=None if f_ext is None else np.array(f_ext, dtype=float),
        cell=None if cell is None else np.array(cell.h),
        newton=getattr(res, "newton", "not tried"),
        crystal=crystal,
        backend=getattr(res, "backend", "numpy"),
    )


def _is_int(v: object) -> TypeGuard[int]:
    return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


def _is_real(v: object) -> TypeGuard[float]:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(
        v, (bool, np.bool_)
    )


def check_jam_args(
    dim: int,
    n: int,
    phi: float | None = None,
    A_G: float | None = None,
    *,
    seed: int = 0,
    ftol: float = 1e-12,
    method: str = "fire",
    max_iter: int | None = None,
    skin: float | None = None,
    cell: Cell | ArrayLike | None = None,
) -> dict:
    """Validate the arguments of :func:`jam` (same meaning and defaults) without jamming.

    Returns them normalised: ``dim``, ``n`` int; ``phi`` and ``A_G`` float, both filled in
    (``phi = n A_G / L^d``, ``L = 1``, or ``L^d = det h`` for a ``cell``); ``ftol`` float;
    ``cell`` a :class:`~vctg_sim.packing.cell.Cell` or None; the rest as given.  Raises
    ``ValueError`` naming the first bad argument and the expected form.  The one home of
    these rules (:func:`vctg_sim.ensemble.jammed_ensemble.make_ensemble` checks with it before it
    writes
    a manifest).
    """
    if not (_is_int(dim) and dim in (2, 3)):
        raise ValueError(f"dim must be 2 or 3, got {dim!r}")
    if not (_is_int(n) and n >= 2):
        raise ValueError(f"n must be an integer >= 2, got {n!r}")
    dim, n = int(dim), int(n)
    if (phi is None) == (A_G is None):
        raise ValueError("give exactly one of phi and A_G")
    box = 1.0
    if cell is not None:
        cell = as_cell(cell, dim, "cell")
        box = cell.side
    if phi is None:
        if not (_is_real(A_G) and math.isfinite(A_G) and A_G > 0):
            raise ValueError(f"A_G must be a finite number > 0, got {A_G!r}")
        phi = n * float(A_G) / box**dim
    if not (_is_real(phi) and math.isfinite(phi)):
        raise ValueError(f"phi must be a finite number, got {phi!r}")
    if not 0.0 < phi <= 1.5:
        raise ValueError(f"phi must be in (0, 1.5], got {phi!r}")
    phi = float(phi)
    d_max = 2.0 * bidisperse_radii(dim, n, phi, box).max()
    if d_max >= (0.5 * box if cell is None else cell.max_cutoff):
        raise ValueError(
            f"n = {n} is too few grains for phi = {phi:.4g} in {dim}D: the large "
            f"grain diameter {d_max:.3g} L reaches half the box (minimum image "
            "ill-defined); use more grains or a lower phi"
        )
    if not (_is_int(seed) and seed >= 0):
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    if not (_is_real(ftol) and math.isfinite(ftol) and ftol > 0):
        raise ValueError(f"ftol must be a finite number > 0, got {ftol!r}")
    if method not in METHODS:
        raise ValueError(f"method must be one of {', '.join(map(repr, METHODS))}, got {method!r}")
    if method == "fire":
        # a VCTG_SIM_BACKEND that names no FIRE path is refused here, before any work
        backend_from_environment()
    if max_iter is not None and not (_is_int(max_iter) and max_iter >= 1):
        raise ValueError(f"max_iter must be None or an integer >= 1, got {max_iter!r}")
    if skin is not None and not (_is_real(skin) and math.isfinite(skin) and skin > 0):
        raise ValueError(f"skin must be None or a finite number > 0, got {skin!r}")
    overlap = mean_overlap_estimate(dim, phi)
    if overlap > MAX_OVERLAP:
        warnings.warn(
            f"phi = {phi:.4g} is far above jamming (phi_J ~ {PHI_J[dim]} in {dim}D): "
            f"grains overlap by ~{100 * overlap:.0f} % of their contact distance "
            f"(> {100 * MAX_OVERLAP:.0f} %), outside the near-jamming regime",
            ImplausibleInputWarning,
            stacklevel=3,
        )
    return dict(
        dim=dim,
        n=n,
        phi=phi,
        A_G=phi * box**dim / n,
        seed=seed,
        ftol=float(ftol),
        method=method,
        max_iter=max_iter,
        skin=skin,
        cell=cell,
    )


def jam(
    dim: int,
    n: int,
    phi: float | None = None,
    A_G: float | None = None,
    seed: int = 0,
    ftol: float = 1e-12,
    method: str = "fire",
    max_iter: int | None = None,
    skin: float | None = None,
    initial_positions: ArrayLike | None = None,
    cell: Cell | ArrayLike | None = None,
) -> Packing:
    """Generate one packing.

    Parameters
    ----------
    dim : 2 or 3.
    n : number of grains (>= 2).
    phi, A_G : exactly one: nominal packing fraction ``phi = n A_G / L^d`` or mean grain
        area/volume ``A_G`` (box units).
    seed : non-negative int; ``numpy.random.default_rng(seed)`` draws the initial
        positions ``[n, dim]``.
    ftol : convergence on ``max |net force| / mean contact force`` (finite, > 0).
    method : ``'fire'`` (default), ``'cg'`` or ``'lbfgs'``.
    max_iter : minimiser iteration cap, >= 1 (default: minimiser's own).
    skin : Verlet skin (default 0.2 small diameters).
    initial_positions : optional ``[n, dim]`` start instead of the random draw.
    cell : optional general periodic cell ``h [dim, dim]`` (or a
        :class:`~vctg_sim.packing.cell.Cell`; columns = cell vectors, box units): grains are
        drawn uniformly in it (reduced coordinates ``rng.random((n, dim))``, lab frame
        ``h s``) and ``phi = N A_G / det h``.
        None (default): the unit cube, today's code path.

    Returns a :class:`Packing`; check ``converged`` and ``jammed``.  Bad arguments: see
    :func:`check_jam_args`.
    """
    t0 = time.perf_counter()
    a = check_jam_args(
        dim,
        n,
        phi,
        A_G,
        seed=seed,
        ftol=ftol,
        method=method,
        max_iter=max_iter,
        skin=skin,
        cell=cell,
    )
    space, radii, x0, model = _jam_start(a, seed, initial_positions)
    res = minimize(model, x0, method=method, ftol=a["ftol"], max_iter=max_iter)
    return build_packing(
        model,
        res.x,
        radii,
        space,
        a["dim"],
        res,
        None,
        phi_nominal=a["phi"],
        A_G=a["A_G"],
        ftol=a["ftol"],
        seed=seed,
        method=method,
        wall_time=time.perf_counter() - t0,
    )


def _jam_start(
    a: dict, seed: int, initial_positions: ArrayLike | None = None
) -> tuple[float | Cell, FloatArray, FloatArray, SoftSpheres]:
    """``(space, radii [n], x0 [n, dim], model)`` for checked :func:`jam` arguments ``a``."""
    dim, n, phi = a["dim"], a["n"], a["phi"]
    space = box = 1.0 if a["cell"] is None else a["cell"]
    if a["cell"] is not None:
        box = cast(Cell, space).side
    radii = bidisperse_radii(dim, n, phi, box)
    if initial_positions is None:
        rng = np.random.default_rng(seed)
        x0 = (
            rng.random((n, dim)) * box
            if a["cell"] is None
            else cast(Cell, space).lab(rng.random((n, dim)))
        )
    else:
        x0 = _validate_positions(initial_positions, n, dim, "initial_positions")
    try:
        model = SoftSpheres(radii, space, 1.0, a["skin"])
    except ValueError as e:
        raise ValueError(f"n={n}, phi={phi}: {e}") from None
    return space, radii, x0, model


def jam_many(
    dim: int,
    n: int,
    phi: float | None = None,
    A_G: float | None = None,
    seeds: Sequence[int] = (0,),
    ftol: float = 1e-12,
    max_iter: int | None = None,
    skin: float | None = None,
    cell: Cell | ArrayLike | None = None,
) -> list[Packing]:
    """:func:`jam` (FIRE) for every seed in ``seeds``, minimised together in one vectorised
    loop (:func:`vctg_sim.packing.batched_fire.fire_many`): the packings are those of
    ``[jam(dim, n, phi, A_G, seed=s, ...) for s in seeds]`` bit for bit, for less per-call
    overhead at small ``n`` (a gain only where the per-call overhead dominates; where the
    elementwise work dominates it is none, so
    :func:`vctg_sim.ensemble.jammed_ensemble.make_ensemble` keeps one packing per task).
    ``wall_time`` of each packing is the batch's wall time over the
    number of packings.  Arguments as :func:`jam`; ``seeds`` a non-empty sequence of
    non-negative ints.  Returns a list of :class:`Packing` in the order of ``seeds``.
    """
    t0 = time.perf_counter()
    seeds = list(seeds)
    if not seeds:
        raise ValueError("seeds must be a non-empty sequence of non-negative integers")
    args = [
        check_jam_args(
            dim,
            n,
            phi,
            A_G,
            seed=s,
            ftol=ftol,
            method="fire",
            max_iter=max_iter,
            skin=skin,
            cell=cell,
        )
        for s in seeds
    ]
    starts = [_jam_start(a, s) for a, s in zip(args, seeds)]
    results = fire_many(
        [st[3] for st in starts],
        [st[2] for st in starts],
        ftol=args[0]["ftol"],
        max_iter=200_000 if max_iter is None else max_iter,
    )
    wall = (time.perf_counter() - t0) / len(seeds)
    out = []
    for a, s, (space, radii, _, model), res in zip(args, seeds, starts, results):
        t1 = time.perf_counter()
        out.append(
            build_packing(
                model,
                res.x,
                radii,
                space,
                a["dim"],
                res,
                None,
                phi_nominal=a["phi"],
                A_G=a["A_G"],
                ftol=a["ftol"],
                seed=s,
                method="fire",
                wall_time=wall + time.perf_counter() - t1,
            )
        )
    return out


def relax(
    packing: Packing,
    external_force: ArrayLike | None = None,
    method: str = "cg",
    ftol: float | None = None,
    max_iter: int | None = None,
    skin: float | None = None,
) -> Packing:
    """Re-minimise ``packing`` from its positions, optionally under a constant external
    force ``[n, dim]`` (the minimised function is ``U - sum_g f_ext_g . x_g``).

    The returned Packing stores ``external_force`` and its ``force_residual`` includes
    it. Pushing a rattler that cannot find support leaves the minimiser unconverged.
    """
    t0 = time.perf_counter()
    if not isinstance(packing, Packing):
        raise ValueError(f"packing must be a Packing, got {type(packing).__name__}")
    ftol = packing.ftol if ftol is None else float(ftol)
    if not ftol > 0:
        raise ValueError(f"ftol must be > 0, got {ftol!r}")
    if max_iter is not None and not (_is_int(max_iter) and max_iter >= 1):
        raise ValueError(f"max_iter must be None or an integer >= 1, got {max_iter!r}")
    x0 = _validate_positions(packing.positions, packing.n, packing.dim, "packing.positions")
    radii = np.asarray(packing.radii, dtype=np.float64)
    if np.any(~np.isfinite(radii)) or np.any(radii <= 0):
        raise ValueError("packing.radii must be finite and > 0")
    f_ext = None
    if external_force is not None:
        f_ext = _validate_positions(external_force, packing.n, packing.dim, "external_force")
    space = packing.space
    model = SoftSpheres(radii, space, 1.0, skin)
    lo = packing.positions_lo
    if lo is not None:
        lo = _validate_positions(lo, packing.n, packing.dim, "packing.positions_lo")
    res = minimize(model, x0, method=method, f_ext=f_ext, ftol=ftol, max_iter=max_iter, x0_lo=lo)
    return build_packing(
        model,
        res.x,
        radii,
        space,
        packing.dim,
        res,
        f_ext,
        phi_nominal=packing.phi_nominal,
        A_G=packing.A_G,
        ftol=ftol,
        seed=packing.seed,
        method=method,
        wall_time=time.perf_counter() - t0,
        crystal=packing.crystal,
    )
