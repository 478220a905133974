"""The state a compiled FIRE run carries between calls (:mod:`vctg_sim.packing.compiled_fire`
and its kernels, :mod:`vctg_sim.packing.fire_kernels`): the layout of its float64 state
vector and the codes of why a run of iterations returned."""

from __future__ import annotations

__all__ = [
    "SEGMENT_STATE",
    "S_DT",
    "S_ALPHA",
    "S_NPOS",
    "S_NNEG",
    "S_IT",
    "S_FN",
    "S_BOUND",
    "S_EVALS",
    "STOP_COUNT",
    "STOP_PENDING",
    "STOP_NEAR",
]

#: the segment's state vector: time step, mixing alpha, P > 0 streak, P <= 0 streak,
#: iterations done, the force norm, the running displacement bound since the segment's last
#: exact test (box units), force evaluations in this segment
S_DT, S_ALPHA, S_NPOS, S_NNEG, S_IT, S_FN, S_BOUND, S_EVALS = range(8)
SEGMENT_STATE = ("dt", "alpha", "n_pos", "n_neg", "it", "fn", "bound", "evals")
#: why a segment returned: its iteration count, a step past what the pair set covers (the
#: forces at the new positions are not evaluated), or forces small enough that the residual
#: must be tested
STOP_COUNT, STOP_PENDING, STOP_NEAR = 0, 1, 2
