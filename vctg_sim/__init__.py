"""vctg_sim: jammed packings of soft frictionless bidisperse disks/spheres (numpy/scipy),
grain force-moment tensors, Fourier-space stress correlations and point-force response."""
from .packing import Packing, jam, relax
