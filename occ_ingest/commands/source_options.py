"""Options that choose and open a LiDAR source (``voxelize``, ``extract``), declared once."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

if TYPE_CHECKING:
    from occ_ingest.scan_source import ScanSource

PANEL_SOURCE = "Source"

SourceArgument = Annotated[
    Path,
    typer.Argument(
        help="The recording: a SemanticKITTI/STU dataset or sequence folder (velodyne/*.bin), or any "
        "other format a source reads (see --source).",
        metavar="SOURCE",
        show_default=False,
    ),
]
SeqOption = Annotated[
    str | None,
    typer.Option(
        "--seq",
        help="Sequence to read in a dataset folder, and the output sequence name (default: the "
        "source's own name); several: all, or names and ranges (125,144-148).",
        rich_help_panel=PANEL_SOURCE,
    ),
]
SourceNameOption = Annotated[
    str | None,
    typer.Option(
        "--source", help="Source format (default: recognised from SOURCE).", rich_help_panel=PANEL_SOURCE
    ),
]
TopicOption = Annotated[
    str | None, typer.Option("--topic", help="Bag topic to read.", rich_help_panel=PANEL_SOURCE)
]
MetaOption = Annotated[
    Path | None,
    typer.Option(
        "--meta",
        help="Ouster sensor metadata JSON (default: beside the recording).",
        rich_help_panel=PANEL_SOURCE,
    ),
]
LabelsOption = Annotated[
    Path | None,
    typer.Option(
        "--labels",
        help="Folder of NNNNNN.label files, one per scan (labelled recordings).",
        rich_help_panel=PANEL_SOURCE,
    ),
]


def open_cli_source(
    path: Path,
    seq: str | None,
    source: str | None,
    topic: str | None,
    meta: Path | None,
    labels: Path | None,
    *,
    tf_lidar_frame: str | None = None,
    pose_frame: str | None = None,
) -> ScanSource:
    """Open SOURCE with the command line's source options."""
    from occ_ingest.converters.lidar.registry import open_source
    from occ_ingest.scan_source import SourceOptions

    options = SourceOptions(
        topic=topic,
        meta=meta,
        labels=labels,
        sequence=seq,
        tf_lidar_frame=tf_lidar_frame,
        pose_frame=pose_frame,
    )
    return open_source(path, options, source)
