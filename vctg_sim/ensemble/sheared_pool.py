"""A pool of jammed packings kept at several strains of quasi-static simple shear, with the
unsheared packings beside it: the ensembles of the class-selection studies, made once and
reused (every step resumable: a rerun jams, shears and measures nothing already on disk).

Configuration ``cfg`` (a dict): ``dim`` (default 2), ``n``, ``phi``, ``pool`` (packings
sheared), ``extra`` (packings left unsheared), ``gammas`` (strains kept, including 0),
``d_gamma`` (the strain step of :func:`vctg_sim.mechanics.quasistatic.simple_shear`).

Layout under ``pool_dir(work_root, cfg)``: ``ensemble/`` (the jammed ensemble, base seed 0,
``pool + extra + 4`` packings: a few spare for unjammed seeds), ``sheared/g{gamma:.4f}/
packing_{k:05d}.npz`` (pool packing ``k`` at strain ``gamma``, its sheared cell in the
file), ``sheared/curve_{k:05d}.npz`` (its stress-strain record), ``response/g{gamma:.4f}-c
{centres}/packing_{k:05d}.npz`` (its point-force response, :func:`pool_responses`) and
``fits/`` (JSON records of the studies' fits, named by :func:`fit_key` /
:func:`selection_key`).
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from vctg_sim.ensemble.jammed_ensemble import make_ensemble
from vctg_sim.mechanics.quasistatic import simple_shear
from vctg_sim.observables.point_force_response import centred_responses
from vctg_sim.observables.stress_correlation import StressCorrelation
from vctg_sim.packing.jammed import Packing
from vctg_sim.storage.jsoncache import cache_key
from vctg_sim.storage.npzfile import write_npz
from vctg_theory.array_types import ComplexArray, FloatArray
from vctg_theory.defaults import default_q_max
from vctg_theory.fit import CorrelationData
from vctg_theory.warnlog import WarningLog

__all__ = [
    "FIT_LAYER",
    "SELECTION_RULE",
    "fit_key",
    "selection_key",
    "pool_dir",
    "state_dir",
    "make_states",
    "fields_of",
    "load_pool",
    "pool_responses",
]


#: the fit layer's changes that change cached fits (not the packings): part of every fit key
FIT_LAYER = "transverse projection: tensor metric"
#: the selection rule (select_class's multiplicity): part of every selection record's key
SELECTION_RULE = "multiplicity: bonferroni"


def fit_key(*parts: object) -> str:
    """Key of a cached fit record: :func:`~vctg_sim.storage.jsoncache.cache_key` of
    :data:`FIT_LAYER` and ``parts`` (the fit's parameters)."""
    return cache_key(FIT_LAYER, *parts)


def selection_key(*parts: object) -> str:
    """Key of a cached selection record: :func:`fit_key` of :data:`SELECTION_RULE` and
    ``parts``."""
    return fit_key(SELECTION_RULE, *parts)


def pool_dir(work_root: Path | str, cfg: Mapping[str, Any]) -> Path:
    """The pool's folder under ``work_root``: named by dim, N, phi and the strain step."""
    dim = cfg.get("dim", 2)
    return (
        Path(work_root)
        / f"selection_shear-{dim}d-n{cfg['n']}-phi{cfg['phi']:.4f}-dg{cfg['d_gamma']:.4f}"
    )


def state_dir(work: Path, gamma: float) -> Path:
    """Folder of the pool's packings at strain ``gamma``."""
    return Path(work) / "sheared" / f"g{gamma:.4f}"


def make_states(cfg: Mapping[str, Any], work: Path, log: WarningLog) -> dict:
    """Jam ``pool + extra`` packings; shear the first ``pool`` jammed ones, keeping the state
    at every strain of ``gammas`` (warnings of the shear into ``log``).  Returns ``{"jam_s",
    "jammed_now", "shear_s", "sheared_now", "sheared_unconverged", "pool", "extra",
    "extra_paths"}`` (wall times in s, counts, the unsheared packings' files)."""
    work = Path(work)
    t = time.perf_counter()
    er = make_ensemble(
        cfg.get("dim", 2),
        cfg["n"],
        phi=cfg["phi"],
        n_packings=cfg["pool"] + cfg["extra"] + 4,
        base_seed=0,
        out_dir=work / "ensemble",
        workers=1,
        progress=False,
    )
    t_jam = time.perf_counter() - t
    jammed = [p for p in er.paths if Packing.load(p).jammed]
    pool, extra = jammed[: cfg["pool"]], jammed[cfg["pool"] : cfg["pool"] + cfg["extra"]]
    gmax, dg = max(cfg["gammas"]), cfg["d_gamma"]
    steps = {g: int(round(g / dg)) for g in cfg["gammas"]}
    t = time.perf_counter()
    n_sheared, unconverged = 0, 0
    for k, path in enumerate(pool):
        outs = [state_dir(work, g) / f"packing_{k:05d}.npz" for g in cfg["gammas"]]
        curve = work / "sheared" / f"curve_{k:05d}.npz"
        if all(o.exists() for o in outs) and curve.exists():
            continue
        with log:
            c = simple_shear(Packing.load(path), gmax, dg, keep_packings=True)
        for g, o in zip(cfg["gammas"], outs, strict=True):
            o.parent.mkdir(parents=True, exist_ok=True)
            c.packings[steps[g]].save(o)
        write_npz(
            curve,
            {
                "strain": c.strain,
                "stress_ratio": c.stress_ratio,
                "energy": c.energy,
                "converged": c.converged,
            },
        )
        n_sheared += 1
        unconverged += int(not c.converged.all())
    return {
        "jam_s": t_jam,
        "jammed_now": len(er.computed),
        "shear_s": time.perf_counter() - t,
        "sheared_now": n_sheared,
        "sheared_unconverged": unconverged,
        "pool": len(pool),
        "extra": len(extra),
        "extra_paths": [str(p) for p in extra],
    }


def fields_of(packings: Sequence[Packing], q_max: float) -> tuple[FloatArray, ComplexArray]:
    """``(q [nq, d], fields [P, nq, d(d+1)/2])``: the stress fields of ``packings`` (one
    periodic geometry) on its lattice up to ``q_max`` (rad / L)."""
    sc = StressCorrelation(q_max, packings[0].dim, box=packings[0].space)
    return sc.q, np.array([sc.field(p) for p in packings])


def load_pool(
    cfg: Mapping[str, Any],
    work_root: Path | str,
    tag: str,
    classes: Sequence[str],
    rotated: Sequence[str],
    alpha: float,
) -> SimpleNamespace:
    """Make or reuse the pool of ``cfg`` under ``work_root`` and measure its fields.

    Returns a namespace: ``work`` (the pool's folder), ``fits_dir``, ``q_max`` (the scene's
    default rule), ``log`` (warnings), ``t0`` (start, ``perf_counter``), ``states {gamma:
    [Packing]}`` (the pool's packings jammed at every strain), ``ok [pool]`` (which of the
    pool are), ``fields {gamma: (q, F)}``, ``qx`` (the unsheared lattice), ``unsheared [P,
    nq, n]`` (the pool at gamma = 0 and the extra packings), ``info`` (:func:`make_states`)
    and ``out`` (the study's result dict begun: tag, config, q_max, alpha, classes,
    rotated, packings_info, pool_used, n_unsheared, n_q_half)."""
    dim = cfg.get("dim", 2)
    work = pool_dir(work_root, cfg)
    q_max = default_q_max(cfg["n"], dim)
    log = WarningLog()
    t0 = time.perf_counter()
    info = make_states(cfg, work, log)
    states = {
        g: [Packing.load(p) for p in sorted(state_dir(work, g).glob("packing_*.npz"))][
            : info["pool"]
        ]
        for g in cfg["gammas"]
    }
    ok = [all(states[g][k].jammed for g in cfg["gammas"]) for k in range(info["pool"])]
    states = {g: [p for p, o in zip(v, ok, strict=True) if o] for g, v in states.items()}
    extra = [Packing.load(p) for p in info.pop("extra_paths")]
    out = {
        "tag": tag,
        "config": cfg,
        "q_max": q_max,
        "alpha": alpha,
        "classes": classes,
        "rotated": rotated,
        "packings_info": info,
        "pool_used": int(sum(ok)),
    }
    fields = {g: fields_of(v, q_max) for g, v in states.items()}
    qx, fx = fields_of(extra, q_max)
    if not np.allclose(qx, fields[0.0][0], rtol=0, atol=1e-12):
        raise RuntimeError("the unsheared cube's q lattice differs from the h = I cell's")
    unsheared = np.concatenate([fields[0.0][1], fx])
    out["n_unsheared"] = int(unsheared.shape[0])
    out["n_q_half"] = int(CorrelationData.from_fields(qx, fx[:2]).select(q_max).q.shape[0])
    return SimpleNamespace(
        work=work,
        fits_dir=work / "fits",
        q_max=q_max,
        log=log,
        t0=t0,
        states=states,
        ok=ok,
        fields=fields,
        qx=qx,
        unsheared=unsheared,
        info=info,
        out=out,
    )


def pool_responses(
    pool: SimpleNamespace, gamma: float, n_packings: int, centres: int
) -> tuple[FloatArray, list[dict]]:
    """The point-force response per unit force of the first ``n_packings`` jammed pool
    packings at strain ``gamma`` (``pool``: :func:`load_pool`), each the mean over its
    ``centres`` :func:`~vctg_sim.observables.point_force_response.nominal_centres`; measured
    once and kept under ``pool.work / 'response'`` (a packing none of whose centres
    converged is left out).  Returns ``(per [P, n_theta, n], records)``, ``records`` one
    ``{"unconverged", "contacts_broken"}`` per packing kept."""
    saved = sorted(state_dir(pool.work, gamma).glob("packing_*.npz"))
    paths = [p for p, o in zip(saved, pool.ok, strict=False) if o]  # beyond the pool: extra
    rdir = pool.work / "response" / f"g{gamma:.4f}-c{centres}"
    rdir.mkdir(parents=True, exist_ok=True)
    per, recs = [], []
    for pth in paths[:n_packings]:
        f = rdir / (pth.stem + ".npz")
        if not f.exists():
            r = centred_responses(Packing.load(pth), centres)
            if r["ang"].shape[0] == 0:
                continue
            write_npz(
                f,
                {
                    "ang": np.mean(r["ang"], 0),
                    "n_ok": r["ang"].shape[0],
                    "unconverged": sum(not x["converged"] for x in r["records"]),
                    "contacts_broken": int(sum(x["contacts_broken"] for x in r["records"])),
                },
            )
        with np.load(f) as z:
            per.append(np.array(z["ang"]))
            recs.append(
                {
                    "unconverged": int(z["unconverged"]),
                    "contacts_broken": int(z["contacts_broken"]) if "contacts_broken" in z else 0,
                }
            )
    return np.array(per), recs
