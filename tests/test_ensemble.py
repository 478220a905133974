"""Resumable, executor-agnostic ensembles (vctg_sim.ensemble.jammed_ensemble) and the
``vctg jam`` CLI."""

import concurrent.futures as cf
import json

import numpy as np
import pytest

from vctg_sim.ensemble.jammed_ensemble import (
    MANIFEST_NAME,
    TIMINGS_NAME,
    load_ensemble,
    make_ensemble,
    packing_path,
    packing_seed,
)
from vctg_sim.packing.jammed import Packing

PARAMS = dict(dim=2, n=128, phi=0.88, base_seed=3, ftol=1e-12)
K = 4


def _same(p, q):
    for name in Packing._ARRAYS:
        a, b = getattr(p, name), getattr(q, name)
        assert a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b), name
    for name in ("seed", "z", "pressure", "phi", "converged", "force_residual", "n_iter"):
        assert getattr(p, name) == getattr(q, name), name


def _files(d):
    return sorted(p.name for p in d.iterdir() if not p.name.startswith("."))


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    d = tmp_path_factory.mktemp("ref")
    res = make_ensemble(n_packings=K, out_dir=d, progress=False, **PARAMS)
    assert res.computed == list(range(K)) and res.skipped == []
    return d, [Packing.load(p) for p in res.paths]


def test_seeds_deterministic_and_distinct():
    s = [packing_seed(0, k) for k in range(100)]
    assert len(set(s)) == 100 and all(0 <= x < 2**63 for x in s)
    assert s == [packing_seed(0, k) for k in range(100)]
    ss = np.random.SeedSequence(0).spawn(3)[2]
    assert packing_seed(0, 2) == int(ss.generate_state(1, np.uint64)[0] >> np.uint64(1))
    assert packing_seed(1, 0) != packing_seed(0, 0)
    with pytest.raises(ValueError, match="base_seed"):
        packing_seed(-1, 0)


def test_resume_bit_identical_no_duplicates(reference, tmp_path):
    ref_dir, ref = reference
    assert [p.seed for p in ref] == [packing_seed(PARAMS["base_seed"], k) for k in range(K)]
    # a partial run (2 of 4), then a "killed" third file: truncated npz + leftover temp file
    r1 = make_ensemble(n_packings=2, out_dir=tmp_path, progress=False, **PARAMS)
    assert r1.computed == [0, 1]
    good = packing_path(tmp_path, 0).read_bytes()
    packing_path(tmp_path, 2).write_bytes(good[: len(good) // 3])
    (tmp_path / ".tmp-leftover.npz").write_bytes(b"junk")
    with pytest.warns(UserWarning, match="unreadable"):
        r2 = make_ensemble(n_packings=K, out_dir=tmp_path, progress=False, **PARAMS)
    assert r2.skipped == [0, 1] and r2.computed == [2, 3]
    assert [w for w in r2.warnings if "unreadable" in w and "packing_00002" in w]
    assert all(isinstance(r2.summaries[k]["warnings"], list) for k in r2.computed)
    assert _files(tmp_path) == (
        [MANIFEST_NAME] + [f"packing_{k:05d}.npz" for k in range(K)] + [TIMINGS_NAME]
    )
    for p, q in zip(load_ensemble(tmp_path, strict=True), ref):
        _same(p, q)
    assert json.loads((tmp_path / MANIFEST_NAME).read_text())["n_packings"] == K
    # a complete folder: nothing recomputed, files untouched
    mtimes = [packing_path(tmp_path, k).stat().st_mtime_ns for k in range(K)]
    r3 = make_ensemble(n_packings=K, out_dir=tmp_path, progress=False, **PARAMS)
    assert r3.computed == [] and r3.skipped == list(range(K))
    assert mtimes == [packing_path(tmp_path, k).stat().st_mtime_ns for k in range(K)]


def test_manifest_mismatch_is_refused(reference):
    ref_dir, _ = reference
    bad = dict(PARAMS, phi=0.9)
    with pytest.raises(ValueError, match="different parameters.*phi"):
        make_ensemble(n_packings=K, out_dir=ref_dir, progress=False, **bad)
    with pytest.raises(ValueError, match="base_seed"):
        make_ensemble(n_packings=K, out_dir=ref_dir, progress=False, **dict(PARAMS, base_seed=4))


def test_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="dim"):
        make_ensemble(4, 128, phi=0.8, out_dir=tmp_path, progress=False)
    with pytest.raises(ValueError, match="n_packings"):
        make_ensemble(2, 128, phi=0.8, n_packings=0, out_dir=tmp_path, progress=False)
    with pytest.raises(ValueError, match="exactly one of phi and A_G"):
        make_ensemble(2, 128, out_dir=tmp_path, progress=False)
    assert not (tmp_path / MANIFEST_NAME).exists()


@pytest.mark.parametrize(
    "kw,word",
    [
        (dict(method="newton"), "method"),
        (dict(ftol=0.0), "ftol"),
        (dict(ftol=float("nan")), "ftol"),
        (dict(max_iter=0), "max_iter"),
        (dict(max_iter=2.5), "max_iter"),
        (dict(skin=-0.01), "skin"),
        (dict(base_seed=-1), "base_seed"),
        (dict(base_seed=1.5), "base_seed"),
        (dict(workers=0), "workers"),
        (dict(n=1), "n must"),
        (dict(phi=2.0), "phi"),
        (dict(phi=None, A_G=-1e-3), "A_G"),
        (dict(executor="pool"), "executor"),
    ],
)
def test_bad_value_writes_nothing_and_corrected_rerun_works(kw, word, tmp_path):
    """Every argument is checked before the manifest is written: a bad value leaves the
    folder empty, so the corrected call into the same folder is not refused."""
    args = dict(dim=2, n=32, phi=0.88, n_packings=1, out_dir=tmp_path, progress=False, workers=1)
    with pytest.raises(ValueError, match=word):
        make_ensemble(**{**args, **kw})
    assert list(tmp_path.iterdir()) == []
    res = make_ensemble(**args, method="cg")
    assert res.computed == [0]
    assert json.loads((tmp_path / MANIFEST_NAME).read_text())["jam_params"]["method"] == "cg"


def test_typo_is_a_type_error_and_leaves_no_manifest(tmp_path):
    with pytest.raises(TypeError, match="metod"):
        make_ensemble(2, 32, phi=0.88, n_packings=1, out_dir=tmp_path, progress=False, metod="cg")
    assert not (tmp_path / MANIFEST_NAME).exists()
    res = make_ensemble(
        2, 32, phi=0.88, n_packings=1, out_dir=tmp_path, progress=False, workers=1, method="cg"
    )
    assert res.computed == [0] and Packing.load(res.paths[0]).method == "cg"


def test_files_get_the_umask_mode(tmp_path):
    """manifest and packings are readable by others (0644 under umask 022), not mkstemp's
    private 0600."""
    import os

    old = os.umask(0o022)
    try:
        make_ensemble(n_packings=1, out_dir=tmp_path, progress=False, workers=1, **PARAMS)
    finally:
        os.umask(old)
    for f in (tmp_path / MANIFEST_NAME, packing_path(tmp_path, 0)):
        assert (f.stat().st_mode & 0o777) == 0o644, f


def test_keyboard_interrupt_cancels_and_resumes(reference, tmp_path, monkeypatch):
    _, ref = reference
    calls = []
    orig = Packing.save

    def save_then_interrupt(self, path):
        orig(self, path)
        calls.append(path)
        if len(calls) == 1:
            raise KeyboardInterrupt

    monkeypatch.setattr(Packing, "save", save_then_interrupt)
    with pytest.raises(KeyboardInterrupt):
        make_ensemble(n_packings=K, out_dir=tmp_path, progress=False, workers=1, **PARAMS)
    monkeypatch.setattr(Packing, "save", orig)
    # the interrupted save is done again, with every other result that had arrived
    saved = sorted(set(calls))
    assert calls.count(calls[0]) == 2 and saved == sorted(tmp_path.glob("packing_*.npz"))
    res = make_ensemble(n_packings=K, out_dir=tmp_path, progress=False, **PARAMS)
    assert len(res.skipped) == len(saved) and len(res.computed) == K - len(saved)
    for p, q in zip(load_ensemble(tmp_path, strict=True), ref):
        _same(p, q)


def test_any_executor_thread_pool(reference, tmp_path):
    _, ref = reference
    with cf.ThreadPoolExecutor(2) as ex:
        make_ensemble(n_packings=2, out_dir=tmp_path, executor=ex, progress=False, **PARAMS)
    for p, q in zip(load_ensemble(tmp_path), ref[:2]):
        _same(p, q)


@pytest.mark.slow
def test_dask_local_cluster_same_packings(reference, tmp_path):
    distributed = pytest.importorskip("distributed")
    _, ref = reference
    with (
        distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
        ) as cluster,
        distributed.Client(cluster) as client,
    ):
        res = make_ensemble(
            n_packings=K, out_dir=tmp_path, executor=client.get_executor(), progress=False, **PARAMS
        )
    assert res.computed == list(range(K))
    for p, q in zip(load_ensemble(tmp_path, strict=True), ref):
        _same(p, q)


def test_cli_jam_smoke(tmp_path, capsys):
    from vctg_sim.cli import main

    out = tmp_path / "ens"
    rc = main(
        [
            "jam",
            "--dim",
            "2",
            "--n",
            "64",
            "--phi",
            "0.88",
            "--packings",
            "2",
            "--seed",
            "0",
            "--out",
            str(out),
            "--workers",
            "2",
            "--quiet",
        ]
    )
    assert rc == 0
    assert _files(out) == [MANIFEST_NAME, "packing_00000.npz", "packing_00001.npz", TIMINGS_NAME]
    text = capsys.readouterr().out
    assert "2 new" in text
    ps = list(load_ensemble(out))
    assert [p.seed for p in ps] == [packing_seed(0, 0), packing_seed(0, 1)]
    assert all(p.positions.shape == (64, 2) for p in ps)
    # resume with the same command: nothing new; a different phi is refused with exit 2
    assert (
        main(
            [
                "jam",
                "--dim",
                "2",
                "--n",
                "64",
                "--phi",
                "0.88",
                "--packings",
                "2",
                "--out",
                str(out),
                "--quiet",
            ]
        )
        == 0
    )
    assert "0 new" in capsys.readouterr().out
    assert (
        main(
            [
                "jam",
                "--dim",
                "2",
                "--n",
                "64",
                "--phi",
                "0.9",
                "--packings",
                "2",
                "--out",
                str(out),
                "--quiet",
            ]
        )
        == 2
    )
    assert "different parameters" in capsys.readouterr().err
