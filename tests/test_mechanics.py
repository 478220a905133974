"""Mechanical moduli from the Hessian (vctg_sim.mechanics.hessian / mechanics / strained_cell /
mechanics_ensemble): every check compares two independent routes or recovers a known
value."""

from __future__ import annotations

import numpy as np
import pytest
import sympy as sp

from vctg_sim.mechanics.elastic_moduli import (
    ElasticModuli,
    isotropic_moduli,
    mandel_eigenvalues,
    prestress_tensor,
)
from vctg_sim.mechanics.hessian import (
    ContactNetwork,
    HessianModes,
    affine_energy_tensor,
    affine_force_field,
    born_tensor,
    contact_network,
    pair_hessian,
    virial_stress,
)
from vctg_sim.mechanics.moduli_ensemble import (
    INCLUSION_RULE,
    MechanicalEnsemble,
    decompression_series,
    fit_power_law,
)
from vctg_sim.mechanics.strained_cell import StrainedCell, finite_difference_moduli
from vctg_sim.packing.jammed import jam
from vctg_theory.voigt import tensor_to_voigt_matrix


@pytest.fixture(scope="module")
def pack2d():
    p = jam(2, 64, 0.86, seed=1)
    assert p.jammed
    return p


@pytest.fixture(scope="module")
def pack3d_stable():
    p = jam(3, 64, 0.68, seed=3)  # stable fixed cell (seeds 3, 4, 6, 8, 10 are)
    assert p.jammed
    return p


@pytest.fixture(scope="module")
def pack3d_unstable():
    p = jam(3, 64, 0.68, seed=1)
    assert p.jammed
    return p


def _shifted(net: ContactNetwork, du=None, strain=None) -> ContactNetwork:
    dr = net.dr.copy()
    if strain is not None:
        dr = dr @ (np.eye(net.dim) + strain).T
    if du is not None:
        dr = dr + du[net.i] - du[net.j]
    return ContactNetwork(
        i=net.i,
        j=net.j,
        dr=dr,
        a_ij=net.a_ij,
        eps=net.eps,
        volume=net.volume,
        n=net.n,
        grains=net.grains,
    )


@pytest.mark.parametrize("which", ["pack2d", "pack3d_stable"])
def test_hessian_and_affine_force_field_are_derivatives_of_the_forces(which, request):
    """H = -dF/dx and Xi = -dF/d eps by central differences of the net contact forces."""
    net = contact_network(request.getfixturevalue(which))
    rng = np.random.default_rng(3)
    h = 1e-7
    du = rng.normal(size=(net.n, net.dim))
    dF = (_shifted(net, du=h * du).net_force() - _shifted(net, du=-h * du).net_force()) / (2 * h)
    Hdu = pair_hessian(net) @ du.ravel()
    assert np.abs(Hdu + dF.ravel()).max() < 1e-5 * np.abs(Hdu).max()
    E = rng.normal(size=(net.dim, net.dim))
    E = 0.5 * (E + E.T)
    dF = (_shifted(net, strain=h * E).net_force() - _shifted(net, strain=-h * E).net_force()) / (
        2 * h
    )
    XiE = np.einsum("gkl,kl->g", affine_force_field(net), E)
    assert np.abs(XiE + dF.ravel()).max() < 1e-5 * np.abs(XiE).max()


def test_born_term_of_a_dilute_pair_equals_its_symbolic_second_derivative():
    """One contact in a cell of volume V: sympy differentiates V(|(I+eps) r|) (linear
    strain) and V(sqrt(r.(I+2 eta).r)) (Lagrangian) twice; the closed-form Born tensor and
    the affine energy tensor must match, and their difference is the prestress term S(tau)."""
    dim, vol, eps_e = 3, 2.5, 1.3
    r0 = np.array([0.031, -0.017, 0.022])
    a = 1.02 * np.linalg.norm(r0)
    net = ContactNetwork(
        i=np.array([0]),
        j=np.array([1]),
        dr=r0[None],
        a_ij=np.array([a]),
        eps=eps_e,
        volume=vol,
        n=2,
        grains=np.arange(2),
    )
    pairs = [(0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)]
    syms = sp.symbols("e0:6")
    e = sp.zeros(dim, dim)
    for s, (i, j) in zip(syms, pairs):
        e[i, j] = e[j, i] = s
    rs = sp.Matrix([sp.Float(c, 30) for c in r0])
    law = lambda r: sp.Float(eps_e, 30) / 2 * (1 - r / sp.Float(a, 30)) ** 2  # noqa: E731
    routes = {
        "linear": law(sp.sqrt(((sp.eye(dim) + e) * rs).dot((sp.eye(dim) + e) * rs))),
        "lagrangian": law(sp.sqrt(rs.dot((sp.eye(dim) + 2 * e) * rs))),
    }
    zero = {s: 0 for s in syms}
    T = {}
    for name, expr in routes.items():
        # d^2/ds_a ds_b of the symmetric parametrisation = R_a R_b T_ab (tensor components)
        M = np.array(sp.hessian(expr, syms).subs(zero).evalf(20), dtype=float)
        w = np.array([1.0 if i == j else 2.0 for i, j in pairs])
        Tv = M / np.outer(w, w) / vol
        T4 = np.zeros((dim,) * 4)
        for p, (i, j) in enumerate(pairs):
            for q, (k, l) in enumerate(pairs):
                for ii, jj in {(i, j), (j, i)}:
                    for kk, ll in {(k, l), (l, k)}:
                        T4[ii, jj, kk, ll] = Tv[p, q]
        T[name] = T4
    scale = np.abs(T["lagrangian"]).max()
    assert np.abs(born_tensor(net) - T["lagrangian"]).max() < 1e-12 * scale
    assert np.abs(affine_energy_tensor(net) - T["linear"]).max() < 1e-12 * scale
    S = prestress_tensor(virial_stress(net))
    assert np.abs(affine_energy_tensor(net) - born_tensor(net) - S).max() < 1e-12 * scale


def test_pressure_and_prestress_relations(pack2d):
    m = ElasticModuli().compute(pack2d)
    assert m.pressure == pytest.approx(pack2d.pressure, rel=1e-12)
    # two routes to the affine Lagrangian tensor: the K-block route minus S(tau) vs nnnn
    assert (
        np.abs(m.affine - prestress_tensor(m.stress) - m.born).max() < 1e-10 * np.abs(m.born).max()
    )
    iso_e, iso_b = m.isotropic("energy"), m.isotropic("stress_response")
    # under prestress: the stress-response bulk/shear differ by O(p) (exact for tau = -p I)
    p_iso = -np.trace(m.stress) / 2
    assert iso_b.bulk - iso_e.bulk == pytest.approx(p_iso / 2, rel=1e-9)
    assert iso_b.shear - iso_e.shear == pytest.approx(-p_iso / 2, rel=1e-9)
    assert m.force_residual < 1e-10 and m.solve_residual < 1e-12


@pytest.mark.parametrize("which, step", [("pack2d", 1e-6), ("pack3d_unstable", 1e-6)])
def test_elastic_tensors_match_quasistatic_finite_differences(which, step, request):
    """Strain the cell, re-minimise (Newton, reduced coordinates), difference the Cauchy
    stress and the relaxed energy: both Hessian-route tensors must agree."""
    p = request.getfixturevalue(which)
    m = ElasticModuli().compute(p)
    fd = finite_difference_moduli(p, step=step)
    assert fd.all_converged and fd.max_residual < 1e-11
    assert not fd.contacts_changed
    for name in ("stress_response", "energy"):
        ref = getattr(m, name)
        err = np.abs(getattr(fd, name) - ref).max() / np.abs(ref).max()
        assert err < 1e-4, (name, err)


@pytest.mark.parametrize("which", ["pack2d", "pack3d_stable"])
def test_hessian_psd_with_exactly_d_translational_zero_modes(which, request):
    p = request.getfixturevalue(which)
    hm = HessianModes(n_modes=8).compute(p)
    assert hm.method == "dense" and hm.positive_semidefinite
    assert hm.n_zero == p.dim and hm.translation_overlap == pytest.approx(1.0, abs=1e-9)
    assert hm.rigid_spectrum and hm.lowest_nontrivial[0] > 1e-4 * hm.k_med
    # the sparse shift-invert path finds the same lowest eigenvalues
    sp_modes = HessianModes(n_modes=8, dense_max=0).compute(p)
    assert sp_modes.method == "eigsh"
    assert np.allclose(sp_modes.lowest_nontrivial, hm.lowest_nontrivial, rtol=1e-8)
    # a grain stripped of its contacts adds d zero modes, which are not translations
    net = contact_network(p)
    g = 5
    keep = (net.i != g) & (net.j != g)
    cut = ContactNetwork(
        i=net.i[keep],
        j=net.j[keep],
        dr=net.dr[keep],
        a_ij=net.a_ij[keep],
        eps=net.eps,
        volume=net.volume,
        n=net.n,
        grains=net.grains,
    )
    hm_cut = HessianModes(n_modes=10).compute(cut)
    assert hm_cut.n_zero == 2 * p.dim and not hm_cut.rigid_spectrum


def test_unstable_cell_detected_by_both_routes_and_excluded(pack3d_stable, pack3d_unstable):
    """A negative elastic-tensor eigenvalue (fixed cell unstable to homogeneous strain) is
    flagged, confirmed by the finite-difference tensor, and excluded from averages by the
    stated rule while its record is kept."""
    bad = ElasticModuli().compute(pack3d_unstable)
    good = ElasticModuli().compute(pack3d_stable)
    assert not bad.cell_stable and good.cell_stable
    fd = finite_difference_moduli(pack3d_unstable, step=1e-6, energy=False)
    fd_eig = mandel_eigenvalues(fd.stress_response)
    assert np.allclose(fd_eig, bad.cell_eigenvalues, rtol=1e-4, atol=1e-6 * abs(fd_eig).max())
    assert fd_eig[0] < 0
    ens = MechanicalEnsemble().compute([pack3d_stable, pack3d_unstable])
    assert list(ens.included) == [True, False]
    assert ens.excluded == {"not_jammed": 0, "solve_failed": 0, "cell_unstable": 1}
    assert ens.summary["n"] == 1 and ens.summary_all_solved["n"] == 2
    assert ens.summary["pressure"]["mean"] == pytest.approx(pack3d_stable.pressure)
    assert "Mandel eigenvalues" in ens.rule and ens.rule == INCLUSION_RULE
    arr = ens.as_arrays()
    assert arr["hessian_stress_response_voigt"].shape == (2, 6, 6)
    assert (
        list(arr["hessian_included"]) == [True, False]
        and arr["hessian_excluded_cell_unstable"] == 1
    )
    assert arr["hessian_mean_pressure"] == pytest.approx(pack3d_stable.pressure)
    assert np.allclose(arr["hessian_stress_response_voigt"][1], bad.voigt("stress_response"))


def test_isotropic_projection_recovers_lame_constants():
    lam, mu = 3.0, 0.7
    for d in (2, 3):
        e = np.eye(d)
        T = lam * np.einsum("ij,kl->ijkl", e, e) + mu * (
            np.einsum("ik,jl->ijkl", e, e) + np.einsum("il,jk->ijkl", e, e)
        )
        iso = isotropic_moduli(T)
        assert iso.lam == pytest.approx(lam) and iso.shear == pytest.approx(mu)
        assert iso.bulk == pytest.approx(lam + 2 * mu / d) and iso.anisotropy < 1e-14
        L = tensor_to_voigt_matrix(T, d)
        assert L[-1, -1] == pytest.approx(2 * mu) and L[0, 0] == pytest.approx(lam + 2 * mu)
        eig = mandel_eigenvalues(T)
        assert eig[-1] == pytest.approx(d * iso.bulk) and np.allclose(eig[:-1], 2 * mu)


def test_bulk_modulus_matches_the_compression_curve(pack2d):
    """B = -V dP/dV from the Hessian vs the simulator's own re-jam (FIRE) of the same
    packing at a slightly smaller phi: in the fixed unit box phi dp/dphi = B - p."""
    m = ElasticModuli().compute(pack2d)
    B = m.isotropic("stress_response").bulk
    dphi = 1e-5
    b = jam(
        2, pack2d.n, pack2d.phi_nominal - dphi, seed=pack2d.seed, initial_positions=pack2d.positions
    )
    assert b.jammed and np.array_equal(b.contacts, pack2d.contacts)
    slope = pack2d.phi_nominal * (pack2d.pressure - b.pressure) / dphi
    assert slope == pytest.approx(B - pack2d.pressure, rel=1e-4)


def test_power_law_fit_recovers_a_known_exponent():
    rng = np.random.default_rng(0)
    x = np.tile(np.geomspace(1e-3, 1e-1, 6), (12, 1)) * rng.uniform(0.9, 1.1, (12, 6))
    y = 0.8 * x**0.5 * rng.lognormal(0, 0.1, x.shape)
    f = fit_power_law(x, y, n_boot=400)
    assert abs(f["exponent"] - 0.5) < 3 * f["error"] and f["error"] < 0.03
    y[:, -1] = -1.0  # a level with a negative mean is not used
    assert not fit_power_law(x, y, n_boot=10)["levels_used"][-1]


def test_bad_input_is_rejected_with_a_clear_error(pack2d):
    with pytest.raises(ValueError, match="packing must be a Packing"):
        contact_network("not a packing")
    with pytest.raises(ValueError, match="system must be a Packing or ContactNetwork"):
        ElasticModuli().compute(np.zeros(3))
    with pytest.raises(ValueError, match="strain must be a symmetric"):
        StrainedCell(pack2d).relax(np.array([[0.0, 1e-6], [0.0, 0.0]]))
    with pytest.raises(ValueError, match="name must be one of"):
        ElasticModuli().compute(pack2d).voigt("bulk")
    with pytest.raises(ValueError, match="deltas must be"):
        decompression_series(2, 64, 0, [0.01, 0.02])


@pytest.mark.slow
def test_shear_to_bulk_ratio_scales_with_distance_to_jamming():
    """O'Hern et al. (2003), harmonic contacts: G/B ~ (phi - phi_J)^(1/2), p ~ (phi - phi_J).
    Small version of benchmarks/bench_mechanics.py: 2D N=128, 4 decompression histories."""
    deltas = [0.05, 0.015, 0.005]
    S = 4
    x, G, B, p = (np.full((S, len(deltas)), np.nan) for _ in range(4))
    for s in range(S):
        pk, phi_J = decompression_series(2, 128, s, deltas)
        for k, rec in enumerate(MechanicalEnsemble().compute(pk).records):
            x[s, k] = pk[k].phi_nominal - phi_J
            G[s, k] = rec["stress_response_shear"]
            B[s, k] = rec["stress_response_bulk"]
            p[s, k] = rec["pressure"]
    f_p = fit_power_law(x, p, n_boot=200)
    f_gb = fit_power_law(x, G, denominator=B, n_boot=200)
    assert f_p["exponent"] == pytest.approx(1.0, abs=0.1)
    assert abs(f_gb["exponent"] - 0.5) < max(3 * f_gb["error"], 0.15), f_gb


@pytest.mark.slow
def test_energy_tensor_agrees_with_jax_md(pack2d):
    """jax_md.elasticity.athermal_moduli on the same non-rattler network (soft_sphere_pair,
    alpha = 2, periodic_general box, fractional coordinates) is the linear-strain energy
    tensor; its CG solve tolerance is 1e-7."""
    jax = pytest.importorskip("jax")
    pytest.importorskip("jax_md")
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    from jax_md import elasticity, energy, space

    p = pack2d
    keep = ~p.rattler
    x = p.positions[keep] + (p.positions_lo[keep] if p.positions_lo is not None else 0.0)
    radii = p.radii[keep]
    large = radii > 1.2 * radii.min()
    r_sp = np.array([radii[~large][0], radii[large][0]])
    box = jnp.eye(p.dim) * p.box
    disp, _ = space.periodic_general(box, fractional_coordinates=True)
    efn = energy.soft_sphere_pair(
        disp,
        species=jnp.asarray(large.astype(np.int32)),
        sigma=jnp.asarray(r_sp[:, None] + r_sp[None, :]),
        epsilon=1.0,
        alpha=2.0,
    )
    C, converged = elasticity.athermal_moduli(efn, check_convergence=True)(
        jnp.asarray(x / p.box), box
    )
    C = np.asarray(C)
    m = ElasticModuli().compute(p)
    assert bool(converged)
    assert np.abs(C - m.energy).max() < 1e-6 * np.abs(m.energy).max()
