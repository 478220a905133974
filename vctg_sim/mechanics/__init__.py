"""Mechanical moduli of a packing: the contact Hessian, affine and non-affine elastic
tensors, strained cells, quasi-static shear, the contact fabric, ensembles of moduli, and
the linear-order response of a crystal to size disorder.
"""

from vctg_sim.mechanics.disorder_expansion import (
    LinearDisorderResponse,
    crystal_stress_field,
    linear_disorder_response,
)
from vctg_sim.mechanics.elastic_moduli import (
    ElasticModuli,
    IsotropicModuli,
    isotropic_moduli,
    paper_K_nu,
)
from vctg_sim.mechanics.fabric import (
    anisotropy,
    cell_stress,
    fabric_tensor,
    principal_angle,
    shear_stress_ratio,
    tensor_summary,
)
from vctg_sim.mechanics.hessian import HessianModes, contact_network, virial_stress
from vctg_sim.mechanics.moduli_ensemble import (
    MechanicalEnsemble,
    decompression_history,
    decompression_series,
    fit_power_law,
    level_table,
)
from vctg_sim.mechanics.quasistatic import (
    StrainCurve,
    simple_shear,
    strain_steps,
    uniaxial_compression,
)
from vctg_sim.mechanics.strained_cell import StrainedCell, finite_difference_moduli

__all__ = [
    "HessianModes",
    "contact_network",
    "virial_stress",
    "ElasticModuli",
    "IsotropicModuli",
    "isotropic_moduli",
    "paper_K_nu",
    "StrainedCell",
    "finite_difference_moduli",
    "StrainCurve",
    "simple_shear",
    "uniaxial_compression",
    "strain_steps",
    "cell_stress",
    "fabric_tensor",
    "anisotropy",
    "principal_angle",
    "shear_stress_ratio",
    "tensor_summary",
    "MechanicalEnsemble",
    "decompression_series",
    "decompression_history",
    "level_table",
    "fit_power_law",
    "LinearDisorderResponse",
    "linear_disorder_response",
    "crystal_stress_field",
]
