"""Sheared ensembles (vctg_sim.ensemble.sheared_ensemble): the same result as shearing each packing
directly, resumable, parameters checked against the folder's manifest."""

import numpy as np
import pytest

from vctg_sim.ensemble.jammed_ensemble import load_ensemble, make_ensemble
from vctg_sim.ensemble.sheared_ensemble import curve_path, load_curve, shear_ensemble
from vctg_sim.mechanics.quasistatic import CURVE_ARRAYS, simple_shear
from vctg_sim.packing.jammed import Packing


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    d = tmp_path_factory.mktemp("jammed")
    make_ensemble(2, 64, phi=0.9, n_packings=2, base_seed=5, out_dir=d, progress=False, workers=1)
    return d


def test_sheared_ensemble_equals_direct_shear_and_resumes(source, tmp_path):
    kw = dict(gamma_max=0.02, d_gamma=0.01, progress=False, workers=1)
    r = shear_ensemble(source, tmp_path, **kw)
    assert r.computed == [0, 1] and r.skipped == []
    src = list(load_ensemble(source))
    out = list(load_ensemble(tmp_path))  # the output folder is an ensemble folder
    for k, (p, q) in enumerate(zip(src, out)):
        c = simple_shear(p, 0.02, 0.01)
        assert q.seed == p.seed and np.isclose(q.cell[0, 1], 0.02, rtol=0, atol=1e-15)
        assert np.array_equal(q.positions, c.packings[-1].positions)
        saved = load_curve(curve_path(tmp_path, k))
        for name in CURVE_ARRAYS:
            assert np.array_equal(saved[name], getattr(c, name)), name
    # resume: a lost curve is recomputed, the rest skipped
    curve_path(tmp_path, 1).unlink()
    r2 = shear_ensemble(source, tmp_path, **kw)
    assert r2.computed == [1] and r2.skipped == [0]
    assert np.array_equal(Packing.load(r2.paths[1]).positions, out[1].positions)
    with pytest.raises(ValueError, match="different parameters"):
        shear_ensemble(source, tmp_path, **dict(kw, gamma_max=0.03))


def test_bad_arguments_leave_nothing_behind(source, tmp_path):
    with pytest.raises(ValueError, match="same sign"):
        shear_ensemble(source, tmp_path / "a", 0.1, -0.01)
    with pytest.raises(ValueError, match="method must be one of"):
        shear_ensemble(source, tmp_path / "b", 0.1, 0.01, method="newton")
    with pytest.raises(ValueError, match="not an ensemble folder"):
        shear_ensemble(tmp_path, tmp_path / "c", 0.1, 0.01)
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
    with pytest.raises(ValueError, match="not a readable shear curve"):
        (tmp_path / "x.npz").write_bytes(b"nope")
        load_curve(tmp_path / "x.npz")
