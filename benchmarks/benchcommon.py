"""Pieces the benchmark scripts share: an ensemble made or reused under benchmarks/work
(:func:`jammed_ensemble`) and the jackknife standard error (:func:`jackknife_se`)."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from vctg_sim.ensemble.jammed_ensemble import make_ensemble
from vctg_sim.packing.jammed import Packing

HERE = Path(__file__).resolve().parent


def jammed_ensemble(out: Path, dim, n, phi, packings, workers, progress=False):
    """``(used, info)``: the first ``packings`` packings of the ensemble in ``out`` (seed 0,
    jammed now or reused), ``used`` the converged jammed ones as ``[(Packing, path)]``;
    ``info`` records the folder, how many were made/reused/not used, the time and the
    warnings."""
    t = time.perf_counter()
    er = make_ensemble(
        dim,
        n,
        phi=phi,
        n_packings=packings,
        base_seed=0,
        out_dir=out,
        workers=workers,
        progress=progress,
    )
    pk = [(Packing.load(p), p) for p in er.paths if p.exists()]
    used = [(p, pth) for p, pth in pk if p.converged and p.jammed]
    return used, {
        "dir": str(out.relative_to(HERE.parent)),
        "made": len(er.computed),
        "reused": len(er.skipped),
        "not_used": len(pk) - len(used),
        "time_s": time.perf_counter() - t,
        "warnings": list(er.warnings),
    }


def jackknife_se(x) -> float:
    """Jackknife standard error of leave-one-out estimates ``x [P]``."""
    x = np.asarray(x, float)
    return float(np.sqrt((x.size - 1) / x.size * np.sum((x - x.mean()) ** 2)))
