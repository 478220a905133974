"""Stress response of jammed packings to a localised ("point") force (paper, Fig. "geometry").

Protocol (docs/conventions.md: measurements; supplement "Additional details on the response
computation"):

* A force ``-F y_hat`` is spread equally over the non-rattler grains whose centres lie
  within a disc (3D: ball) of radius ``r0 = 0.05`` around a centre ``c``; a compensating
  ``+F y_hat`` is spread equally over the non-rattler grains that cross the line (3D:
  plane) ``y = c_y - a`` (``a = 0.45``; periodic, "crossing" = ``|dy| < radius``).  The
  total external force is zero to rounding (the last line grain absorbs the residual).
* The packing is re-minimised with the force (``vctg_sim.packing.jammed.relax``, CG by default);
  the response is the coarse-grained stress field with the force minus the field without,
  both in coordinates relative to ``c`` (minimum image).
* Per packing, the disc centre runs over every non-rattler grain within ``r0`` of a
  nominal centre (default the box centre; ``max_centres`` keeps the closest ones, for
  speed) and the responses are averaged; then averaged over packings (mean and standard
  error over packings).  If no grain lies within ``r0`` of the nominal centre (small 3D
  packings) the nearest non-rattler is the single centre.
* Optional mirror symmetrisation about the y axis, ``x -> -x`` (the paper does this for
  ``sigma_xx`` and ``sigma_yy``): the binned fields are averaged with their mirror image
  (cell ``i -> n_grid - 1 - i`` along x, sector ``theta -> pi - theta``); the
  components with an odd number of ``x`` indices (``xy``, ``xz``) change sign, as a true
  reflection requires (so ``sigma_xy`` is *anti*-symmetrised).
* Maps: box averages (sum of grain force moments in a cell / cell volume, i.e. a stress)
  on an ``n_grid^d`` grid spanning ``[-extent, extent)`` per axis around ``c``.  The
  response bins ``sigma_g(with) - sigma_g(without)`` at the grain's *unperturbed* position
  (Lagrangian), so grains pushed across a cell edge (the centre grain sits exactly on
  one) give no spurious jumps; for small displacements this equals the difference of the
  two box-averaged fields.
  Angular response: the same box average over sectors of the annulus
  ``0.075 <= r <= 0.3``; 2D sectors in ``theta = atan2(y, x)`` over ``(-pi, pi]``, 3D
  cones in the polar angle from ``+y`` (axis of the force) over ``[0, pi]``.

General periodic cell (a packing with ``cell``, :mod:`vctg_sim.packing.cell`): the same protocol
in the lab frame, with the cell's minimum image, the nominal centre at the cell's centre and
the map half-width limited to the minimum-image domain (:func:`periodic_geometry`); the
line / plane ``y = c_y - a`` must be a lattice plane (e.g. simple shear of x by y).

Units: F in eps/L (mean contact force of an N = 8192, phi = 0.88 packing ~ 0.1; the paper
uses F ~ 10); response maps in force moment / volume (divide by F for a Green's function).
Every relaxation is reported in ``records`` (convergence, residual, contacts broken/made);
nothing is silently dropped.  Measured (2D, phi = 0.88): the response is linear (F vs 2F
within 1e-4) for F <~ 1e-3 fbar (fbar = mean contact force); contacts start to break at
F ~ 1e-2 fbar (N = 512); at N = 2048, F = 10 fbar converges (ftol 1e-10) but ~28% of the
contacts change, and at F = 100 fbar (the paper's F / fbar) CG stalls at a residual ~5
with ~90% of the contacts changed -- check ``summary()`` before trusting a large-F average.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable
from dataclasses import replace
from typing import Self

import numpy as np

from vctg_sim.observables.accumulate import RunningMean
from vctg_sim.packing.cell import Cell
from vctg_sim.packing.jammed import Packing, relax
from vctg_sim.packing.minimizers import METHODS
from vctg_sim.packing.space import displacement, minimum_image
from vctg_theory.array_types import ArrayLike, FloatArray, IntArray
from vctg_theory.defaults import POINT_FORCE
from vctg_theory.pointforce import PointForceProtocol, check_cell_matrix
from vctg_theory.voigt import stress_to_voigt, voigt_labels, voigt_pairs, voigt_size
from vctg_theory.warnlog import WarningLog

__all__ = [
    "point_force",
    "PointForceResponse",
    "mirror_signs",
    "contact_set",
    "periodic_geometry",
    "nominal_centres",
    "centred_responses",
]


def mirror_signs(dim: int) -> np.ndarray:
    """Voigt signs ``[n]`` of a stress under the reflection ``x -> -x``."""
    return np.array([(-1.0) ** ((i == 0) + (j == 0)) for i, j in voigt_pairs(dim)])


def point_force(
    packing: Packing,
    centre: ArrayLike,
    F: float,
    r0: float = POINT_FORCE["r0"],
    a: float = POINT_FORCE["a"],
) -> tuple[FloatArray, IntArray, IntArray]:
    """External force field of the protocol: ``(f_ext [n, d], disc_idx, line_idx)``.

    ``centre [d]`` (box units), ``F`` total force (the disc gets ``-F y_hat``, the line/plane
    ``y = centre_y - a`` gets ``+F y_hat``).  Only non-rattlers are loaded.  ValueError if
    the disc or the line holds no grain or they overlap.
    """
    pos = np.asarray(packing.positions, dtype=float)
    n, dim = pos.shape
    disp, y_period, _, _ = periodic_geometry(packing)
    c = np.asarray(centre, dtype=float)
    if c.shape != (dim,):
        raise ValueError(f"centre must have shape ({dim},), got {c.shape}")
    if not np.isfinite(F):
        raise ValueError(f"F must be finite, got {F!r}")
    if not (r0 > 0 and a > 0):
        raise ValueError(f"r0 and a must be > 0, got r0={r0!r}, a={a!r}")
    live = ~np.asarray(packing.rattler, dtype=bool)
    rel = disp(pos, c)
    disc = np.nonzero(live & (np.linalg.norm(rel, axis=1) <= r0))[0]
    dy_line = minimum_image(pos[:, 1] - (c[1] - a), y_period)
    line = np.nonzero(live & (np.abs(dy_line) < np.asarray(packing.radii)))[0]
    if disc.size == 0:
        raise ValueError(f"no non-rattler grain within r0={r0} of centre {c}")
    if line.size == 0:
        raise ValueError(f"no non-rattler grain crosses the line y = {c[1] - a}")
    if np.intersect1d(disc, line).size:
        raise ValueError(
            f"the disc (r0={r0}) and the compensating line (a={a}) share grains; "
            "increase a or decrease r0"
        )
    f = np.zeros((n, dim))
    f[disc, 1] = -F / disc.size
    f[line, 1] = F / line.size
    f[line[-1], 1] -= f[:, 1].sum()  # exact balance up to one rounding
    return f, disc, line


def periodic_geometry(packing: Packing):
    """The protocol's periodic geometry for ``packing``: ``(displacement(a, b) -> minimum
    image a - b [.., d], y period of the compensating line / plane, nominal centre [d],
    largest map half-width)``.

    Cube of side L: ``L``, the box centre, ``L / 2``.  A general
    :class:`~vctg_sim.packing.cell.Cell` needs lattice planes ``y = const`` (every cell vector but
    the second has zero y component, e.g. simple shear of x by y); the y period is then
    ``h_yy``, the centre ``h (1/2, ..)`` and the half-width that of the largest centred
    cube inside the minimum-image domain ``|h^-1 r|_k <= 1/2``, ``1 / (2 max_k
    |row k of h^-1|_1)``.
    """
    if packing.cell is None:
        L = float(packing.box)
        return (lambda a, b: displacement(a, b, L)), L, np.full(packing.dim, L / 2), L / 2
    cell = packing.space
    check_cell_matrix(cell.h, packing.dim)  # y = const lattice planes for the line
    half = 0.5 / float(np.abs(cell.h_inv).sum(axis=1).max())
    return cell.displacement, float(cell.h[1, 1]), cell.lab(np.full(packing.dim, 0.5)), half


def contact_set(packing: Packing) -> set:
    """The contacts of ``packing`` as a set of ``(i, j)`` int pairs with ``i < j``."""
    c = np.sort(np.asarray(packing.contacts, dtype=np.int64).reshape(-1, 2), axis=1)
    return set(map(tuple, c))


class PointForceResponse(RunningMean):
    """Point-force response, averaged over disc centres and packings (freud style).

    Parameters (constructor; protocol defaults from :data:`vctg_theory.defaults.POINT_FORCE`):
    ``F`` (total force, eps/L, default 10), ``r0`` (0.05), ``a`` (0.45),
    ``n_grid`` (map cells per axis, even, default 32), ``extent`` (map half-width, default
    L/2), ``max_centres`` (None: every grain in the nominal disc), ``symmetrize`` (False),
    ``annulus`` ((0.075, 0.3)), ``n_theta`` (angular bins, even, default 24), ``centre``
    (nominal disc centre, default the box centre); the relaxation
    (:func:`~vctg_sim.packing.jammed.relax`):
    ``method`` ('cg'), ``ftol`` (default 1e-10; None: the packing's own -- measured: CG at
    N = 2048 stalls at a residual 1.6e-12, the rounding floor, so 1e-12 flags every
    relaxation as unconverged), ``max_iter`` (None: the minimiser's cap), ``skin`` (None:
    the Verlet default); ``skip_unconverged`` (True: a relaxation that did not converge is
    recorded but left out of the averages, with a warning).

    Data (``compute``): a ``Packing``.  Results: ``map``/``map_err`` ``[n_grid]*d + [n]``
    (Voigt response, mean / s.e. over packings), ``background`` (the field without force,
    same grid), ``coords``, ``angular()``, ``records`` (one dict per relaxation, with the
    warnings raised during it as ``"warnings"``: list of ``"Category: message"``),
    ``n_packings``, ``n_relaxations``, ``cell`` (the packings' cell matrix ``[d, d]``, None
    for the cube: :class:`vctg_theory.fit.ResponseData` puts the model's images on its lattice).
    """

    def __init__(
        self,
        F: float = 10.0,
        r0: float = POINT_FORCE["r0"],
        a: float = POINT_FORCE["a"],
        n_grid: int = POINT_FORCE["n_grid"],
        extent: float | None = None,
        max_centres: int | None = None,
        symmetrize: bool = False,
        annulus: tuple[float, float] = POINT_FORCE["annulus"],
        n_theta: int = POINT_FORCE["n_theta"],
        centre: ArrayLike | None = None,
        method: str = "cg",
        ftol: float | None = 1e-10,
        max_iter: int | None = None,
        skin: float | None = None,
        skip_unconverged: bool = True,
    ):
        if not np.isfinite(F):
            raise ValueError(f"F must be finite, got {F!r}")
        if int(n_grid) != n_grid or n_grid < 2 or n_grid % 2:
            raise ValueError(f"n_grid must be an even integer >= 2, got {n_grid!r}")
        if max_centres is not None and (int(max_centres) != max_centres or max_centres < 1):
            raise ValueError(f"max_centres must be a positive integer or None, got {max_centres!r}")
        #: the protocol's geometry (validated there; its box is set by the first packing)
        self.protocol = PointForceProtocol(r0=r0, a=a, annulus=tuple(annulus), n_theta=n_theta)
        r1, r2 = self.protocol.annulus
        if extent is not None and not extent > 0:
            raise ValueError(f"extent must be > 0, got {extent!r}")
        if method not in METHODS:
            raise ValueError(
                f"method must be one of {', '.join(map(repr, METHODS))}, got {method!r}"
            )
        if ftol is not None and not (np.isfinite(ftol) and ftol > 0):
            raise ValueError(f"ftol must be None or a finite number > 0, got {ftol!r}")
        if max_iter is not None and (
            isinstance(max_iter, bool) or int(max_iter) != max_iter or max_iter < 1
        ):
            raise ValueError(f"max_iter must be None or an integer >= 1, got {max_iter!r}")
        if skin is not None and not (np.isfinite(skin) and skin > 0):
            raise ValueError(f"skin must be None or a finite number > 0, got {skin!r}")
        self.F, self.r0, self.a = float(F), float(r0), float(a)
        self.n_grid, self.extent = int(n_grid), extent
        self.max_centres = None if max_centres is None else int(max_centres)
        self.symmetrize, self.annulus, self.n_theta = bool(symmetrize), (r1, r2), int(n_theta)
        self.centre = None if centre is None else np.asarray(centre, dtype=float)
        self.method, self.ftol = method, ftol
        self.max_iter = None if max_iter is None else int(max_iter)
        self.skin = None if skin is None else float(skin)
        self.skip_unconverged = bool(skip_unconverged)
        self.dim = None
        self.reset()

    def reset(self) -> Self:
        """Forget all accumulated packings and records; returns self."""
        super().reset()
        self.records = []
        self._L = None
        #: the packings' cell matrix ``[d, d]`` (None: the cube), for the model's image lattice
        self.cell = None
        return self

    # -- binning
    def _grid_sum(self, rel, sv):
        """Box average of Voigt stresses at relative positions onto the map grid."""
        dim, ng, ext = self.dim, self.n_grid, self._ext
        cell = np.floor((rel + ext) / (2 * ext) * ng).astype(int)
        ok = np.all((cell >= 0) & (cell < ng), axis=1)
        flat = np.ravel_multi_index(tuple(cell[ok].T), (ng,) * dim)
        w = sv[ok]
        out = np.stack(
            [np.bincount(flat, weights=w[:, k], minlength=ng**dim) for k in range(w.shape[1])], -1
        )
        return out.reshape((ng,) * dim + (w.shape[1],)) / (2 * ext / ng) ** dim

    def _sector_sum(self, rel, sv):
        r = np.linalg.norm(rel, axis=1)
        r1, r2 = self.annulus
        ok = (r >= r1) & (r <= r2)
        if self.dim == 2:
            th = np.arctan2(rel[ok, 1], rel[ok, 0])
            edges = self._theta_edges
            vol = np.diff(edges) * (r2**2 - r1**2) / 2
        else:
            th = np.arccos(np.clip(rel[ok, 1] / r[ok], -1, 1))
            edges = self._theta_edges
            vol = (2 * np.pi / 3) * (r2**3 - r1**3) * -np.diff(np.cos(edges))
        ib = np.clip(np.searchsorted(edges, th, side="left") - 1, 0, self.n_theta - 1)
        out = np.stack(
            [
                np.bincount(ib, weights=sv[ok, k], minlength=self.n_theta)
                for k in range(sv.shape[1])
            ],
            -1,
        )
        return out / vol[:, None]

    def _fields(self, pos, sig, c):
        rel = self._disp(pos, c)
        sv = stress_to_voigt(np.asarray(sig, dtype=float))
        m, a = self._grid_sum(rel, sv), self._sector_sum(rel, sv)
        if self.symmetrize:
            # mirror the binned fields (not the grains), so that grains on a cell edge
            # (the centre grain) are mirrored exactly: cell i -> n_grid - 1 - i along x
            s = mirror_signs(self.dim)
            m = 0.5 * (m + m[::-1] * s)
            if self.dim == 2:  # theta -> pi - theta: bin i -> (n/2 - 1 - i) mod n
                j = (self.n_theta // 2 - 1 - np.arange(self.n_theta)) % self.n_theta
                a = 0.5 * (a + a[j] * s)
            else:  # polar angle from +y is invariant under x -> -x
                a = 0.5 * (a + a * s)
        return m, a

    # -- data
    def centres_for(self, packing: Packing) -> IntArray:
        """Indices of the grains used as disc centres for ``packing`` (closest first)."""
        disp, _, middle, _ = periodic_geometry(packing)
        c0 = middle if self.centre is None else self.centre
        if c0.shape != (packing.dim,):
            raise ValueError(f"centre must have shape ({packing.dim},), got {c0.shape}")
        d = np.linalg.norm(disp(packing.positions, c0), axis=1)
        idx = np.nonzero(~np.asarray(packing.rattler, bool) & (d <= self.r0))[0]
        idx = idx[np.argsort(d[idx], kind="stable")]
        if idx.size == 0:  # small 3D packings: fall back to the nearest non-rattler
            live = np.nonzero(~np.asarray(packing.rattler, bool))[0]
            if live.size == 0:
                raise ValueError("packing has no non-rattler grains")
            idx = live[[np.argmin(d[live])]]
        return idx if self.max_centres is None else idx[: self.max_centres]

    def compute(
        self,
        packing: Packing,
        reset: bool = False,
        relax_fn: Callable[..., Packing] | None = None,
    ) -> Self:
        """Measure the response of one packing (all its disc centres); returns self.

        ``relax_fn`` (default :func:`vctg_sim.packing.jammed.relax`) is called as
        ``relax_fn(packing, external_force=..., method=..., ftol=..., max_iter=...,
        skin=...)`` and must return a ``Packing``.  Warnings raised during a relaxation are
        recorded in its record (``"warnings"``), not passed on; the "did not converge;
        left out" warning of ``skip_unconverged`` is passed on.
        """
        if not isinstance(packing, Packing):
            raise ValueError(f"packing must be a Packing, got {type(packing).__name__}")
        if reset:
            self.reset()
        if relax_fn is None:
            relax_fn = relax
        dim, L = int(packing.dim), float(packing.box)
        if self.dim is None:
            self.dim = dim
        elif dim != self.dim:
            raise ValueError(f"packing has dim {dim} but earlier packings had dim {self.dim}")
        disp, _, _, half = periodic_geometry(packing)
        # the box side identifies the cube; a general cell is identified by its matrix
        key = L if packing.cell is None else tuple(np.ravel(packing.cell).tolist())
        if self._L is None:
            if packing.cell is not None:
                if self.extent is not None and self.extent > half:
                    raise ValueError(
                        f"extent {self.extent} exceeds {half:.4g}, the largest map "
                        "half-width inside this cell's minimum-image domain"
                    )
                if self.annulus[1] >= packing.space.max_cutoff:
                    raise ValueError(
                        f"annulus outer radius {self.annulus[1]} >= the cell's "
                        f"minimum-image bound {packing.space.max_cutoff:.4g}"
                    )
            self._L, self._disp = key, disp
            self.cell = None if packing.cell is None else np.array(packing.cell, dtype=np.float64)
            self._ext = half if self.extent is None else float(self.extent)
            self.protocol = replace(self.protocol, box=L)
            self._theta_edges = self.protocol.sector_edges(dim)
        elif key != self._L:
            raise ValueError(f"packing box {key} differs from earlier packings' box {self._L}")
        pos0 = np.asarray(packing.positions, dtype=float)
        base_contacts = contact_set(packing)
        rat0 = np.asarray(packing.rattler, bool)
        maps, angs, bgs = [], [], []
        for g in self.centres_for(packing):
            c = pos0[g].copy()
            f_ext, disc, line = point_force(packing, c, self.F, self.r0, self.a)
            with WarningLog() as log:
                new = relax_fn(
                    packing,
                    external_force=f_ext,
                    method=self.method,
                    ftol=self.ftol,
                    max_iter=self.max_iter,
                    skin=self.skin,
                )
            if not isinstance(new, Packing):
                raise TypeError(f"relax_fn must return a Packing, got {type(new).__name__}")
            cs = contact_set(new)
            rec = {
                "seed": packing.seed,
                "centre_grain": int(g),
                "n_disc": int(disc.size),
                "n_line": int(line.size),
                "total_external_force": f_ext.sum(axis=0).tolist(),
                "converged": bool(new.converged),
                "reason": str(new.reason),
                "force_residual": float(new.force_residual),
                "n_iter": int(new.n_iter),
                "contacts_broken": len(base_contacts - cs),
                "contacts_made": len(cs - base_contacts),
                "rattlers_changed": int(np.sum(np.asarray(new.rattler, bool) != rat0)),
                "used": True,
                "warnings": log.lines,
            }
            if not rec["converged"] and self.skip_unconverged:
                rec["used"] = False
                warnings.warn(
                    f"relax did not converge (seed {rec['seed']}, centre grain {g}: "
                    f"{rec['reason']}, residual {rec['force_residual']:.3g}); left out",
                    stacklevel=2,
                )
            self.records.append(rec)
            if not rec["used"]:
                continue
            # Lagrangian binning: each grain enters at its unperturbed position, so a grain
            # displaced across a cell edge does not show up as a spurious jump.
            m1, a1 = self._fields(pos0, np.asarray(new.grain_stress) - packing.grain_stress, c)
            m0, _ = self._fields(pos0, packing.grain_stress, c)
            maps.append(m1)
            angs.append(a1)
            bgs.append(m0)
        if maps:
            self._add(map=np.mean(maps, 0), ang=np.mean(angs, 0), bg=np.mean(bgs, 0))
        return self

    # -- results
    @property
    def n_relaxations(self) -> int:
        return len(self.records)

    @property
    def labels(self) -> tuple[str, ...]:
        return voigt_labels(self.dim)

    @property
    def coords(self) -> FloatArray:
        """Cell centres ``[n_grid]`` (same on every axis), relative to the force centre."""
        self._require()
        h = 2 * self._ext / self.n_grid
        return -self._ext + h * (np.arange(self.n_grid) + 0.5)

    @property
    def map(self) -> np.ndarray:
        return self._mean("map")

    @property
    def map_err(self) -> np.ndarray:
        return self._sem("map")

    @property
    def background(self) -> np.ndarray:
        """Mean field without the force on the same grid (the paper's panel (a))."""
        return self._mean("bg")

    def angular(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``(theta_centres [n_theta], response [n_theta, n], err [n_theta, n])``: sector box
        averages on the annulus (integrate over r: multiply by the annulus width measure)."""
        e = self._theta_edges
        return 0.5 * (e[1:] + e[:-1]), self._mean("ang"), self._sem("ang")

    def summary(self) -> dict:
        """Counts over all relaxations: total, unconverged, contacts broken/made, and the
        warnings of all relaxations (``"warnings"``: deduplicated lines with counts)."""
        r = self.records
        log = WarningLog()
        for x in r:
            log.update(x["warnings"])
        return {
            "relaxations": len(r),
            "unconverged": sum(not x["converged"] for x in r),
            "used": sum(x["used"] for x in r),
            "contacts_broken": sum(x["contacts_broken"] for x in r),
            "contacts_made": sum(x["contacts_made"] for x in r),
            "max_force_residual": max((x["force_residual"] for x in r), default=np.nan),
            "n_voigt": voigt_size(self.dim) if self.dim else None,
            "warnings": log.lines,
        }


def nominal_centres(space: float | Cell, k: int, dim: int | None = None) -> FloatArray:
    """``k`` force centres ``[k, d]`` spread over a periodic geometry: the lab points
    ``h (1/2 + j / m)`` of an ``m^d >= k`` grid in reduced coordinates (mod 1), the cell's
    centre first.  ``space``: a :class:`~vctg_sim.packing.cell.Cell` (its matrix ``h``, a
    sheared cell too), or the cube's side ``box`` with ``dim`` (``h = box I``) -- what
    :attr:`Packing.space <vctg_sim.packing.jammed.Packing.space>` gives; lengths in ``L``."""
    if k < 1:
        raise ValueError(f"k must be >= 1 centres, got {k}")
    if hasattr(space, "h"):
        h = np.asarray(space.h, dtype=np.float64)
    elif dim is None:
        raise ValueError("nominal_centres: a cube's side needs dim (the packing's dimension)")
    else:
        h = float(space) * np.eye(dim)
    d = h.shape[0]
    m = math.ceil(k ** (1.0 / d) - 1e-9)
    g = np.stack(np.meshgrid(*[np.arange(m)] * d, indexing="ij"), -1).reshape(-1, d)[:k]
    return np.mod(0.5 + g / m, 1.0) @ h.T


def centred_responses(packing: Packing, k: int, force: float = POINT_FORCE["force"]) -> dict:
    """The point-force response of ``packing`` at its ``k`` :func:`nominal_centres`, one
    centre at a time, per unit force: the force is ``force`` times the mean contact force.

    Returns ``{"ang" [k_ok, n_theta, n] (the angular responses per unit force of the
    centres whose relaxation converged), "theta" [n_theta] (rad), "records" (every centre's
    relaxation record), "F" (the force applied, eps / L), "protocol", "time_s", "warnings"
    (counts)}``; an unconverged centre is recorded and left out of ``ang``."""
    F = force * float(np.linalg.norm(packing.contact_forces, axis=1).mean())
    angs, recs = [], []
    protocol = None
    t = time.perf_counter()
    with WarningLog() as log:
        for c in nominal_centres(packing.space, k, packing.dim):
            r = PointForceResponse(F=F, centre=c, max_centres=1).compute(packing)
            protocol = r.protocol
            recs.extend(r.records)
            if r.n_packings:
                angs.append(r.angular()[1] / F)
    protocol = protocol if protocol is not None else PointForceResponse().protocol
    return {
        "ang": np.array(angs),
        "theta": protocol.sector_centres(packing.dim),
        "records": recs,
        "F": F,
        "protocol": protocol,
        "time_s": time.perf_counter() - t,
        "warnings": log.counts,
        "warning_lines": log.lines,
    }
