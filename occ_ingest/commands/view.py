"""``occ-ingest view PATH``: inspect a dataset in Rerun (voxels by class, scans, trajectory, cameras).

The options become one :class:`occ_ingest.view.dataset.ViewConfig`;
:func:`occ_ingest.view.dataset.view_dataset` logs the dataset; this module shows the progress and
prints what was written.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from occ_ingest.commands.box_options import BoxesCalibOption, BoxesFormatOption, ShownBoxesOption
from occ_ingest.commands.prediction_options import (
    ClassSplitOption,
    DatasetFramesOption,
    DatasetLabelMapOption,
    DatasetSeqOption,
    FromLogitsOption,
    InstanceClassesOption,
    PredOption,
    RegionClassesOption,
    RegionWeightOption,
    score_config,
)
from occ_ingest.commands.rerun_options import BindOption, GrpcPortOption, RerunOption, WebPortOption


def view(
    path: Annotated[Path, typer.Argument(help="Dataset root or sequence folder (any of the three layouts).")],
    *,
    seq: DatasetSeqOption = None,
    frames: DatasetFramesOption = None,
    save: Annotated[
        Path | None,
        typer.Option("--save", help="Write the recording here (default ./<folder>_<seq>.rrd when headless)."),
    ] = None,
    spawn: Annotated[
        bool, typer.Option("--spawn", help="Open the native Rerun viewer and stream to it.")
    ] = False,
    serve: Annotated[
        bool, typer.Option("--serve", help="Serve the web viewer on localhost and wait (Ctrl-C to stop).")
    ] = False,
    voxels: Annotated[
        str,
        typer.Option("--voxels", help="Voxel drawing: 'points' (voxel-sized spheres, class ids) or 'cubes'."),
    ] = "points",
    masks: Annotated[
        str,
        typer.Option(
            "--masks",
            help="Invalid/occluded voxels: 'coarse' (surface of 0.4 m blocks), 'surface', 'all', 'off'.",
        ),
    ] = "coarse",
    jpeg_quality: Annotated[
        int,
        typer.Option("--jpeg-quality", help="Re-encode images as JPEG of this quality; 0 keeps PNG bytes."),
    ] = 85,
    no_project: Annotated[
        bool, typer.Option("--no-project", help="Do not project voxels/points into the camera images.")
    ] = False,
    label_map: DatasetLabelMapOption = None,
    force: Annotated[bool, typer.Option("--force", help="Overwrite an existing .rrd.")] = False,
    pred: PredOption = None,
    threshold: Annotated[
        float | None,
        typer.Option(
            "--threshold",
            help="Score threshold of the FP/FN error voxels (default: 95 % TPR over the shown frames).",
        ),
    ] = None,
    from_logits: FromLogitsOption = False,
    class_split: ClassSplitOption = "semantickitti",
    instance_classes: InstanceClassesOption = None,
    region_classes: RegionClassesOption = None,
    region_weight: RegionWeightOption = 0.5,
    rerun: RerunOption = None,
    bind: BindOption = "127.0.0.1",
    web_port: WebPortOption = 9090,
    grpc_port: GrpcPortOption = 9876,
    boxes: ShownBoxesOption = None,
    boxes_format: BoxesFormatOption = "auto",
    boxes_calib: BoxesCalibOption = None,
) -> int:
    """Inspect a dataset in Rerun.

    Voxels by class with anomalies as bright boxes, invalid/occluded voxels as toggleable entities,
    scans coloured by label, the trajectory and ego pose, the sensor rig, camera images with the
    voxels (or points) projected into them, and per-frame counts.

    PATH is recognised as a VAA-STU dataset (written by `occ-ingest stu`), a raw STU/SemanticKITTI
    sequence or a KITTI stereo folder (from `bag2kitti`/`zed2kitti`). Headless by default: writes an
    .rrd and prints the command that opens it.

    With --pred (VAA-STU only): the predicted classes, the anomaly score (blue low, red high; voxels
    predicted empty get the minimum score) and the ground truth in three 3D views with one start
    camera, FP/FN voxels at --threshold (hidden at first), per-frame AuROC/AP, the score projected
    into the camera and bird's-eye views. --serve listens on 127.0.0.1 unless --bind says otherwise.

    Examples:
      occ-ingest view vaa-stu --seq 1 --save sample.rrd
      occ-ingest view vaa-stu --seq 1 --pred predictions --rerun serve
    """
    from rich.console import Console

    from occ_ingest.commands.progress import stage_bars
    from occ_ingest.commands.rerun_options import live_session, rerun_targets
    from occ_ingest.errors import ConfigError
    from occ_ingest.view.dataset import ViewConfig, view_dataset
    from occ_ingest.view.live import RerunTargets, serve_until_stopped

    targets = rerun_targets(rerun, bind, web_port, grpc_port)
    if targets is not None and targets.path is not None:
        if save is not None and save != targets.path:
            raise ConfigError(f"--save {save} and --rerun {targets.path}: one .rrd per run")
        save = targets.path
    config = ViewConfig(
        path=path,
        seq=seq,
        frames=frames,
        save=save,
        spawn=spawn or (targets is not None and targets.spawn),
        serve=serve or (targets is not None and targets.serve),
        connect=() if targets is None else targets.urls,
        score_config=score_config(class_split, instance_classes, region_classes, region_weight),
        voxel_style=voxels,
        masks=masks,
        jpeg_quality=jpeg_quality,
        project=not no_project,
        label_map=label_map,
        force=force,
        pred=pred,
        threshold=threshold,
        from_logits=from_logits,
        bind=bind,
        web_port=web_port,
        grpc_port=grpc_port,
        boxes=boxes,
        boxes_format=boxes_format,
        boxes_calib=boxes_calib,
    )
    err = Console(stderr=True, soft_wrap=True)
    out = Console(soft_wrap=True)

    def serving(url: str) -> None:
        serve_until_stopped(
            lambda: out.print(f"serving the web viewer at {url} (Ctrl-C to stop)", markup=False)
        )

    # The checks before any work and the lost-view warning of the other commands (serve: its own server).
    checked = RerunTargets(path=config.save, spawn=config.spawn, urls=config.connect, bind=config.bind)
    with live_session(checked, force=config.force), stage_bars("view") as progress:
        result = view_dataset(
            config,
            progress=progress,
            notes=lambda note: err.print(f"note: {note}", markup=False, highlight=False),
            serving=serving,
        )
    if result.path is not None:
        size_mb = result.path.stat().st_size / 1e6
        out.print(
            f"wrote {result.path} ({result.frames} frames of {result.layout} sequence {result.seq}, "
            f"{size_mb:.1f} MB)",
            markup=False,
            highlight=False,
        )
        out.print(f"open it with: rerun {result.path}", markup=False, highlight=False)
    return 0


def register(app: typer.Typer) -> None:
    """Add ``view`` to the app."""
    app.command("view")(view)
