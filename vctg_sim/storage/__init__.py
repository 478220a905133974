"""Files on disk: atomic ``.npz`` writes, the lock that keeps one run per output
directory, and JSON records computed once and reused.
"""

from vctg_sim.storage.dirlock import DirectoryBusy, DirectoryLock, check_output_dir
from vctg_sim.storage.jsoncache import cache_key, cached_json, jsonable
from vctg_sim.storage.npzfile import write_npz

__all__ = [
    "write_npz",
    "DirectoryLock",
    "DirectoryBusy",
    "check_output_dir",
    "cached_json",
    "cache_key",
    "jsonable",
]
