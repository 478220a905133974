"""Sheared ensembles: every packing of a jammed ensemble sheared quasi-statically
(:func:`vctg_sim.mechanics.quasistatic.simple_shear`), resumable, on any Executor.

``shear_ensemble(source_dir, out_dir, gamma_max, d_gamma)`` shears packing ``k`` of the
ensemble in ``source_dir`` (:func:`vctg_sim.ensemble.jammed_ensemble.make_ensemble`) to
``gamma_max`` and saves, atomically and at once, the final state as
``out_dir/packing_{k:05d}.npz`` (a :class:`~vctg_sim.packing.jammed.Packing` with its
sheared ``cell``: ``out_dir`` is itself an ensemble folder,
:func:`vctg_sim.ensemble.jammed_ensemble.load_ensemble` reads it) and the stress-strain
record as ``out_dir/curve_{k:05d}.npz`` (the arrays
:data:`~vctg_sim.mechanics.quasistatic.CURVE_ARRAYS`).

Seeds.  The protocol has no random step: packing ``k`` keeps the seed of its source, and
the result depends only on the source packing and the protocol parameters, so a resumed
run writes the same arrays as an uninterrupted one.

Resume.  ``out_dir/manifest.json`` records the source ensemble's manifest (without its
``n_packings``) and the protocol; a rerun checks them and refuses a mismatch (ValueError
naming the parameters); finished ``k`` (both files readable, the packing with the source
seed) are skipped.  ``out_dir`` is locked for the call
(:class:`vctg_sim.storage.dirlock.DirectoryLock`).  An interrupt saves every result that
reached this process (:func:`vctg_sim.ensemble.workers.stop_and_save`), as
:func:`~vctg_sim.ensemble.jammed_ensemble.make_ensemble` does.  Warnings raised in the
workers are recorded (``ShearEnsembleResult.warnings``); a task that raised is reported
in a ``RuntimeError`` after all others are saved.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import json
import zipfile
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from vctg_sim.ensemble.jammed_ensemble import MANIFEST_NAME, ensemble_paths, packing_path
from vctg_sim.ensemble.workers import WorkerPool, stop_and_save
from vctg_sim.mechanics.quasistatic import CURVE_ARRAYS, simple_shear, strain_steps
from vctg_sim.packing.jammed import Packing
from vctg_sim.packing.minimizers import METHODS
from vctg_sim.storage.dirlock import DirectoryLock
from vctg_sim.storage.npzfile import write_npz
from vctg_theory.fileio import write_json
from vctg_theory.warnlog import WarningLog

__all__ = ["shear_ensemble", "ShearEnsembleResult", "curve_path", "load_curve", "FORMAT"]

FORMAT = "vctg.ShearEnsemble/1"


def curve_path(out_dir: Path | str, k: int) -> Path:
    """Stress-strain record of packing ``k``: ``out_dir/curve_{k:05d}.npz``."""
    return Path(out_dir) / f"curve_{k:05d}.npz"


def load_curve(path: Path | str) -> dict[str, np.ndarray]:
    """The arrays of a saved curve ``{name: array}``
    (:data:`~vctg_sim.mechanics.quasistatic.CURVE_ARRAYS`); ValueError naming the file if it
    is not one."""
    try:
        # opened here: np.load leaves its own handle open on a truncated file
        with open(path, "rb") as fh, np.load(fh, allow_pickle=False) as z:
            missing = [k for k in CURVE_ARRAYS if k not in z.files]
            if missing:
                raise ValueError(f"missing arrays {missing}")
            return {k: np.array(z[k]) for k in CURVE_ARRAYS}
    except FileNotFoundError:
        raise
    except (ValueError, OSError, EOFError, zipfile.BadZipFile) as e:
        raise ValueError(
            f"{path!r} is not a readable shear curve ({e}); delete it (rerunning the shear "
            "recomputes it)"
        ) from e


@dataclass
class ShearEnsembleResult:
    """Summary of a :func:`shear_ensemble` call: ``out_dir``; ``paths`` / ``curve_paths``
    of every ``k``; ``computed`` / ``skipped`` (sheared now / found done);
    ``not_converged`` (computed ``k`` with an unconverged step); ``warnings`` (all
    warnings of the run, ``"Category: message"`` lines with counts)."""

    out_dir: Path
    paths: list
    curve_paths: list
    computed: list = field(default_factory=list)
    skipped: list = field(default_factory=list)
    not_converged: list = field(default_factory=list)
    warnings: list = field(default_factory=list)


def _shear_task(k: int, packing: Packing, gamma_max, d_gamma, method, ftol, max_iter):
    """Worker: shear one packing -> ``(k, final Packing, {curve arrays}, {warning: count})``.
    Top level so that process pools can pickle it; the packing travels with the task, so a
    cluster's workers need no shared file system."""
    with WarningLog() as log:
        c = simple_shear(packing, gamma_max, d_gamma, method=method, ftol=ftol, max_iter=max_iter)
    return k, c.packings[-1], {name: getattr(c, name) for name in CURVE_ARRAYS}, log.counts


def _done(out: Path, k: int, seed) -> bool:
    try:
        p = Packing.load(packing_path(out, k))
        load_curve(curve_path(out, k))
    except (ValueError, OSError):
        return False
    return p.seed == seed


def shear_ensemble(
    source_dir: Path | str,
    out_dir: Path | str,
    gamma_max: float,
    d_gamma: float,
    *,
    method: str = "fire",
    ftol: float | None = None,
    max_iter: int | None = None,
    only: Iterable[int] | None = None,
    executor: cf.Executor | None = None,
    workers: int = 2,
    progress: bool = True,
    lock: bool = True,
) -> ShearEnsembleResult:
    """Shear every packing of the ensemble in ``source_dir`` to ``gamma_max`` in steps
    ``d_gamma`` and save the results in ``out_dir`` (see the module docstring).

    ``gamma_max``, ``d_gamma``, ``method``, ``ftol``, ``max_iter``: as
    :func:`vctg_sim.mechanics.quasistatic.simple_shear`; ``executor`` / ``workers`` /
    ``progress`` / ``lock``: as :func:`vctg_sim.ensemble.jammed_ensemble.make_ensemble`.
    ``only``: the ``k`` to shear (default every packing on disk; e.g. only the jammed
    ones) -- a packing's result does not depend on which others are sheared.  All
    arguments are checked before anything is written.
    """
    strain_steps(gamma_max, d_gamma)
    if method not in METHODS:
        raise ValueError(f"method must be one of {', '.join(map(repr, METHODS))}, got {method!r}")
    if ftol is not None and not (np.isfinite(ftol) and ftol > 0):
        raise ValueError(f"ftol must be None or a finite number > 0, got {ftol!r}")
    if max_iter is not None and (
        isinstance(max_iter, bool) or int(max_iter) != max_iter or max_iter < 1
    ):
        raise ValueError(f"max_iter must be None or an integer >= 1, got {max_iter!r}")
    if isinstance(workers, bool) or int(workers) != workers or workers < 1:
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    src = Path(source_dir)
    sources = ensemble_paths(src)  # ValueError if not an ensemble folder
    src_manifest = json.loads((src / MANIFEST_NAME).read_text())
    src_manifest.pop("n_packings", None)
    protocol = {
        "gamma_max": float(gamma_max),
        "d_gamma": float(d_gamma),
        "method": method,
        "ftol": None if ftol is None else float(ftol),
        "max_iter": None if max_iter is None else int(max_iter),
    }
    manifest = json.loads(
        json.dumps(
            {
                "format": FORMAT,
                "source": src_manifest,
                "protocol": protocol,
                "n_packings": len(sources),
            },
            sort_keys=True,
        )
    )
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with contextlib.ExitStack() as stack:
        if lock:
            stack.enter_context(DirectoryLock(out))
        mpath = out / MANIFEST_NAME
        if mpath.exists():
            old = json.loads(mpath.read_text())
            diff = sorted(
                k
                for k in set(old) | set(manifest)
                if k != "n_packings" and old.get(k) != manifest.get(k)
            )
            if diff:
                raise ValueError(
                    f"out_dir {out} holds a sheared ensemble made with different "
                    f"parameters ({', '.join(diff)}); use another out_dir"
                )
        write_json(mpath, manifest)
        ks = [int(p.stem.split("_")[1]) for p in sources]
        if only is not None:
            missing = sorted(set(only) - set(ks))
            if missing:
                raise ValueError(f"only: packings {missing} are not in {src}")
            sources = [p for k, p in zip(ks, sources, strict=True) if k in set(only)]
            ks = [k for k in ks if k in set(only)]
        res = ShearEnsembleResult(
            out_dir=out,
            paths=[packing_path(out, k) for k in ks],
            curve_paths=[curve_path(out, k) for k in ks],
        )
        loaded = {k: Packing.load(p) for k, p in zip(ks, sources, strict=True)}
        todo = [k for k in ks if not _done(out, k, loaded[k].seed)]
        res.skipped = [k for k in ks if k not in todo]
        log = WarningLog()
        if todo:
            pool = None
            if executor is None:
                executor = pool = stack.enter_context(WorkerPool(int(workers)))
            bar = stack.enter_context(
                tqdm(
                    total=len(ks),
                    initial=len(res.skipped),
                    disable=not progress,
                    unit="packing",
                    desc=f"shear to {gamma_max}",
                )
            )
            errors: dict[int, Exception] = {}
            taken: set[cf.Future] = set()

            def take(fut: cf.Future) -> None:
                """Save the sheared packing and curve of a finished task (or its error)."""
                k = futures[fut]
                try:
                    _, p, curve, counts = fut.result()
                except Exception as exc:  # noqa: BLE001 - reported after the others
                    taken.add(fut)
                    errors[k] = exc
                    bar.update(1)
                    return
                p.save(packing_path(out, k))
                write_npz(curve_path(out, k), curve)
                taken.add(fut)
                res.computed.append(k)
                if not np.all(curve["converged"]):
                    res.not_converged.append(k)
                log.update(counts)
                bar.update(1)

            futures = {}
            try:
                for k in todo:
                    fut = executor.submit(
                        _shear_task, k, loaded.pop(k), gamma_max, d_gamma, method, ftol, max_iter
                    )
                    futures[fut] = k
                for fut in cf.as_completed(futures):
                    take(fut)
            except BaseException:
                stop_and_save(futures, pool, taken, take)
                raise
            if errors:
                bad = sorted(errors)
                raise RuntimeError(
                    f"{len(bad)} of {len(todo)} shears failed (k = {bad}); first "
                    f"error: {errors[bad[0]]!r}.  Saved ones are kept; rerun to retry."
                )
        res.computed.sort()
        res.not_converged.sort()
        res.warnings = log.lines
        return res
