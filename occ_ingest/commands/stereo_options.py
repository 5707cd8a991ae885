"""Options ``bag2kitti`` and ``zed2kitti`` share (same names, defaults and help)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

OutOption = Annotated[
    Path, typer.Option("--out", "-o", help="Output dataset root DIR (DIR/sequences/<seq>/...).")
]
SeqOption = Annotated[str, typer.Option(help="Sequence name.")]
AlphaOption = Annotated[
    float, typer.Option(help="Rectification zoom: 0 valid pixels only, 1 all source pixels.")
]
RerunOption = Annotated[
    Path | None,
    typer.Option(
        "--rerun",
        help="Also log each written frame (left PNG, calib, depth, pose) to this Rerun .rrd; "
        "open it with `rerun FILE.rrd`.",
    ),
]
ForceOption = Annotated[bool, typer.Option("--force", help="Replace an existing different output.")]
KittiSizeOption = Annotated[
    bool,
    typer.Option(
        "--kitti-size",
        help="Finish with KITTI's geometry for camera-only networks: uniform resize to KITTI's focal length "
        "(fx 707.09) and a 1220x370 window centred on the principal point (crop, or black padding); "
        "P0..P3 follow exactly.",
    ),
]
