"""Scene measurements: stress correlations and point-force response of a scene's packings.

:func:`measure_scene` returns a flat dict of arrays and scalars (written as ``data.npz`` by
:func:`vctg_sim.scene.run.run_scene`): per-packing scalars and tensors (``packing_stress``,
the cell's stress ``[P, d, d]``; ``packing_fabric``, the contact fabric ``[P, d, d]``); for
``"correlations"`` the lattice
``C(q)`` up to ``q_max``, per-packing Fourier fields, angular profiles (plain means over the
lattice points of each angular bin: ``_angular_bins``, ``_bin_mean``) and
real-space maps; for ``"response"`` the point-force response maps and angular response
(:mod:`vctg_sim.observables.point_force_response`, one task per packing on a local
process pool or the run's executor: ``_response_task``); for
``"hessian"`` the mechanical moduli, ``hessian_*`` (:mod:`vctg_sim.scene.mechanics`).
:func:`theory_bins`: a class's correlator averaged over the same bins (for the figures).

Warnings raised while measuring (in this process and in the response workers) are
recorded, never silenced: ``out["warnings"]`` lists them as deduplicated
``"Category: message"`` lines with counts; each response relaxation record carries its
own (``"warnings"``).
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from vctg_sim.ensemble.cluster import results_in_order
from vctg_sim.ensemble.workers import WorkerPool
from vctg_sim.mechanics.fabric import cell_stress, fabric_tensor
from vctg_sim.observables.point_force_response import PointForceResponse
from vctg_sim.observables.stress_correlation import StressCorrelation, gauss_residual
from vctg_sim.packing.jammed import Packing
from vctg_sim.scene.mechanics import PREFIX as MECHANICS_PREFIX
from vctg_sim.scene.mechanics import measure_mechanics
from vctg_sim.scene.schema import Scene
from vctg_theory.kernels import correlator
from vctg_theory.stats import mean_sem
from vctg_theory.warnlog import WarningLog

__all__ = ["measure_scene", "theory_bins", "gauss_check"]


def _angular_bins(q, dim, n_theta, n_phi):
    """Bin index of each lattice q (2D: theta = atan2(q_y, q_x) over (-pi, pi]; 3D:
    polar angle over [0, pi] x azimuth over (-pi, pi]), number of bins, bin centres."""
    phi = np.arctan2(q[:, 1], q[:, 0])
    te = np.linspace(-np.pi, np.pi, n_theta + 1) if dim == 2 else np.linspace(0, np.pi, n_theta + 1)
    if dim == 2:
        it = np.clip(np.searchsorted(te, phi, side="left") - 1, 0, n_theta - 1)
        return it, n_theta, 0.5 * (te[1:] + te[:-1]), None
    th = np.arccos(np.clip(q[:, 2] / np.linalg.norm(q, axis=1), -1, 1))
    pe = np.linspace(-np.pi, np.pi, n_phi + 1)
    it = np.clip(np.searchsorted(te, th, side="right") - 1, 0, n_theta - 1)
    ip = np.clip(np.searchsorted(pe, phi, side="left") - 1, 0, n_phi - 1)
    return it * n_phi + ip, n_theta * n_phi, 0.5 * (te[1:] + te[:-1]), 0.5 * (pe[1:] + pe[:-1])


def _bin_mean(values, idx, nb):
    """Mean of ``values [nq, ...]`` over lattice points in each bin -> ``[nb, ...]`` (NaN if
    empty)."""
    flat = values.reshape(values.shape[0], -1)
    cnt = np.bincount(idx, minlength=nb).astype(float)
    out = np.stack(
        [np.bincount(idx, weights=flat[:, k], minlength=nb) for k in range(flat.shape[1])], -1
    )
    with np.errstate(invalid="ignore", divide="ignore"):
        out = out / cnt[:, None]
    out[cnt == 0] = np.nan
    return out.reshape((nb,) + values.shape[1:])


def gauss_check(q, fields, box: float = 1.0) -> dict:
    """Gauss-law residual of measured fields per ``|q|`` shell: ``gauss_q [ns]`` (shell
    centres, width ``2 pi / L``) and ``gauss_residual [ns]``, the median over packings and
    lattice points of ``|q . sigma(q)| / (|q| |sigma(q)|)`` (``fields [P, nq, n]``)."""
    r = gauss_residual(q, fields)  # [P, nq]
    shell = np.rint(np.linalg.norm(q, axis=1) * box / (2 * np.pi)).astype(int)
    ks = np.unique(shell)
    return {
        "gauss_q": ks * 2 * np.pi / box,
        "gauss_residual": np.array([np.median(r[:, shell == k]) for k in ks]),
    }


def _response_task(source, params):
    """Worker: point-force response of one packing (top level for process pools).
    ``source``: the packing's file, or the :class:`Packing` itself (a cluster's workers need
    no access to the files).

    Returns ``(fields or None, records, F, {warning text: count})``."""
    p = source if isinstance(source, Packing) else Packing.load(source)
    fbar = float(np.linalg.norm(p.contact_forces, axis=1).mean())
    F = params["force"] * fbar
    r = PointForceResponse(
        F=F,
        r0=params["r0"],
        a=params["a"],
        n_grid=params["n_grid"],
        max_centres=params["max_centres"],
        symmetrize=params["symmetrize"],
        annulus=tuple(params["annulus"]),
        n_theta=params["n_theta"],
    )
    with WarningLog() as log:
        r.compute(p)
    if r.n_packings == 0:
        return None, r.records, F, log.counts
    th, ang, _ = r.angular()
    # normalise by F so packings with different mean contact forces average consistently
    return (
        {
            "map": r.map / F,
            "ang": ang / F,
            "bg": r.background,
            "coords": r.coords,
            "theta": th,
            "cell": r.cell,
        },
        r.records,
        F,
        log.counts,
    )


def measure_scene(
    scene: Scene,
    packings: list[Packing],
    paths: list[Path],
    progress: bool = True,
    executor: cf.Executor | None = None,
) -> dict:
    """Measure what the scene asks for; returns a flat dict of arrays/scalars (-> data.npz)
    plus ``"warnings"`` (list of str, see the module docstring).

    ``executor``: a ``concurrent.futures.Executor`` (e.g. a dask cluster's) for the
    per-packing response and Hessian tasks, which then receive the packings themselves;
    None: a local :class:`~vctg_sim.ensemble.workers.WorkerPool` of ``scene.workers``
    processes (in this process if 1).
    A task that fails on the executor is reported naming its packing (``RuntimeError``)."""
    log = WarningLog()
    with log:
        out = _measure(scene, packings, paths, progress, log, executor)
    out["warnings"] = log.lines
    return out


def _measure(scene, packings, paths, progress, log, executor):
    d = scene.dim
    out = {}
    # -1: a packing read from a file (no seed)
    out["packing_seed"] = np.array([-1 if p.seed is None else p.seed for p in packings])
    out["packing_phi"] = np.array([p.phi for p in packings])
    out["packing_z_minus_ziso"] = np.array([p.z - 2 * d for p in packings])
    out["packing_pressure"] = np.array([p.pressure for p in packings])
    out["packing_rattler_fraction"] = np.array([np.mean(p.rattler) for p in packings])
    out["packing_mean_contact_force"] = np.array(
        [np.linalg.norm(p.contact_forces, axis=1).mean() for p in packings]
    )
    # anisotropy per packing: the cell's stress tensor [P, d, d] and the contact fabric
    out["packing_stress"] = np.array([cell_stress(p) for p in packings])
    out["packing_fabric"] = np.array([fabric_tensor(p) for p in packings])
    if "correlations" in scene.measure:
        # the packings' periodic geometry (the box, or the common cell of a sheared scene)
        sc = StressCorrelation(
            scene.q_max,
            d,
            box=packings[0].space,
            n_theta=scene.n_theta,
            n_phi=scene.n_phi,
            estimator=scene.estimator,
        )
        sc.keep_density = "protocol" in scene.systematics
        idx, nb, tc, pc = _angular_bins(sc.q, d, scene.n_theta, scene.n_phi)
        prof, fields, density, mean_stress = [], [], [], []
        for p in tqdm(packings, desc="correlations", unit="packing", disable=not progress):
            sc.compute(p)
            F = sc.last_field
            fields.append(F)
            Cp = (F[:, :, None] * np.conj(F[:, None, :])).real
            prof.append(_bin_mean(Cp, idx, nb))
            if sc.last_density is not None:
                density.append(sc.last_density)
                mean_stress.append(sc.last_mean_stress)
        prof = np.array(prof)  # [P, nb, n, n]
        out["q"], out["q_n"] = sc.q, sc.n_vectors
        out["C"], out["C_err"] = sc.C.real, sc.C_err.real
        out["fields"] = np.array(fields)  # [P, nq, n] complex
        if density:
            out["density_fields"] = np.array(density)  # [P, nq] complex
            out["mean_stress"] = np.array(mean_stress)  # [P, n]
        if sc.subtract_mean:
            out["C_leak"] = sc.C_leak.real
        out.update(gauss_check(sc.q, out["fields"]))
        out["ang_bin"] = idx
        out["ang_theta"] = tc
        if pc is not None:
            out["ang_phi"] = pc
        out["ang_per_packing"] = prof
        m, s = mean_sem(prof)
        out["ang"], out["ang_err"] = m, s
        coords, rs = sc.real_space()
        out["rs_coords"], out["rs_map"] = coords[0], rs
        pm, pe = sc.pressure_correlation_mean()
        out["pressure_corr_mean"], out["pressure_corr_mean_err"] = pm, pe
    if "response" in scene.measure:
        params = dict(scene.response)
        res, recs, forces = [], [], []
        # workers die with this process and are terminated on an interrupt (WorkerPool)
        local_pool = scene.workers > 1 and executor is None
        with WorkerPool(scene.workers) if local_pool else contextlib.nullcontext() as pool:
            if executor is not None:
                it = results_in_order(
                    executor,
                    _response_task,
                    [(pk, params) for pk in packings],
                    [Path(pth).name for pth in paths],
                    "response",
                    progress,
                )
            elif pool:
                it = pool.executor.map(_response_task, paths, [params] * len(paths))
            else:
                it = (_response_task(pth, params) for pth in paths)
            no_bar = not progress or executor is not None  # results_in_order has its own bar
            for r, rec, F, counts in tqdm(
                it, total=len(paths), desc="response", unit="packing", disable=no_bar
            ):
                log.update(counts)
                recs.extend(rec)
                forces.append(F)
                if r is not None:
                    res.append(r)
        if not res:
            raise RuntimeError("response: no relaxation converged; see the records")
        for k in ("map", "ang"):
            m, s = mean_sem(np.array([r[k] for r in res]))
            out[f"resp_{k}"], out[f"resp_{k}_err"] = m, s
        out["resp_ang_per_packing"] = np.array([r["ang"] for r in res])
        out["resp_bg"] = np.mean([r["bg"] for r in res], axis=0)
        out["resp_coords"], out["resp_theta"] = res[0]["coords"], res[0]["theta"]
        out["resp_force"] = np.array(forces)
        out["resp_relaxations"] = len(recs)
        out["resp_unconverged"] = sum(not r["converged"] for r in recs)
        out["resp_contacts_broken"] = sum(r["contacts_broken"] for r in recs)
        out["resp_packings_used"] = len(res)
        cells = [r["cell"] for r in res if r["cell"] is not None]
        if cells:  # a general cell (all the scene's packings share it): the model's lattice
            out["resp_cell"] = cells[0]
    if "hessian" in scene.measure:
        ens = measure_mechanics(packings, scene.workers, progress, executor)
        log.update(ens.warnings)
        out.update(ens.as_arrays(MECHANICS_PREFIX))
    return out


def theory_bins(m, values, q, idx, nb, kernel=None):
    """A class's correlator averaged over the measurement's angular bins.

    ``m`` a :class:`vctg_theory.ModulusClass`, ``values`` its parameter values, ``q [nq, d]``
    the lattice (1/L), ``idx [nq]`` / ``nb`` the bins of ``_angular_bins``; ``kernel``
    (default ``correlator(m)``) ``C(q, **values) -> [nq, n, n]``.  Returns ``[nb, n, n]``."""
    C = (kernel or correlator(m))(q, **values)
    return _bin_mean(C, idx, nb)
