"""occ-ingest: sensor recordings to semantic-occupancy datasets (VAA-STU, KITTI-like stereo)."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("occ-ingest")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+source"

__all__ = ["__version__"]
