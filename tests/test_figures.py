"""Figures a physicist can publish from, checked on the matplotlib objects: labelled axes
with units, a colour bar for every colour map, measured and theory on one scale that clips
neither, legends off the data, pi ticks on every angle axis, a visible colour for every
curve, no blank bins in the Hammer maps.

The data are synthetic (the isotropic theory on the lattice plus noise), so the checks are
about the figures, not about a simulation."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.collections import PathCollection, QuadMesh
from matplotlib.colors import to_rgb

from vctg_sim.observables.stress_correlation import q_lattice
from vctg_sim.scene import figures as plot
from vctg_sim.scene.measure import theory_bins
from vctg_sim.scene.run import parse_scene
from vctg_theory.fit import ClassSpec
from vctg_theory.pointforce import PointForceModel

ISO = {"K": 0.05, "nu": 0.3}


def _fit_entry(name, dim, params):
    return {
        "base_class": name,
        "rotated": False,
        "params": {k: {"value": v} for k, v in params.items()},
    }


def _synthetic(dim, response):
    rng = np.random.default_rng(3)
    q_max = 20.0 if dim == 2 else 13.0
    scene = parse_scene(
        {
            "dim": dim,
            "n": 256,
            "phi": 0.88 if dim == 2 else 0.7,
            "packings": 4,
            "q_max": q_max,
            "measure": ["correlations"] + (["response"] if response else []),
            "correlations": {"n_theta": 12} if dim == 2 else {"n_theta": 6, "n_phi": 12},
        },
        source="synthetic.toml",
    )
    q, qn = q_lattice(q_max, 1.0, dim)
    spec = ClassSpec("isotropic", dim)
    C = spec.correlator(q, ISO)
    Cm = C * (1 + 0.3 * rng.standard_normal(C.shape))
    Cm = 0.5 * (Cm + np.swapaxes(Cm, 1, 2))
    phi = np.arctan2(q[:, 1], q[:, 0])
    nt = scene.n_theta
    if dim == 2:
        idx = np.clip(np.digitize(phi, np.linspace(-np.pi, np.pi, nt + 1)) - 1, 0, nt - 1)
        nb, tc = nt, np.linspace(-np.pi, np.pi, nt + 1)[:-1] + np.pi / nt
    else:
        th = np.arccos(q[:, 2] / np.linalg.norm(q, axis=1))
        it = np.clip(np.digitize(th, np.linspace(0, np.pi, nt + 1)) - 1, 0, nt - 1)
        ip = np.clip(
            np.digitize(phi, np.linspace(-np.pi, np.pi, scene.n_phi + 1)) - 1, 0, scene.n_phi - 1
        )
        idx, nb, tc = (
            it * scene.n_phi + ip,
            nt * scene.n_phi,
            np.linspace(0, np.pi, nt + 1)[:-1] + np.pi / (2 * nt),
        )
    ang = theory_bins(None, {}, q, idx, nb, kernel=lambda qq: spec.correlator(qq, ISO))
    data = {
        "q": q,
        "q_n": qn,
        "C": Cm,
        "C_err": 0.3 * np.abs(C),
        "ang_bin": idx,
        "ang_theta": tc,
        "ang": ang,
        "ang_err": 0.2 * np.abs(ang) + 1e-4,
        "ang_per_packing": np.stack([ang] * 4),
        "packing_phi": rng.uniform(0.86, 0.87, 4),
        "packing_z_minus_ziso": rng.uniform(0.6, 0.7, 4),
        "packing_pressure": rng.uniform(4, 5, 4),
    }
    if dim == 3:
        data["ang_phi"] = np.linspace(-np.pi, np.pi, scene.n_phi + 1)[:-1] + np.pi / scene.n_phi
    if response:
        rt = PointForceModel(scene.protocol, dim)
        ra = rt.response(lambda qq: spec.green(qq, ISO))
        g = scene.response["n_grid"]
        n = ra.shape[1]
        edges = scene.protocol.sector_edges(dim)
        data.update(
            resp_theta=0.5 * (edges[1:] + edges[:-1]),
            resp_ang=ra * (1 + 0.2 * rng.standard_normal(ra.shape)),
            resp_ang_err=0.2 * np.abs(ra) + 0.01,
            resp_coords=(np.arange(g) - g / 2 + 0.5) / g,
            resp_map=rng.standard_normal((g,) * dim + (n,)),
            resp_bg=rng.standard_normal((g,) * dim + (n,)),
        )
    fitres = {"selected": "isotropic", "fits": {"isotropic": _fit_entry("isotropic", dim, ISO)}}
    if dim == 2:
        fitres["fits"]["square"] = _fit_entry("square", 2, {"L11": 0.3, "L12": 0.1, "L33": 0.4})
    return scene, data, fitres


@pytest.fixture(scope="module")
def two_d():
    return _synthetic(2, response=True)


def _images(fig):
    """(axes, mappable) of every colour-mapped panel (colour-bar axes excluded)."""
    cb_axes = {
        id(m.colorbar.ax)
        for ax in fig.axes
        for m in ax.images + ax.collections
        if getattr(m, "colorbar", None) is not None
    }
    out = []
    for ax in fig.axes:
        if id(ax) in cb_axes:
            continue
        for m in ax.images + [
            c
            for c in ax.collections
            if isinstance(c, (QuadMesh, PathCollection)) and c.get_array() is not None
        ]:
            out.append((ax, m))
    return out


def _by_component(imgs):
    """``[(measured, theory), ...]`` of ``_images`` paired by the component in the titles."""
    groups = {}
    for ax, m in imgs:
        groups.setdefault(ax.get_title().split(" ")[0], []).append((ax, m))
    assert all(len(g) == 2 and "measured" in g[0][0].get_title() for g in groups.values())
    return list(groups.values())


def _colorbars(fig):
    return [ax for ax in fig.axes if ax.get_label() == "<colorbar>"]


def _legend_off_the_data(fig):
    fig.canvas.draw()
    assert not any(ax.get_legend() for ax in fig.axes), "a legend sits inside a panel"
    assert fig.legends, "no legend"
    r = fig.canvas.get_renderer()
    lb = fig.legends[0].get_window_extent(r)
    for ax in fig.axes:
        if ax.get_visible() and ax.get_label() != "<colorbar>":
            assert not lb.overlaps(ax.get_window_extent(r)), "legend overlaps a panel"


def _has_pi_ticks(ax):
    return any("pi" in t.get_text() or "π" in t.get_text() for t in ax.get_xticklabels())


def test_pinch_points_labels_colourbars_and_a_shared_unclipped_scale(two_d):
    scene, data, fitres = two_d
    fig = plot.fig_pinch_points(scene, data, fitres)
    imgs = _images(fig)
    assert len(imgs) == 12 and len(_colorbars(fig)) == 6
    for (ax_m, im_m), (ax_t, im_t) in _by_component(imgs):
        assert im_m.get_clim() == im_t.get_clim()
        lo, hi = im_m.get_clim()
        both = np.concatenate(
            [np.ravel(im_m.get_array().compressed()), np.ravel(im_t.get_array().compressed())]
        )
        assert lo <= both.min() and both.max() <= hi, "measured or theory values clip"
        for ax in (ax_m, ax_t):
            assert (
                "q_x" in ax.get_xlabel()
                and "2\\pi/L" in ax.get_xlabel()
                and "q_y" in ax.get_ylabel()
            )
            assert len(ax.get_xticks()) >= 3
    assert all("varepsilon" in cb.get_ylabel() for cb in _colorbars(fig))
    plt.close(fig)


def test_angular_profiles_y_label_pi_ticks_and_legend_off_the_data(two_d):
    scene, data, fitres = two_d
    fig = plot.fig_angular(scene, data, fitres)
    panels = [ax for ax in fig.axes if ax.get_visible()]
    assert len(panels) == 6
    for ax in panels:
        assert ax.get_ylabel() and "varepsilon" in ax.get_ylabel() and _has_pi_ticks(ax)
    _legend_off_the_data(fig)
    plt.close(fig)


@pytest.mark.parametrize("name", ["fig_real_space", "fig_response_maps"])
def test_maps_have_axes_in_L_and_a_colourbar_each(two_d, name):
    scene, data, fitres = two_d
    fig = getattr(plot, name)(scene, data, fitres)
    imgs = _images(fig)
    assert imgs
    for ax, _ in imgs:
        assert (
            "($L$)" in ax.get_xlabel() and "($L$)" in ax.get_ylabel() and len(ax.get_xticks()) >= 3
        )
    n_cb = len(_colorbars(fig))
    # real space: one bar per measured/theory pair; response: background + (measured, theory)
    assert n_cb == (len(imgs) // 2 if name == "fig_real_space" else 2 * len(imgs) // 3)
    if name == "fig_real_space":
        pairs = _by_component(imgs)
    else:  # rows: background, measured, theory
        pairs = [(imgs[i + 1], imgs[i + 2]) for i in range(0, len(imgs), 3)]
        assert all(
            "measured" in a.get_title() and "theory" in b.get_title() for (a, _), (b, _) in pairs
        )
    for (_, a), (_, b) in pairs:
        assert a.get_clim() == b.get_clim()
    plt.close(fig)


def test_response_angular_pi_ticks_visible_nu_half_and_legend_off(two_d):
    scene, data, fitres = two_d
    fig = plot.fig_response_angular(scene, data, fitres)
    panels = [ax for ax in fig.axes if ax.get_visible()]
    for ax in panels:
        assert _has_pi_ticks(ax) and ax.get_ylabel()
        for line in ax.get_lines():
            if "0.50" in line.get_label():
                r, g, b = to_rgb(line.get_color())
                assert 0.2126 * r + 0.7152 * g + 0.0722 * b < 0.7, "the nu = 0.5 curve is too pale"
    _legend_off_the_data(fig)
    plt.close(fig)


@pytest.mark.slow
def test_scene_figures_write_every_png(two_d, tmp_path):
    scene, data, fitres = two_d
    names = []
    paths = plot.scene_figures(scene, data, fitres, tmp_path, progress=names.append)
    assert (
        [p.split("/")[-1] for p in paths]
        == names
        == [
            "ensemble.png",
            "pinch_points.png",
            "angular_profiles.png",
            "real_space.png",
            "response_maps.png",
            "response_angular.png",
        ]
    )
    assert all((tmp_path / n).stat().st_size > 10_000 for n in names)


@pytest.mark.slow
def test_hammer_has_no_blank_bins_and_a_colourbar_per_component():
    scene, data, fitres = _synthetic(3, response=False)
    fig = plot.fig_hammer(scene, data, fitres)
    meshes = [m for _, m in _images(fig) if isinstance(m, QuadMesh)]
    dots = [m for _, m in _images(fig) if isinstance(m, PathCollection)]
    assert len(meshes) == 21 and len(dots) == 21 and len(_colorbars(fig)) == 21
    for m in meshes:
        assert np.all(np.isfinite(np.ma.filled(m.get_array(), np.nan))), (
            "blank bins in the theory map"
        )
    for d, m in zip(dots, meshes):
        assert d.get_clim() == m.get_clim()
        assert np.all(np.isfinite(d.get_array()))
        assert len(d.get_offsets()) >= 2 * 13  # every lattice direction and its antipode
    plt.close(fig)
