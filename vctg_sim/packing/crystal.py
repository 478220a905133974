"""Near-crystalline packings: compressed crystals of soft frictionless grains whose
elastic symmetry class is known in advance.

:data:`LATTICES` names the crystals offered; each is rigid under compression (every
eigenvalue of the Hessian elastic tensor ``stress_response`` of
:class:`vctg_sim.mechanics.ElasticModuli` is > 0, checked in ``tests/test_crystal.py``):

``"triangular"`` (2D)
    monodisperse hexagonal crystal, 6 contacts per grain; elastically isotropic.
``"square_binary"`` (2D)
    a square crystal of large discs with a small disc in the centre of every square
    (the 2D analogue of CsCl): large-large contacts along the square's edges, large-small
    contacts along its diagonals (8 contacts per large disc, 4 per small one), radius
    ratio ``sqrt(2) - 1`` so that both close at the same compression.  A square crystal of
    one size (4 contacts, nearest neighbours only) has no shear rigidity; the small discs
    brace it.  Expected class ``square``.
``"fcc"`` (3D)
    monodisperse face-centred cubic, 12 contacts per grain; class ``cubic``.
``"bcc"`` (3D)
    the *binary* CsCl crystal on the body-centred cubic sites: large grains on one simple
    cubic sublattice touching along the cube edges (6 large + 8 small contacts), small
    grains at the cube centres (8 large contacts), radius ratio ``sqrt(3) - 1``.
    Monodisperse bcc with its 8 nearest-neighbour contacts is not rigid: its
    nearest-neighbour springs give ``C11 = C12`` (no resistance to a tetragonal shear) and
    the prestress of compression makes ``(C11 - C12) / 2`` negative (a negative eigenvalue
    of the cell's elastic tensor).  Class ``cubic``.

:func:`crystal_start` builds the start: sites of ``cells`` unit cells per axis, optionally
rotated, with vacancies, size polydispersity and site displacements, in a periodic cell
commensurate with the lattice (unit volume, ``phi = sum of grain volumes / det h``).
:func:`jam_crystal` minimises it into a :class:`~vctg_sim.packing.jammed.Packing` through
the same path as :func:`~vctg_sim.packing.jammed.jam` (same minimisers, rattler,
rigidity and convergence rules), with the crystal's parameters in ``Packing.crystal``.

Orientation convention (the one of the rotated classes of :mod:`vctg_theory.fit`,
``ClassSpec(..., rotated=True).Q``): ``rotation`` turns lattice *and* cell by ``R``
(positions ``x -> R x``, cell ``h -> R h``).  2D: an angle ``theta`` in radians,
counter-clockwise, ``R = [[cos, -sin], [sin, cos]]`` -- the elastic tensor of the rotated
crystal is the rotated class with ``theta0 = theta`` (modulo the class's period).  3D: a
rotation matrix ``[3, 3]`` or the z-y-z Euler angles ``(alpha, beta, gamma)`` in radians,
``R = Rz(alpha) Ry(beta) Rz(gamma)``, the angles ``ClassSpec`` fits.

Units: lengths in units of the cube of the cell's volume (``det h = 1``), as for amorphous
packings; energies in units of ``eps = 1``.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple, TypeGuard

import numpy as np

from vctg_sim.packing.cell import Cell
from vctg_sim.packing.jammed import (
    MAX_OVERLAP,
    ImplausibleInputWarning,
    Packing,
    build_packing,
    grain_volume,
)
from vctg_sim.packing.minimizers import METHODS, minimize
from vctg_sim.packing.pair_potential import SoftSpheres

__all__ = [
    "Lattice",
    "LATTICES",
    "CrystalStart",
    "crystal_start",
    "jam_crystal",
    "crystal_sites",
    "check_crystal_args",
    "rotation_matrix",
    "random_rotation",
]


@dataclass(frozen=True)
class Lattice:
    """One crystal of :data:`LATTICES`.

    ``dim``; ``sides [dim]``: the conventional unit cell's side lengths (rectangular, in
    units of the lattice constant); ``basis [sites, dim]``: reduced coordinates of its
    sites; ``radius [sites]``: each site's radius when the crystal just touches (lattice
    units; the largest grain has radius 1/2 of the closest large-large distance);
    ``coordination [sites]``: contacts of each site in the compressed perfect crystal;
    ``expected_class``: the symmetry class name of :mod:`vctg_theory` its elastic tensor
    has; ``phi_contact``: packing fraction at which the perfect crystal's contacts close
    (below it the crystal has no contacts).
    """

    name: str
    dim: int
    sides: tuple
    basis: tuple
    radius: tuple
    coordination: tuple
    expected_class: str
    description: str

    @property
    def sites(self) -> int:
        """Sites per unit cell."""
        return len(self.basis)

    @property
    def mean_coordination(self) -> float:
        return float(np.mean(self.coordination))

    @property
    def phi_contact(self) -> float:
        vol = grain_volume(np.array(self.radius), self.dim).sum()
        return float(vol / np.prod(self.sides))

    @property
    def nearest_distance(self) -> float:
        """Shortest site-site distance (lattice units)."""
        b = np.array(self.basis) * np.array(self.sides)
        shifts = np.stack(np.meshgrid(*[[-1.0, 0.0, 1.0]] * self.dim, indexing="ij"), -1).reshape(
            -1, self.dim
        ) * np.array(self.sides)
        d = b[:, None, None, :] - b[None, :, None, :] + shifts[None, None, :, :]
        r = np.linalg.norm(d, axis=-1)
        return float(r[r > 1e-12].min())


_S2, _S3 = math.sqrt(2.0), math.sqrt(3.0)

#: ``cells``: unit cells on every axis, or one count per axis
Cells = int | Sequence[int]
#: ``rotation``: None, ``"random"``, a 2D angle (radians), 3D Euler angles or a matrix
Rotation = float | str | Sequence[float] | Sequence[Sequence[float]] | np.ndarray | None

#: the crystals offered, by name (see the module docstring)
LATTICES: dict[str, Lattice] = {
    "triangular": Lattice(
        "triangular",
        2,
        (1.0, _S3),  # rectangular cell 1 x sqrt(3) of the unit-spacing triangular lattice
        ((0.0, 0.0), (0.5, 0.5)),
        (0.5, 0.5),
        (6, 6),
        "isotropic",
        "monodisperse hexagonal crystal",
    ),
    "square_binary": Lattice(
        "square_binary",
        2,
        (1.0, 1.0),
        ((0.0, 0.0), (0.5, 0.5)),
        (0.5, _S2 / 2 - 0.5),
        (8, 4),
        "square",
        "square crystal of large discs, a small disc (radius ratio sqrt 2 - 1) in every square",
    ),
    "fcc": Lattice(
        "fcc",
        3,
        (1.0, 1.0, 1.0),
        ((0.0, 0.0, 0.0), (0.5, 0.5, 0.0), (0.5, 0.0, 0.5), (0.0, 0.5, 0.5)),
        (_S2 / 4,) * 4,
        (12, 12, 12, 12),
        "cubic",
        "monodisperse face-centred cubic crystal",
    ),
    "bcc": Lattice(
        "bcc",
        3,
        (1.0, 1.0, 1.0),
        ((0.0, 0.0, 0.0), (0.5, 0.5, 0.5)),
        (0.5, _S3 / 2 - 0.5),
        (14, 8),
        "cubic",
        "binary CsCl crystal on the bcc sites (radius ratio sqrt 3 - 1)",
    ),
}


class CrystalStart(NamedTuple):
    """A crystal before minimisation: ``positions [n, dim]`` (box units, in the cell),
    ``radii [n]``, ``cell`` (the periodic :class:`~vctg_sim.packing.cell.Cell`, unit
    volume), ``site [n]`` (int: index of each grain's site in the unit cell, the row of
    ``Lattice.basis``) and ``params`` (the checked crystal parameters as recorded in
    ``Packing.crystal``)."""

    positions: np.ndarray
    radii: np.ndarray
    cell: Cell
    site: np.ndarray
    params: dict


def _is_int(v: object) -> TypeGuard[int]:
    return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


def _is_real(v: object) -> TypeGuard[float]:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(
        v, (bool, np.bool_)
    )


def _rot2(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


def _rot_zyz(a: float, b: float, g: float) -> np.ndarray:
    def rz(t):
        c, s = math.cos(t), math.sin(t)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    c, s = math.cos(b), math.sin(b)
    ry = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    return rz(a) @ ry @ rz(g)


def random_rotation(dim: int, rng: np.random.Generator) -> np.ndarray:
    """A rotation ``[dim, dim]`` uniform on SO(dim) drawn from ``rng``: 2D an angle uniform
    in ``[0, 2 pi)`` (one ``rng.random()``), 3D a unit quaternion from four standard normals
    (uniform on the 3-sphere, hence Haar on SO(3))."""
    if dim == 2:
        return _rot2(2.0 * math.pi * float(rng.random()))
    if dim != 3:
        raise ValueError(f"dim must be 2 or 3, got {dim!r}")
    w, x, y, z = rng.standard_normal(4) / 1.0
    nq = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / nq, x / nq, y / nq, z / nq
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def rotation_matrix(rotation: Rotation, dim: int) -> np.ndarray | None:
    """The rotation ``[dim, dim]`` that ``rotation`` means (see the module docstring):
    None -> None; 2D a number (radians, counter-clockwise); 3D three z-y-z Euler angles
    (radians) or a ``[3, 3]`` proper rotation matrix.  ``"random"`` is not resolved here
    (:func:`crystal_start` draws it from its seed).  ValueError naming ``rotation``."""
    if rotation is None:
        return None
    if dim == 2 and _is_real(rotation):
        if not math.isfinite(rotation):
            raise ValueError(f"rotation must be a finite angle (radians), got {rotation!r}")
        return _rot2(float(rotation))
    try:
        r = np.asarray(rotation, dtype=np.float64)
    except (TypeError, ValueError):
        r = None
    if r is not None and np.all(np.isfinite(r)):
        if dim == 3 and r.shape == (3,):
            return _rot_zyz(*map(float, r))
        if r.shape == (dim, dim):
            if np.allclose(r @ r.T, np.eye(dim), atol=1e-10) and np.linalg.det(r) > 0:
                return r.copy()
            raise ValueError("rotation must be a proper rotation matrix (R R^T = 1, det R = +1)")
    what = "an angle in radians" if dim == 2 else "three z-y-z Euler angles or a 3x3 matrix"
    raise ValueError(
        f'rotation must be None, "random" or {what} for a {dim}D lattice, got {rotation!r}'
    )


def _cells_tuple(cells, dim: int, lattice: str) -> tuple:
    if _is_int(cells):
        cells = (int(cells),) * dim
    elif isinstance(cells, (list, tuple, np.ndarray)) and all(_is_int(c) for c in cells):
        cells = tuple(int(c) for c in cells)
        if len(cells) != dim:
            raise ValueError(
                f"cells has {len(cells)} entries but the {lattice!r} lattice is {dim}D "
                f"(give one integer or {dim})"
            )
    else:
        raise ValueError(f"cells must be an integer >= 1 or {dim} of them, got {cells!r}")
    if min(cells) < 1:
        raise ValueError(f"cells must be >= 1 per axis, got {cells!r}")
    return cells


def check_crystal_args(
    lattice: str,
    cells: Cells,
    phi: float,
    *,
    delta: float = 0.0,
    rotation: Rotation = None,
    vacancies: float = 0.0,
    displacement: float = 0.0,
    seed: int = 0,
    dim: int | None = None,
    ftol: float = 1e-12,
    method: str = "fire",
    max_iter: int | None = None,
    skin: float | None = None,
) -> dict:
    """Validate the arguments of :func:`crystal_start` and the minimiser arguments of
    :func:`jam_crystal` (same meaning) without building.

    Returns them normalised: ``lattice`` (name), ``dim``, ``cells`` (tuple of ints),
    ``phi``, ``delta``, ``vacancies``, ``displacement`` floats, ``rotation`` (None,
    ``"random"`` or the matrix ``[dim, dim]``), ``seed``, ``n_sites`` and ``n`` (grains
    after the vacancies), ``ftol``, ``method``, ``max_iter``, ``skin``.  ``dim``: if given,
    the dimension the lattice must have.
    ``ValueError`` naming the first bad argument; an
    :class:`~vctg_sim.packing.jammed.ImplausibleInputWarning` when the grains overlap by more
    than ``MAX_OVERLAP`` of their contact distance.  The one
    home of these rules (the scene parser and the ensemble maker check with it)."""
    if not (isinstance(lattice, str) and lattice in LATTICES):
        raise ValueError(f"lattice must be one of {list(LATTICES)}, got {lattice!r}")
    lat = LATTICES[lattice]
    if dim is not None and dim != lat.dim:
        raise ValueError(f"lattice {lattice!r} is {lat.dim}D but dim = {dim!r}")
    cells = _cells_tuple(cells, lat.dim, lattice)
    if not (_is_real(phi) and math.isfinite(phi) and 0.0 < phi <= 1.5):
        raise ValueError(f"phi must be a finite number in (0, 1.5], got {phi!r}")
    if not (_is_real(delta) and 0.0 <= delta <= 0.5):
        raise ValueError(
            f"delta must be a number in [0, 0.5] (relative standard deviation of the "
            f"radii), got {delta!r}"
        )
    if not (_is_real(vacancies) and 0.0 <= vacancies < 1.0):
        raise ValueError(f"vacancies must be a fraction in [0, 1), got {vacancies!r}")
    if not (_is_real(displacement) and 0.0 <= displacement <= 0.5):
        raise ValueError(
            f"displacement must be a number in [0, 0.5] (units of the nearest-neighbour "
            f"distance), got {displacement!r}"
        )
    if not (_is_int(seed) and seed >= 0):
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    if not (_is_real(ftol) and math.isfinite(ftol) and ftol > 0):
        raise ValueError(f"ftol must be a finite number > 0, got {ftol!r}")
    if method not in METHODS:
        raise ValueError(f"method must be one of {', '.join(map(repr, METHODS))}, got {method!r}")
    if max_iter is not None and not (_is_int(max_iter) and max_iter >= 1):
        raise ValueError(f"max_iter must be None or an integer >= 1, got {max_iter!r}")
    if skin is not None and not (_is_real(skin) and math.isfinite(skin) and skin > 0):
        raise ValueError(f"skin must be None or a finite number > 0, got {skin!r}")
    if isinstance(rotation, str):
        if rotation != "random":
            raise ValueError(
                f'rotation must be None, "random", an angle or a matrix, got {rotation!r}'
            )
        rot: str | np.ndarray | None = "random"
    else:
        rot = rotation_matrix(rotation, lat.dim)
    n_sites = lat.sites * int(np.prod(cells))
    n = n_sites - int(round(float(vacancies) * n_sites))
    if n < 2:
        raise ValueError(
            f"vacancies = {vacancies!r} leaves {n} of {n_sites} grains; use more cells or fewer"
        )
    # the largest grain (delta: uniform sizes up to 1 + sqrt(3) delta) at phi must keep its
    # contacts inside the minimum-image range of the cell (cell shape: rotation-invariant)
    side = np.array(lat.sides) * np.array(cells)
    scale = float(np.prod(side)) ** (-1.0 / lat.dim)
    cell = Cell(np.diag(side * scale))
    grow = (phi / lat.phi_contact * n_sites / n) ** (1.0 / lat.dim)
    d_max = 2.0 * max(lat.radius) * scale * grow * (1.0 + math.sqrt(3.0) * delta)
    if d_max >= cell.max_cutoff:
        raise ValueError(
            f"cells = {list(cells)} is too few unit cells: the largest contact distance "
            f"{d_max:.3g} L reaches half the cell's plane spacing (minimum image "
            "ill-defined); use more cells"
        )
    overlap = (phi / lat.phi_contact) ** (1.0 / lat.dim) - 1.0
    if overlap > MAX_OVERLAP:
        warnings.warn(
            f"phi = {phi:.4g} compresses the {lattice} crystal (contact at phi = "
            f"{lat.phi_contact:.4f}) by ~{100 * overlap:.0f} % of the contact distance "
            f"(> {100 * MAX_OVERLAP:.0f} %), outside the near-jamming regime",
            ImplausibleInputWarning,
            stacklevel=3,
        )
    return dict(
        lattice=lattice,
        dim=lat.dim,
        cells=cells,
        phi=float(phi),
        delta=float(delta),
        rotation=rot,
        vacancies=float(vacancies),
        displacement=float(displacement),
        seed=int(seed),
        n_sites=n_sites,
        n=n,
        ftol=float(ftol),
        method=method,
        max_iter=max_iter,
        skin=skin,
    )


def crystal_sites(lattice: str, cells: Cells) -> int:
    """Number of sites of ``cells`` unit cells (int or one per axis) of ``lattice``: the
    grains of a crystal without vacancies."""
    lat = LATTICES.get(lattice) if isinstance(lattice, str) else None
    if lat is None:
        raise ValueError(f"lattice must be one of {list(LATTICES)}, got {lattice!r}")
    return lat.sites * int(np.prod(_cells_tuple(cells, lat.dim, lattice)))


def crystal_start(
    lattice: str,
    cells: Cells,
    phi: float,
    *,
    delta: float = 0.0,
    rotation: Rotation = None,
    vacancies: float = 0.0,
    displacement: float = 0.0,
    seed: int = 0,
    dim: int | None = None,
) -> CrystalStart:
    """The start of a near-crystalline packing (before minimisation).

    Parameters
    ----------
    lattice : a name of :data:`LATTICES`.
    cells : unit cells per axis, an int (every axis) or one int >= 1 per axis.  The
        periodic cell is ``h = s R diag(cells * Lattice.sides)`` with ``s`` the scale of unit
        volume (``det h = 1``), commensurate with the lattice; for ``"triangular"`` the
        unit cell is the 1 x sqrt(3) rectangle with 2 sites, so the cell is a rectangle of
        aspect ``cells[0] : sqrt(3) cells[1]``.
    phi : packing fraction ``sum of grain volumes / det h`` in (0, 1.5], hit exactly by
        rescaling all radii (compressed when above ``Lattice.phi_contact``).
    delta : size polydispersity in [0, 0.5]: each grain's radius is its site's radius times
        ``1 + delta u``, ``u`` uniform on ``[-sqrt 3, sqrt 3]`` (relative standard
        deviation ``delta``), then all rescaled to ``phi``.
    rotation : None, ``"random"`` (uniform on SO(d), :func:`random_rotation`, from the
        seed) or a rotation (:func:`rotation_matrix`: 2D an angle in radians, 3D z-y-z
        Euler angles or a matrix); turns the lattice and the cell, ``h -> R h``.
    vacancies : fraction in [0, 1) of the sites removed, ``round(vacancies n_sites)``
        drawn without replacement.
    displacement : random displacement of each site, independent normal components of
        standard deviation ``displacement`` x the nearest-neighbour distance (in the
        lattice frame, turned with it), in [0, 0.5].
    seed : non-negative int; ``numpy.random.default_rng(seed)`` draws, in this order and
        always (so that each parameter changes only its own effect): the random rotation,
        ``u [n_sites]``, a permutation of the sites (the first ones are the vacancies),
        the displacements ``[n_sites, dim]``.
    dim : optional: the dimension the caller expects (ValueError if the lattice differs).

    Returns a :class:`CrystalStart`; ValueError naming a bad argument
    (:func:`check_crystal_args`).
    """
    a = check_crystal_args(
        lattice,
        cells,
        phi,
        delta=delta,
        rotation=rotation,
        vacancies=vacancies,
        displacement=displacement,
        seed=seed,
        dim=dim,
    )
    return _start(a)


def _start(a: dict) -> CrystalStart:
    lat = LATTICES[a["lattice"]]
    d, cells = lat.dim, a["cells"]
    rng = np.random.default_rng(a["seed"])
    r_random = random_rotation(d, rng)
    R = r_random if isinstance(a["rotation"], str) else a["rotation"]
    n_sites = a["n_sites"]
    u = rng.uniform(-math.sqrt(3.0), math.sqrt(3.0), n_sites)
    order = rng.permutation(n_sites)
    noise = rng.standard_normal((n_sites, d))

    # sites in lattice units: every unit cell offset, then every basis site
    idx = np.stack(np.meshgrid(*[np.arange(c) for c in cells], indexing="ij"), -1).reshape(-1, d)
    basis = np.array(lat.basis)
    sides = np.array(lat.sides)
    pos = ((idx[:, None, :] + basis[None, :, :]) * sides).reshape(-1, d)
    site = np.tile(np.arange(lat.sites), idx.shape[0])
    pos = pos + noise * (a["displacement"] * lat.nearest_distance)
    keep = np.sort(order[n_sites - a["n"] :])  # vacancies: the first entries of order
    pos, site = pos[keep], site[keep]
    rad = np.array(lat.radius)[site] * (1.0 + a["delta"] * u[keep])

    side = sides * np.array(cells)
    scale = float(np.prod(side)) ** (-1.0 / d)
    h = np.diag(side * scale)
    if R is not None:
        h = R @ h
        pos = pos @ R.T
    cell = Cell(h)
    rad = rad * scale
    rad = rad * (a["phi"] * cell.volume / grain_volume(rad, d).sum()) ** (1.0 / d)
    x = cell.wrap(pos * scale)
    params = {
        "lattice": a["lattice"],
        "cells": list(cells),
        "delta": a["delta"],
        "rotation": "random"
        if isinstance(a["rotation"], str)
        else (None if R is None else "given"),
        "rotation_matrix": None if R is None else R.tolist(),
        "vacancies": a["vacancies"],
        "displacement": a["displacement"],
        "n_sites": n_sites,
        "expected_class": lat.expected_class,
    }
    return CrystalStart(x, rad, cell, site, params)


def jam_crystal(
    lattice: str,
    cells: Cells,
    phi: float,
    *,
    delta: float = 0.0,
    rotation: Rotation = None,
    vacancies: float = 0.0,
    displacement: float = 0.0,
    seed: int = 0,
    dim: int | None = None,
    ftol: float = 1e-12,
    method: str = "fire",
    max_iter: int | None = None,
    skin: float | None = None,
) -> Packing:
    """A near-crystalline packing: :func:`crystal_start` (same arguments) minimised with
    :func:`~vctg_sim.packing.minimizers.minimize` (``method``, ``ftol``, ``max_iter``,
    ``skin`` as in :func:`~vctg_sim.packing.jammed.jam`) and built as ``jam`` builds its
    packings (same rattler, rigidity, convergence rules and fields; ``cell`` the crystal's
    cell, ``seed`` the seed).  ``Packing.crystal`` records the crystal parameters
    (lattice, cells, delta, rotation and its matrix, vacancies, displacement, n_sites,
    expected_class), saved with the packing.  A perfect crystal (``delta = 0``, no
    displacement) is force balanced as built: the minimiser stops at once."""
    t0 = time.perf_counter()
    a = check_crystal_args(
        lattice,
        cells,
        phi,
        delta=delta,
        rotation=rotation,
        vacancies=vacancies,
        displacement=displacement,
        seed=seed,
        dim=dim,
        ftol=ftol,
        method=method,
        max_iter=max_iter,
        skin=skin,
    )
    st = _start(a)
    d = st.cell.dim
    model = SoftSpheres(st.radii, st.cell, 1.0, skin)
    res = minimize(model, st.positions, method=method, ftol=float(ftol), max_iter=max_iter)
    return build_packing(
        model,
        res.x,
        st.radii,
        st.cell,
        d,
        res,
        None,
        phi_nominal=float(phi),
        A_G=float(phi) * st.cell.volume / st.radii.size,
        ftol=float(ftol),
        seed=seed,
        method=method,
        wall_time=time.perf_counter() - t0,
        crystal=st.params,
    )
