"""Figures of a scene run (matplotlib, Agg backend): measured vs theory.

:func:`scene_figures` writes, as the scene's measurements allow:

* ``pinch_points.png`` -- ``C_ab(q)`` on the q lattice (``|q| <= q_max``), measured (top)
  vs theory of the selected class (bottom), every Voigt component pair (3D: the
  ``q_z = 0`` plane, all 21 pairs);
* ``angular_profiles.png`` -- angular profiles (mean over lattice points per angular
  bin) with standard errors over packings, vs every fitted class (2D);
* ``hammer.png`` (3D) -- Hammer projections of the (theta, phi) angular profiles of all 21
  correlators, measured vs theory;
* ``real_space.png`` -- real-space correlation maps (the inverse lattice transform of
  ``C`` restricted to ``|q| <= q_max``) measured vs theory (3D: ``z = 0`` slice);
* ``response_maps.png`` -- background stress, measured response and theory response per
  component (per unit force; 3D: ``z = 0`` slice);
* ``response_angular.png`` -- angular response on the annulus with error bars vs the
  selected class and isotropic curves for several Poisson ratios (as in the paper);
* ``ensemble.png`` -- per-packing phi, z - z_iso and pressure.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from vctg_theory.fit import ClassSpec
from vctg_theory.pointforce import PointForceModel
from vctg_theory.voigt import voigt_labels
from vctg_sim.correlations import hammer
from vctg_sim.measure import theory_bins

__all__ = ["scene_figures", "lattice_image", "real_space_from_lattice", "FIGURE_NAMES",
           "remove_stale_figures", "fig_ensemble"]

#: every file name a scene run can write into ``figures/`` (and so may remove on a rerun)
FIGURE_NAMES = ("ensemble.png", "pinch_points.png", "angular_profiles.png", "hammer.png",
                "real_space.png", "response_maps.png", "response_angular.png")


def _plt():
    import matplotlib
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt
    return plt


def _pairs(n):
    return [(a, b) for a in range(n) for b in range(a, n)]


def _clabel(labels, a, b):
    return f"$C_{{{labels[a]}{labels[b]}}}$"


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
    val = np.fft.fftshift(np.fft.fftn(A, axes=axes), axes=axes).real / L ** dim
    return (np.arange(n_grid) - n_grid // 2) * (L / n_grid), val


def _sym_lim(*arrs):
    v = max(float(np.nanmax(np.abs(a))) if np.any(np.isfinite(a)) else 0.0 for a in arrs)
    return v if v > 0 else 1.0


def _fit_spec(fit, dim):
    """``(ClassSpec, fit-coordinate parameters)`` of one entry of ``fit.json``'s ``fits``."""
    return ClassSpec(fit["base_class"], dim, fit["rotated"]), {k: p["value"] for k, p in fit["params"].items()}


def _model_C(fit, dim, q):
    """The fitted class's correlator ``[nq, n, n]`` at ``q`` (rotated classes included)."""
    spec, p = _fit_spec(fit, dim)
    return spec.correlator(q, p)


def _model_bins(fit, dim, data, nb):
    """The fitted correlator averaged over the lattice points of each angular bin."""
    spec, p = _fit_spec(fit, dim)
    return theory_bins(None, {}, data["q"], data["ang_bin"], nb, kernel=lambda q: spec.correlator(q, p))


def _save(fig, path):
    fig.savefig(path, dpi=110, bbox_inches="tight")
    import matplotlib.pyplot as plt
    plt.close(fig)
    return str(path)


# ----------------------------------------------------------------------------- figures
def fig_pinch_points(scene, data, fitres, path):
    plt = _plt()
    dim, n = scene.dim, 3 if scene.dim == 2 else 6
    labels = voigt_labels(dim)
    sel = fitres["selected"]
    Cth = _model_C(fitres["fits"][sel], dim, data["q"])
    pairs = _pairs(n)
    dq = 2 * np.pi
    if dim == 2:
        nrow, ncol = 2, len(pairs)
        fig, axs = plt.subplots(nrow, ncol, figsize=(2.6 * ncol, 5.4), squeeze=False)
        slots = [((0, k), (1, k)) for k in range(len(pairs))]
    else:
        ncol, nrow = 6, int(np.ceil(len(pairs) / 3))
        fig, axs = plt.subplots(nrow, ncol, figsize=(2.2 * ncol, 2.2 * nrow), squeeze=False)
        slots = [((k // 3, 2 * (k % 3)), (k // 3, 2 * (k % 3) + 1)) for k in range(len(pairs))]
    for k, (a, b) in enumerate(pairs):
        im_m, M = lattice_image(data["q_n"], data["C"][:, a, b])
        im_t, _ = lattice_image(data["q_n"], Cth[:, a, b])
        lim = _sym_lim(im_t)
        ext = [-(M + 0.5) * dq, (M + 0.5) * dq] * 2
        for (r, c), img, tag in ((slots[k][0], im_m, "measured"), (slots[k][1], im_t, f"theory ({sel})")):
            ax = axs[r, c]
            ax.imshow(img.T, origin="lower", extent=ext, cmap="RdBu_r", vmin=-lim, vmax=lim)
            ax.set_title(f"{_clabel(labels, a, b)} {tag}", fontsize=8)
            ax.set_xticks([])
            ax.set_yticks([])
    for ax in axs[:, 0]:
        if ax.figure is fig:
            ax.set_ylabel("$q_y$")
    fig.suptitle(f"Pinch points: C(q), |q| ≤ {scene.q_max:.3g}" + (" (q_z = 0 plane)" if dim == 3 else "")
                 + f"; {data['ang_per_packing'].shape[0]} packings, N = {scene.n}", fontsize=10)
    return _save(fig, path)


def fig_angular(scene, data, fitres, path):
    plt = _plt()
    labels = voigt_labels(2)
    th = data["ang_theta"]
    pairs = _pairs(3)
    fig, axs = plt.subplots(2, 3, figsize=(12, 6.5), squeeze=False)
    fine_curves = {}
    for cls, f in fitres["fits"].items():
        fine_curves[cls] = _model_bins(f, 2, data, th.size)
    for k, (a, b) in enumerate(pairs):
        ax = axs.ravel()[k]
        ax.errorbar(th, data["ang"][:, a, b], yerr=data["ang_err"][:, a, b], fmt="o", ms=3,
                    color="k", lw=0.8, capsize=1.5, label="measured ± s.e.")
        for cls, C in fine_curves.items():
            ls = "-" if cls == fitres["selected"] else "--"
            ax.plot(th, C[:, a, b], ls, lw=1.3, label=f"{cls}" + (" (selected)" if cls == fitres["selected"] else ""))
        ax.set_title(_clabel(labels, a, b), fontsize=10)
        ax.set_xlabel(r"$\theta$ of $\mathbf{q}$")
        ax.set_xticks([-np.pi, -np.pi / 2, 0, np.pi / 2, np.pi], [r"$-\pi$", r"$-\pi/2$", "0", r"$\pi/2$", r"$\pi$"])
        ax.axhline(0, color="0.7", lw=0.5)
    axs[0, 0].legend(fontsize=7)
    fig.suptitle(f"Angular profiles (mean over |q| ≤ {scene.q_max:.3g} per bin), theory averaged over the "
                 "same lattice points", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def fig_hammer(scene, data, fitres, path):
    plt = _plt()
    labels = voigt_labels(3)
    sel = fitres["selected"]
    nt, npz = data["ang_theta"].size, data["ang_phi"].size
    th_bins = _model_bins(fitres["fits"][sel], 3, data, nt * npz)
    te = np.linspace(0, np.pi, nt + 1)
    pe = np.linspace(-np.pi, np.pi, npz + 1)
    T, P = np.meshgrid(te, pe, indexing="ij")
    Hx, Hy = hammer(T, P)
    pairs = _pairs(6)
    fig, axs = plt.subplots(7, 6, figsize=(16, 14), squeeze=False)
    for k, (a, b) in enumerate(pairs):
        meas = data["ang"][:, a, b].reshape(nt, npz)
        theo = th_bins[:, a, b].reshape(nt, npz)
        lim = _sym_lim(theo)
        for j, (img, tag) in enumerate(((meas, "meas."), (theo, "theory"))):
            ax = axs[k // 3, 2 * (k % 3) + j]
            ax.pcolormesh(Hx, Hy, np.ma.masked_invalid(img), cmap="RdBu_r", vmin=-lim, vmax=lim,
                          shading="flat")
            ax.set_aspect("equal")
            ax.set_axis_off()
            ax.set_title(f"{_clabel(labels, a, b)} {tag}", fontsize=8)
    fig.suptitle(f"Hammer projections of the angular profiles (|q| ≤ {scene.q_max:.3g}); theory: {sel}. "
                 "Blank: no lattice points in the bin", fontsize=10)
    return _save(fig, path)


def fig_real_space(scene, data, fitres, path):
    plt = _plt()
    dim = scene.dim
    n = 3 if dim == 2 else 6
    labels = voigt_labels(dim)
    sel = fitres["selected"]
    Cth = _model_C(fitres["fits"][sel], dim, data["q"])
    ng = 64 if dim == 2 else 32       # band-limited: a finer grid only interpolates
    coords, th = real_space_from_lattice(data["q_n"], Cth, n_grid=ng)
    _, meas = real_space_from_lattice(data["q_n"], data["C"], n_grid=ng)
    if dim == 3:
        mid = meas.shape[2] // 2
        meas, th = meas[:, :, mid], th[:, :, mid]
    pairs = _pairs(n)
    h = coords[1] - coords[0]
    ext = [coords[0] - h / 2, coords[-1] + h / 2] * 2
    if dim == 2:
        fig, axs = plt.subplots(2, len(pairs), figsize=(2.6 * len(pairs), 5.4), squeeze=False)
        slots = [((0, k), (1, k)) for k in range(len(pairs))]
    else:
        fig, axs = plt.subplots(7, 6, figsize=(13, 15), squeeze=False)
        slots = [((k // 3, 2 * (k % 3)), (k // 3, 2 * (k % 3) + 1)) for k in range(len(pairs))]
    for k, (a, b) in enumerate(pairs):
        lim = _sym_lim(meas[..., a, b], th[..., a, b])
        for (r, c), img, tag in ((slots[k][0], meas[..., a, b], "measured"), (slots[k][1], th[..., a, b], "theory")):
            ax = axs[r, c]
            ax.imshow(img.T, origin="lower", extent=ext, cmap="RdBu_r", vmin=-lim, vmax=lim)
            ax.set_title(f"{_clabel(labels, a, b)}(r) {tag}", fontsize=8)
            ax.set_xticks([])
            ax.set_yticks([])
    fig.suptitle(f"Real-space correlations (inverse transform of C(q), |q| ≤ {scene.q_max:.3g}: coarse-grained "
                 f"on {2 * np.pi / scene.q_max:.3g} L" + ("; z = 0 slice" if dim == 3 else "") + f"); theory: {sel}",
                 fontsize=10)
    return _save(fig, path)


def _response_map(rt, spec, p, coords):
    """Theory response map per unit force: the fit model's ``sigma(q) = G(q) f(q)`` on its
    lattice (:class:`PointForceModel` ``rt``), transformed back and averaged over the map cells
    (centres ``coords``, same per axis)."""
    d, L = rt.dim, rt.protocol.box
    k = 2 * np.pi / L
    sq = rt.fourier_stress(lambda q: spec.green(q, p))                 # [nq, n]
    nv = np.rint(rt.q / k).astype(int)
    n_max = int(np.abs(nv).max())
    full = np.zeros((2 * n_max + 1,) * d + (sq.shape[1],), complex)
    full[tuple((nv + n_max).T)] = sq
    k1 = k * np.arange(-n_max, n_max + 1)
    h = coords[1] - coords[0]
    E = np.exp(-1j * k1[:, None] * coords[None, :]) * np.sinc(k1 * h / (2 * np.pi))[:, None]
    sub = "abc"[:d]
    out = "ijk"[:d]
    spec_str = f"{sub}n," + ",".join(f"{a}{i}" for a, i in zip(sub, out)) + f"->{out}n"
    return np.einsum(spec_str, full, *([E] * d)).real / rt.V


def fig_response_maps(scene, data, fitres, path):
    plt = _plt()
    dim = scene.dim
    labels = voigt_labels(dim)
    rp = scene.response
    sel = fitres["selected"]
    spec, p = _fit_spec(fitres["fits"][sel], dim)
    thmap = _response_map(PointForceModel(scene.protocol, dim), spec, p, np.asarray(data["resp_coords"], float))
    meas, bg = data["resp_map"], data["resp_bg"]
    if dim == 3:
        mid = meas.shape[2] // 2
        meas, bg, thmap = meas[:, :, mid], bg[:, :, mid], thmap[:, :, mid]
    c = data["resp_coords"]
    h = c[1] - c[0]
    ext = [c[0] - h / 2, c[-1] + h / 2] * 2
    n = meas.shape[-1]
    fig, axs = plt.subplots(n, 3, figsize=(10, 3.1 * n), squeeze=False)
    for a in range(n):
        lim = _sym_lim(thmap[..., a]) * 0.5
        lb = _sym_lim(bg[..., a] - np.mean(bg[..., a]))
        for j, (img, tag, l) in enumerate(((bg[..., a] - np.mean(bg[..., a]), "background (− mean)", lb),
                                            (meas[..., a], "measured response / F", lim),
                                            (thmap[..., a], f"theory ({sel}) / F", lim))):
            ax = axs[a, j]
            ax.imshow(img.T, origin="lower", extent=ext, cmap="RdBu_r", vmin=-l, vmax=l)
            ax.set_title(f"$\\sigma_{{{labels[a]}}}$ {tag}", fontsize=9)
            ax.set_xticks([])
            ax.set_yticks([])
    fig.suptitle(f"Point-force response (force −F ŷ on a disc r0 = {rp['r0']} at the centre, +F ŷ on the line "
                 f"y = −{rp['a']}); colour range of response ±½ max|theory|" + ("; z = 0 slice" if dim == 3 else ""),
                 fontsize=9)
    fig.tight_layout()
    return _save(fig, path)


def fig_response_angular(scene, data, fitres, path):
    plt = _plt()
    dim = scene.dim
    labels = voigt_labels(dim)
    rp = scene.response
    th = data["resp_theta"]
    rt = PointForceModel(scene.protocol, dim)

    def model(spec, p):
        return rt.response(lambda q: spec.green(q, p))
    curves = {}
    for cls, f in fitres["fits"].items():
        curves[f"{cls} fit"] = model(*_fit_spec(f, dim))
    iso = ClassSpec("isotropic", dim)
    ref = {nu: model(iso, {"K": 1.0, "nu": nu}) for nu in (0.0, 0.25, 0.38, 0.5 - 1e-3)}
    n = data["resp_ang"].shape[1]
    nc = min(n, 3)
    nr = int(np.ceil(n / nc))
    fig, axs = plt.subplots(nr, nc, figsize=(4.4 * nc, 3.8 * nr), squeeze=False)
    for a in range(n):
        ax = axs.ravel()[a]
        for nu, cv in ref.items():
            ax.plot(th, cv[:, a], ":", lw=1, color=plt.cm.viridis(nu / 0.5), label=f"isotropic ν = {nu:.2f}")
        for lab, cv in curves.items():
            ax.plot(th, cv[:, a], "-" if lab.startswith(fitres["selected"]) else "--", lw=1.5, label=lab)
        ax.errorbar(th, data["resp_ang"][:, a], yerr=data["resp_ang_err"][:, a], fmt="o", ms=3, color="k",
                    capsize=1.5, lw=0.8, label="measured ± s.e.")
        ax.set_title(f"$\\sigma_{{{labels[a]}}}$ / F on {rp['annulus'][0]} ≤ r ≤ {rp['annulus'][1]}", fontsize=9)
        ax.set_xlabel(r"$\theta$" + (" (from +y)" if dim == 3 else ""))
        ax.axhline(0, color="0.7", lw=0.5)
    axs[0, 0].legend(fontsize=6)
    fig.tight_layout()
    return _save(fig, path)


def fig_ensemble(scene, data, path):
    plt = _plt()
    fig, axs = plt.subplots(1, 3, figsize=(11, 3))
    for ax, key, lab in zip(axs, ("packing_phi", "packing_z_minus_ziso", "packing_pressure"),
                            ("φ (after rattler removal)", "z − z_iso", "pressure P")):
        v = np.asarray(data[key])
        ax.hist(v, bins=max(3, min(20, v.size)), color="C0", alpha=0.8)
        ax.axvline(v.mean(), color="k", lw=1)
        ax.set_xlabel(lab)
    axs[0].set_ylabel("packings")
    fig.suptitle(f"Ensemble: {scene.dim}D, N = {scene.n}, {np.asarray(data['packing_phi']).size} packings", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def scene_figures(scene, data, fitres, out_dir) -> list:
    """Write every figure the scene's measurements allow into ``out_dir``; returns paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = [fig_ensemble(scene, data, out / "ensemble.png")]
    if "C" in data:
        paths.append(fig_pinch_points(scene, data, fitres, out / "pinch_points.png"))
        if scene.dim == 2:
            paths.append(fig_angular(scene, data, fitres, out / "angular_profiles.png"))
        else:
            paths.append(fig_hammer(scene, data, fitres, out / "hammer.png"))
        paths.append(fig_real_space(scene, data, fitres, out / "real_space.png"))
    if "resp_map" in data:
        paths.append(fig_response_maps(scene, data, fitres, out / "response_maps.png"))
        paths.append(fig_response_angular(scene, data, fitres, out / "response_angular.png"))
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
