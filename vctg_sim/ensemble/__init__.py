"""Ensembles of packings: seeds, files, resumable jamming and shearing on any
``concurrent.futures.Executor``, and the worker pool that ends cleanly on a signal.
"""
from vctg_sim.ensemble.jammed_ensemble import make_ensemble, load_ensemble, EnsembleResult, ensemble_paths, packing_path, packing_seed, saved_count
from vctg_sim.ensemble.sheared_ensemble import shear_ensemble, ShearEnsembleResult, load_curve
from vctg_sim.ensemble.workers import WorkerPool, Terminated, exit_status

__all__ = ["make_ensemble", "load_ensemble", "EnsembleResult", "ensemble_paths", "packing_path", "packing_seed", "saved_count", "shear_ensemble", "ShearEnsembleResult", "load_curve", "WorkerPool", "Terminated", "exit_status"]
