"""Shared helpers for the tests, the kernel-cache sandbox, and the test options.

Every run generates its kernels into a fresh temporary ``$VCTG_CACHE_DIR`` (set here, at
import, before any test imports :mod:`vctg_theory`; removed at exit), so neither CI nor a
developer's run reads or writes a user's ``~/.cache/vctg``; child processes inherit it.

Tiers: ``python -m pytest -q -m "not slow"`` is the quick tier; ``python -m pytest -q``
runs everything.  ``--update-golden`` (alias ``--update``) rewrites the golden kernel
sources under ``tests/golden/`` instead of failing on a difference.
"""

from __future__ import annotations

import atexit
import importlib.util
import os
import shutil
import sys
import tempfile
from pathlib import Path

CACHE_PREFIX = "vctg-test-cache-"


def load_script(path: Path, name: str):
    """The repository script at ``path`` (a benchmark, the docs generator, a derivation)
    imported as module ``name``; registered in ``sys.modules`` so that its dataclasses can
    look their module up."""
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def _remove_orphaned_caches() -> None:
    """Cache dirs of test sessions that were killed (SIGTERM/SIGKILL skip atexit): their
    name carries the session's pid; a dir whose process is gone is removed."""
    for d in Path(tempfile.gettempdir()).glob(CACHE_PREFIX + "*"):
        try:
            pid = int(d.name[len(CACHE_PREFIX) :].split("-")[0])
            os.kill(pid, 0)
        except ValueError:
            continue  # not ours
        except ProcessLookupError:
            shutil.rmtree(d, ignore_errors=True)
        except PermissionError:
            continue  # alive, another user's


def _session_cache_dir() -> Path:
    """The controller makes (and at exit removes) the session's cache dir; pytest-xdist
    workers inherit it through the environment and share it, so a kernel one worker
    generated is read, not regenerated, by the other (writes are atomic)."""
    inherited = os.environ.get("VCTG_CACHE_DIR", "")
    if os.environ.get("PYTEST_XDIST_WORKER") and Path(inherited).name.startswith(CACHE_PREFIX):
        return Path(inherited)
    _remove_orphaned_caches()
    d = Path(tempfile.mkdtemp(prefix=f"{CACHE_PREFIX}{os.getpid()}-"))
    atexit.register(shutil.rmtree, d, ignore_errors=True)
    return d


SESSION_CACHE_DIR = _session_cache_dir()
os.environ["VCTG_CACHE_DIR"] = str(SESSION_CACHE_DIR)
# sympy's factorisation of the 3D cubic closed forms takes 3-7 s at PYTHONHASHSEED=0 and ran
# past 10 min under one random seed in a fresh-clone CI: the xdist workers (spawned after
# this import, inheriting the environment) get a fixed seed; a run without -n keeps its own
os.environ.setdefault("PYTHONHASHSEED", "0")
# figures render off screen in every test process (before anything imports matplotlib)
os.environ.setdefault("MPLBACKEND", "Agg")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

import vctg_theory as vt  # noqa: E402


def pytest_addoption(parser):
    parser.addoption(
        "--update-golden",
        "--update",
        action="store_true",
        dest="update_golden",
        help="rewrite tests/golden/ from the symbolic layer instead of diffing",
    )


ALL_CLASSES = [(d, name) for d in (2, 3) for name in vt.class_names(d)]
# The 3D cubic closed forms cost 12-100 s of sympy (measured over PYTHONHASHSEED 0-5:
# 17, 17, 19, 13, 98, 23 s CPU for C alone): the per-class tests run them in the slow tier.
SLOW_CLASSES = {(3, "cubic")}
CLASS_CASES = [
    pytest.param(d, name, marks=pytest.mark.slow) if (d, name) in SLOW_CLASSES else (d, name)
    for d, name in ALL_CLASSES
]


def random_values(m, rng, spread: float = 0.4) -> dict:
    """Random parameter values of class ``m`` whose action is positive definite:
    diagonal entries in [2, 3], off-diagonal in [-spread, spread], lam, mu in [0.3, 2]."""
    for _ in range(200):
        v = {}
        for p in m.params:
            if p in ("lam", "mu"):
                v[p] = float(rng.uniform(0.3, 2.0))
            elif p.startswith("L") and len(p) == 3 and p[1:].isdigit():
                v[p] = (
                    float(rng.uniform(2.0, 3.0))
                    if p[1] == p[2]
                    else float(rng.uniform(-spread, spread))
                )
            else:  # e.g. a rotation angle
                v[p] = float(rng.uniform(0, 2 * np.pi))
        try:
            m.effective_compliance(**v)
            return v
        except ValueError:
            continue
    raise RuntimeError(f"no positive definite values found for {m!r}")


def generic_q(rng, dim: int, npts: int = 6) -> np.ndarray:
    """Unit-ish wave vectors well away from coordinate planes (|q_i| >= 0.2 |q|)."""
    out = []
    while len(out) < npts:
        q = rng.normal(size=dim)
        q /= np.linalg.norm(q)
        if np.all(np.abs(q) > 0.2):
            out.append(q * rng.uniform(0.5, 3.0))
    return np.array(out)


def effective_W(m, values) -> np.ndarray:
    return m.effective_compliance(**values)


def theory_fields_with_density(dim, grid, P, seed, n_points=200):
    """Stand-ins for a scene's correlation measurement: ``P`` force-balanced theory fields
    ``R [P, nq, n]`` (isotropic lam = 1, mu = 0.5; sampler lattice up to Nyquist), the density
    fields ``rho [P, nq]`` of ``n_points`` uniform points, mean stresses ``sb [P, n]``
    (normal components 0.03 + noise), and ``q [nq, d]``."""
    from vctg_sim.observables.stress_correlation import fourier_sum
    from vctg_theory.sampler import StressFieldSampler

    smp = StressFieldSampler(vt.moduli("isotropic", dim), {"lam": 1.0, "mu": 0.5}, grid)
    qf = smp.q.reshape(-1, dim)
    qn = np.linalg.norm(qf, axis=1)
    keep = (qn > 0) & (qn <= smp.nyquist_q_max()) & ~smp.nyquist.ravel()
    q, nv = qf[keep], np.rint(qf[keep] / (2 * np.pi)).astype(int)
    rng = np.random.default_rng(seed)
    R = np.array([smp.fourier(rng).reshape(-1, smp.n)[keep] for _ in range(P)])
    pos = rng.random((P, n_points, dim))
    rho = np.array(
        [fourier_sum(pos[p], np.ones((n_points, 1)), np.ones(dim), nv)[:, 0] for p in range(P)]
    )
    sb = np.zeros((P, smp.n))
    sb[:, :dim] = 0.03
    sb += 0.005 * rng.normal(size=(P, smp.n))
    return q, R, rho, sb


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
