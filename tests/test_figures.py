"""Figures a referee can read, checked on the drawn matplotlib objects: text >= 8 pt and
inside the figure, no two tick labels overlapping (their boxes from the renderer), every
axis labelled (or beside the panel whose axis it shares), a colour bar beside every
colour-mapped panel with that panel's scale, a sequential map from 0 for data that are all
>= 0 and a diverging symmetric one otherwise, no blank map without a "zero by symmetry"
note, legends off the data, pi ticks on every angle axis.

Every figure of a small 2D and a small 3D scene is drawn from synthetic data (the isotropic
theory on the lattice plus noise), so the checks are about the figures, not a simulation;
the transforms the figures use are checked against independent routes."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.collections import PathCollection
from matplotlib.colors import to_rgb
from matplotlib.image import AxesImage
from matplotlib.text import Text
from matplotlib.transforms import Bbox

from vctg_sim.observables.stress_correlation import hammer, q_lattice
from vctg_sim.scene import figures as plot
from vctg_sim.scene.figure_style import DIVERGING, SEQUENTIAL, colour_scale
from vctg_sim.scene.figures_mechanics import fig_mechanics
from vctg_sim.scene.figures_shear import fig_stress_strain
from vctg_sim.scene.measure import theory_bins
from vctg_sim.scene.mechanics import PREFIX, QUANTITIES, TENSORS
from vctg_sim.scene.run import parse_scene
from vctg_sim.storage.npzfile import write_npz
from vctg_theory.fit import ClassSpec
from vctg_theory.pointforce import PointForceModel

ISO = {"K": 0.05, "nu": 0.3}
MIN_PT = 8.0


def _fit_entry(name, params):
    return {
        "base_class": name,
        "rotated": False,
        "params": {k: {"value": v} for k, v in params.items()},
        "derived": {
            "K": {"value": ISO["K"], "stderr": 0.002},
            "nu": {"value": ISO["nu"], "stderr": 0.02, "identified": True},
        },
    }


def _hessian(rng, P, dim, excluded=0):
    """``hessian_*`` arrays of ``P`` packings, the first ``excluded`` of them left out."""
    inc = np.ones(P, bool)
    inc[:excluded] = False
    d = {
        f"{PREFIX}included": inc,
        f"{PREFIX}ok": np.ones(P, bool),
        f"{PREFIX}cell_stable": inc.copy(),
        f"{PREFIX}pressure": rng.uniform(4, 5, P),
        f"{PREFIX}cell_min_eigenvalue": np.where(inc, 1.0, -1.0) * rng.uniform(5, 20, P),
    }
    for k in ("not_jammed", "solve_failed", "cell_unstable"):
        d[f"{PREFIX}excluded_{k}"] = np.array(excluded if k == "cell_unstable" else 0)
    for t in TENSORS:
        for q, _ in QUANTITIES:
            d[f"{PREFIX}{t}_{q}"] = rng.uniform(0.1, 0.45, P)
        d[f"{PREFIX}{t}_K_paper"] = rng.uniform(1, 2, P)
    return d


def _synthetic(dim, seed=3):
    rng = np.random.default_rng(seed)
    q_max = 20.0 if dim == 2 else 13.0
    scene = parse_scene(
        {
            "dim": dim,
            "n": 256,
            "phi": 0.88 if dim == 2 else 0.7,
            "packings": 6,
            "q_max": q_max,
            "workers": 1,
            "measure": ["correlations", "response", "hessian"],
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
        idx, nb = it * scene.n_phi + ip, nt * scene.n_phi
        tc = np.linspace(0, np.pi, nt + 1)[:-1] + np.pi / (2 * nt)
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
        "ang_per_packing": np.stack([ang] * 6),
        # the 3D demo's packing fractions: their ticks once ran into one string
        "packing_phi": np.array([0.68749, 0.68772, 0.6885, 0.68899, 0.68925, 0.68871]),
        "packing_z_minus_ziso": rng.uniform(1.63, 1.73, 6),
        "packing_pressure": rng.uniform(14.5, 16, 6),
    }
    if dim == 3:
        data["ang_phi"] = np.linspace(-np.pi, np.pi, scene.n_phi + 1)[:-1] + np.pi / scene.n_phi
    rt = PointForceModel(scene.protocol, dim)
    ra = rt.response(lambda qq: spec.green(qq, ISO))
    g = 16 if dim == 3 else scene.response["n_grid"]
    n = ra.shape[1]
    edges = scene.protocol.sector_edges(dim)
    bg = rng.standard_normal((g,) * dim + (n,))
    bg[(g // 2,) * dim] = 1e3  # the forced grain's own stress, always in the centre cell
    data.update(
        resp_theta=0.5 * (edges[1:] + edges[:-1]),
        resp_ang=ra * (1 + 0.2 * rng.standard_normal(ra.shape)),
        resp_ang_err=0.2 * np.abs(ra) + 0.01,
        resp_coords=(np.arange(g) - g / 2 + 0.5) / g,
        resp_map=rng.standard_normal((g,) * dim + (n,)),
        resp_bg=bg,
    )
    data.update(_hessian(rng, 6, dim))
    fits = {"isotropic": _fit_entry("isotropic", ISO)}
    if dim == 2:
        fits["square"] = _fit_entry("square", {"L11": 0.3, "L12": 0.1, "L33": 0.4})
    return scene, data, {"selected": "isotropic", "fits": fits}


@pytest.fixture(scope="module")
def two_d():
    return _synthetic(2)


@pytest.fixture(scope="module")
def three_d():
    return _synthetic(3)


# ----------------------------------------------------------------------------- checks
def _colour_mapped(fig):
    """``[(artist, axes, values)]``: every image and coloured scatter off the colour bars."""
    cbar_axes = {id(cb.ax) for cb in _colourbars(fig)}
    out = []
    for ax in fig.axes:
        if id(ax) in cbar_axes or not ax.get_visible():
            continue
        for m in ax.images + ax.collections:
            if isinstance(m, (AxesImage, PathCollection)) and m.get_array() is not None:
                out.append((m, ax, np.ma.filled(np.ma.asarray(m.get_array(), float), np.nan)))
    return out


def _colourbars(fig):
    seen, out = set(), []
    for ax in fig.axes:
        for m in ax.images + ax.collections:
            cb = getattr(m, "colorbar", None)
            if cb is not None and id(cb) not in seen:
                seen.add(id(cb))
                out.append(cb)
    return out


def _extent(artist, ax, r):
    if isinstance(artist, AxesImage):
        return artist.get_window_extent(r)
    xy = ax.transData.transform(artist.get_offsets())
    return Bbox.from_extents(*xy.min(0), *xy.max(0))


def _bar_of(artist, ax, fig, r):
    """The nearest colour bar right of ``artist`` in its row."""
    e = _extent(artist, ax, r)
    best, dist = None, np.inf
    for cb in _colourbars(fig):
        b = cb.ax.get_window_extent(r)
        mid = 0.5 * (e.y0 + e.y1)
        if b.y0 <= mid <= b.y1 and b.x0 >= e.x1 - 2 and b.x0 - e.x1 < dist:
            best, dist = cb, b.x0 - e.x1
    assert best is not None, f"no colour bar right of the panel {ax.get_title()!r}"
    assert dist < 2.6 * fig.dpi, "the colour bar is not beside its panel"
    return best


def _tick_labels(ax):
    """The tick labels ``ax`` draws: those of the ticks inside its view limits."""
    out = []
    for axis in (ax.xaxis, ax.yaxis):
        lo, hi = sorted(axis.get_view_interval())
        tol = 1e-9 * (hi - lo)
        for tick in axis.get_major_ticks(len(axis.get_majorticklocs())):
            if tick.get_loc() is not None and lo - tol <= tick.get_loc() <= hi + tol:
                out += [t for t in (tick.label1, tick.label2) if t.get_visible()]
    return [t for t in out if t.get_text().strip()]


def _texts(fig):
    """Every text the figure draws."""
    ticks = {
        id(t)
        for ax in fig.axes
        for axis in (ax.xaxis, ax.yaxis)
        for tick in axis.majorTicks + axis.minorTicks
        for t in (tick.label1, tick.label2)
    }
    other = [
        t
        for t in fig.findobj(Text)
        if id(t) not in ticks
        and t.get_visible()
        and t.get_text().strip()
        and (t.axes is None or t.axes.get_visible())
    ]
    return other + [t for ax in fig.axes if ax.get_visible() for t in _tick_labels(ax)]


def check_figure(fig):
    """Every check that applies to any figure (see the module docstring)."""
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    fb = fig.bbox
    # text size, and nothing cut at the edge of the figure
    for t in _texts(fig):
        assert t.get_fontsize() >= MIN_PT, f"{t.get_text()!r} at {t.get_fontsize()} pt"
        b = t.get_window_extent(r)
        assert (
            b.x0 >= fb.x0 - 1 and b.x1 <= fb.x1 + 1 and b.y0 >= fb.y0 - 1 and b.y1 <= fb.y1 + 1
        ), f"{t.get_text()!r} leaves the figure"
    # tick labels of all axes (colour bars included): no two boxes overlap
    boxes, names = [], []
    for ax in fig.axes:
        if not ax.get_visible():
            continue
        for t in _tick_labels(ax):
            if True:
                b = t.get_window_extent(r)
                boxes.append([b.x0 + 0.5, b.y0 + 0.5, b.x1 - 0.5, b.y1 - 0.5])
                names.append(t.get_text())
    B = np.array(boxes).reshape(-1, 4)
    over = (
        (B[:, None, 0] < B[None, :, 2])
        & (B[None, :, 0] < B[:, None, 2])
        & (B[:, None, 1] < B[None, :, 3])
        & (B[None, :, 1] < B[:, None, 3])
    )
    np.fill_diagonal(over, False)
    i, j = np.nonzero(over) if over.size else ((), ())
    assert not len(i), f"tick labels overlap: {names[i[0]]!r} and {names[j[0]]!r}"
    # every axis labelled, or beside the panel whose axis it shares
    cbar_axes = {id(cb.ax) for cb in _colourbars(fig)}
    panels = [ax for ax in fig.axes if ax.get_visible() and ax.axison and id(ax) not in cbar_axes]
    for ax in panels:
        noted = any(plot.ZERO_NOTE in t.get_text() for t in ax.texts)
        if noted:
            continue
        assert ax.get_xlabel().strip(), f"x axis of {ax.get_title()!r} unlabelled"
        if any(t in ax.yaxis.get_ticklabels() for t in _tick_labels(ax)):
            assert ax.get_ylabel().strip(), f"y axis of {ax.get_title()!r} unlabelled"
        else:
            p = ax.get_position()
            left = [
                o
                for o in panels
                if o is not ax
                and abs(o.get_position().y0 - p.y0) < 1e-6
                and 0 < p.x0 - o.get_position().x1 < 0.05
            ]
            assert left and left[0].get_ylabel() and left[0].get_ylim() == ax.get_ylim(), (
                f"y axis of {ax.get_title()!r}: no ticks and no labelled neighbour"
            )
    for cb in _colourbars(fig):
        assert cb.ax.get_ylabel().strip(), "colour bar without a label"
    # colour maps: a bar beside every panel with its scale; the kind of map by the data
    groups = {}
    for m, ax, v in _colour_mapped(fig):
        cb = _bar_of(m, ax, fig, r)
        assert tuple(m.get_clim()) == tuple(cb.mappable.get_clim()), "panel and bar differ"
        assert m.cmap.name == cb.mappable.cmap.name
        finite = v[np.isfinite(v)]
        assert finite.size and np.abs(finite).max() > 0, "a blank colour-mapped panel"
        groups.setdefault(id(cb), []).append((m, finite))
    for members in groups.values():
        vals = np.concatenate([f for _, f in members])
        lo, hi = members[0][0].get_clim()
        if vals.min() >= 0:
            assert members[0][0].cmap.name == SEQUENTIAL and lo == 0, "non-negative data"
        else:
            assert members[0][0].cmap.name == DIVERGING and lo == -hi, "signed data"
    # a panel frame with nothing in it must say why
    for ax in panels:
        drawn = ax.images or ax.collections or ax.lines or ax.patches
        assert drawn or any(plot.ZERO_NOTE in t.get_text() for t in ax.texts), (
            f"blank panel {ax.get_title()!r} without a note"
        )
    return r


def _unclipped(fig):
    """Measured and theory of one component share one scale that spans both."""
    r = fig.canvas.get_renderer()
    by_bar = {}
    for m, ax, v in _colour_mapped(fig):
        by_bar.setdefault(id(_bar_of(m, ax, fig, r)), []).append((m, v))
    for members in by_bar.values():
        lo, hi = members[0][0].get_clim()
        vals = np.concatenate([v[np.isfinite(v)] for _, v in members])
        assert lo <= vals.min() + 1e-15 and vals.max() <= hi + 1e-15, "a panel clips"
    return by_bar


def _legend_off_the_data(fig):
    assert not any(ax.get_legend() for ax in fig.axes), "a legend sits inside a panel"
    assert fig.legends, "no legend"
    r = fig.canvas.get_renderer()
    lb = fig.legends[0].get_window_extent(r)
    for ax in fig.axes:
        if ax.get_visible():
            assert not lb.overlaps(ax.get_window_extent(r)), "legend overlaps a panel"


def _has_pi_ticks(ax):
    return any("pi" in t.get_text() or "π" in t.get_text() for t in ax.get_xticklabels())


FIGS_2D = (
    "fig_pinch_points",
    "fig_angular",
    "fig_real_space",
    "fig_response_maps",
    "fig_response_angular",
)
FIGS_3D = (
    "fig_pinch_points",
    "fig_hammer",
    "fig_real_space",
    "fig_response_maps",
    "fig_response_angular",
)


# ----------------------------------------------------------------------------- tests
@pytest.fixture(scope="module", params=[2, 3], ids=["2d", "3d"])
def drawn(request, two_d, three_d):
    """``(dim, scene data, {figure function: Figure})``: every figure of the scene, drawn."""
    scene, data, fitres = two_d if request.param == 2 else three_d
    th = plot._Theory(scene, data, fitres)
    figs = {
        n: getattr(plot, n)(scene, data, fitres, None, th)
        for n in (FIGS_2D if request.param == 2 else FIGS_3D)
    }
    figs["fig_ensemble"] = plot.fig_ensemble(scene, data)
    figs["fig_mechanics"] = fig_mechanics(scene, data, fitres)
    yield request.param, (scene, data, fitres), figs
    for fig in figs.values():
        plt.close(fig)


def test_every_figure_is_readable(drawn):
    for fig in drawn[2].values():
        check_figure(fig)


def test_maps_share_an_unclipped_scale_and_3d_shows_every_component(drawn):
    dim, _, figs = drawn
    n_pairs = 6 if dim == 2 else 21
    for name in ("fig_pinch_points", "fig_real_space", "fig_hammer"):
        if name not in figs:
            continue
        fig = figs[name]
        fig.canvas.draw()
        groups = _unclipped(fig)
        # one bar per component, both panels drawn (the isotropic theory vanishes nowhere)
        assert len(groups) == n_pairs and all(len(g) == 2 for g in groups.values())
        heads = [t.get_text() for t in fig.texts]
        if dim == 3 and name != "fig_hammer":
            # xx-xz is odd in the z component: not on z = 0 but on y = 0
            assert any(h.startswith("$C_{xxxz}") and "y = 0" in h for h in heads)
            assert any(h.startswith("$C_{xxxx}") and "z = 0" in h for h in heads)


def test_3d_lattice_slice_is_the_theory_at_those_points(three_d):
    """The q_y = 0 panel of C_xx,xz holds the correlator at the lattice points with n_y = 0
    (evaluated here directly), in (n_x, n_z) order."""
    scene, data, fitres = three_d
    fig = plot.fig_pinch_points(scene, data, fitres)
    theory = [ax for ax in fig.axes if ax.get_title() == "theory: isotropic"]
    heads = [t.get_text() for t in fig.texts if t.get_text().startswith("$C_")]
    k = [i for i, h in enumerate(heads) if h.startswith("$C_{xxxz}")][0]
    img = np.asarray(theory[k].images[0].get_array()).T  # imshow was given img.T
    keep = data["q_n"][:, 1] == 0
    want = ClassSpec("isotropic", 3).correlator(data["q"][keep], ISO)[:, 0, 4]
    M = (img.shape[0] - 1) // 2
    got = img[data["q_n"][keep, 0] + M, data["q_n"][keep, 2] + M]
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15)
    assert np.abs(want).max() > 0.1 * np.abs(data["C"][:, 0, 4]).max()
    plt.close(fig)


def test_a_component_zero_for_the_class_is_noted_without_a_colour_map(two_d):
    scene, data, fitres = two_d
    th = plot._Theory(scene, data, fitres)
    C = th.lattice("isotropic").copy()
    C[:, 0, 2] = C[:, 2, 0] = 0.0  # as if the class forbade C_xx,xy
    th._memo[("lattice", "isotropic")] = C
    fig = plot.fig_pinch_points(scene, data, fitres, None, th)
    check_figure(fig)
    noted = [ax for ax in fig.axes if any(plot.ZERO_NOTE in t.get_text() for t in ax.texts)]
    assert len(noted) == 1 and not noted[0].images
    assert len(_colourbars(fig)) == 6  # the measured panel keeps its bar
    plt.close(fig)


@pytest.mark.parametrize("dim, axis", [(2, None), (3, 2), (3, 0)])
def test_real_space_plane_equals_the_fft_route(dim, axis):
    """Direct sum on a plane through r = 0 vs the periodic FFT of the whole lattice."""
    q, qn = q_lattice(13.0 if dim == 3 else 30.0, 1.0, dim)
    C = ClassSpec("isotropic", dim).correlator(q, ISO)
    coords, full = plot.real_space_from_lattice(qn, C, n_grid=16)
    plane = plot.real_space_plane(qn, C, coords, axis)
    if dim == 3:
        idx = [slice(None)] * 3
        idx[axis] = 8  # coords[8] = 0
        full = full[tuple(idx)]
    np.testing.assert_allclose(plane, full, atol=1e-12 * np.abs(full).max())


def test_hann_taper_and_the_inverse_hammer_projection():
    q = np.array([[0.0, 0.0], [5.0, 0.0], [0.0, 10.0], [30.0, 40.0]])
    np.testing.assert_allclose(plot.hann_taper(q, 10.0), [1.0, 0.5, 0.0, 0.0], atol=1e-15)
    rng = np.random.default_rng(0)
    theta, phi = np.arccos(rng.uniform(-1, 1, 200)), rng.uniform(-np.pi, np.pi, 200)
    t2, p2, inside = plot.hammer_inverse(*hammer(theta, phi))
    assert inside.all()
    np.testing.assert_allclose(t2, theta, atol=1e-9)
    np.testing.assert_allclose(p2, phi, atol=1e-9)
    assert not plot.hammer_inverse(2.9, 0.0)[2]


def test_response_background_scale_leaves_out_the_forced_cells(two_d):
    scene, data, fitres = two_d
    fig = plot.fig_response_maps(scene, data, fitres)
    fig.canvas.draw()
    bg = [m for m, ax, _ in _colour_mapped(fig) if ax.get_title().startswith("background")]
    assert len(bg) == 3
    for m in bg:
        lo, hi = m.get_clim()
        assert lo == -hi and hi < 5.0, "the forced grain's cell set the scale"
        assert m.colorbar.extend != "neither"
    assert "outside the force disc" in fig.texts[0].get_text()
    plt.close(fig)


def test_colour_scale_kinds_and_robust_limits():
    s = colour_scale(np.array([0.0, 1.0, 2.0]), np.array([[0.5, np.nan]]))
    assert (s.kind, s.vmin, s.vmax, s.extend) == ("sequential", 0.0, 2.0, "neither")
    s = colour_scale(np.array([-1.0, 3.0]))
    assert (s.kind, s.vmin, s.vmax) == ("diverging", -3.0, 3.0)
    v = np.r_[np.linspace(-1, 1, 99), 1e3]
    mask = np.zeros(v.size, bool)
    mask[-1] = True
    s = colour_scale(v, percentile=99, exclude=mask)
    assert s.vmax == pytest.approx(np.percentile(np.abs(v[:-1]), 99)) and s.extend == "max"


@pytest.mark.parametrize("outlier", [False, True])
def test_response_angular_references_apart_from_the_fits(two_d, outlier):
    scene, data, fitres = two_d
    if outlier:  # one sector far off: drawn as a triangle on the frame, and said so
        data = {**data, "resp_ang": data["resp_ang"].copy()}
        data["resp_ang"][3, 1] = 50.0
    fig = plot.fig_response_angular(scene, data, fitres)
    fig.canvas.draw()
    panels = [ax for ax in fig.axes if ax.get_visible()]
    for ax in panels:
        assert _has_pi_ticks(ax) and ax.get_ylabel()
        refs = [ln for ln in ax.get_lines() if ln.get_label().startswith("isotropic, ν")]
        fits = [ln for ln in ax.get_lines() if ln.get_label().endswith(("fit", "(selected)"))]
        assert len(refs) == 4 and fits
        for ln in refs:
            r, g, b = to_rgb(ln.get_color())
            assert 0.2126 * r + 0.7152 * g + 0.0722 * b < 0.7, "a reference curve is too pale"
            for f in fits:
                dist = np.linalg.norm(np.subtract(to_rgb(ln.get_color()), to_rgb(f.get_color())))
                assert dist > 0.3, f"{ln.get_label()} looks like {f.get_label()}"
    triangles = sum(ln.get_marker() in ("^", "v") for ax in panels for ln in ax.get_lines())
    assert triangles == outlier
    assert ("open triangles: 1 measured" in fig.texts[0].get_text()) == outlier
    check_figure(fig)
    _legend_off_the_data(fig)
    plt.close(fig)


def test_angular_profiles_pi_ticks_and_legend_off_the_data(two_d):
    scene, data, fitres = two_d
    fig = plot.fig_angular(scene, data, fitres)
    fig.canvas.draw()
    panels = [ax for ax in fig.axes if ax.get_visible()]
    assert len(panels) == 6
    for ax in panels:
        assert "varepsilon" in ax.get_ylabel() and _has_pi_ticks(ax)
    _legend_off_the_data(fig)
    plt.close(fig)


@pytest.mark.parametrize("excluded", [0, 2])
def test_mechanics_legend_lists_the_excluded_only_when_there_are(two_d, excluded):
    scene, data, fitres = two_d
    d = {**data, **_hessian(np.random.default_rng(1), 6, 2, excluded=excluded)}
    fig = fig_mechanics(scene, d, fitres)
    check_figure(fig)
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert any("excluded" in lab for lab in labels) == (excluded > 0)
    crosses = sum(
        len(ln.get_xdata()) for ax in fig.axes for ln in ax.get_lines() if ln.get_marker() == "x"
    )
    assert crosses == 5 * excluded  # nu and G/B (two tensors each) and the eigenvalue panel
    _legend_off_the_data(fig)
    plt.close(fig)


def test_stress_strain_figure(tmp_path):
    rng = np.random.default_rng(2)
    paths = []
    for k in range(3):
        m = 40
        g = np.linspace(0, 0.1, m)
        e = np.cumsum(rng.uniform(-0.2, 1, m))
        curve = {
            "strain": g,
            "stress": np.zeros((m, 2, 2)),
            "pressure": np.full(m, 2.0),
            "shear_stress": 0.1 * np.tanh(20 * g) + 0.005 * rng.standard_normal(m),
            "stress_ratio": np.zeros(m),
            "deviatoric_ratio": np.zeros(m),
            "fabric": np.zeros((m, 2, 2)),
            "energy": e,
            "n_contacts": np.full(m, 500),
            "contacts_made": rng.integers(0, 5, m),
            "contacts_broken": rng.integers(0, 5, m),
            "converged": np.ones(m, bool),
            "remapped": np.zeros(m, bool),
            "residual": np.full(m, 1e-13),
            "cells": np.tile(np.eye(2), (m, 1, 1)),
        }
        paths.append(tmp_path / f"curve_{k}.npz")
        write_npz(paths[-1], curve)
    fig = fig_stress_strain(paths, None)
    check_figure(fig)
    _legend_off_the_data(fig)
    plt.close(fig)
    assert fig_stress_strain(paths, tmp_path / "s.png") == str(tmp_path / "s.png")


@pytest.mark.parametrize("dim", [2, pytest.param(3, marks=pytest.mark.slow)])
def test_scene_figures_in_workers_write_the_same_pngs_as_in_one_process(dim, tmp_path):
    scene, data, fitres = _synthetic(dim, seed=5)
    names = []
    one = plot.scene_figures(scene, data, fitres, tmp_path / "one", workers=1)
    two = plot.scene_figures(scene, data, fitres, tmp_path / "two", names.append, workers=2)
    expect = [
        "ensemble.png",
        "pinch_points.png",
        "angular_profiles.png" if dim == 2 else "hammer.png",
        "real_space.png",
        "response_maps.png",
        "response_angular.png",
        "mechanics.png",
    ]
    assert [p.split("/")[-1] for p in one] == [p.split("/")[-1] for p in two] == expect
    assert sorted(names) == sorted(expect)
    for a, b in zip(one, two):
        assert open(a, "rb").read() == open(b, "rb").read(), a
