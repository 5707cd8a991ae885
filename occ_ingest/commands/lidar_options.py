"""Options ``stu`` and ``voxelize`` share, declared once, and the conversion both run.

:func:`with_voxelize_options` appends the shared options to a command's own and hands the command
one :class:`VoxelizeOptions` instead. ``JobsOption`` is also the ``--jobs`` of the stereo commands.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import inspect
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from occ_ingest.commands.rerun_options import (
    BindOption,
    GrpcPortOption,
    RerunOption,
    WebPortOption,
    live_session,
    rerun_targets,
)
from occ_ingest.errors import ConfigError
from occ_ingest.execution.local import MAX_AUTO_WORKERS

if TYPE_CHECKING:
    from rich.console import Console
    from rich.progress import Progress, TaskID

    from occ_ingest.execution.config import ExecutionConfig
    from occ_ingest.kernel.boxes import BoxLabelling
    from occ_ingest.pipeline.cameras import CameraRun
    from occ_ingest.pipeline.voxelize import VoxelizeConfig, VoxelizeResult
    from occ_ingest.scan_source import ScanSource
    from occ_ingest.view.live import RerunTargets

PANEL_IO = "Input and output"
PANEL_AGG = "Aggregation (defaults: the reference release config)"
PANEL_RUN = "Execution (the output does not depend on it)"

JobsOption = Annotated[
    int | None,
    typer.Option(
        "--jobs",
        "-j",
        help="Frames computed at once (workers); 1 computes in the calling thread. Default: one per "
        f"core, at most {MAX_AUTO_WORKERS}.",
        rich_help_panel=PANEL_RUN,
    ),
]


def parse_frames(text: str | None) -> tuple[int, int | None] | None:
    """``START:END`` (END exclusive; either may be empty; ``N`` alone is frame N) -> (start, end)."""
    from occ_ingest.kernel.frame_range import parse_frame_range

    start, end = parse_frame_range(text)
    if start is None and end is None:
        return None
    return (start or 0, end)


def parse_ego_box(text: str) -> tuple[float, float, float] | None:
    """``X_MIN,X_MAX,Y_ABS`` in metres, or ``none``."""
    if text.strip().lower() == "none":
        return None
    try:
        x_min, x_max, y_abs = (float(v) for v in text.split(","))
    except ValueError as err:
        raise ConfigError(f"--ego-box must be X_MIN,X_MAX,Y_ABS or none, got {text!r}") from err
    return (x_min, x_max, y_abs)


def _option(name: str, annotation: Any, default: Any) -> inspect.Parameter:
    return inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, annotation=annotation, default=default)


# The shared options: (name, type with its typer.Option, default). Defaults: the release config.
SHARED_OPTIONS = (
    _option(
        "out",
        Annotated[Path, typer.Option("--out", "-o", help="Output dataset root.", rich_help_panel=PANEL_IO)],
        Path("vaa-stu"),
    ),
    _option(
        "poses",
        Annotated[
            str,
            typer.Option(
                "--poses",
                help="kiss-icp (LiDAR odometry), file (the recording's poses: <seq>/poses.txt, KITTI "
                "camera convention with the input calib Tr) or tf (a bag's /tf trajectory of the LiDAR "
                "from a fixed frame: odom, map or world, or --pose-frame). Default: file when there are "
                "poses, else tf when the bag's TF has that trajectory, else kiss-icp.",
                rich_help_panel=PANEL_AGG,
            ),
        ],
        "auto",
    ),
    _option(
        "future",
        Annotated[int, typer.Option(help="Future scans aggregated per frame.", rich_help_panel=PANEL_AGG)],
        70,
    ),
    _option(
        "stride", Annotated[int, typer.Option(help="Write every N-th scan.", rich_help_panel=PANEL_AGG)], 5
    ),
    _option(
        "min_range",
        Annotated[float, typer.Option(help="Drop points closer (m).", rich_help_panel=PANEL_AGG)],
        2.5,
    ),
    _option(
        "max_range",
        Annotated[float, typer.Option(help="Drop points farther (m).", rich_help_panel=PANEL_AGG)],
        70.0,
    ),
    _option(
        "ego_box",
        Annotated[
            str,
            typer.Option(
                help="Drop X_MIN < x < X_MAX, |y| < Y_ABS (m, scan frame), or none.",
                rich_help_panel=PANEL_AGG,
            ),
        ],
        "-2,3,2",
    ),
    _option(
        "frames",
        Annotated[
            str | None,
            typer.Option(
                help="Only output frames in START:END (scan indices, END exclusive; 10:, :50 or 7 alone).",
                rich_help_panel=PANEL_IO,
            ),
        ],
        None,
    ),
    _option(
        "label_map",
        Annotated[
            str | None,
            typer.Option(
                help="Label map for labels/*_1_X.npy: occood, stu, semantic-kitti, geometry or a YAML path "
                "(default: occood for a labelled recording, geometry for an unlabelled one, whose every "
                "point counts as occupied).",
                rich_help_panel=PANEL_IO,
            ),
        ],
        None,
    ),
    _option(
        "visibility",
        Annotated[
            str,
            typer.Option(
                help="reference (gen_data's walk cache) or exact (every voxel walked).",
                rich_help_panel=PANEL_AGG,
            ),
        ],
        "reference",
    ),
    _option(
        "bin_occupancy",
        Annotated[
            str,
            typer.Option(
                help="label (reference: majority label != 0) or any (any point) for .bin.",
                rich_help_panel=PANEL_AGG,
            ),
        ],
        "label",
    ),
    _option("rerun", RerunOption, None),
    _option("bind", BindOption, "127.0.0.1"),
    _option("web_port", WebPortOption, 9090),
    _option("grpc_port", GrpcPortOption, 9876),
    _option("jobs", JobsOption, None),
    _option(
        "executor",
        Annotated[
            str,
            typer.Option(
                help="Where frames are computed: auto (threads, or inline for one job), inline, threads, "
                'processes, ray (pip install "occ-ingest[ray]").',
                rich_help_panel=PANEL_RUN,
            ),
        ],
        "auto",
    ),
    _option(
        "address",
        Annotated[
            str | None,
            typer.Option(
                help="--executor ray: the cluster (auto, or ray://HEAD:10001); default: a local Ray.",
                rich_help_panel=PANEL_RUN,
            ),
        ],
        None,
    ),
    _option(
        "ray_transfer",
        Annotated[
            str,
            typer.Option(
                help="--executor ray: how frames get their scans: paths (each worker reads them from "
                "the shared files), object-store (each scan read once into Ray's object store), auto "
                "(object-store with --address, else paths).",
                rich_help_panel=PANEL_RUN,
            ),
        ],
        "auto",
    ),
    _option(
        "force",
        Annotated[
            bool, typer.Option("--force", help="Redo existing frames / overwrite other-config output.")
        ],
        False,
    ),
)


@dataclass(frozen=True)
class VoxelizeOptions:
    """The shared options as given on the command line."""

    out: Path
    poses: str
    future: int
    stride: int
    min_range: float
    max_range: float
    ego_box: str
    frames: str | None
    label_map: str | None
    visibility: str
    bin_occupancy: str
    rerun: list[str] | None
    bind: str
    web_port: int
    grpc_port: int
    jobs: int | None
    executor: str
    address: str | None
    ray_transfer: str
    force: bool
    deskew: bool = False  # a voxelize option (stu's scans carry no per-point times)
    boxes: BoxLabelling | None = None  # a voxelize option (--boxes, resolved for its source)

    def config(self) -> VoxelizeConfig:
        """The voxelization config (validated)."""
        with option_names():
            return self._config()

    def _config(self) -> VoxelizeConfig:
        from occ_ingest.kernel.aggregation import ScanFilter
        from occ_ingest.kernel.odometry import OdometryConfig
        from occ_ingest.pipeline.voxelize import VoxelizeConfig

        return VoxelizeConfig(
            future=self.future,
            stride=self.stride,
            scan_filter=ScanFilter(
                min_range=self.min_range, max_range=self.max_range, ego_box=parse_ego_box(self.ego_box)
            ),
            poses=self.poses,  # type: ignore[arg-type]  # validated by VoxelizeConfig
            odometry=OdometryConfig(min_range=self.min_range, deskew=self.deskew),
            frames=parse_frames(self.frames),
            label_map=self.label_map,
            visibility=self.visibility,  # type: ignore[arg-type]
            bin_occupancy=self.bin_occupancy,  # type: ignore[arg-type]
            boxes=self.boxes,
        )

    def rerun_targets(self) -> RerunTargets | None:
        """The validated ``--rerun`` targets (None without any)."""
        return rerun_targets(self.rerun, self.bind, self.web_port, self.grpc_port)

    def execution(self) -> ExecutionConfig:
        """Where frames are computed (validated)."""
        from occ_ingest.execution.config import ExecutionConfig

        with option_names():
            return ExecutionConfig(
                executor=self.executor,  # type: ignore[arg-type]
                jobs=self.jobs,
                address=self.address,
                ray_transfer=self.ray_transfer,  # type: ignore[arg-type]
            )


@contextlib.contextmanager
def option_names() -> Iterator[None]:
    """Name the option in a config error: the library's message starts with the field
    (``bin_occupancy must be ...``), the user reads ``--bin-occupancy must be ...``."""
    from occ_ingest.execution.config import ExecutionConfig
    from occ_ingest.pipeline.voxelize import VoxelizeConfig

    try:
        yield
    except ConfigError as err:
        field, _, rest = str(err).partition(" ")
        if field in {
            f.name for config in (VoxelizeConfig, ExecutionConfig) for f in dataclasses.fields(config)
        }:
            raise ConfigError(f"--{field.replace('_', '-')} {rest}") from err
        raise


def with_voxelize_options(command: Callable[..., int]) -> Callable[..., int]:
    """Give ``command`` (which takes ``options: VoxelizeOptions`` and its own options) the shared
    options as keyword options of its own, for Typer."""
    own = [
        p.replace(kind=inspect.Parameter.KEYWORD_ONLY)
        for p in inspect.signature(command, eval_str=True).parameters.values()
        if p.name != "options"
    ]
    shared = [p.name for p in SHARED_OPTIONS]

    @functools.wraps(command)
    def wrapper(**kwargs: Any) -> int:
        options = VoxelizeOptions(**{name: kwargs.pop(name) for name in shared})
        return command(options=options, **kwargs)

    parameters = [*own, *SHARED_OPTIONS]
    wrapper.__signature__ = inspect.Signature(parameters, return_annotation=int)  # type: ignore[attr-defined]
    wrapper.__annotations__ = {p.name: p.annotation for p in parameters} | {"return": int}
    return wrapper


def _progress_bar(console: Console) -> Progress:
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        console=console,
        transient=False,
    )


class _StageBars:
    """The library's (sequence, stage, done, total) progress as one bar per sequence and stage,
    plus an overall bar of frames when several sequences run."""

    def __init__(self, bar: Progress) -> None:
        self.bar = bar
        self.tasks: dict[tuple[str, str], TaskID] = {}
        self.frames_done: dict[str, int] = {}
        self.overall: TaskID | None = None

    def set_total(self, n_sequences: int, total: int) -> None:
        self.overall = self.bar.add_task(f"{n_sequences} sequences: frames", total=total)

    def __call__(self, seq: str, stage: str, done: int, total: int) -> None:
        if (seq, stage) not in self.tasks:
            self.tasks[seq, stage] = self.bar.add_task(f"seq {seq} {stage}", total=total)
        self.bar.update(self.tasks[seq, stage], completed=done)
        if self.overall is not None and stage == "voxelize":
            self.bar.advance(self.overall, done - self.frames_done.get(seq, 0))
            self.frames_done[seq] = done


def _print_warnings(console: Console, result: VoxelizeResult, prefix: str = "") -> None:
    for jump in result.pose_jumps:
        console.print(
            f"warning: {prefix}implausible pose step at frame {jump.frame}: {jump.distance_m:.2f} m "
            f"({jump.speed_mps:.1f} m/s)",
            markup=False,
        )
    for note in result.notes:
        console.print(f"note: {prefix}{note}", markup=False)
    for line in result.box_warnings:
        console.print(f"warning: {prefix}{line}", markup=False)


def convert_with_progress(
    source: ScanSource,
    options: VoxelizeOptions,
    command: str,
    seq: str | None = None,
    cameras: CameraRun | None = None,
) -> VoxelizeResult:
    """Voxelize ``source`` into ``options.out`` (``occ_ingest.pipeline.batch.convert_sequence``) with
    a progress display; print the summary table, pose warnings and notes (stderr; the table on stdout).
    ``cameras``: the recording's camera(s) (``SequenceRun``)."""
    from rich.console import Console
    from rich.table import Table

    from occ_ingest.execution.config import make_executor
    from occ_ingest.pipeline.batch import PRELOAD, convert_sequence

    name = seq or source.name
    console = Console(stderr=True)
    started = time.perf_counter()
    config = options.config()
    executor = make_executor(options.execution(), n_jobs=len(source) // config.stride + 1, preload=PRELOAD)
    with live_session(options.rerun_targets(), force=options.force) as targets:
        with _progress_bar(console) as bar, contextlib.closing(executor):
            bars = _StageBars(bar)
            with option_names():  # plan's "frames ... selects no output frame"
                result = convert_sequence(
                    source,
                    options.out,
                    config,
                    executor,
                    name=name,
                    force=options.force,
                    rerun=targets,
                    command=command,
                    progress=lambda stage, done, total: bars(name, stage, done, total),
                    cameras=cameras,
                )
        elapsed = time.perf_counter() - started
        table = Table(title=f"{command}: sequence {name} -> {result.out_dir}")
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
        _print_warnings(console, result)
    return result


def convert_sequences(
    names: list[str],
    open_one: Callable[[str], ScanSource],
    options: VoxelizeOptions,
    command: str,
    open_cameras: Callable[[str, ScanSource], CameraRun | None] | None = None,
) -> int:
    """Voxelize several sequences (``occ_ingest.pipeline.batch.convert_sequences``; ``open_cameras``:
    each one's cameras) in one progress display, printing each failing sequence's error line as it
    happens, then a summary table; returns the exit code (1 when any sequence failed)."""
    from rich.console import Console
    from rich.table import Table

    from occ_ingest.pipeline.batch import convert_sequences as convert_batch

    if options.rerun:
        raise ConfigError("--rerun logs one sequence; choose one with --seq")
    config = options.config()
    execution = options.execution()
    console = Console(stderr=True, soft_wrap=True)  # an error line stays one line
    with _progress_bar(console) as bar:
        bars = _StageBars(bar)
        with option_names():
            outcomes = convert_batch(
                names,
                open_one,
                options.out,
                config,
                execution,
                force=options.force,
                command=command,
                progress=bars,
                on_failure=lambda line: console.print(line, markup=False, highlight=False),
                on_total=lambda total: bars.set_total(len(names), total),
                open_cameras=open_cameras,
            )
    table = Table(title=f"{command}: {len(names)} sequences -> {options.out}")
    for column in ("sequence", "written", "kept", "skipped", "anomaly voxels", "s/frame", "status"):
        table.add_column(column, justify="left" if column in ("sequence", "status") else "right")
    for outcome in outcomes:
        r = outcome.result
        if r is None:
            table.add_row(outcome.seq, "", "", "", "", "", "failed")
            continue
        per_frame = f"{outcome.seconds / r.written:.2f}" if r.written else ""
        anomaly = str(sum(f.anomaly for f in r.frames))
        row = (str(r.written), str(r.reused), str(len(r.skipped_unlabelled)), anomaly, per_frame, "ok")
        table.add_row(outcome.seq, *row)
        _print_warnings(console, r, prefix=f"sequence {outcome.seq}: ")
    Console().print(table)
    return 1 if any(o.error is not None for o in outcomes) else 0
