"""Figures of a scene run (matplotlib, Agg backend): measured vs theory, ready to publish.

Every panel has labelled axes with units, every colour map a colour bar with units, and
measured and theory panels of one component share one colour scale that spans both (so
neither is clipped; where a scale is deliberately narrower -- the response maps, whose
point-force singularity would swamp everything -- the colour bar's arrows say so).
Legends sit below the panels, never on the data; angles are ticked in multiples of pi;
palettes are colour-blind safe (Okabe-Ito lines, a red-blue diverging map).

Units (``L = 1`` box side, ``eps = 1`` energy): ``q`` in ``2 pi / L`` (the lattice index),
positions in ``L`` (the small-grain diameter ``d_s`` is quoted), ``C(q)`` in ``eps^2``
(:mod:`vctg_sim.observables.stress_correlation`), real-space ``C(r)`` in ``eps^2 / L^d``, response
per unit
force in ``1 / L^(d-1)``, background stress in ``eps / L^d``.

Each ``fig_*(scene, data, fitres, path)`` writes one figure (``path=None``: returns the open
``Figure``); :func:`scene_figures` writes, as the scene's measurements allow:

* ``pinch_points.png`` -- ``C_ab(q)`` on the q lattice (``|q| <= q_max``), measured vs
  theory of the selected class, every Voigt component pair (3D: the ``q_z = 0`` plane);
* ``angular_profiles.png`` (2D) -- angular profiles (mean over the lattice points of each
  bin) with standard errors over packings, vs every fitted class averaged over the same
  lattice points;
* ``hammer.png`` (3D) -- Hammer projections of all 21 correlators: measured as one dot per
  lattice direction (no empty bins: there are no bins), theory as the smooth map of the
  selected class (``C`` depends on the direction of ``q`` only);
* ``real_space.png`` -- real-space correlation maps (the inverse lattice transform of ``C``
  restricted to ``|q| <= q_max``), measured vs theory (3D: ``z = 0`` slice);
* ``response_maps.png`` -- background stress, measured and theory response per unit force
  per component (3D: ``z = 0`` slice), force disc and counter-force line marked;
* ``response_angular.png`` -- angular response on the annulus with error bars vs every
  fitted class and isotropic references for several Poisson-like ratios ``nu``;
* ``ensemble.png`` -- per-packing phi, z - z_iso and pressure;
* ``mechanics.png`` -- when the scene measures ``"hessian"``: mechanical ``nu``, ``G/B`` per
  packing beside the emergent ones, cell stability (:mod:`vctg_sim.scene.figures_mechanics`).
"""

from __future__ import annotations

import textwrap
from math import gcd
from pathlib import Path

import numpy as np

from vctg_sim.observables.stress_correlation import hammer
from vctg_sim.packing.jammed import bidisperse_radii
from vctg_sim.scene.figures_mechanics import fig_mechanics
from vctg_sim.scene.measure import theory_bins
from vctg_theory.fit import ClassSpec
from vctg_theory.pointforce import PointForceModel
from vctg_theory.voigt import voigt_labels

__all__ = [
    "scene_figures",
    "lattice_image",
    "real_space_from_lattice",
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
    "NU_REFERENCES",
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
)
#: colour-blind-safe qualitative palette (Okabe & Ito 2008), black first
OKABE_ITO = ("#000000", "#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#F0E442")
DIVERGING = "RdBu_r"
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


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _cmap():
    plt = _plt()
    return plt.get_cmap(DIVERGING).with_extremes(bad="0.88")  # grey: no data (q = 0, |q| > q_max)


def _pairs(n):
    return [(a, b) for a in range(n) for b in range(a, n)]


def _clabel(labels, a, b):
    return f"$C_{{{labels[a]}{labels[b]}}}$"


def _pi_ticks(ax, lo, hi, axis="x"):
    ticks, names = _PI_TICKS[(lo, hi)]
    (ax.set_xticks if axis == "x" else ax.set_yticks)(ticks, names)


def _sym_lim(*arrs):
    """Half-width of a symmetric colour range spanning every finite value of ``arrs``."""
    v = max(float(np.nanmax(np.abs(a))) if np.any(np.isfinite(a)) else 0.0 for a in arrs)
    return v if v > 0 else 1.0


def _small_diameter(scene) -> float:
    """Small-grain diameter ``d_s`` (units of L) of the scene's packings."""
    return 2.0 * float(bidisperse_radii(scene.dim, scene.n, scene.phi_nominal)[0])


def _colorbar(fig, im, axes, label, extend="neither"):
    cb = fig.colorbar(im, ax=axes, shrink=0.8, aspect=30, pad=0.02, fraction=0.04, extend=extend)
    cb.set_label(label, fontsize=7)
    cb.ax.tick_params(labelsize=6)
    cb.formatter.set_powerlimits((-3, 4))
    cb.update_ticks()
    return cb


def _title(fig, text, fontsize=9):
    """A suptitle wrapped to the figure's width (long captions are never cut off)."""
    width = max(40, int(fig.get_figwidth() * 72 / (0.55 * fontsize)))
    fig.suptitle(textwrap.fill(text, width), fontsize=fontsize)


def _bottom_legend(fig, ax, ncol=None):
    handles, labels = ax.get_legend_handles_labels()
    fig.legend(
        handles,
        labels,
        loc="outside lower center",
        ncol=ncol or min(len(labels), 4),
        fontsize=8,
        frameon=False,
    )


def lattice_image(q_n, values, plane_axis=None):
    """Place lattice values ``[nq]`` on a 2D image indexed by the integer vectors ``q_n``.

    3D: keep the points with ``n[plane_axis] == 0`` (default z).  Returns ``(img, M)``
    with ``img[i, j]`` at ``n_x = i - M``, ``n_y = j - M`` (NaN where no lattice point)."""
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


def _fit_spec(fit, dim):
    """``(ClassSpec, fit-coordinate parameters)`` of one entry of ``fit.json``'s ``fits``."""
    spec = ClassSpec(
        fit["base_class"], dim, fit["rotated"], fit.get("screened", False)
    )  # absent: older fit.json
    return spec, {k: p["value"] for k, p in fit["params"].items()}


def _model_C(fit, dim, q):
    """The fitted class's correlator ``[nq, n, n]`` at ``q`` (rotated classes included)."""
    spec, p = _fit_spec(fit, dim)
    return spec.correlator(q, p)


def _model_bins(fit, dim, data, nb):
    """The fitted correlator averaged over the lattice points of each angular bin."""
    spec, p = _fit_spec(fit, dim)
    return theory_bins(
        None, {}, data["q"], data["ang_bin"], nb, kernel=lambda q: spec.correlator(q, p)
    )


def _save(fig, path):
    """Write and close ``fig``; with ``path`` None return the open figure instead (tests)."""
    if path is None:
        return fig
    fig.savefig(path, dpi=110)
    _plt().close(fig)
    return str(path)


def _pair_grid(plt, n_pairs, dim, panel=2.3, aspect=1.0):
    """``(fig, [(ax_measured, ax_theory), ...])``: 2D one column per pair (measured above
    theory), 3D three pairs per row (side by side); ``aspect`` = panel height / width."""
    if dim == 2:
        fig, axs = plt.subplots(
            2,
            n_pairs,
            figsize=(panel * 1.2 * n_pairs, 2 * panel + 0.9),
            layout="constrained",
            squeeze=False,
        )
        return fig, [(axs[0, k], axs[1, k]) for k in range(n_pairs)]
    nrow = int(np.ceil(n_pairs / 3))
    fig, axs = plt.subplots(
        nrow,
        6,
        figsize=(6 * panel * 1.1, nrow * (panel * aspect + 0.35) + 0.9),
        layout="constrained",
        squeeze=False,
    )
    return fig, [(axs[k // 3, 2 * (k % 3)], axs[k // 3, 2 * (k % 3) + 1]) for k in range(n_pairs)]


def _lattice_ticks(ax, M):
    step = max(1, int(np.ceil(M / 3)))
    t = np.arange(-(M // step) * step, M + 1, step)
    ax.set_xticks(t)
    ax.set_yticks(t)
    ax.tick_params(labelsize=6)


# ----------------------------------------------------------------------------- figures
def fig_pinch_points(scene, data, fitres, path=None):
    plt = _plt()
    dim, n = scene.dim, 3 if scene.dim == 2 else 6
    labels = voigt_labels(dim)
    sel = fitres["selected"]
    Cth = _model_C(fitres["fits"][sel], dim, data["q"])
    pairs = _pairs(n)
    fig, slots = _pair_grid(plt, len(pairs), dim)
    cm = _cmap()
    for k, (a, b) in enumerate(pairs):
        im_m, M = lattice_image(data["q_n"], data["C"][:, a, b])
        im_t, _ = lattice_image(data["q_n"], Cth[:, a, b])
        lim = _sym_lim(im_m, im_t)
        ext = [-(M + 0.5), M + 0.5] * 2
        for ax, img, tag in (
            (slots[k][0], im_m, "measured"),
            (slots[k][1], im_t, f"theory ({sel})"),
        ):
            im = ax.imshow(img.T, origin="lower", extent=ext, cmap=cm, vmin=-lim, vmax=lim)
            ax.set_title(f"{_clabel(labels, a, b)} {tag}", fontsize=8)
            _lattice_ticks(ax, M)
            ax.set_xlabel(r"$q_x$ ($2\pi/L$)", fontsize=7)
            ax.set_ylabel(r"$q_y$ ($2\pi/L$)", fontsize=7)
        _colorbar(fig, im, list(slots[k]), r"$C$ ($\varepsilon^2$)")
    _title(
        fig,
        f"Pinch points: C(q) on the lattice, |q| ≤ {scene.q_max:.3g}/L"
        + (", q_z = 0 plane" if dim == 3 else "")
        + f"; {data['ang_per_packing'].shape[0]} packings, N = {scene.n}. One colour scale "
        "per component spans measured and theory; grey: no lattice point (q = 0, |q| > q_max)",
    )
    return _save(fig, path)


def fig_angular(scene, data, fitres, path=None):
    plt = _plt()
    labels = voigt_labels(2)
    th = data["ang_theta"]
    pairs = _pairs(3)
    fig, axs = plt.subplots(2, 3, figsize=(12, 6.8), layout="constrained", squeeze=False)
    sel = fitres["selected"]
    curves = {cls: _model_bins(f, 2, data, th.size) for cls, f in fitres["fits"].items()}
    for k, (a, b) in enumerate(pairs):
        ax = axs.ravel()[k]
        ax.axhline(0, color="0.75", lw=0.6)
        ax.errorbar(
            th,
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
                th,
                C[:, a, b],
                "-" if cls == sel else "--",
                lw=1.6 if cls == sel else 1.1,
                color=OKABE_ITO[1 + j % 7],
                label=cls + (" (selected)" if cls == sel else ""),
            )
        ax.set_title(_clabel(labels, a, b), fontsize=10)
        ax.set_xlabel(r"direction of $\mathbf{q}$, $\theta = \mathrm{atan2}(q_y, q_x)$")
        ax.set_ylabel(f"{_clabel(labels, a, b)}, bin mean ($\\varepsilon^2$)")
        _pi_ticks(ax, -np.pi, np.pi)
        ax.set_xlim(-np.pi, np.pi)
    _bottom_legend(fig, axs[0, 0])
    _title(
        fig,
        f"Angular profiles: mean of C(q) over the lattice points (|q| ≤ {scene.q_max:.3g}/L) "
        f"of each of {th.size} angular bins (gaps: bins without a lattice point); theory "
        "averaged over the same points",
        fontsize=10,
    )
    return _save(fig, path)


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


def fig_hammer(scene, data, fitres, path=None):
    plt = _plt()
    labels = voigt_labels(3)
    sel = fitres["selected"]
    spec, p = _fit_spec(fitres["fits"][sel], 3)
    th_m, ph_m, meas = _lattice_directions(data["q_n"], data["C"])
    te, pe = np.linspace(0, np.pi, 61), np.linspace(-np.pi, np.pi, 121)
    tc, pc = 0.5 * (te[1:] + te[:-1]), 0.5 * (pe[1:] + pe[:-1])
    T, P = np.meshgrid(tc, pc, indexing="ij")
    qabs = float(np.mean(np.linalg.norm(data["q"], axis=1)))
    qdir = np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], -1).reshape(-1, 3)
    theo = spec.correlator(qabs * qdir, p).reshape(T.shape + (6, 6))
    Te, Pe = np.meshgrid(te, pe, indexing="ij")
    Hx, Hy = hammer(Te, Pe)
    hx, hy = hammer(th_m, ph_m)
    outline = hammer(
        np.r_[np.zeros(1), np.linspace(0, np.pi, 50), np.full(1, np.pi)],
        np.r_[np.full(1, np.pi), np.full(50, np.pi), np.full(1, np.pi)],
    )
    cm = _cmap()
    fig, slots = _pair_grid(plt, 21, 3, panel=2.4, aspect=0.5)
    for k, (a, b) in enumerate(_pairs(6)):
        lim = _sym_lim(meas[:, a, b], theo[..., a, b])
        ax_m, ax_t = slots[k]
        ax_m.scatter(
            hx,
            hy,
            c=meas[:, a, b],
            s=28,
            cmap=cm,
            vmin=-lim,
            vmax=lim,
            edgecolors="0.3",
            linewidths=0.3,
        )
        im = ax_t.pcolormesh(Hx, Hy, theo[..., a, b], cmap=cm, vmin=-lim, vmax=lim, shading="flat")
        for ax, tag in ((ax_m, "measured"), (ax_t, f"theory ({sel})")):
            for sgn in (1, -1):
                ax.plot(sgn * outline[0], outline[1], color="0.5", lw=0.5)
            ax.set_aspect("equal")
            ax.set_axis_off()
            ax.set_title(f"{_clabel(labels, a, b)} {tag}", fontsize=7)
        _colorbar(fig, im, [ax_m, ax_t], r"$C$ ($\varepsilon^2$)")
    _title(
        fig,
        "Hammer projections of C over the directions of q (polar angle from +z, azimuth "
        "from +x). Measured: one dot per lattice direction, C averaged over the points "
        f"along ±q with |q| ≤ {scene.q_max:.3g}/L; theory ({sel}): C(q̂), which depends on "
        "the direction only. One colour scale per component spans both.",
        fontsize=9,
    )
    return _save(fig, path)


def fig_real_space(scene, data, fitres, path=None):
    plt = _plt()
    dim = scene.dim
    n = 3 if dim == 2 else 6
    labels = voigt_labels(dim)
    sel = fitres["selected"]
    Cth = _model_C(fitres["fits"][sel], dim, data["q"])
    ng = 64 if dim == 2 else 32  # band-limited: a finer grid only interpolates
    coords, th = real_space_from_lattice(data["q_n"], Cth, n_grid=ng)
    _, meas = real_space_from_lattice(data["q_n"], data["C"], n_grid=ng)
    if dim == 3:
        mid = meas.shape[2] // 2
        meas, th = meas[:, :, mid], th[:, :, mid]
    h = coords[1] - coords[0]
    ext = [coords[0] - h / 2, coords[-1] + h / 2] * 2
    pairs = _pairs(n)
    fig, slots = _pair_grid(plt, len(pairs), dim)
    for k, (a, b) in enumerate(pairs):
        lim = _sym_lim(meas[..., a, b], th[..., a, b])
        for ax, img, tag in (
            (slots[k][0], meas[..., a, b], "measured"),
            (slots[k][1], th[..., a, b], "theory"),
        ):
            im = ax.imshow(img.T, origin="lower", extent=ext, cmap=DIVERGING, vmin=-lim, vmax=lim)
            ax.set_title(f"{_clabel(labels, a, b)}(r) {tag}", fontsize=8)
            ax.set_xticks([-0.5, 0, 0.5])
            ax.set_yticks([-0.5, 0, 0.5])
            ax.tick_params(labelsize=6)
            ax.set_xlabel("$x$ ($L$)", fontsize=7)
            ax.set_ylabel("$y$ ($L$)", fontsize=7)
        _colorbar(fig, im, list(slots[k]), rf"$C(\mathbf{{r}})$ ($\varepsilon^2/L^{dim}$)")
    _title(
        fig,
        f"Real-space correlations: inverse lattice transform of C(q), |q| ≤ {scene.q_max:.3g}/L "
        f"(resolution 2π/q_max = {2 * np.pi / scene.q_max:.3g} L = "
        f"{2 * np.pi / scene.q_max / _small_diameter(scene):.3g} small-grain diameters "
        f"d_s = {_small_diameter(scene):.3g} L)"
        + ("; z = 0 slice" if dim == 3 else "")
        + f"; theory: {sel}",
        fontsize=9,
    )
    return _save(fig, path)


def _response_map(rt, spec, p, coords):
    """Theory response map per unit force: the fit model's ``sigma(q) = G(q) f(q)`` on its
    lattice (:class:`PointForceModel` ``rt``), transformed back and averaged over the map cells
    (centres ``coords``, same per axis)."""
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
    sub = "abc"[:d]
    out = "ijk"[:d]
    spec_str = f"{sub}n," + ",".join(f"{a}{i}" for a, i in zip(sub, out)) + f"->{out}n"
    return np.einsum(spec_str, full, *([E] * d)).real / rt.V


def _robust_lim(*arrs, q=98.0):
    """Symmetric colour half-range: the ``q``-th percentile of ``|values|`` (the point-force
    singularity would otherwise leave the far field one flat colour)."""
    v = np.concatenate([np.abs(np.asarray(a)).ravel() for a in arrs])
    v = v[np.isfinite(v)]
    lim = float(np.percentile(v, q)) if v.size else 0.0
    return lim if lim > 0 else 1.0


def fig_response_maps(scene, data, fitres, path=None):
    plt = _plt()
    dim = scene.dim
    labels = voigt_labels(dim)
    rp = scene.response
    sel = fitres["selected"]
    spec, p = _fit_spec(fitres["fits"][sel], dim)
    thmap = _response_map(
        PointForceModel(scene.protocol, dim), spec, p, np.asarray(data["resp_coords"], float)
    )
    meas, bg = data["resp_map"], data["resp_bg"]
    if dim == 3:
        mid = meas.shape[2] // 2
        meas, bg, thmap = meas[:, :, mid], bg[:, :, mid], thmap[:, :, mid]
    c = data["resp_coords"]
    h = c[1] - c[0]
    ext = [c[0] - h / 2, c[-1] + h / 2] * 2
    n = meas.shape[-1]
    fig, axs = plt.subplots(n, 3, figsize=(11, 3.0 * n + 0.8), layout="constrained", squeeze=False)
    theta = np.linspace(0, 2 * np.pi, 100)
    for a in range(n):
        lim = _robust_lim(meas[..., a], thmap[..., a])
        clipped = max(np.nanmax(np.abs(meas[..., a])), np.nanmax(np.abs(thmap[..., a]))) > lim
        bga = bg[..., a] - np.mean(bg[..., a])
        lb = _sym_lim(bga)
        for j, (img, tag, l, cmap) in enumerate(
            (
                (bga, "background − its mean", lb, DIVERGING),
                (meas[..., a], "measured response / F", lim, DIVERGING),
                (thmap[..., a], f"theory ({sel}) / F", lim, DIVERGING),
            )
        ):
            ax = axs[a, j]
            im = ax.imshow(img.T, origin="lower", extent=ext, cmap=cmap, vmin=-l, vmax=l)
            ax.set_title(f"$\\sigma_{{{labels[a]}}}$ {tag}", fontsize=9)
            ax.set_xlabel("$x - x_c$ ($L$)", fontsize=7)
            ax.set_ylabel("$y - y_c$ ($L$)", fontsize=7)
            ax.tick_params(labelsize=6)
            if j:
                ax.plot(rp["r0"] * np.cos(theta), rp["r0"] * np.sin(theta), color="k", lw=0.7)
                if -rp["a"] >= ext[2]:
                    ax.axhline(-rp["a"], color="k", lw=0.7, ls="--")
            if j == 0:
                _colorbar(fig, im, ax, rf"$\sigma$ ($\varepsilon/L^{dim}$)")
        _colorbar(
            fig,
            im,
            [axs[a, 1], axs[a, 2]],
            rf"$\sigma/F$ ($1/L^{dim - 1}$)" if dim > 2 else r"$\sigma/F$ ($1/L$)",
            extend="both" if clipped else "neither",
        )
    _title(
        fig,
        f"Point-force response: −F ŷ spread over the disc r0 = {rp['r0']} L (circle) at the "
        "centre, "
        f"+F ŷ on the line y = −{rp['a']} L (dashed); measured and theory share a colour scale "
        "(98th percentile of |σ/F|; arrows: values beyond it near the force)"
        + ("; z = 0 slice" if dim == 3 else ""),
        fontsize=9,
    )
    return _save(fig, path)


def _robust_ylim(ax, x, meas, curves):
    """y range spanning the model curves and the central 90 % of the measured points; the
    points beyond it (e.g. the tiny polar cones of 3D sectors) are drawn as open triangles
    on the frame with their value, never silently cut."""
    core = np.concatenate([np.ravel(c) for c in curves] + [np.nanpercentile(meas, [5, 95])])
    lo, hi = float(np.nanmin(core)), float(np.nanmax(core))
    pad = 0.25 * (hi - lo if hi > lo else max(abs(hi), 1.0))
    lo, hi = lo - pad, hi + pad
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
                fontsize=6,
                color=OKABE_ITO[2],
            )


#: Poisson-like ratios of the isotropic reference curves of the angular response
NU_REFERENCES = (0.0, 0.25, 0.38, 0.5 - 1e-3)


def fig_response_angular(scene, data, fitres, path=None):
    plt = _plt()
    dim = scene.dim
    labels = voigt_labels(dim)
    rp = scene.response
    th = data["resp_theta"]
    rt = PointForceModel(scene.protocol, dim)

    def model(spec, p):
        return rt.response(lambda q: spec.green(q, p))

    curves = {cls: model(*_fit_spec(f, dim)) for cls, f in fitres["fits"].items()}
    iso = ClassSpec("isotropic", dim)
    ref = {nu: model(iso, {"K": 1.0, "nu": nu}) for nu in NU_REFERENCES}
    # a sequential ramp that stays dark enough to see on white (viridis' yellow end is not)
    ref_colours = plt.get_cmap("viridis")(np.linspace(0.0, 0.72, len(ref)))
    n = data["resp_ang"].shape[1]
    nc = min(n, 3)
    nr = int(np.ceil(n / nc))
    fig, axs = plt.subplots(
        nr, nc, figsize=(4.6 * nc, 3.6 * nr + 0.9), layout="constrained", squeeze=False
    )
    sel = fitres["selected"]
    unit = r"$1/L$" if dim == 2 else rf"$1/L^{dim - 1}$"
    for a in range(n):
        ax = axs.ravel()[a]
        ax.axhline(0, color="0.75", lw=0.6)
        for (nu, cv), col in zip(ref.items(), ref_colours):
            ax.plot(th, cv[:, a], ":", lw=1.3, color=col, label=f"isotropic, ν = {nu:.2f}")
        for j, (cls, cv) in enumerate(curves.items()):
            ax.plot(
                th,
                cv[:, a],
                "-" if cls == sel else "--",
                lw=1.7 if cls == sel else 1.2,
                color=OKABE_ITO[1 + j % 7],
                label=f"{cls} fit" + (" (selected)" if cls == sel else ""),
            )
        ax.errorbar(
            th,
            data["resp_ang"][:, a],
            yerr=data["resp_ang_err"][:, a],
            fmt="o",
            ms=3,
            color=OKABE_ITO[0],
            capsize=1.5,
            lw=0.8,
            label="measured ± s.e. over packings",
        )
        _robust_ylim(
            ax,
            th,
            data["resp_ang"][:, a],
            [cv[:, a] for cv in list(ref.values()) + list(curves.values())],
        )
        ax.set_title(
            f"$\\sigma_{{{labels[a]}}}/F$ on {rp['annulus'][0]} ≤ r/L ≤ {rp['annulus'][1]}",
            fontsize=9,
        )
        if dim == 2:
            ax.set_xlabel(r"$\theta = \mathrm{atan2}(y, x)$ around the force")
            _pi_ticks(ax, -np.pi, np.pi)
            ax.set_xlim(-np.pi, np.pi)
        else:
            ax.set_xlabel(r"polar angle $\theta$ from $+y$ (the force axis)")
            _pi_ticks(ax, 0.0, np.pi)
            ax.set_xlim(0, np.pi)
        ax.set_ylabel(f"$\\sigma_{{{labels[a]}}}/F$ ({unit})")
    for ax in axs.ravel()[n:]:
        ax.set_visible(False)
    _bottom_legend(fig, axs[0, 0], ncol=4)
    _title(
        fig,
        "Angular response per unit force on the annulus (sector averages); isotropic references "
        "for several ν (the response depends on ν only: G is unchanged by W → cW); open "
        "triangles: measured sectors beyond the plotted range, with their value",
        fontsize=10,
    )
    return _save(fig, path)


def fig_ensemble(scene, data, path=None):
    plt = _plt()
    fig, axs = plt.subplots(1, 3, figsize=(11, 3.2), layout="constrained")
    for ax, key, lab in zip(
        axs,
        ("packing_phi", "packing_z_minus_ziso", "packing_pressure"),
        (
            "φ of the non-rattlers",
            "z − z_iso (contacts per non-rattler − 2d)",
            rf"pressure $P$ ($\varepsilon/L^{scene.dim}$)",
        ),
    ):
        v = np.asarray(data[key])
        ax.hist(v, bins=max(3, min(20, v.size)), color=OKABE_ITO[1], alpha=0.85)
        ax.axvline(v.mean(), color="k", lw=1, label="mean")
        ax.set_xlabel(lab)
        ax.yaxis.set_major_locator(plt.MaxNLocator(integer=True))  # counts of packings
        ax.tick_params(labelsize=7)
    axs[0].set_ylabel("packings")
    _title(
        fig,
        f"Ensemble: {scene.dim}D, N = {scene.n}, nominal φ = {scene.phi_nominal:.4g}, "
        f"{np.asarray(data['packing_phi']).size} packings (line: mean)",
        fontsize=10,
    )
    return _save(fig, path)


def scene_figures(scene, data, fitres, out_dir, progress=None) -> list:
    """Write every figure the scene's measurements allow into ``out_dir``; returns paths.
    ``progress(name)`` (optional) is called before each figure."""
    say = progress or (lambda name: None)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    jobs = [("ensemble.png", lambda f: fig_ensemble(scene, data, f))]
    if "C" in data:
        jobs.append(("pinch_points.png", lambda f: fig_pinch_points(scene, data, fitres, f)))
        if scene.dim == 2:
            jobs.append(("angular_profiles.png", lambda f: fig_angular(scene, data, fitres, f)))
        else:
            jobs.append(("hammer.png", lambda f: fig_hammer(scene, data, fitres, f)))
        jobs.append(("real_space.png", lambda f: fig_real_space(scene, data, fitres, f)))
    if "resp_map" in data:
        jobs.append(("response_maps.png", lambda f: fig_response_maps(scene, data, fitres, f)))
        jobs.append(
            ("response_angular.png", lambda f: fig_response_angular(scene, data, fitres, f))
        )
    if "hessian_included" in data:
        jobs.append(("mechanics.png", lambda f: fig_mechanics(scene, data, fitres, f)))
    paths = []
    for name, make in jobs:
        say(name)
        paths.append(make(out / name))
    return paths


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
