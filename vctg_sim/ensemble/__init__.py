"""Ensembles of packings: seeds, files, resumable jamming and shearing on any
``concurrent.futures.Executor``, the worker pool that ends cleanly on a signal, and a
dask cluster as the executor (``--scheduler``).
"""

from vctg_sim.ensemble.cluster import results_in_order, scheduler_executor
from vctg_sim.ensemble.jammed_ensemble import (
    EnsembleResult,
    cached_ensemble,
    ensemble_paths,
    load_ensemble,
    make_ensemble,
    packing_path,
    packing_seed,
    saved_count,
)
from vctg_sim.ensemble.sheared_ensemble import ShearEnsembleResult, load_curve, shear_ensemble
from vctg_sim.ensemble.sheared_pool import (
    fields_of,
    fit_key,
    load_pool,
    make_states,
    pool_dir,
    pool_responses,
    selection_key,
    state_dir,
)
from vctg_sim.ensemble.workers import Terminated, WorkerPool, exit_status

__all__ = [
    "make_ensemble",
    "cached_ensemble",
    "load_pool",
    "pool_dir",
    "state_dir",
    "make_states",
    "fields_of",
    "pool_responses",
    "fit_key",
    "selection_key",
    "load_ensemble",
    "EnsembleResult",
    "ensemble_paths",
    "packing_path",
    "packing_seed",
    "saved_count",
    "shear_ensemble",
    "ShearEnsembleResult",
    "load_curve",
    "WorkerPool",
    "Terminated",
    "exit_status",
    "scheduler_executor",
    "results_in_order",
]
