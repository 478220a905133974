"""What is measured on a packing: grain stresses, their Fourier-space correlations
``C_ijkl(q)``, real-space correlation maps and the point-force response.
"""

from vctg_sim.observables.accumulate import RunningMean
from vctg_sim.observables.grain_stress import StressField, extract_stress_grains
from vctg_sim.observables.point_force_response import (
    PointForceResponse,
    centred_responses,
    nominal_centres,
    point_force,
)
from vctg_sim.observables.realspace_map import RealSpaceCorrelation, coarse_grain
from vctg_sim.observables.stress_correlation import (
    StressCorrelation,
    fourier_sum,
    gauss_residual,
    hammer,
    mean_subtraction_leak,
    q_lattice,
)

__all__ = [
    "StressField",
    "extract_stress_grains",
    "StressCorrelation",
    "q_lattice",
    "fourier_sum",
    "gauss_residual",
    "hammer",
    "mean_subtraction_leak",
    "RealSpaceCorrelation",
    "coarse_grain",
    "PointForceResponse",
    "point_force",
    "nominal_centres",
    "centred_responses",
    "RunningMean",
]
