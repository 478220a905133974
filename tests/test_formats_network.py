"""vctg_sim.formats.contact_network: grain stresses from measured contact forces, the
per-grain balance check, and the correlation measurement run on a ForceNetwork."""

import functools

import numpy as np
import pytest

from vctg_sim.formats import ForceNetwork, cell_matrix, force_network
from vctg_sim.observables.grain_stress import extract_stress_grains
from vctg_sim.observables.stress_correlation import StressCorrelation
from vctg_sim.packing import ImplausibleInputWarning, Packing, jam, relax, simple_shear_cell

RTOL = 1e-12


@functools.cache
def native(kind):
    if kind == "2d":
        return jam(2, 64, phi=0.88, seed=1)
    if kind == "3d":
        return jam(3, 64, phi=0.70, seed=1)
    if kind == "2d-shear":
        return jam(2, 64, phi=0.88, seed=2, cell=simple_shear_cell(2, 0.3))
    if kind == "2d-rattler":
        return jam(2, 64, phi=0.86, seed=3)
    raise KeyError(kind)


@pytest.mark.parametrize("kind", ["2d", "3d", "2d-shear", "2d-rattler"])
@pytest.mark.parametrize("points", [False, True])
def test_network_of_native_forces_has_the_packings_stresses(kind, points):
    p = native(kind)
    net = ForceNetwork.from_packing(p, with_contact_points=points)
    assert isinstance(net, Packing)
    np.testing.assert_array_equal(net.rattler, p.rattler)
    np.testing.assert_array_equal(net.contacts, p.contacts)
    scale = np.abs(p.grain_stress).max()
    assert np.abs(net.grain_stress - p.grain_stress).max() <= RTOL * scale
    assert net.pressure == pytest.approx(p.pressure, rel=RTOL)
    assert net.z == p.z and net.phi == pytest.approx(p.phi, rel=1e-15)
    # the native packing is balanced to ftol: so is every grain of its network
    assert net.force_residual <= 10 * p.ftol and net.jammed
    assert np.isnan(net.energy) and net.method == "measured"


@pytest.mark.parametrize("kind", ["2d", "3d", "2d-shear"])
def test_stress_correlation_on_a_network_equals_the_packings(kind):
    p = native(kind)
    net = ForceNetwork.from_packing(p)
    q_max = 14.0
    on_packing = StressCorrelation(q_max, p.dim, box=p.space).compute(p)
    on_network = StressCorrelation(q_max, net.dim, box=net.space).compute(net)
    C = on_packing.C
    assert np.abs(on_network.C - C).max() <= RTOL * np.abs(C).max()
    pos_p, sv_p, _, _ = extract_stress_grains(p)
    pos_n, sv_n, _, _ = extract_stress_grains(net)
    np.testing.assert_array_equal(pos_n, pos_p)
    assert np.abs(sv_n - sv_p).max() <= RTOL * np.abs(sv_p).max()


def _photoelastic_like(p, noise=0.0, seed=0):
    """A packing's contacts as an experiment reports them: both orders (i, j) and (j, i)
    mixed, forces with a measurement error of relative size ``noise``, 3D-stored."""
    rng = np.random.default_rng(seed)
    c, f = p.contacts.copy(), p.contact_forces.copy()
    flip = rng.random(c.shape[0]) < 0.5
    c[flip] = c[flip, ::-1]
    f[flip] = -f[flip]
    f = f * (1 + noise * rng.standard_normal(f.shape))
    return c, f


def test_contact_order_does_not_matter_and_2d_as_3d():
    p = native("2d")
    c, f = _photoelastic_like(p)
    x3 = np.column_stack([p.positions, np.zeros(p.n)])
    f3 = np.column_stack([f, np.zeros(len(f))])
    h = np.eye(3)
    net = force_network(x3, p.radii, h, c, f3, source="discs.csv")
    assert net.dim == 2
    np.testing.assert_array_equal(net.contacts, p.contacts)
    assert np.abs(net.grain_stress - p.grain_stress).max() <= RTOL * np.abs(p.grain_stress).max()


def test_max_residual_flags_or_refuses():
    p = native("2d")
    c, f = _photoelastic_like(p, noise=0.05, seed=1)
    net = force_network(p.positions, p.radii, 1.0, c, f, max_residual=0.1)
    assert net.unbalanced.any() and not net.unbalanced.all()
    np.testing.assert_array_equal(net.unbalanced, net.grain_residual > 0.1)
    assert not net.converged and not net.jammed and net.ftol == 0.1
    quiet = force_network(p.positions, p.radii, 1.0, c, f)
    assert not quiet.unbalanced.any() and quiet.converged and quiet.force_residual > 0.01
    with pytest.raises(ValueError, match="grains out of force balance above max_residual") as e:
        force_network(
            p.positions,
            p.radii,
            1.0,
            c,
            f,
            max_residual=0.1,
            unbalanced="refuse",
            source="run7.csv frame 0",
        )
    assert "\n" not in str(e.value) and "run7.csv frame 0" in str(e.value)


def test_min_force_makes_rattlers_recursively():
    p = native("2d")
    c, f = p.contacts, p.contact_forces.copy()
    # silence every contact of grain 0 but two: it becomes a rattler (fewer than d + 1)
    mine = np.flatnonzero((c == 0).any(axis=1))
    f[mine[2:]] = 0.0
    net = force_network(p.positions, p.radii, 1.0, c, f)
    assert net.rattler[0] and np.all(net.grain_stress[0] == 0)
    assert not np.any((net.contacts == 0).any(axis=1))
    tiny = force_network(
        p.positions,
        p.radii,
        1.0,
        c,
        p.contact_forces,
        min_force=np.linalg.norm(p.contact_forces, axis=1).max(),
    )
    assert tiny.rattler.all() and tiny.contacts.shape[0] == 0


def test_length_and_force_scales():
    p = native("3d")
    net = force_network(
        p.positions, p.radii, 1.0, p.contacts, p.contact_forces, length_scale=1e-3, force_scale=2.0
    )  # mm -> m, a force unit
    assert net.box == pytest.approx(1e-3)
    np.testing.assert_allclose(
        net.grain_stress,
        2e-3 * p.grain_stress,
        rtol=0,
        atol=RTOL * 2e-3 * np.abs(p.grain_stress).max(),
    )


def test_save_and_load_keep_the_network(tmp_path):
    p = native("2d-shear")
    net = ForceNetwork.from_packing(p, with_contact_points=True, max_residual=1e-6)
    net.save(tmp_path / "net.npz")
    back = ForceNetwork.load(tmp_path / "net.npz")
    assert isinstance(back, ForceNetwork) and back.max_residual == 1e-6
    np.testing.assert_array_equal(back.grain_residual, net.grain_residual)
    np.testing.assert_array_equal(back.contact_points, net.contact_points)
    np.testing.assert_array_equal(back.grain_stress, net.grain_stress)
    plain = Packing.load(tmp_path / "net.npz")  # any Packing reader takes it
    np.testing.assert_array_equal(plain.grain_stress, net.grain_stress)


def test_a_network_can_be_re_minimised_as_a_harmonic_packing():
    p = native("2d")
    r = relax(ForceNetwork.from_packing(p))
    assert type(r) is Packing and r.converged


@pytest.mark.parametrize(
    "bad, match",
    [
        ("self", "joins grain 3 to itself"),
        ("range", r"contact indices must lie in \[0, 64\)"),
        ("float_contacts", "contacts must be \\[m, 2\\] integer"),
        ("force_shape", "forces must be \\[m, 2\\]"),
        ("nan_force", "forces contain NaN or inf"),
        ("points", "contact_points must be"),
        ("policy", "unbalanced must be one of"),
        ("scale", "force_scale must be a finite number > 0"),
    ],
)
def test_network_input_errors(bad, match):
    p = native("2d")
    c, f = p.contacts.copy(), p.contact_forces.copy()
    kw = {}
    if bad == "self":
        c[0] = [3, 3]
    elif bad == "range":
        c[0, 1] = 64
    elif bad == "float_contacts":
        c = c.astype(float)
    elif bad == "force_shape":
        f = f[:, :1]
    elif bad == "nan_force":
        f[2, 0] = np.nan
    elif bad == "points":
        kw["contact_points"] = np.zeros((3, 2))
    elif bad == "policy":
        kw["unbalanced"] = "drop"
    elif bad == "scale":
        kw["force_scale"] = -1.0
    with pytest.raises(ValueError, match=match) as e:
        force_network(p.positions, p.radii, 1.0, c, f, source="exp.h5", **kw)
    assert "\n" not in str(e.value) and str(e.value).startswith("exp.h5: ")


def test_forces_with_the_wrong_sign_warn():
    p = native("2d")
    with pytest.warns(ImplausibleInputWarning, match="negate them"):
        force_network(p.positions, p.radii, cell_matrix(p), p.contacts, -p.contact_forces)
