"""Stability of the simulator where methods fail: each failure is detected and reported.

(benchmarks/bench_stability.py charts the same regimes; these are the cheap checks.)
"""

import numpy as np
import pytest

from vctg_sim.observables.point_force_response import PointForceResponse, contact_set, point_force
from vctg_sim.packing.jammed import UNJAMMED_ENERGY_PER_GRAIN, jam, relax

DIM = 2
N = 128


def _isostatic_contacts(p):
    """Minimal number of contacts of a rigid periodic network of the non-rattlers:
    d (N' - 1) constraints (global translations are free) + 1 (positive pressure)."""
    return DIM * (p.n_nonrattlers - 1) + 1


def test_below_phi_j_is_reported_unjammed():
    p = jam(DIM, N, phi=0.80, seed=0, ftol=1e-12)
    assert p.converged and p.reason == "converged"
    assert p.jammed is False
    assert p.energy / p.n <= UNJAMMED_ENERGY_PER_GRAIN
    # nothing load-bearing is reported: every grain is a rattler, no stress
    assert p.n_nonrattlers == 0 and p.contacts.shape[0] == 0
    assert p.z == 0.0 and p.pressure == 0.0
    assert not np.any(p.grain_stress)


@pytest.mark.parametrize("method", ["fire", "cg"])
def test_too_small_max_iter_is_reported_not_silent(method):
    p = jam(DIM, N, phi=0.88, seed=1, ftol=1e-12, method=method, max_iter=50)
    assert p.converged is False
    assert p.reason == "max_iter"
    assert p.n_iter <= 50
    assert p.force_residual > p.ftol  # the reported residual says why
    # relax under a force with a tiny budget: same contract
    q = jam(DIM, N, phi=0.88, seed=1, ftol=1e-11)
    assert q.converged
    live = ~q.rattler
    f = np.zeros((N, DIM))
    f[live] = np.random.default_rng(0).normal(size=(live.sum(), DIM))
    f[live] -= f[live].mean(axis=0)  # zero net force
    f *= 1e-2 * np.linalg.norm(q.contact_forces, axis=1).mean()
    r = relax(q, external_force=f, max_iter=3)
    assert r.converged is False and r.reason == "max_iter" and r.force_residual > r.ftol


@pytest.mark.slow
def test_near_phi_j_jammed_implies_isostatic_and_converged():
    """phi_J(N=256) ~ 0.841 +- 0.002 (bench_stability); just above it every packing is
    either reported unjammed or jammed with a rigid (hyperstatic) non-rattler network, and
    never jammed with a residual above tolerance."""
    ftol = 1e-11
    seen = {"jammed": 0, "unjammed": 0}
    for phi in (0.842, 0.846):
        for seed in range(3):
            p = jam(DIM, N, phi=phi, seed=seed, ftol=ftol)
            # the flag and the stored residual agree, always
            assert p.converged == (p.force_residual <= ftol)
            if not p.jammed:
                seen["unjammed"] += 1
                assert p.z == 0.0 and p.pressure == 0.0
                continue
            seen["jammed"] += 1
            assert p.converged, (phi, seed, p.reason, p.force_residual)
            assert p.pressure > 0
            # every non-rattler has >= d + 1 contacts among non-rattlers
            cnt = np.bincount(p.contacts.ravel(), minlength=p.n)
            assert np.all(cnt[~p.rattler] >= DIM + 1)
            assert np.all(cnt[p.rattler] == 0)
            # constraint count: N_c >= d (N' - 1) + 1, i.e. z - z_iso >= -2(d - 1)/N'
            assert p.contacts.shape[0] >= _isostatic_contacts(p), (phi, seed)
            assert p.z_minus_ziso >= -2.0 * (DIM - 1) / p.n_nonrattlers - 1e-12
            # force balance on every non-rattler (contact forces alone)
            net = np.zeros((p.n, DIM))
            np.add.at(net, p.contacts[:, 0], p.contact_forces)
            np.add.at(net, p.contacts[:, 1], -p.contact_forces)
            fbar = np.linalg.norm(p.contact_forces, axis=1).mean()
            assert np.abs(net).max() <= 10 * ftol * fbar
    assert seen["jammed"] > 0


@pytest.mark.slow
def test_contact_breaking_force_is_recorded():
    p = jam(DIM, 256, phi=0.88, seed=3, ftol=1e-12)
    fbar = float(np.linalg.norm(p.contact_forces, axis=1).mean())
    out = {}
    for ratio in (1e-4, 3.0):
        resp = PointForceResponse(
            F=ratio * fbar, max_centres=1, n_grid=8, ftol=1e-10, skip_unconverged=False
        )
        resp.compute(p)
        rec = resp.records[0]
        # the record matches an independent relaxation with the same force
        c = p.positions[resp.centres_for(p)[0]]
        f_ext, _, _ = point_force(p, c, ratio * fbar)
        new = relax(p, external_force=f_ext, method="cg", ftol=1e-10)
        before, after = contact_set(p), contact_set(new)
        assert rec["contacts_broken"] == len(before - after)
        assert rec["contacts_made"] == len(after - before)
        assert rec["converged"] == new.converged
        s = resp.summary()
        assert s["contacts_broken"] == rec["contacts_broken"]
        assert s["contacts_made"] == rec["contacts_made"]
        out[ratio] = rec
    assert out[1e-4]["contacts_broken"] + out[1e-4]["contacts_made"] == 0  # linear regime
    assert out[3.0]["contacts_broken"] + out[3.0]["contacts_made"] > 0  # reported


# A deterministic near-phi_J case (2D N=512, seed 211, phi = phi_J(seed) + 0.003 from
# benchmarks/bench_stability.py) where FIRE stalls in a slowly decaying hypostatic state.
STALL_CASE = dict(dim=2, n=512, phi=0.8399531250000002, seed=211, ftol=1e-11)


@pytest.fixture(scope="module")
def stalled():
    return jam(**STALL_CASE)


@pytest.mark.slow
def test_stall_near_phi_j_is_reported(stalled):
    p = stalled
    assert p.converged == (p.force_residual <= p.ftol)
    if not p.converged:
        assert p.reason in ("stalled", "max_iter", "nonfinite")
        assert p.force_residual > p.ftol


@pytest.mark.slow
def test_stalled_state_is_not_flagged_jammed(stalled):
    p = stalled
    assert not (p.jammed and p.force_residual > p.ftol)
