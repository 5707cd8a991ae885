"""The LiDAR source registry: a source name -> the function that opens it.

A new recording format is one module with an opener ``(path, options) -> ScanSource`` and one line
in :data:`SOURCES` (plus, when it can be recognised from the path, one in :func:`detect_source`).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from converters.folder_source import open_folder
from occ_ingest.errors import ConfigError, InputError
from occ_ingest.scan_source import ScanSource, SourceOptions

Opener = Callable[[Path, SourceOptions], ScanSource]

SOURCES: dict[str, Opener] = {
    "folder": open_folder,  # STU / SemanticKITTI sequence folder (velodyne/*.bin)
}


def detect_source(path: Path) -> str:
    """The source name for ``path`` recognised from what it is (a folder: ``folder``)."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file or folder")
    if path.is_dir():
        return "folder"
    raise InputError(f"{path}: not a recording occ-ingest knows (sources: {', '.join(SOURCES)})")


def open_source(path: Path, options: SourceOptions | None = None, source: str | None = None) -> ScanSource:
    """Open ``path`` with the named source (None: recognised from the path)."""
    name = source if source is not None else detect_source(path)
    opener = SOURCES.get(name)
    if opener is None:
        raise ConfigError(f"unknown source {name!r} (known: {', '.join(SOURCES)})")
    return opener(Path(path), options or SourceOptions())
