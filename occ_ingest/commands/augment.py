"""``occ-ingest augment DATASET ... --out OUT``: insert objects painted into camera images into a
SemanticKITTI-layout dataset (OccOoD's Realistic Anomaly Augmentation, phases 2 and 3).

Options -> :class:`occ_ingest.augment.config.AugmentConfig` and the rows ->
:func:`occ_ingest.augment.run.run_augment` (reading, placement, staging, lock and manifest) -> print.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from occ_ingest.augment.config import DEFAULT_SAMPLES, DEFAULT_STEP_SCALE, AugmentConfig, AugmentRow
from occ_ingest.augment.frame import placement_note
from occ_ingest.augment.run import run_augment
from occ_ingest.commands.rerun_options import (
    BindOption,
    GrpcPortOption,
    RerunOption,
    WebPortOption,
    live_session,
    rerun_targets,
)
from occ_ingest.errors import ConfigError


def augment(
    dataset: Annotated[
        Path, typer.Argument(help="SemanticKITTI-layout dataset root (VAA-STU <seq>/ or sequences/<seq>/).")
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="New dataset root (outside DATASET).")],
    seq: Annotated[str | None, typer.Option("--seq", help="Sequence folder name.")] = None,
    frame: Annotated[int | None, typer.Option("--frame", help="Frame number (voxels/NNNNNN.label).")] = None,
    image: Annotated[
        Path | None, typer.Option("--image", help="Edited image (replaces the frame's image).")
    ] = None,
    mask: Annotated[
        Path | None, typer.Option("--mask", help="Mask image of the object (non-zero = object).")
    ] = None,
    depth: Annotated[
        Path | None,
        typer.Option("--depth", help="Pseudo-depth of the original image (.npy float or 8/16-bit PNG)."),
    ] = None,
    depth_edited: Annotated[
        Path | None, typer.Option("--depth-edited", help="Pseudo-depth of the edited image (same size).")
    ] = None,
    batch: Annotated[
        Path | None,
        typer.Option(
            "--batch",
            help="CSV (header) or JSON list of rows seq, frame, image, mask, depth, depth_edited "
            "[, class, depth_kind, method]; relative paths from the file's folder.",
        ),
    ] = None,
    depth_kind: Annotated[
        str, typer.Option("--depth-kind", help="depth or inverse (Depth Anything's relative inverse depth).")
    ] = "inverse",
    method: Annotated[
        str,
        typer.Option(
            "--method", help="svr (RBF SVR, the paper's) or scale-shift (least squares in inverse depth)."
        ),
    ] = "svr",
    class_name: Annotated[
        str, typer.Option("--class", help="Inserted class: a name of the label map's labels or a raw id.")
    ] = "anomaly",
    samples: Annotated[
        int, typer.Option("--samples", help="LiDAR points the depth fit uses at most.")
    ] = DEFAULT_SAMPLES,
    step_scale: Annotated[
        float,
        typer.Option("--step-scale", help="s: ray-march samples per voxel edge (step 1/s voxel = 0.2/s m)."),
    ] = DEFAULT_STEP_SCALE,
    scans: Annotated[
        Path | None,
        typer.Option(
            "--scans",
            help="Folder of the frames' NNNNNN.bin scans (default: the sequence's velodyne/, else the "
            "input sequence its manifest.json names).",
        ),
    ] = None,
    label_map: Annotated[
        str | None,
        typer.Option(
            "--label-map",
            help="occood, stu, semantic-kitti, geometry or FILE.yaml (default: the dataset's, else occood).",
        ),
    ] = None,
    future: Annotated[
        int | None,
        typer.Option(
            "--future",
            help="Future scans whose origins count for .invalid (default: the dataset's, else 70).",
        ),
    ] = None,
    lifting: Annotated[
        str,
        typer.Option(
            "--lifting",
            help="robust (edge-robust surface model, ground anchoring, thickness) or per-pixel "
            "(every mask pixel at its own depth, the paper's).",
        ),
    ] = "robust",
    copy: Annotated[
        bool, typer.Option("--copy", help="Copy unchanged files instead of hard-linking them.")
    ] = False,
    force: Annotated[bool, typer.Option("--force", help="Replace an existing OUT.")] = False,
    rerun: RerunOption = None,
    bind: BindOption = "127.0.0.1",
    web_port: WebPortOption = 9090,
    grpc_port: GrpcPortOption = 9876,
) -> int:
    """Insert an object painted into a frame's camera image into its voxel grid, as a new dataset.

    OccOoD's Realistic Anomaly Augmentation, phases 2 and 3. The depth fit maps the original image's
    pseudo-depth at the projected LiDAR points to their distance from the camera (--method svr: RBF
    SVR; scale-shift: least squares in inverse depth), is applied to the edited image's pseudo-depth
    inside the mask, and the object is lifted into the LiDAR frame (--lifting robust: a surface from
    the mask's interior, so smeared edge pixels place no voxels, its depth scale anchored where it
    stands on the LiDAR road, filled behind its visible surface) and voxelized with the class;
    voxels on the camera rays before it are set free. .invalid/.occluded and
    labels/<seq>/*_1_{1,2,8}.npy are recomputed. OUT gets the augmented sequences (unchanged files
    hard-linked), the edited image in place of the original and a manifest listing every inserted
    object and how it was placed. With --rerun each augmented frame is logged as it is computed
    (the edited voxels, the image with the pasted object, each object's voxels in a box captioned
    with how it was placed).

    Examples:
      occ-ingest augment vaa --seq 1 --frame 5 --image edited.png --mask mask.png \\
          --depth depth.npy --depth-edited depth_edited.npy --out vaa-aug
      occ-ingest augment vaa --batch rows.csv --lifting per-pixel --out vaa-aug
      occ-ingest augment vaa --batch rows.csv --out vaa-aug \\
          --rerun serve --rerun vaa-aug.rrd
    """
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn

    config = AugmentConfig(
        method=method,
        depth_kind=depth_kind,
        class_name=class_name,
        samples=samples,
        step_scale=step_scale,
        future=future,
        label_map=label_map,
        scans=scans,
        copy=copy,
        lifting=lifting,
    )
    single = (seq, frame, image, mask, depth, depth_edited)
    rows: list[AugmentRow] | Path
    if batch is not None:
        if any(v is not None for v in single):
            raise ConfigError(
                "--batch replaces --seq/--frame/--image/--mask/--depth/--depth-edited; give one or the other"
            )
        rows = batch
    else:
        names = ("--seq", "--frame", "--image", "--mask", "--depth", "--depth-edited")
        missing = [n for n, v in zip(names, single, strict=True) if v is None]
        if missing:
            raise ConfigError(f"missing {', '.join(missing)} (or give --batch FILE)")
        rows = [AugmentRow(str(seq), int(frame), image, mask, depth, depth_edited)]  # type: ignore[arg-type]
    with live_session(rerun_targets(rerun, bind, web_port, grpc_port), force=force) as targets:
        with Progress(
            TextColumn("augmenting"),
            BarColumn(),
            TextColumn("{task.completed}/{task.total} frames"),
            console=Console(stderr=True),
            transient=True,
        ) as bar:
            task = bar.add_task("augment", total=None)
            objects = run_augment(
                dataset,
                out,
                rows,
                config,
                force=force,
                progress=lambda done, total: bar.update(task, completed=done, total=total),
                rerun=targets,
            )
        console = Console()
        for record in objects:
            fit = record["depth_fit"]
            console.print(
                f"seq {record['seq']} frame {record['frame']:06d}: "
                f"{record['voxels']} voxels of {record['class']} at {record['centroid_lidar_m']} m, "
                f"fit {fit['method']} on {fit['points_used']} points (AbsRel {fit['abs_rel']:.3f})"
                + f", {placement_note(record['lifting'])}",
                highlight=False,
            )
        console.print(f"wrote {out}")
    return 0


def register(app: typer.Typer) -> None:
    """Add ``augment`` to the app."""
    app.command("augment")(augment)
