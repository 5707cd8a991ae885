"""``occ-ingest stu``: voxelize an STU LiDAR sequence into the VAA-STU dataset."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

import typer

from occ_ingest.errors import ConfigError

PANEL_IO = "Input and output"
PANEL_AGG = "Aggregation (defaults: the reference release config)"


def parse_frames(text: str | None) -> tuple[int, int] | None:
    """``START:END`` (END exclusive; either may be empty; ``N`` alone is frame N) -> (start, end)."""
    from converters.stu import OPEN_END
    from occ_ingest.frame_range import parse_frame_range

    start, end = parse_frame_range(text)
    if start is None and end is None:
        return None
    return (start or 0, end if end is not None else OPEN_END)


def parse_ego_box(text: str) -> tuple[float, float, float] | None:
    """``X_MIN,X_MAX,Y_ABS`` in metres, or ``none``."""
    if text.strip().lower() == "none":
        return None
    try:
        x_min, x_max, y_abs = (float(v) for v in text.split(","))
    except ValueError as err:
        raise ConfigError(f"--ego-box must be X_MIN,X_MAX,Y_ABS or none, got {text!r}") from err
    return (x_min, x_max, y_abs)


def stu(
    seq: Annotated[
        str, typer.Option("--seq", help="Sequence folder name (e.g. 1, 125, 00).", rich_help_panel=PANEL_IO)
    ] = "1",
    root: Annotated[
        Path | None,
        typer.Option(
            "--root",
            envvar="STU_ROOT",
            help="STU dataset root holding <seq>/velodyne (or sequences/<seq>). Default: $STU_ROOT, "
            "else the built-in simulated sample (made on first use in the user cache).",
            rich_help_panel=PANEL_IO,
        ),
    ] = None,
    out: Annotated[Path, typer.Option("--out", help="Output dataset root.", rich_help_panel=PANEL_IO)] = Path(
        "vaa-stu"
    ),
    poses: Annotated[
        str,
        typer.Option(
            "--poses",
            help="kiss-icp (LiDAR odometry) or file (<seq>/poses.txt, KITTI camera convention with the input "
            "calib Tr). Default: file when poses.txt exists, else kiss-icp.",
            rich_help_panel=PANEL_AGG,
        ),
    ] = "auto",
    future: Annotated[
        int, typer.Option(help="Future scans aggregated per frame.", rich_help_panel=PANEL_AGG)
    ] = 70,
    stride: Annotated[int, typer.Option(help="Write every N-th scan.", rich_help_panel=PANEL_AGG)] = 5,
    min_range: Annotated[
        float, typer.Option(help="Drop points closer (m).", rich_help_panel=PANEL_AGG)
    ] = 2.5,
    max_range: Annotated[
        float, typer.Option(help="Drop points farther (m).", rich_help_panel=PANEL_AGG)
    ] = 70.0,
    ego_box: Annotated[
        str,
        typer.Option(
            help="Drop X_MIN < x < X_MAX, |y| < Y_ABS (m, scan frame), or none.", rich_help_panel=PANEL_AGG
        ),
    ] = "-2,3,2",
    frames: Annotated[
        str | None,
        typer.Option(
            help="Only output frames in START:END (scan indices, END exclusive; 10:, :50 or 7 alone).",
            rich_help_panel=PANEL_IO,
        ),
    ] = None,
    camera_config: Annotated[
        Path | None,
        typer.Option(
            help="STU camera_config folder (default: <seq>/camera_config or ROOT/camera_config).",
            rich_help_panel=PANEL_IO,
        ),
    ] = None,
    label_map: Annotated[
        str,
        typer.Option(
            help="Label map for labels/*_1_X.npy: occood, stu or a YAML path.", rich_help_panel=PANEL_IO
        ),
    ] = "occood",
    visibility: Annotated[
        str,
        typer.Option(
            help="reference (gen_data's walk cache) or exact (every voxel walked).", rich_help_panel=PANEL_AGG
        ),
    ] = "reference",
    bin_occupancy: Annotated[
        str,
        typer.Option(
            help="label (reference: majority label != 0) or any (any point) for .bin.",
            rich_help_panel=PANEL_AGG,
        ),
    ] = "label",
    rerun: Annotated[
        Path | None,
        typer.Option(
            help="Also log the frames to this Rerun .rrd while converting.", rich_help_panel=PANEL_IO
        ),
    ] = None,
    force: Annotated[
        bool, typer.Option("--force", help="Redo existing frames / overwrite other-config output.")
    ] = False,
) -> int:
    """Voxelize an STU LiDAR sequence into VAA-STU (SemanticKITTI scene-completion format).

    Aggregates each output scan with its future scans (kiss-icp or file poses), votes the majority raw
    label per voxel (0 unlabeled, 1 inlier, 2 anomaly), traces .occluded/.invalid from the sensor
    origins, and writes voxels/, labels/<seq>/*_1_{1,2,8}.npy, calib.txt, poses.txt, images and
    manifest.json. Reruns resume; frames already written with the same config are kept. One run
    at a time writes OUT/<seq> (a second one is refused while the first holds its lock).
    """
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TaskID,
        TextColumn,
        TimeRemainingColumn,
    )
    from rich.table import Table

    from converters.stu import StuConfig, convert_sequence, open_sequence
    from occ_ingest import atomic
    from occ_ingest.aggregation import ScanFilter
    from occ_ingest.locking import output_lock
    from occ_ingest.odometry import OdometryConfig

    console = Console(stderr=True)
    config = StuConfig(
        future=future,
        stride=stride,
        scan_filter=ScanFilter(min_range=min_range, max_range=max_range, ego_box=parse_ego_box(ego_box)),
        poses=poses,  # type: ignore[arg-type]  # validated by StuConfig
        odometry=OdometryConfig(min_range=min_range),
        frames=parse_frames(frames),
        label_map=label_map,
        visibility=visibility,  # type: ignore[arg-type]
        bin_occupancy=bin_occupancy,  # type: ignore[arg-type]
    )
    if root is None:
        from occ_ingest.simulation import default_cache_dir, ensure_sample, sample_is_ready

        if sample_is_ready(seq):
            console.print(
                f"no --root and no $STU_ROOT: built-in sample sequence {seq} in {default_cache_dir()}"
            )
            root = ensure_sample(seq)
        else:
            console.print(
                f"no --root and no $STU_ROOT: simulating the built-in sample sequence {seq} "
                f"(first use) into {default_cache_dir()}"
            )
            with Progress(
                TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), console=console
            ) as bar:
                task = bar.add_task(f"simulate seq {seq}", total=None)
                root = ensure_sample(
                    seq, progress=lambda done, total: bar.update(task, completed=done, total=total)
                )
    sequence = open_sequence(root, seq, camera_config)
    started = time.perf_counter()
    with (
        output_lock(Path(out) / sequence.name),
        Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeRemainingColumn(),
            console=console,
            transient=False,
        ) as bar,
    ):
        for folder in (Path(out) / sequence.name, Path(out) / "labels" / sequence.name):
            atomic.remove_stale_temporaries(folder)  # left by a killed run (we hold the lock)
        tasks: dict[str, TaskID] = {}

        def progress(stage: str, done: int, total: int) -> None:
            if stage not in tasks:
                tasks[stage] = bar.add_task(f"seq {seq} {stage}", total=total)
            bar.update(tasks[stage], completed=done)

        if rerun is None:
            result = convert_sequence(sequence, out, config, force=force, progress=progress)
        else:
            from occ_ingest.labelmap import load_label_map
            from occ_ingest.viewer import RerunRecorder

            with RerunRecorder(rerun, load_label_map(label_map), force=force) as recorder:
                result = convert_sequence(
                    sequence, out, config, force=force, progress=progress, recorder=recorder
                )
    elapsed = time.perf_counter() - started
    table = Table(title=f"occ-ingest stu: sequence {seq} -> {result.out_dir}")
    table.add_column("item")
    table.add_column("value", justify="right")
    table.add_row("frames written", str(result.written))
    table.add_row("frames kept from an earlier run", str(result.reused))
    table.add_row("frames skipped (no labelled point)", str(len(result.skipped_unlabelled)))
    table.add_row("anomaly voxels (all frames)", str(sum(f.anomaly for f in result.frames)))
    table.add_row("NaN/inf points dropped", str(result.nonfinite_points))
    if result.written:
        table.add_row("seconds per written frame", f"{elapsed / result.written:.2f}")
    Console().print(table)
    for jump in result.pose_jumps:
        console.print(
            f"warning: implausible pose step at frame {jump.frame}: {jump.distance_m:.2f} m "
            f"({jump.speed_mps:.1f} m/s)",
            markup=False,
        )
    for note in result.notes:
        console.print(f"note: {note}", markup=False)
    return 0


def register(app: typer.Typer) -> None:
    """Add ``stu`` to the app."""
    app.command("stu")(stu)
