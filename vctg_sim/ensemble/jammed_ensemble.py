"""Embarrassingly parallel ensembles of jammed packings, resumable, on any Executor.

``make_ensemble`` jams ``n_packings`` packings through any ``concurrent.futures.Executor``
(a local :class:`vctg_sim.ensemble.workers.WorkerPool` by default; ``dask.distributed``'s
``client.get_executor()`` works unchanged) and saves each finished packing at once,
atomically (``Packing.save``), as ``out_dir/packing_{k:05d}.npz``.  The main process is the
only writer, so workers need no shared file system.

Seeds.  Packing ``k`` uses ``packing_seed(base_seed, k)``: the first 64-bit word of
``numpy.random.SeedSequence(base_seed, spawn_key=(k,))`` (identical to
``SeedSequence(base_seed).spawn(k + 1)[k]``) shifted right by one bit (a non-negative
63-bit int).  It depends on nothing but ``(base_seed, k)``, so which worker runs a packing,
in which order, and whether the run was interrupted do not change any packing: a resumed
run gives the same arrays, bit for bit, as an uninterrupted one.  (The npz *bytes* may
differ neither: packing files hold no wall time and fixed zip timestamps, so identical
runs write byte-identical files; the wall time of each packing is kept beside them in
``out_dir/timings.json``.)

Arguments.  Every argument is checked (:func:`vctg_sim.packing.jammed.check_jam_args` for the
ones forwarded to ``jam``) before anything is written, so a bad value leaves no manifest
behind and an unknown keyword is Python's own ``TypeError``.

Warnings raised while jamming (in the workers) are recorded, not lost: per packing in
``summaries[k]["warnings"]`` and over the run in ``EnsembleResult.warnings``.

Processes and interrupts.  The default pool is a :class:`vctg_sim.ensemble.workers.WorkerPool`:
its workers exit when this process dies (also by ``kill -9``) and are terminated, in
bounded time (:meth:`~vctg_sim.ensemble.workers.WorkerPool.terminate`), when the call ends
early (``KeyboardInterrupt``,
:class:`vctg_sim.ensemble.workers.Terminated`, an error); every packing whose result
reached this process by then -- also one a worker was still sending -- is saved before the
exception goes on (:func:`vctg_sim.ensemble.workers.stop_and_save`).  ``out_dir`` is
locked for the call (:class:`vctg_sim.storage.dirlock.DirectoryLock`): a second
``make_ensemble`` on the same folder while this one runs raises
:class:`vctg_sim.storage.dirlock.DirectoryBusy` naming it.

Resume.  ``out_dir/manifest.json`` records the run parameters.  A rerun into the same
folder checks them (all but ``n_packings``, which may grow to extend an ensemble; the
seeds of existing packings do not depend on it) and refuses a mismatch with a
``ValueError`` naming the differing parameters.  Files that load and carry the expected
seed, dim and n are skipped; unreadable or inconsistent files are recomputed (warning).
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import json
import os
import time
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from vctg_sim.ensemble.workers import WorkerPool, stop_and_save
from vctg_sim.packing.cell import Cell
from vctg_sim.packing.crystal import check_crystal_args, jam_crystal
from vctg_sim.packing.jammed import Packing, check_jam_args, jam
from vctg_sim.storage.dirlock import DirectoryLock
from vctg_theory.array_types import ArrayLike
from vctg_theory.fileio import write_json
from vctg_theory.warnlog import WarningLog

__all__ = [
    "cached_ensemble",
    "packing_seed",
    "make_ensemble",
    "load_ensemble",
    "ensemble_paths",
    "EnsembleResult",
    "MANIFEST_NAME",
    "TIMINGS_NAME",
    "packing_path",
    "saved_count",
]

MANIFEST_NAME = "manifest.json"
TIMINGS_NAME = "timings.json"
_FORMAT = "vctg-ensemble/1"
SEED_RULE = "int(SeedSequence(base_seed, spawn_key=(k,)).generate_state(1, uint64)[0] >> 1)"


def packing_seed(base_seed: int, k: int) -> int:
    """Seed of packing ``k`` of an ensemble with ``base_seed`` (see module docstring)."""
    for name, v in (("base_seed", base_seed), ("k", k)):
        if not (_is_count(v) and v >= 0):
            raise ValueError(f"{name} must be a non-negative integer, got {v!r}")
    ss = np.random.SeedSequence(int(base_seed), spawn_key=(int(k),))
    return int(ss.generate_state(1, dtype=np.uint64)[0] >> np.uint64(1))


def _is_count(v) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


def packing_path(out_dir: Path | str, k: int) -> Path:
    """File of packing ``k`` in ``out_dir``: ``out_dir/packing_{k:05d}.npz``."""
    return Path(out_dir) / f"packing_{k:05d}.npz"


@dataclass
class EnsembleResult:
    """Summary of a ``make_ensemble`` call.  ``paths`` lists all packings of the ensemble
    (``k = 0 .. n_packings-1``); ``computed``/``skipped`` the ``k`` jammed now / found valid;
    ``not_converged`` the computed ``k`` whose minimiser did not converge (saved anyway,
    flagged in the file); ``unjammed`` every ``k`` (computed or skipped) whose packing is
    not jammed (:attr:`vctg_sim.packing.jammed.Packing.jammed`: e.g. ``phi`` below jamming);
    ``summaries[k]`` a few scalars of each computed packing and the warnings raised while
    jamming it; ``warnings`` all warnings of the run (jamming and file checks) as
    deduplicated ``"Category: message"`` lines with counts."""

    out_dir: Path
    paths: list
    computed: list = field(default_factory=list)
    skipped: list = field(default_factory=list)
    not_converged: list = field(default_factory=list)
    unjammed: list = field(default_factory=list)
    summaries: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)

    @property
    def jammed(self) -> list:
        """``k`` of the packings of the ensemble that are on disk and jammed."""
        return sorted(k for k in self.computed + self.skipped if k not in self.unjammed)


def _jam_task(k: int, seed: int, params: dict):
    """Worker: jam one packing (a crystal when ``params`` has ``crystal``), recording its
    warnings -> ``(k, Packing, {text: count})``.  Top level so that process pools and dask
    can pickle it."""
    with WarningLog() as log:
        if "crystal" in params:
            kw = {k_: v for k_, v in params.items() if k_ not in ("n", "A_G", "crystal")}
            p = jam_crystal(seed=seed, **params["crystal"], **kw)
        else:
            p = jam(seed=seed, **params)
    return k, p, log.counts


def _canon(d: dict) -> dict:
    return json.loads(json.dumps(d, sort_keys=True))


def _read_manifest(path: Path) -> dict:
    """The manifest in ``path``; ``ValueError`` naming the file and what to do otherwise."""
    todo = (
        "delete it (the packings beside it are checked and reused) or choose another output folder"
    )
    try:
        m = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ValueError(
            f"{path}: cannot read the ensemble manifest ({exc.strerror or exc}); {todo}"
        ) from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(
            f"{path}: the ensemble manifest is not valid JSON (truncated? {exc}); {todo}"
        ) from None
    if not isinstance(m, dict) or not isinstance(m.get("n_packings"), int):
        raise ValueError(f"{path}: not an ensemble manifest (no n_packings); {todo}")
    return m


def _valid_file(path: Path, seed: int, dim: int, n: int, log: WarningLog):
    """The packing in ``path`` if it is the expected one, else None; a file that is not is
    reported (a warning, also counted in ``log``) and will be recomputed."""
    if not path.exists():
        return None
    try:
        p = Packing.load(path)
    except (ValueError, OSError) as exc:
        msg = f"{path}: unreadable ({exc!r}); recomputing it"
    else:
        if p.seed == seed and p.dim == dim and p.positions.shape == (n, dim):
            return p
        msg = f"{path}: seed/dim/n do not match the manifest; recomputing it"
    log.add(f"UserWarning: {msg}")
    warnings.warn(msg, stacklevel=3)
    return None


def _read_timings(path: Path) -> dict:
    try:
        t = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return t if isinstance(t, dict) else {}


def make_ensemble(
    dim: int,
    n: int,
    phi: float | None = None,
    A_G: float | None = None,
    *,
    n_packings: int = 8,
    base_seed: int = 0,
    out_dir: Path | str = "vctg-ensemble",
    ftol: float = 1e-12,
    method: str = "fire",
    max_iter: int | None = None,
    skin: float | None = None,
    cell: Cell | ArrayLike | None = None,
    executor: cf.Executor | None = None,
    workers: int = 2,
    progress: bool = True,
    lock: bool = True,
    crystal: dict | None = None,
) -> EnsembleResult:
    """Jam ``n_packings`` packings of ``n`` grains in ``dim`` dimensions and save them.

    Forwarded to :func:`vctg_sim.packing.jammed.jam` (same meaning and checks): ``dim`` (2 or 3),
    ``n`` (>= 2), exactly one of ``phi`` (nominal packing fraction in (0, 1.5]) and
    ``A_G`` (mean grain area/volume, box L = 1), ``ftol`` (> 0), ``method`` (``'fire'``,
    ``'cg'`` or ``'lbfgs'``), ``max_iter`` (None or >= 1), ``skin`` (None or > 0),
    ``cell`` (None: the unit cube; or a general periodic cell ``h [dim, dim]`` /
    :class:`vctg_sim.packing.cell.Cell`, recorded in the manifest).
    ``n_packings`` (>= 1) packings, seeds from ``base_seed`` (non-negative int, see
    :func:`packing_seed`), saved in ``out_dir``.  ``executor``: any
    ``concurrent.futures.Executor``; default a local pool of ``workers`` (>= 1) processes
    (a :class:`vctg_sim.ensemble.workers.WorkerPool`) owned by this call.
    ``progress``: a tqdm bar.  ``lock``: hold ``out_dir``'s
    :class:`vctg_sim.storage.dirlock.DirectoryLock` for the call (``DirectoryBusy`` if another
    process holds it).
    ``crystal``: near-crystalline packings instead (:func:`vctg_sim.packing.crystal.jam_crystal`
    of packing ``k``'s seed): a dict of its keywords ``lattice``, ``cells`` and optionally
    ``delta``, ``rotation`` (``"random"``: one per packing, from its seed), ``vacancies``,
    ``displacement``; ``n`` must be the crystal's number of grains, ``phi`` given, ``A_G``
    and ``cell`` None; recorded in the manifest (``jam_params.crystal``).

    All arguments are checked before the manifest is written (``ValueError`` naming the
    argument).  A ``KeyboardInterrupt`` (or any ``BaseException``) cancels the pending
    futures, terminates the own pool's workers (bounded in time), saves every packing
    whose result reached this process (also one a worker was sending) and re-raises.  A
    packing whose task raised is reported in a ``RuntimeError`` at the end, after all
    others are saved; rerunning retries it.  Unjammed packings are not an error here:
    they are listed in ``unjammed`` (callers decide).
    Returns an :class:`EnsembleResult`.
    """
    if crystal is not None:
        a = _check_crystal(crystal, dim, n, phi, A_G, cell, ftol, method, max_iter, skin)
    else:
        a = check_jam_args(
            dim, n, phi, A_G, ftol=ftol, method=method, max_iter=max_iter, skin=skin, cell=cell
        )
    for name, v in (("n_packings", n_packings), ("workers", workers)):
        if not (_is_count(v) and v >= 1):
            raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
    packing_seed(base_seed, 0)  # validates base_seed
    if not isinstance(out_dir, (str, os.PathLike)):
        raise ValueError(f"out_dir must be a path (str or os.PathLike), got {out_dir!r}")
    if executor is not None and not isinstance(executor, cf.Executor):
        raise ValueError(
            f"executor must be None or a concurrent.futures.Executor, got {type(executor).__name__}"
        )
    for name, v in (("progress", progress), ("lock", lock)):
        if not isinstance(v, bool):
            raise ValueError(f"{name} must be True or False, got {v!r}")
    dim, n, n_packings = a["dim"], a["n"], int(n_packings)
    # phi / A_G as given (the other one is derived by jam); max_iter / skin only when set,
    # so manifests of runs with the defaults stay comparable
    params = dict(
        dim=dim,
        n=n,
        phi=None if phi is None else float(phi),
        A_G=None if A_G is None else float(A_G),
        ftol=a["ftol"],
        method=method,
    )
    if max_iter is not None:
        params["max_iter"] = int(max_iter)
    if skin is not None:
        params["skin"] = float(skin)
    if a["cell"] is not None:
        params["cell"] = a["cell"].h.tolist()
    if crystal is not None:
        params["crystal"] = a["crystal"]
    manifest = _canon(
        {
            "format": _FORMAT,
            "base_seed": int(base_seed),
            "seed_rule": SEED_RULE,
            "jam_params": params,
            "n_packings": n_packings,
        }
    )

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with contextlib.ExitStack() as stack:
        if lock:
            stack.enter_context(DirectoryLock(out))
        return _run(
            out, manifest, params, dim, n, n_packings, base_seed, executor, workers, progress, stack
        )


_CRYSTAL_KEYS = ("lattice", "cells", "delta", "rotation", "vacancies", "displacement")


def _check_crystal(crystal, dim, n, phi, A_G, cell, ftol, method, max_iter, skin) -> dict:
    """:func:`make_ensemble`'s arguments for a crystal ensemble, checked as
    :func:`~vctg_sim.packing.crystal.jam_crystal` checks them; returns ``check_jam_args``'s
    keys plus ``crystal``, the keywords to record (rotation as given, a matrix as a list)."""
    if not isinstance(crystal, dict) or "lattice" not in crystal or "cells" not in crystal:
        raise ValueError(
            f"crystal must be a dict with 'lattice' and 'cells' (and optionally "
            f"{', '.join(_CRYSTAL_KEYS[2:])}), got {crystal!r}"
        )
    unknown = sorted(set(crystal) - set(_CRYSTAL_KEYS))
    if unknown:
        raise ValueError(f"crystal: unknown keys {unknown}; known: {list(_CRYSTAL_KEYS)}")
    if A_G is not None or phi is None:
        raise ValueError("a crystal ensemble takes phi (not A_G)")
    if cell is not None:
        raise ValueError("cell must be None for a crystal ensemble (the lattice sets the cell)")
    kw = {k: crystal[k] for k in _CRYSTAL_KEYS[2:] if k in crystal}
    c = check_crystal_args(
        crystal["lattice"],
        crystal["cells"],
        phi,
        dim=dim,
        ftol=ftol,
        method=method,
        max_iter=max_iter,
        skin=skin,
        **kw,
    )
    if n != c["n"]:
        raise ValueError(
            f"n = {n!r} but the {c['lattice']} crystal of cells {list(c['cells'])} has "
            f"{c['n']} grains"
        )
    rot = kw.get("rotation")
    rec = {
        "lattice": c["lattice"],
        "cells": list(c["cells"]),
        "delta": c["delta"],
        "rotation": rot if rot is None or isinstance(rot, str) else np.asarray(rot).tolist(),
        "vacancies": c["vacancies"],
        "displacement": c["displacement"],
    }
    return dict(dim=c["dim"], n=c["n"], ftol=c["ftol"], cell=None, crystal=rec)


def _run(
    out, manifest, params, dim, n, n_packings, base_seed, executor, workers, progress, stack
) -> EnsembleResult:
    """The body of :func:`make_ensemble` once the arguments are checked and ``out`` is
    locked (``stack`` owns the lock and, here, the pool)."""
    mpath = out / MANIFEST_NAME
    if mpath.exists():
        old = _read_manifest(mpath)
        diff = sorted(
            k
            for k in set(old) | set(manifest)
            if k != "n_packings" and old.get(k) != manifest.get(k)
        )
        if diff:
            detail = "; ".join(
                f"{k}: folder has {old.get(k)!r}, requested {manifest.get(k)!r}" for k in diff
            )
            raise ValueError(
                f"out_dir {out} holds an ensemble made with different parameters "
                f"({detail}); use another out_dir"
            )
        manifest["n_packings"] = max(int(old.get("n_packings", 0)), n_packings)
    write_json(mpath, manifest)

    seeds = [packing_seed(base_seed, k) for k in range(n_packings)]
    paths = [packing_path(out, k) for k in range(n_packings)]
    res = EnsembleResult(out_dir=out, paths=paths)
    log = WarningLog()
    todo = []
    for k in range(n_packings):
        p = _valid_file(paths[k], seeds[k], dim, n, log)
        if p is None:
            todo.append(k)
            continue
        res.skipped.append(k)
        if not p.jammed:
            res.unjammed.append(k)
    if not todo:
        res.warnings = log.lines
        return res

    pool = None
    if executor is None:
        executor = pool = stack.enter_context(WorkerPool(int(workers)))
    tpath = out / TIMINGS_NAME
    timings = _read_timings(tpath)
    bar = stack.enter_context(
        tqdm(
            total=n_packings,
            initial=len(res.skipped),
            disable=not progress,
            unit="packing",
            desc=f"jam {dim}D N={n}",
            smoothing=0.1,
        )
    )
    futures, errors, taken = {}, {}, set()

    def take(fut: cf.Future) -> None:
        """Save the packing of a finished task (or record its error)."""
        k = futures[fut]
        try:
            _, p, counts = fut.result()
        except Exception as exc:  # noqa: BLE001 - report after the others are saved
            taken.add(fut)
            errors[k] = exc
            bar.update(1)
            return
        p.save(paths[k])
        taken.add(fut)  # after the save: an interrupt during it leaves the result to save
        timings[paths[k].name] = {"wall_time_s": float(p.wall_time), "n_iter": int(p.n_iter)}
        write_json(tpath, dict(sorted(timings.items())))
        res.computed.append(k)
        if not p.converged:
            res.not_converged.append(k)
        if not p.jammed:
            res.unjammed.append(k)
        packing_log = WarningLog()
        packing_log.update(counts)
        log.update(counts)
        res.summaries[k] = {
            "seed": seeds[k],
            "converged": bool(p.converged),
            "jammed": bool(p.jammed),
            "z": float(p.z),
            "pressure": float(p.pressure),
            "phi": float(p.phi),
            "warnings": packing_log.lines,
        }
        bar.update(1)
        bar.set_postfix(
            not_conv=len(res.not_converged),
            unjammed=len(res.unjammed),
            failed=len(errors),
            refresh=False,
        )

    try:
        for k in todo:
            futures[executor.submit(_jam_task, k, seeds[k], params)] = k
        for fut in cf.as_completed(futures):
            take(fut)
    except BaseException:
        stop_and_save(futures, pool, taken, take)
        raise
    res.computed.sort()
    res.not_converged.sort()
    res.unjammed.sort()
    res.warnings = log.lines
    if errors:
        ks = sorted(errors)
        raise RuntimeError(
            f"{len(ks)} of {len(todo)} packings failed (k = {ks}); first error: "
            f"{errors[ks[0]]!r}.  Saved packings are kept; rerun to retry."
        )
    return res


def saved_count(out_dir: Path | str) -> tuple[int, int]:
    """``(packings on disk, packings the manifest asks for)`` of an ensemble folder
    (``(0, 0)`` without a readable manifest) -- what an interrupted run reports."""
    out = Path(out_dir)
    try:
        m = json.loads((out / MANIFEST_NAME).read_text())
        total = int(m["n_packings"])
    except (OSError, ValueError, KeyError, TypeError):
        return 0, 0
    return sum(packing_path(out, k).exists() for k in range(total)), total


def ensemble_paths(out_dir: Path | str) -> list[Path]:
    """Existing packing files of the ensemble in ``out_dir``, in ``k`` order."""
    out = Path(out_dir)
    mpath = out / MANIFEST_NAME
    if not mpath.exists():
        raise ValueError(
            f"{out} has no {MANIFEST_NAME}: not an ensemble folder (vctg jam --out makes one)"
        )
    m = _read_manifest(mpath)
    return [p for p in (packing_path(out, k) for k in range(int(m["n_packings"]))) if p.exists()]


def load_ensemble(
    out_dir: Path | str, converged_only: bool = False, strict: bool = False
) -> Iterator[Packing]:
    """Iterate over the packings saved in ``out_dir`` (``k`` order), as ``Packing`` objects.

    ``converged_only`` skips packings whose minimiser did not converge; ``strict`` raises
    ``ValueError`` if any packing listed in the manifest is missing (default: skip it).
    """
    out = Path(out_dir)
    paths = ensemble_paths(out)
    if strict:
        m = _read_manifest(out / MANIFEST_NAME)
        missing = [k for k in range(int(m["n_packings"])) if not packing_path(out, k).exists()]
        if missing:
            raise ValueError(
                f"out_dir {out}: packings {missing} are missing (resume make_ensemble)"
            )
    for p in paths:
        pk = Packing.load(p)
        if converged_only and not pk.converged:
            continue
        yield pk


def cached_ensemble(
    out_dir: Path | str,
    dim: int,
    n: int,
    phi: float,
    packings: int,
    workers: int = 1,
    progress: bool = False,
) -> tuple[list[tuple[Packing, Path]], dict]:
    """The first ``packings`` packings of the ensemble in ``out_dir`` (``base_seed`` 0):
    jammed now or reused from an earlier call (:func:`make_ensemble`, resumable).

    Returns ``(used, info)``: ``used`` the converged jammed ones as ``[(Packing, path)]``;
    ``info`` ``{"dir", "made", "reused", "not_used", "time_s", "warnings"}`` (the folder, how
    many were jammed now / reused / not used, the wall time in s and the run's warnings)."""
    t = time.perf_counter()
    er = make_ensemble(
        dim,
        n,
        phi=phi,
        n_packings=packings,
        base_seed=0,
        out_dir=out_dir,
        workers=workers,
        progress=progress,
    )
    pk = [(Packing.load(p), p) for p in er.paths if p.exists()]
    used = [(p, pth) for p, pth in pk if p.converged and p.jammed]
    return used, {
        "dir": str(out_dir),
        "made": len(er.computed),
        "reused": len(er.skipped),
        "not_used": len(pk) - len(used),
        "time_s": time.perf_counter() - t,
        "warnings": list(er.warnings),
    }
