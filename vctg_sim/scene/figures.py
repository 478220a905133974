"""Figures of a scene run (matplotlib, Agg backend): measured vs theory, ready to publish.

Every panel has labelled axes with units, every colour-mapped panel a colour bar beside it
(measured and theory of one component share one scale, and so one bar, right of the pair),
text is >= 8 pt at the saved size, and the panels sit at fixed positions
(:mod:`vctg_sim.scene.figure_style`).  A quantity whose plotted values are all >= 0 is
drawn with a sequential map from 0, a signed one with a diverging map and symmetric limits.
A component that vanishes by symmetry on the plane a 3D figure would show is shown on a
coordinate plane where it does not vanish; one that vanishes on the whole lattice for the
fitted class is marked "zero by symmetry" (no colour map).  Legends sit below the panels,
angles are ticked in multiples of pi; palettes are colour-blind safe.

Units (``L = 1`` box side, ``eps = 1`` energy): ``q`` in ``2 pi / L`` (the lattice index),
positions in ``L`` (the small-grain diameter ``d_s`` is quoted), ``C(q)`` in ``eps^2``
(:mod:`vctg_sim.observables.stress_correlation`), real-space ``C(r)`` in ``eps^2 / L^d``,
response per unit force in ``1 / L^(d-1)``, background stress in ``eps / L^d``.

Each ``fig_*(scene, data, fitres, path)`` writes one figure (``path=None``: returns the open
``Figure``); :func:`scene_figures` writes, as the scene's measurements allow (evaluating
each theory value the figures share once):

* ``pinch_points.png`` -- ``C_ab(q)`` on the q lattice (``|q| <= q_max``), measured vs
  theory of the selected class, every Voigt component pair (3D: a plane through ``q = 0``);
* ``angular_profiles.png`` (2D) -- angular profiles (mean over the lattice points of each
  bin) with standard errors over packings, vs every fitted class averaged over the same
  lattice points;
* ``hammer.png`` (3D) -- Hammer projections of all 21 correlators over the directions of
  ``q`` with a graticule (key: poles and meridians): measured as one dot per lattice
  direction, theory as the smooth map of the selected class;
* ``real_space.png`` -- real-space correlation maps (the inverse lattice transform of ``C``
  over ``|q| <= q_max`` with a Hann taper), zoomed on the central correlation, measured vs
  theory (3D: a plane through ``r = 0``);
* ``response_maps.png`` -- background stress, measured and theory response per unit force
  per component (3D: a plane through the force centre), force disc and counter-force line
  marked; the colour limits leave out the cells of the forced grains;
* ``response_angular.png`` -- angular response on the annulus with error bars vs every
  fitted class and isotropic references for several Poisson-like ratios ``nu``;
* ``ensemble.png`` -- per-packing phi, z - z_iso and pressure;
* ``mechanics.png`` -- when the scene measures ``"hessian"``: mechanical ``nu``, ``G/B`` per
  packing beside the emergent ones, cell stability (:mod:`vctg_sim.scene.figures_mechanics`).
"""

from __future__ import annotations

from math import gcd
from pathlib import Path

import numpy as np

from vctg_sim.ensemble.workers import WorkerPool
from vctg_sim.observables.stress_correlation import hammer
from vctg_sim.packing.jammed import bidisperse_radii
from vctg_sim.scene.figure_style import (
    DIVERGING,
    FONT,
    OKABE_ITO,
    SEQUENTIAL,
    attach_colourbar,
    colour_scale,
    drawing,
    legend_below,
    line_grid,
    map_grid,
    panel_title,
    pyplot,
    save,
    style_axes,
    warm_up,
    zero_panel,
)
from vctg_sim.scene.figures_mechanics import fig_mechanics
from vctg_sim.scene.measure import theory_bins
from vctg_theory.fit import ClassSpec
from vctg_theory.pointforce import PointForceModel
from vctg_theory.voigt import voigt_labels

__all__ = [
    "scene_figures",
    "lattice_image",
    "real_space_from_lattice",
    "real_space_plane",
    "hann_taper",
    "hammer_inverse",
    "FIGURE_NAMES",
    "remove_stale_figures",
    "fig_ensemble",
    "fig_pinch_points",
    "fig_angular",
    "fig_hammer",
    "fig_real_space",
    "fig_response_maps",
    "fig_response_angular",
    "OKABE_ITO",
    "DIVERGING",
    "SEQUENTIAL",
    "NU_REFERENCES",
    "ZERO_NOTE",
]

#: every file name a scene run can write into ``figures/`` (and so may remove on a rerun)
FIGURE_NAMES = (
    "ensemble.png",
    "pinch_points.png",
    "angular_profiles.png",
    "hammer.png",
    "real_space.png",
    "response_maps.png",
    "response_angular.png",
    "mechanics.png",
    "stress_strain.png",
)
#: the note of a panel whose theory vanishes identically (no colour map is drawn)
ZERO_NOTE = "zero by symmetry"
#: Poisson-like ratios of the isotropic reference curves of the angular response
NU_REFERENCES = (0.0, 0.25, 0.38, 0.5 - 1e-3)
#: relative size below which a theory slice counts as zero (rounding of the kernels)
_ZERO_REL = 1e-9
_AXIS_NAMES = "xyz"
_PI_TICKS = {
    (-np.pi, np.pi): (
        [-np.pi, -np.pi / 2, 0, np.pi / 2, np.pi],
        [r"$-\pi$", r"$-\pi/2$", "0", r"$\pi/2$", r"$\pi$"],
    ),
    (0.0, np.pi): (
        [0, np.pi / 4, np.pi / 2, 3 * np.pi / 4, np.pi],
        ["0", r"$\pi/4$", r"$\pi/2$", r"$3\pi/4$", r"$\pi$"],
    ),
}


def _pairs(n):
    return [(a, b) for a in range(n) for b in range(a, n)]


def _clabel(labels, a, b, arg=""):
    return f"$C_{{{labels[a]}{labels[b]}}}{arg}$"


def _pi_ticks(ax, lo, hi, axis="x"):
    ticks, names = _PI_TICKS[(lo, hi)]
    (ax.set_xticks if axis == "x" else ax.set_yticks)(ticks, names)


def _small_diameter(scene) -> float:
    """Small-grain diameter ``d_s`` (units of L) of the scene's packings."""
    return 2.0 * float(bidisperse_radii(scene.dim, scene.n, scene.phi_nominal)[0])


def _n_packings(data) -> int:
    return int(np.asarray(data["packing_phi"]).size)


def lattice_image(q_n, values, plane_axis=None):
    """Place lattice values ``[nq]`` on a 2D image indexed by the integer vectors ``q_n``.

    3D: keep the points with ``n[plane_axis] == 0`` (default z).  Returns ``(img, M)``
    with ``img[i, j]`` at ``n_a = i - M``, ``n_b = j - M`` (``a < b`` the two other axes;
    NaN where no lattice point)."""
    q_n = np.asarray(q_n)
    v = np.asarray(values)
    if q_n.shape[1] == 3:
        ax = 2 if plane_axis is None else plane_axis
        keep = q_n[:, ax] == 0
        q_n, v = np.delete(q_n[keep], ax, axis=1), v[keep]
    M = int(np.abs(q_n).max())
    img = np.full((2 * M + 1, 2 * M + 1), np.nan)
    img[q_n[:, 0] + M, q_n[:, 1] + M] = v
    return img, M


def real_space_from_lattice(q_n, C, L=1.0, n_grid=None):
    """Same transform as ``StressCorrelation.real_space``: ``(1/V) sum_q C(q) e^{-i q.r}``
    on a periodic grid; ``C [nq, n, n]``.  Returns ``(coords [n_grid], value [g]*d + [n, n])``."""
    q_n = np.asarray(q_n)
    dim = q_n.shape[1]
    M = int(np.abs(q_n).max())
    if n_grid is None:
        n_grid = int(2 ** np.ceil(np.log2(2 * M + 1)))
    A = np.zeros((n_grid,) * dim + C.shape[1:], dtype=complex)
    A[tuple((q_n % n_grid).T)] = C
    axes = tuple(range(dim))
    val = np.fft.fftshift(np.fft.fftn(A, axes=axes), axes=axes).real / L**dim
    return (np.arange(n_grid) - n_grid // 2) * (L / n_grid), val


def hann_taper(q, q_max):
    """Hann window ``cos^2(pi |q| / (2 q_max))`` of the lattice points ``q [nq, d]`` (1/L):
    1 at ``q = 0``, 0 with zero slope at ``|q| = q_max`` (no ringing from a sharp cutoff)."""
    x = np.clip(np.linalg.norm(np.asarray(q, float), axis=1) / q_max, 0.0, 1.0)
    return np.cos(0.5 * np.pi * x) ** 2


def real_space_plane(q_n, C, coords, plane_axis=None, L=1.0):
    """``(1/V) sum_q C(q) e^{-i q.r}`` on the plane ``r[plane_axis] = 0`` (3D; 2D: the
    plane), at the points ``coords [g]`` (units of L) on each of its two axes.

    ``C [nq, ...]`` on the integer lattice ``q_n [nq, d]`` (``q = 2 pi n / L``).  A plane
    through ``r = 0`` is the 2D transform of the lattice summed along ``plane_axis``, so the
    3D volume is never formed.  Returns ``[g, g, ...]`` (real part; real for ``C(-q) =
    C(q)``), first index the lower of the two in-plane axes."""
    q_n = np.asarray(q_n, int)
    C = np.asarray(C)
    dim = q_n.shape[1]
    if dim == 3:
        ax = 2 if plane_axis is None else plane_axis
        q_n = np.delete(q_n, ax, axis=1)
    M = int(np.abs(q_n).max())
    A = np.zeros((2 * M + 1, 2 * M + 1) + C.shape[1:], complex)
    np.add.at(A, (q_n[:, 0] + M, q_n[:, 1] + M), C)
    k = 2 * np.pi / L * np.arange(-M, M + 1)
    E = np.exp(-1j * k[:, None] * np.asarray(coords, float)[None, :])  # [2M+1, g]
    out = np.tensordot(E, np.tensordot(E, A, axes=([0], [1])), axes=([0], [1]))  # [g_a, g_b]
    return out.real / L**dim


def hammer_inverse(x, y):
    """Inverse of :func:`vctg_sim.observables.stress_correlation.hammer`: ``(theta, phi,
    inside)`` of the projected points ``(x, y)``; ``inside`` False outside the ellipse
    ``(x / 2 sqrt2)^2 + (y / sqrt2)^2 <= 1`` (there theta, phi are NaN)."""
    x, y = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
    inside = (x / (2 * np.sqrt(2))) ** 2 + (y / np.sqrt(2)) ** 2 <= 1.0
    z = np.sqrt(np.clip(1.0 - (x / 4) ** 2 - (y / 2) ** 2, 0.0, None))
    phi = 2 * np.arctan2(z * x, 2 * (2 * z**2 - 1))
    theta = np.arcsin(np.clip(z * y, -1.0, 1.0)) + np.pi / 2
    return np.where(inside, theta, np.nan), np.where(inside, phi, np.nan), inside


def _fit_spec(fit, dim):
    """``(ClassSpec, fit-coordinate parameters)`` of one entry of ``fit.json``'s ``fits``."""
    spec = ClassSpec(
        fit["base_class"], dim, fit["rotated"], fit.get("screened", False)
    )  # absent: older fit.json
    return spec, {k: p["value"] for k, p in fit["params"].items()}


def _response_map(rt, spec, p, coords):
    """Theory response map per unit force ``[g]*d + [n]``: the fit model's
    ``sigma(q) = G(q) f(q)`` on its lattice (:class:`PointForceModel` ``rt``), transformed
    back and averaged over the map cells (centres ``coords [g]``, same per axis)."""
    d, L = rt.dim, rt.protocol.box
    k = 2 * np.pi / L
    sq = rt.fourier_stress(lambda q: spec.green(q, p))  # [nq, n]
    nv = np.rint(rt.q / k).astype(int)
    n_max = int(np.abs(nv).max())
    full = np.zeros((2 * n_max + 1,) * d + (sq.shape[1],), complex)
    full[tuple((nv + n_max).T)] = sq
    full[tuple((n_max - nv).T)] = sq.conj()  # the model holds half the lattice (real field)
    k1 = k * np.arange(-n_max, n_max + 1)
    h = coords[1] - coords[0]
    E = np.exp(-1j * k1[:, None] * coords[None, :]) * np.sinc(k1 * h / (2 * np.pi))[:, None]
    out = full
    for _ in range(d):  # contract one lattice axis per pass; the cell axis goes last
        out = np.tensordot(out, E, axes=([0], [0]))
    return np.moveaxis(out, 0, -1).real / rt.V


class _Theory:
    """The theory values the figures of one scene share, each evaluated once: the fitted
    classes' correlators on the measured lattice, their bin means, the point-force model
    (its construction dominates the response figures) and its responses."""

    def __init__(self, scene, data, fitres):
        self.scene, self.data, self.fitres, self.dim = scene, data, fitres, scene.dim
        self._memo = {}

    def _get(self, key, make):
        if key not in self._memo:
            self._memo[key] = make()
        return self._memo[key]

    def spec(self, cls):
        return self._get(("spec", cls), lambda: _fit_spec(self.fitres["fits"][cls], self.dim))

    def lattice(self, cls):
        """``C [nq, n, n]`` of class ``cls`` at the measured lattice ``data["q"]``."""

        def make():
            spec, p = self.spec(cls)
            return spec.correlator(self.data["q"], p)

        return self._get(("lattice", cls), make)

    def bins(self, cls):
        """The correlator averaged over the lattice points of each angular bin."""

        def make():
            d, C = self.data, self.lattice(cls)
            return theory_bins(
                None, {}, d["q"], d["ang_bin"], d["ang_theta"].size, kernel=lambda q: C
            )

        return self._get(("bins", cls), make)

    def model(self):
        return self._get("pfm", lambda: PointForceModel(self.scene.protocol, self.dim))

    def response(self, spec, p, key):
        return self._get(("resp", key), lambda: self.model().response(lambda q: spec.green(q, p)))

    def response_map(self, cls):
        def make():
            spec, p = self.spec(cls)
            return _response_map(self.model(), spec, p, np.asarray(self.data["resp_coords"], float))

        return self._get(("resp_map", cls), make)


def _theory(theory, scene, data, fitres):
    return theory if theory is not None else _Theory(scene, data, fitres)


def _plane_choice(slices, whole):
    """Index of the first of ``slices`` (theory values on candidate planes, preferred first)
    that does not vanish, and whether the component vanishes on the whole lattice
    (``whole``: its values there).  ``(index, zero)``; ``zero`` True: index 0."""
    scale = float(np.nanmax(np.abs(whole))) if np.size(whole) else 0.0
    ref = max(scale, 1e-300)
    if scale <= _ZERO_REL * ref or not np.isfinite(scale):
        return 0, True
    for k, s in enumerate(slices):
        if float(np.nanmax(np.abs(s))) > 1e-6 * scale:
            return k, False
    return int(np.argmax([np.nanmax(np.abs(s)) for s in slices])), False


def _plane_axes(dim, held):
    """``(in-plane axis names (a, b), held axis name or None)`` of a slice."""
    if dim == 2:
        return ("x", "y"), None
    a, b = (i for i in range(3) if i != held)
    return (_AXIS_NAMES[a], _AXIS_NAMES[b]), _AXIS_NAMES[held]


def _map_panel(ax, img, ext, scale, title, xlab, ylab, label_y=True):
    im = ax.imshow(img.T, origin="lower", extent=ext, interpolation="nearest", **scale.kwargs())
    panel_title(ax, title)
    ax.set_xlabel(xlab)
    if label_y:
        ax.set_ylabel(ylab)
    else:  # beside the panel whose y axis (label, ticks) it shares
        ax.set_yticks([])
    style_axes(ax)
    return im


def _zero_theory(ax, cls):
    zero_panel(ax, f"{ZERO_NOTE}\n({cls})")
    ax.tick_params(left=False, bottom=False, labelleft=False, labelbottom=False)


def _lattice_ticks(M):
    step = max(1, int(np.ceil(M / 2)))
    return np.arange(-(M // step) * step, M + 1, step)


# ----------------------------------------------------------------------------- figures
def fig_pinch_points(scene, data, fitres, path=None, theory=None):
    th = _theory(theory, scene, data, fitres)
    dim, n = scene.dim, 3 if scene.dim == 2 else 6
    labels = voigt_labels(dim)
    sel = fitres["selected"]
    Cth = th.lattice(sel)
    pairs = _pairs(n)
    planes = (2, 1, 0) if dim == 3 else (None,)
    plane_txt = (
        "; each component on a plane through q = 0 where it does not vanish by symmetry: "
        "q_z = 0, else q_y = 0, else q_x = 0 (headers)"
        if dim == 3
        else ""
    )
    caption = (
        f"Pinch points: C(q) on the q lattice, |q| ≤ {scene.q_max:.3g}/L, "
        f"{_n_packings(data)} packings, N = {scene.n}; measured beside the theory of the "
        f"selected class ({sel}). One colour scale per component: sequential from 0 where "
        "every value is ≥ 0, diverging and symmetric where values are signed; grey: no "
        "lattice point (q = 0, |q| > q_max)" + plane_txt
    )
    panel = 1.6 if dim == 2 else 1.45
    sheet, cells = map_grid(len(pairs), 3, panel, panel, caption)
    for k, (a, b) in enumerate(pairs):
        views = [lattice_image(data["q_n"], Cth[:, a, b], pa) for pa in planes]
        pick, zero = _plane_choice([v[0] for v in views], Cth[:, a, b])
        held = planes[pick]
        im_t, M = views[pick]
        im_m, _ = lattice_image(data["q_n"], data["C"][:, a, b], held)
        (xa, ya), hn = _plane_axes(dim, held)
        scale = colour_scale(im_m) if zero else colour_scale(im_m, im_t)
        ext = [-(M + 0.5), M + 0.5] * 2
        ax_m, ax_t = cells[k]["axes"]
        head = _clabel(labels, a, b) + (f" on $q_{hn} = 0$" if hn else "")
        sheet.text(*cells[k]["header"], head, ha="center", va="bottom", fontsize=FONT["header"])
        xl, yl = rf"$q_{xa}$ ($2\pi/L$)", rf"$q_{ya}$ ($2\pi/L$)"
        im = _map_panel(ax_m, im_m, ext, scale, "measured", xl, yl)
        if zero:
            _zero_theory(ax_t, sel)
        else:
            _map_panel(ax_t, im_t, ext, scale, f"theory: {sel}", xl, yl, label_y=False)
        t = _lattice_ticks(M)
        ax_m.set_xticks(t)
        ax_m.set_yticks(t)
        if not zero:
            ax_t.set_xticks(t)
        attach_colourbar(sheet, im, cells[k]["cax"], r"$C$ ($\varepsilon^2$)", scale.extend)
    return save(sheet.fig, path)


def fig_angular(scene, data, fitres, path=None, theory=None):
    th = _theory(theory, scene, data, fitres)
    labels = voigt_labels(2)
    ang_t = data["ang_theta"]
    sel = fitres["selected"]
    curves = {cls: th.bins(cls) for cls in fitres["fits"]}
    caption = (
        f"Angular profiles: mean of C(q) over the lattice points (|q| ≤ {scene.q_max:.3g}/L) "
        f"of each of {ang_t.size} angular bins (gaps: bins without a lattice point) ± s.e. "
        f"over {_n_packings(data)} packings; every fitted class averaged over the same points"
    )
    legend_rows = int(np.ceil((len(curves) + 1) / 4))
    sheet, axs = line_grid(2, 3, 3.3, 2.3, caption, legend_rows=legend_rows)
    for k, (a, b) in enumerate(_pairs(3)):
        ax = axs[k // 3][k % 3]
        ax.axhline(0, color="0.75", lw=0.6)
        ax.errorbar(
            ang_t,
            data["ang"][:, a, b],
            yerr=data["ang_err"][:, a, b],
            fmt="o",
            ms=3,
            color=OKABE_ITO[0],
            lw=0.8,
            capsize=1.5,
            label="measured ± s.e. over packings",
        )
        for j, (cls, C) in enumerate(curves.items()):
            ax.plot(
                ang_t,
                C[:, a, b],
                "-" if cls == sel else "--",
                lw=1.6 if cls == sel else 1.1,
                color=OKABE_ITO[1 + j % 7],
                label=cls + (" (selected)" if cls == sel else ""),
            )
        panel_title(ax, _clabel(labels, a, b))
        ax.set_xlabel(r"direction of $\mathbf{q}$, $\theta = \mathrm{atan2}(q_y, q_x)$")
        ax.set_ylabel(f"{_clabel(labels, a, b)}, bin mean ($\\varepsilon^2$)")
        _pi_ticks(ax, -np.pi, np.pi)
        ax.set_xlim(-np.pi, np.pi)
        style_axes(ax)
    handles, names = axs[0][0].get_legend_handles_labels()
    legend_below(sheet, handles, names, ncol=4)
    return save(sheet.fig, path)


def _lattice_directions(q_n, values):
    """Mean of ``values [nq, ...]`` per lattice direction, ``+q`` and ``-q`` together
    (C(-q) = C(q) for real fields): ``(theta [m], phi [m], mean [m, ...])`` with both
    members of each antipodal pair listed (so the dots cover the whole sphere)."""
    groups = {}
    for i, v in enumerate(np.asarray(q_n, int)):
        g = gcd(gcd(int(v[0]), int(v[1])), int(v[2]))
        u = tuple(int(x) // g for x in v)
        key = max(u, tuple(-x for x in u))
        groups.setdefault(key, []).append(i)
    dirs, means = [], []
    for key, idx in groups.items():
        m = np.mean(values[idx], axis=0)
        for s in (1, -1):
            dirs.append(np.array(key, float) * s)
            means.append(m)
    d = np.array(dirs)
    d /= np.linalg.norm(d, axis=1)[:, None]
    return np.arccos(np.clip(d[:, 2], -1, 1)), np.arctan2(d[:, 1], d[:, 0]), np.array(means)


#: graticule of the Hammer maps: meridians (azimuth phi) and parallels (polar angle theta)
_MERIDIANS = (-np.pi / 2, 0.0, np.pi / 2)
_PARALLELS = (np.pi / 4, np.pi / 2, 3 * np.pi / 4)
_HX, _HY = 2 * np.sqrt(2), np.sqrt(2)


def _graticule():
    """``(x, y)`` of the graticule and the outline as one NaN-separated polyline."""
    t = np.linspace(0, np.pi, 61)
    f = np.linspace(-np.pi, np.pi, 121)
    parts = [hammer(t, np.full_like(t, m)) for m in _MERIDIANS]
    parts += [hammer(np.full_like(f, p), f) for p in _PARALLELS]
    parts += [hammer(t, np.full_like(t, s * np.pi)) for s in (1, -1)]  # the outline
    xs = np.concatenate([np.r_[x, np.nan] for x, _ in parts])
    ys = np.concatenate([np.r_[y, np.nan] for _, y in parts])
    return xs, ys


def _hammer_place(rect):
    """``(scale, x centre, y centre)`` mapping Hammer coordinates into the panel ``rect``
    (inches on the canvas, y downwards)."""
    left, top, w, h = rect
    return 0.5 * w / (_HX * 1.02), left + w / 2, top + h / 2


def _on_canvas(rect, x, y):
    s, cx, cy = _hammer_place(rect)
    return cx + s * np.asarray(x), cy - s * np.asarray(y)


def _hammer_key(sheet, grat):
    """The labelled graticule: poles, the axes where the meridians cross the equator, the
    polar angles of the parallels."""
    left, top, w, h = sheet.key
    rect = (left + 0.2, top + 0.3, w - 0.4, (w - 0.4) / 2)
    ax = sheet.canvas
    ax.plot(*_on_canvas(rect, *grat), color="0.3", lw=0.45)
    s, cx, cy = _hammer_place(rect)
    ax.text(cx, top + 0.02, "key: directions of q", ha="center", va="top", fontsize=FONT["title"])
    kw = {"fontsize": FONT["tick"], "ha": "center"}
    for phi, name in ((0.0, "+x"), (np.pi / 2, "+y"), (-np.pi / 2, "−y")):
        x, y = _on_canvas(rect, *hammer(np.pi / 2, phi))
        ax.text(x, y - 0.03, name, va="bottom", **kw)
    ax.text(cx - s * _HX - 0.04, cy, "−x", va="center", fontsize=FONT["tick"], ha="right")
    ax.text(cx + s * _HX + 0.04, cy, "−x", va="center", fontsize=FONT["tick"], ha="left")
    ax.text(cx, cy + s * _HY + 0.03, "+z (θ = 0)", va="top", **kw)
    ax.text(cx, cy - s * _HY - 0.03, "−z (θ = π)", va="bottom", **kw)
    for p, name in ((np.pi / 4, "π/4"), (3 * np.pi / 4, "3π/4")):
        x, y = _on_canvas(rect, *hammer(p, -0.8 * np.pi))
        ax.text(x - 0.03, y, name, va="center", fontsize=FONT["tick"], ha="right")


def fig_hammer(scene, data, fitres, path=None, theory=None):
    th = _theory(theory, scene, data, fitres)
    labels = voigt_labels(3)
    sel = fitres["selected"]
    spec, p = th.spec(sel)
    th_m, ph_m, meas = _lattice_directions(data["q_n"], data["C"])
    nx, ny = 160, 80
    xe, ye = np.linspace(-_HX, _HX, nx + 1), np.linspace(-_HY, _HY, ny + 1)
    X, Y = np.meshgrid(0.5 * (xe[1:] + xe[:-1]), 0.5 * (ye[1:] + ye[:-1]))  # [ny, nx]
    T, P, inside = hammer_inverse(X, Y)
    qabs = float(np.mean(np.linalg.norm(data["q"], axis=1)))
    t, f = T[inside], P[inside]
    qdir = np.stack([np.sin(t) * np.cos(f), np.sin(t) * np.sin(f), np.cos(t)], -1)
    theo = np.full(X.shape + (6, 6), np.nan)
    theo[inside] = spec.correlator(qabs * qdir, p)
    hx, hy = hammer(th_m, ph_m)
    grat = _graticule()
    caption = (
        "Hammer projections of C over the directions q̂ of q (equal area; key: poles ±z, "
        "meridians through ±x, ±y; parallels at polar angles π/4, π/2, 3π/4). Measured: one "
        f"dot per lattice direction, C averaged over the points along ±q with |q| ≤ "
        f"{scene.q_max:.3g}/L ({_n_packings(data)} packings, N = {scene.n}); theory ({sel}): "
        f"C(q̂) at |q| = {qabs:.3g}/L. One colour scale per component spans both: "
        "sequential from 0 where every value is ≥ 0, diverging and symmetric where signed."
    )
    sheet, cells = map_grid(21, 3, 1.9, 0.95, caption, ticks=False, key=(2.3, 1.45))
    ax = sheet.canvas
    _hammer_key(sheet, grat)
    lines_x, lines_y = [], []
    for k, (a, b) in enumerate(_pairs(6)):
        scale = colour_scale(meas[:, a, b], theo[..., a, b])
        cmap = scale.cmap.with_extremes(bad=(1, 1, 1, 0))  # transparent outside the sphere
        kw = {"cmap": cmap, "vmin": scale.vmin, "vmax": scale.vmax}
        r_m, r_t = cells[k]["rects"]
        sc = ax.scatter(
            *_on_canvas(r_m, hx, hy),
            c=meas[:, a, b],
            s=13,
            edgecolors="0.3",
            linewidths=0.3,
            zorder=3,
            **kw,
        )
        s, cx, cy = _hammer_place(r_t)
        ext = [cx - s * _HX, cx + s * _HX, cy + s * _HY, cy - s * _HY]
        ax.imshow(theo[..., a, b], origin="lower", extent=ext, interpolation="nearest", **kw)
        for r, tag in ((r_m, "measured"), (r_t, f"theory: {sel}")):
            gx, gy = _on_canvas(r, *grat)
            lines_x += [gx, [np.nan]]
            lines_y += [gy, [np.nan]]
            ax.text(
                r[0] + r[2] / 2, r[1] - 0.04, tag, ha="center", va="bottom", fontsize=FONT["title"]
            )
        sheet.text(
            *cells[k]["header"],
            _clabel(labels, a, b),
            ha="center",
            va="bottom",
            fontsize=FONT["header"],
        )
        attach_colourbar(sheet, sc, cells[k]["cax"], r"$C$ ($\varepsilon^2$)", scale.extend)
    ax.plot(np.concatenate(lines_x), np.concatenate(lines_y), color="0.3", lw=0.45, zorder=4)
    ax.set_aspect("auto")
    ax.set_xlim(0, sheet.width)
    ax.set_ylim(sheet.height, 0)
    return save(sheet.fig, path)


def _real_space_half_width(scene) -> float:
    """Half-width (L) of the real-space maps: the central correlation spans a few
    resolutions 2 pi / q_max; twice that, in steps of 0.05 L, at most L / 2."""
    return float(min(0.5, np.ceil(round(4 * np.pi / scene.q_max / 0.05, 6)) * 0.05))


def _inner_ticks(half):
    """``[-t, 0, t]``: the largest round ``t <= 0.8 half`` (labels clear of the panel's
    corners, so the labels of neighbouring panels never meet)."""
    t = max(v for v in (0.05, 0.1, 0.2, 0.25, 0.4, 0.5) if v <= 0.8 * half + 1e-12)
    return [-t, 0.0, t]


def fig_real_space(scene, data, fitres, path=None, theory=None):
    th = _theory(theory, scene, data, fitres)
    dim = scene.dim
    n = 3 if dim == 2 else 6
    labels = voigt_labels(dim)
    sel = fitres["selected"]
    w = hann_taper(data["q"], scene.q_max)[:, None, None]
    half = _real_space_half_width(scene)
    g = 97 if dim == 2 else 65  # odd: r = 0 is a pixel centre
    coords = np.linspace(-half, half, g)
    planes = (2, 1, 0) if dim == 3 else (None,)
    Cm, Ct = w * data["C"], w * th.lattice(sel)
    meas = [real_space_plane(data["q_n"], Cm, coords, pa) for pa in planes]
    theo = [real_space_plane(data["q_n"], Ct, coords, pa) for pa in planes]
    h = coords[1] - coords[0]
    ext = [coords[0] - h / 2, coords[-1] + h / 2] * 2
    res = 2 * np.pi / scene.q_max
    ds = _small_diameter(scene)
    caption = (
        f"Real-space correlations: inverse lattice transform of C(q) over |q| ≤ "
        f"{scene.q_max:.3g}/L with a Hann taper cos²(π|q|/2q_max) (no ringing from the "
        f"cutoff; resolution ~2π/q_max = {res:.3g} L = {res / ds:.3g} small-grain diameters "
        f"d_s = {ds:.3g} L), shown within ±{half:.2g} L of r = 0; theory: {sel}. One colour "
        "scale per component spans measured and theory"
        + ("; each component on a plane through r = 0 where it does not vanish" if dim == 3 else "")
    )
    sheet, cells = map_grid(
        len(_pairs(n)), 3, 1.6 if dim == 2 else 1.45, 1.6 if dim == 2 else 1.45, caption
    )
    unit = rf"$C(\mathbf{{r}})$ ($\varepsilon^2/L^{dim}$)"
    ticks = _inner_ticks(half)
    for k, (a, b) in enumerate(_pairs(n)):
        whole = np.concatenate([t[..., a, b].ravel() for t in theo])
        pick, zero = _plane_choice([t[..., a, b] for t in theo], whole)
        (xa, ya), hn = _plane_axes(dim, planes[pick])
        im_m, im_t = meas[pick][..., a, b], theo[pick][..., a, b]
        scale = colour_scale(im_m) if zero else colour_scale(im_m, im_t)
        ax_m, ax_t = cells[k]["axes"]
        head = _clabel(labels, a, b, r"(\mathbf{r})") + (f" on ${hn} = 0$" if hn else "")
        sheet.text(*cells[k]["header"], head, ha="center", va="bottom", fontsize=FONT["header"])
        xl, yl = f"${xa}$ ($L$)", f"${ya}$ ($L$)"
        im = _map_panel(ax_m, im_m, ext, scale, "measured", xl, yl)
        if zero:
            _zero_theory(ax_t, sel)
        else:
            _map_panel(ax_t, im_t, ext, scale, f"theory: {sel}", xl, yl, label_y=False)
            ax_t.set_xticks(ticks)
        ax_m.set_xticks(ticks)
        ax_m.set_yticks(ticks)
        attach_colourbar(sheet, im, cells[k]["cax"], unit, scale.extend)
    return save(sheet.fig, path)


def _disc_mask(coords, r0):
    """Cells ``[g, g]`` of a plane through the force centre whose centre lies within the
    force disc (radius ``r0``): the forced grains' own stress sits there."""
    X, Y = np.meshgrid(coords, coords, indexing="ij")
    return X**2 + Y**2 <= r0**2


def fig_response_maps(scene, data, fitres, path=None, theory=None):
    th = _theory(theory, scene, data, fitres)
    dim = scene.dim
    labels = voigt_labels(dim)
    rp = scene.response
    sel = fitres["selected"]
    thmap = th.response_map(sel)
    meas, bg = np.asarray(data["resp_map"]), np.asarray(data["resp_bg"])
    c = np.asarray(data["resp_coords"], float)
    h = c[1] - c[0]
    ext = [c[0] - h / 2, c[-1] + h / 2] * 2
    n = meas.shape[-1]
    mid = meas.shape[0] // 2
    disc = _disc_mask(c, rp["r0"])
    theta = np.linspace(0, 2 * np.pi, 100)
    caption = (
        f"Point-force response: −F ŷ spread over the grains within r0 = {rp['r0']} L of the "
        f"centre (circle), +F ŷ on the {'line' if dim == 2 else 'plane'} y = −{rp['a']} L "
        "(dashed); background: the mean stress without the force. Colour limits: 99th "
        "percentile of |σ| over the cells outside the force disc (the forced grains' own "
        "stress would set the scale; arrows: values beyond); measured and theory share one"
        + (
            "; 3D: each component on a plane through the centre where it does not vanish"
            if dim == 3
            else ""
        )
    )
    panel = 2.2 if dim == 2 else 1.75
    sheet, cells = map_grid(2 * n, 2, panel, panel, caption, panels=(1, 2))
    unit = rf"$\sigma/F$ ($1/L^{dim - 1}$)" if dim > 2 else r"$\sigma/F$ ($1/L$)"
    planes = (2, 1, 0) if dim == 3 else (None,)
    rticks = _inner_ticks(float(ext[1]))

    def plane(v, held):
        if held is None:
            return v
        idx = [slice(None)] * 3
        idx[held] = mid
        return v[tuple(idx)]

    for a in range(n):
        slices = [plane(thmap[..., a], pa) for pa in planes]
        pick, zero = _plane_choice(slices, thmap[..., a])
        held = planes[pick]
        (xa, ya), hn = _plane_axes(dim, held)
        m_a, t_a, b_a = plane(meas[..., a], held), slices[pick], plane(bg[..., a], held)
        b_a = b_a - np.mean(b_a[~disc])
        sb = colour_scale(b_a, percentile=99, exclude=disc)
        sr = (
            colour_scale(m_a, percentile=99, exclude=disc)
            if zero
            else colour_scale(m_a, t_a, percentile=99, exclude=disc)
        )
        where = f" on ${hn} - {hn}_c = 0$" if hn else ""
        xl, yl = f"${xa} - {xa}_c$ ($L$)", f"${ya} - {ya}_c$ ($L$)"
        comp = f"$\\sigma_{{{labels[a]}}}$"
        cb_cell, rc = cells[2 * a], cells[2 * a + 1]
        im_b = _map_panel(cb_cell["axes"][0], b_a, ext, sb, "background − its mean", xl, yl)
        cb_cell["axes"][0].set_xticks(rticks)
        cb_cell["axes"][0].set_yticks(rticks)
        sheet.text(
            *cb_cell["header"], comp + where, ha="center", va="bottom", fontsize=FONT["header"]
        )
        sheet.text(
            *rc["header"],
            comp + " per unit force" + where,
            ha="center",
            va="bottom",
            fontsize=FONT["header"],
        )
        attach_colourbar(
            sheet, im_b, cb_cell["cax"], rf"$\sigma$ ($\varepsilon/L^{dim}$)", sb.extend
        )
        ax_m, ax_t = rc["axes"]
        im = _map_panel(ax_m, m_a, ext, sr, "measured", xl, yl)
        if zero:
            _zero_theory(ax_t, sel)
        else:
            _map_panel(ax_t, t_a, ext, sr, f"theory: {sel}", xl, yl, label_y=False)
        for ax in (ax_m,) if zero else (ax_m, ax_t):
            ax.plot(rp["r0"] * np.cos(theta), rp["r0"] * np.sin(theta), color="k", lw=0.7)
            if ya == "y" and -rp["a"] >= ext[2]:
                ax.axhline(-rp["a"], color="k", lw=0.7, ls="--")
        ax_m.set_xticks(rticks)
        ax_m.set_yticks(rticks)
        if not zero:
            ax_t.set_xticks(rticks)
        attach_colourbar(sheet, im, rc["cax"], unit, sr.extend)
    return save(sheet.fig, path)


def _robust_range(meas, curves):
    """``(lo, hi)``: a y range spanning the model ``curves`` and the central 90 % of the
    measured points ``meas``, padded by a quarter of its width."""
    core = np.concatenate([np.ravel(c) for c in curves] + [np.nanpercentile(meas, [5, 95])])
    lo, hi = float(np.nanmin(core)), float(np.nanmax(core))
    pad = 0.25 * (hi - lo if hi > lo else max(abs(hi), 1.0))
    return lo - pad, hi + pad


def _beyond(meas, lo, hi):
    return int(np.sum(np.isfinite(meas) & ((meas < lo) | (meas > hi))))


def _robust_ylim(ax, x, meas, lo, hi):
    """Set the y range ``(lo, hi)``; the measured points beyond it (e.g. the tiny polar
    cones of 3D sectors) are drawn as open triangles on the frame with their value, never
    silently cut."""
    ax.set_ylim(lo, hi)
    for xi, yi in zip(x, meas):
        if np.isfinite(yi) and not lo <= yi <= hi:
            edge = hi if yi > hi else lo
            ax.plot(
                xi, edge, "^" if yi > hi else "v", ms=6, mfc="none", mec=OKABE_ITO[2], clip_on=False
            )
            ax.annotate(
                f"{yi:.3g}",
                (xi, edge),
                textcoords="offset points",
                xytext=(4, -9 if yi > hi else 3),
                fontsize=FONT["tick"],
                color=OKABE_ITO[2],
            )


#: greys of the isotropic reference curves (dark enough on white, apart from every fit colour)
_REF_GREYS = ("0.12", "0.32", "0.48", "0.62")


def fig_response_angular(scene, data, fitres, path=None, theory=None):
    th = _theory(theory, scene, data, fitres)
    dim = scene.dim
    labels = voigt_labels(dim)
    rp = scene.response
    ang_t = data["resp_theta"]
    curves = {cls: th.response(*th.spec(cls), ("fit", cls)) for cls in fitres["fits"]}
    iso = ClassSpec("isotropic", dim)
    ref = {nu: th.response(iso, {"K": 1.0, "nu": nu}, ("nu", nu)) for nu in NU_REFERENCES}
    n = data["resp_ang"].shape[1]
    nc = min(n, 3)
    nr = int(np.ceil(n / nc))
    sel = fitres["selected"]
    unit = r"$1/L$" if dim == 2 else rf"$1/L^{dim - 1}$"
    n_entries = len(ref) + len(curves) + 1
    meas = np.asarray(data["resp_ang"])
    ranges = [
        _robust_range(meas[:, a], [cv[:, a] for cv in list(ref.values()) + list(curves.values())])
        for a in range(n)
    ]
    beyond = sum(_beyond(meas[:, a], *ranges[a]) for a in range(n))
    caption = (
        "Angular response per unit force on the annulus "
        f"{rp['annulus'][0]} ≤ r/L ≤ {rp['annulus'][1]} (sector averages ± s.e. over "
        f"{_n_packings(data)} packings) vs every fitted class; grey dotted: isotropic "
        "references for several ν (the response depends on ν only: G is unchanged by W → cW)"
        + (
            f"; open triangles: {beyond} measured sectors beyond the plotted range, with "
            "their value"
            if beyond
            else ""
        )
    )
    sheet, axs = line_grid(nr, nc, 3.6, 2.5, caption, legend_rows=int(np.ceil(n_entries / 4)))
    for a in range(n):
        ax = axs[a // nc][a % nc]
        ax.axhline(0, color="0.8", lw=0.6)
        for (nu, cv), col in zip(ref.items(), _REF_GREYS):
            ax.plot(ang_t, cv[:, a], ":", lw=1.3, color=col, label=f"isotropic, ν = {nu:.2f}")
        for j, (cls, cv) in enumerate(curves.items()):
            ax.plot(
                ang_t,
                cv[:, a],
                "-" if cls == sel else "--",
                lw=1.7 if cls == sel else 1.2,
                color=OKABE_ITO[1 + j % 7],
                label=f"{cls} fit" + (" (selected)" if cls == sel else ""),
            )
        ax.errorbar(
            ang_t,
            data["resp_ang"][:, a],
            yerr=data["resp_ang_err"][:, a],
            fmt="o",
            ms=3,
            color=OKABE_ITO[0],
            capsize=1.5,
            lw=0.8,
            label="measured ± s.e. over packings",
        )
        _robust_ylim(ax, ang_t, meas[:, a], *ranges[a])
        panel_title(ax, f"$\\sigma_{{{labels[a]}}}/F$")
        if dim == 2:
            ax.set_xlabel(r"$\theta = \mathrm{atan2}(y, x)$ around the force")
            _pi_ticks(ax, -np.pi, np.pi)
            ax.set_xlim(-np.pi, np.pi)
        else:
            ax.set_xlabel(r"polar angle $\theta$ from $+y$ (the force axis)")
            _pi_ticks(ax, 0.0, np.pi)
            ax.set_xlim(0, np.pi)
        ax.set_ylabel(f"$\\sigma_{{{labels[a]}}}/F$ ({unit})")
        style_axes(ax)
    for ax in [x for row in axs for x in row][n:]:
        ax.set_visible(False)
    handles, names = axs[0][0].get_legend_handles_labels()
    legend_below(sheet, handles, names, ncol=4)
    return save(sheet.fig, path)


def fig_ensemble(scene, data, path=None):
    plt = pyplot()
    n_p = _n_packings(data)
    caption = (
        f"Ensemble: {scene.dim}D, N = {scene.n}, nominal φ = {scene.phi_nominal:.4g}, "
        f"{n_p} packings (histograms; line: mean)"
    )
    sheet, axs = line_grid(1, 3, 3.0, 2.1, caption)
    for ax, key, lab in zip(
        axs[0],
        ("packing_phi", "packing_z_minus_ziso", "packing_pressure"),
        (
            "φ of the non-rattlers",
            r"$z - z_\mathrm{iso}$ (contacts per non-rattler $- 2d$)",
            rf"pressure $P$ ($\varepsilon/L^{scene.dim}$)",
        ),
    ):
        v = np.asarray(data[key], float)
        bins = max(3, min(20, v.size))
        hist_range = None
        if np.ptp(v) <= 1e-9 * max(abs(v.mean()), 1e-300):
            # equal up to rounding (e.g. phi of crystals without rattlers): a narrow window
            # around the value, since matplotlib cannot bin a range of a few ulps
            w = 1e-6 * max(abs(v.mean()), 1e-12)
            hist_range = (v.mean() - w, v.mean() + w)
        ax.hist(v, bins=bins, range=hist_range, color=OKABE_ITO[1], alpha=0.85)
        ax.axvline(v.mean(), color="k", lw=1)
        ax.set_xlabel(lab)
        ax.set_ylabel("packings")
        ax.xaxis.set_major_locator(plt.MaxNLocator(4))
        fmt = plt.ScalarFormatter(useOffset=False)
        ax.xaxis.set_major_formatter(fmt)
        ax.yaxis.set_major_locator(plt.MaxNLocator(integer=True))  # counts of packings
        style_axes(ax)
    return save(sheet.fig, path)


def _figure_jobs(scene, data) -> list:
    """The figures the scene's measurements allow, as jobs: tuples of file names drawn
    together (the two response figures share the point-force model, the costliest theory
    value), the costliest jobs first (so a pool of workers finishes them together)."""
    jobs: list[tuple[str, ...]] = []
    if "C" in data:
        jobs.append(("real_space.png",))
        jobs.append(("pinch_points.png",))
        jobs.append(("angular_profiles.png",) if scene.dim == 2 else ("hammer.png",))
    if "resp_map" in data:
        jobs.insert(0, ("response_maps.png", "response_angular.png"))
    jobs.append(("ensemble.png",))
    if "hessian_included" in data:
        jobs.append(("mechanics.png",))
    return jobs


_MAKERS = {
    "pinch_points.png": fig_pinch_points,
    "angular_profiles.png": fig_angular,
    "hammer.png": fig_hammer,
    "real_space.png": fig_real_space,
    "response_maps.png": fig_response_maps,
    "response_angular.png": fig_response_angular,
}


def _draw_job(names, scene, data, fitres, out_dir, say=None) -> list:
    """Write the figures ``names`` (one job of :func:`_figure_jobs`) into ``out_dir``;
    ``say(name)`` (optional) before each."""
    th = _Theory(scene, data, fitres)
    paths = []
    with drawing():
        for name in names:
            if say is not None:
                say(name)
            path = Path(out_dir) / name
            if name == "ensemble.png":
                paths.append(fig_ensemble(scene, data, path))
            elif name == "mechanics.png":
                paths.append(fig_mechanics(scene, data, fitres, path))
            else:
                paths.append(_MAKERS[name](scene, data, fitres, path, th))
    return paths


def scene_figures(scene, data, fitres, out_dir, progress=None, workers=None) -> list:
    """Write every figure the scene's measurements allow into ``out_dir``; returns their
    paths (in :data:`FIGURE_NAMES` order).  ``progress(name)`` (optional) is called as each
    figure is started (with workers: as it is handed to one).  ``workers`` processes draw
    independent figures at the same time (default: the scene's ``workers``; 1: all in this
    process; the PNGs are the same byte for byte)."""
    say = progress or (lambda name: None)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    jobs = _figure_jobs(scene, data)
    n_work = min(len(jobs), int(scene.workers if workers is None else workers))
    order = {name: k for k, name in enumerate(FIGURE_NAMES)}
    done: dict[str, object] = {}  # figure name -> what _draw_job reported for it
    if n_work <= 1:
        for names in jobs:
            done.update(zip(names, _draw_job(names, scene, data, fitres, out, say)))
    else:
        warm_up()  # here once, not in every worker
        with WorkerPool(n_work) as pool:
            futures = []
            for names in jobs:
                for name in names:
                    say(name)
                futures.append(
                    (names, pool.executor.submit(_draw_job, names, scene, data, fitres, out))
                )
            for names, fut in futures:
                done.update(zip(names, fut.result()))
    return [done[name] for name in sorted(done, key=order.__getitem__)]


def remove_stale_figures(fig_dir, keep) -> list:
    """Remove the scene figures (:data:`FIGURE_NAMES`) in ``fig_dir`` that are not in
    ``keep`` (paths or names of this run's figures): a rerun that no longer makes a figure
    must not leave the old one beside the new results.  Other files are left alone.
    Returns the removed names."""
    keep = {Path(k).name for k in keep}
    removed = []
    for name in FIGURE_NAMES:
        f = Path(fig_dir) / name
        if name not in keep and f.is_file():
            f.unlink()
            removed.append(name)
    return removed
