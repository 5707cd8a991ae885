"""occ-ingest: sensor recordings to semantic-occupancy datasets (VAA-STU, KITTI-like stereo)."""

import os
from importlib.metadata import PackageNotFoundError, version

# numba would try TBB first and warn that the TBB bundled with other wheels is too old; OpenMP
# is thread-safe and always present with the compiler runtime numba ships against.
os.environ.setdefault("NUMBA_THREADING_LAYER", "omp")

try:
    __version__ = version("occ-ingest")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+source"

__all__ = ["__version__"]
