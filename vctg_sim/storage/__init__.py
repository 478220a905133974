"""Files on disk: atomic ``.npz`` writes and the lock that keeps one run per output
directory.
"""

from vctg_sim.storage.dirlock import DirectoryBusy, DirectoryLock, check_output_dir
from vctg_sim.storage.npzfile import write_npz

__all__ = ["write_npz", "DirectoryLock", "DirectoryBusy", "check_output_dir"]
