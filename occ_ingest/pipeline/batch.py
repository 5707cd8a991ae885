"""Voxelize one or several sequences into a dataset root, safely: what ``stu`` and ``voxelize`` do
around the pipeline, here so that Python callers get it too.

Around each sequence's :class:`~occ_ingest.pipeline.voxelize.SequenceRun`: the output lock (one run
at a time writes ``OUT/<seq>``), removal of the temporaries a killed run left, and the optional
Rerun recorder. Several sequences share one executor (:func:`run_sequences`); one with bad input
fails alone, and ``OUT/run_summary.json`` records them all.
"""

from __future__ import annotations

import contextlib
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from occ_ingest.dataset.vaa_stu import VaaStuLayout
from occ_ingest.errors import ConfigError, OccIngestError
from occ_ingest.execution.config import ExecutionConfig, make_executor
from occ_ingest.io import atomic
from occ_ingest.io.locking import output_lock
from occ_ingest.io.manifest import write_manifest
from occ_ingest.io.outputs import check_file_output, check_folder_output
from occ_ingest.pipeline.voxelize import (
    ProgressCallback,
    SequenceOpener,
    SequenceRun,
    VoxelizeConfig,
    VoxelizeResult,
    output_frames,
    run,
    run_sequences,
)

if TYPE_CHECKING:
    from occ_ingest.execution.local import Executor
    from occ_ingest.pipeline.cameras import CameraRun
    from occ_ingest.scan_source import ScanSource
    from occ_ingest.view.live import RerunTargets
    from occ_ingest.view.viewer import RerunRecorder

PRELOAD = ("occ_ingest.pipeline.voxelize",)  # what process and Ray workers import while the run is prepared

# (sequence, stage, done, total): stages are "odometry", "voxelize", ... as SequenceRun reports them.
BatchProgress = Callable[[str, str, int, int], None]


def check_outputs(
    out_root: Path, names: Sequence[str], *, rerun: RerunTargets | None = None, force: bool = False
) -> None:
    """Check every path a conversion of ``names`` into ``out_root`` will write, before any work
    (:mod:`occ_ingest.io.outputs`): the dataset root, each ``<seq>`` and ``labels/<seq>`` folder
    (existing ones are resumed), ``run_summary.json`` of a batch and the ``.rrd`` of ``rerun``.

    Raises:
        OutputPathError / OutputExistsError: a path that the run could not write at its end.
    """
    out_root = Path(out_root)
    check_folder_output(out_root, what="the dataset root")
    for name in names:
        check_folder_output(out_root / name, what=f"sequence {name}")
        check_folder_output(out_root / "labels" / name, what=f"the labels of sequence {name}")
    if len(names) > 1:
        check_file_output(out_root / "run_summary.json", force=True, what="the run summary")
    if rerun is not None and rerun.path is not None:
        check_file_output(rerun.path, force=force, what="the Rerun recording")


def guarded_sequence(
    stack: contextlib.ExitStack,
    source: ScanSource,
    out_root: Path,
    config: VoxelizeConfig,
    *,
    name: str | None = None,
    force: bool = False,
    rerun: RerunTargets | None = None,
    recorder: RerunRecorder | None = None,
    command: str = "occ-ingest voxelize",
    progress: ProgressCallback | None = None,
    cameras: CameraRun | None = None,
) -> SequenceRun:
    """Prepare sequence ``name`` (default ``source.name``) of ``out_root``: take its output lock and
    remove what killed runs left (both held on ``stack``), open a recorder logging to the ``rerun``
    targets (``occ_ingest.view.live.parse_targets``) unless a ``recorder`` is given, and make its
    :class:`SequenceRun` (``cameras``: see it)."""
    name = name or source.name
    check_outputs(out_root, [name], rerun=rerun if recorder is None else None, force=force)
    sink = VaaStuLayout.create(out_root, name, config.grid)
    stack.enter_context(output_lock(Path(out_root) / name))
    for folder in (Path(out_root) / name, Path(out_root) / "labels" / name):
        atomic.remove_stale_temporaries(folder)
    if recorder is None and rerun is not None:
        from occ_ingest.kernel.labelmap import load_label_map
        from occ_ingest.view.viewer import CAM, RerunRecorder

        recorder = stack.enter_context(
            RerunRecorder.for_targets(
                rerun,
                load_label_map(config.label_map or "occood"),  # auto (None): the labelled default
                force=force,
                description=f"# {command}\n\n- input: `{source.name}`\n- output: `{sink.seq_dir}`\n",
                app_id=f"occ_ingest_{name}",
                cameras=(CAM,),
            )
        )
    return SequenceRun(
        source,
        sink,
        config,
        force=force,
        progress=progress,
        recorder=recorder,
        command=command,
        cameras=cameras,
    )


def convert_sequence(
    source: ScanSource,
    out_root: Path,
    config: VoxelizeConfig,
    executor: Executor | None = None,
    *,
    name: str | None = None,
    force: bool = False,
    progress: ProgressCallback | None = None,
    rerun: RerunTargets | None = None,
    recorder: RerunRecorder | None = None,
    command: str = "occ-ingest voxelize",
    cameras: CameraRun | None = None,
) -> VoxelizeResult:
    """Voxelize ``source`` into ``out_root/<name>`` and ``out_root/labels/<name>`` (``name``: default
    ``source.name``) under the sequence's output lock (:func:`guarded_sequence`), its frames computed
    by ``executor`` (None: ``make_executor``'s default, closed at the end); ``cameras``: the
    recording's camera(s) (``occ_ingest.converters.stereo.rig.open_camera_rig``, ``CameraRun``). Raises the
    first :class:`OccIngestError`."""
    with contextlib.ExitStack() as stack:
        sequence = guarded_sequence(
            stack,
            source,
            out_root,
            config,
            name=name,
            force=force,
            rerun=rerun,
            recorder=recorder,
            command=command,
            progress=progress,
            cameras=cameras,
        )
        if executor is None:
            n_frames = len(output_frames(len(source), config.stride, config.frames))
            executor = stack.enter_context(
                contextlib.closing(make_executor(ExecutionConfig(), n_jobs=n_frames, preload=PRELOAD))
            )
        return run(sequence, executor)


def parse_sequences(text: str, available: Callable[[], list[str]]) -> list[str] | None:
    """The sequences of ``--seq``: None for one name (the single-sequence run); ``all`` (every
    sequence ``available`` lists), or names and numeric ranges: ``125,144-148`` (a range keeps
    the width of its first end: ``00-02`` is 00, 01, 02)."""
    text = text.strip()
    if text == "all":
        return available()
    if "," not in text and not re.fullmatch(r"\d+-\d+", text):
        return None
    names: list[str] = []
    for item in (part.strip() for part in text.split(",")):
        if match := re.fullmatch(r"(\d+)-(\d+)", item):
            first, last = match.groups()
            if int(last) < int(first):
                raise ConfigError(f"--seq {text!r}: range {item} ends before it starts")
            width = len(first) if first.startswith("0") else 0
            names += [f"{n:0{width}d}" for n in range(int(first), int(last) + 1)]
        elif item:
            names.append(item)
    if not names:
        raise ConfigError(f"--seq {text!r}: no sequence named")
    return list(dict.fromkeys(names))


@dataclass
class SequenceOutcome:
    """One sequence of a multi-sequence run: its result, or the error line it failed with."""

    seq: str
    result: VoxelizeResult | None = None
    error: str | None = None
    seconds: float = 0.0

    def fail(self, err: OccIngestError) -> str:
        """Record ``err`` (on one line); return the line to print."""
        self.error = " ".join(str(err).split())
        return f"error: sequence {self.seq}: {self.error}"


def convert_sequences(
    names: Sequence[str],
    open_source: Callable[[str], ScanSource],
    out_root: Path,
    config: VoxelizeConfig,
    execution: ExecutionConfig | None = None,
    *,
    force: bool = False,
    command: str = "occ-ingest voxelize",
    progress: BatchProgress | None = None,
    on_failure: Callable[[str], None] | None = None,
    on_total: Callable[[int], None] | None = None,
    open_cameras: Callable[[str, ScanSource], CameraRun | None] | None = None,
) -> list[SequenceOutcome]:
    """Voxelize the sequences ``names`` (each opened by ``open_source``, its cameras, if any, by
    ``open_cameras(name, source)``: see :class:`SequenceRun`) into ``out_root`` through one
    executor, their frames side by side (:func:`run_sequences`). A sequence with bad input
    fails alone: ``on_failure`` gets its error line as it happens, and the others are converted.
    ``on_total`` gets the number of output frames once the sources are open. Writes
    ``out_root/run_summary.json``; returns the outcomes in the order of ``names``."""
    if not names:
        raise ConfigError("--seq all: no sequences found")
    execution = execution or ExecutionConfig()
    check_outputs(out_root, names, force=force)
    outcomes = {name: SequenceOutcome(name) for name in names}

    def failed(outcome: SequenceOutcome, err: OccIngestError) -> None:
        line = outcome.fail(err)
        if on_failure is not None:
            on_failure(line)

    sources: dict[str, ScanSource] = {}
    cameras: dict[str, CameraRun | None] = {}
    for name in names:  # all opened (validated) first: the total of frames is known
        try:
            opened = open_source(name)
            cameras[name] = None if open_cameras is None else open_cameras(name, opened)
            sources[name] = opened
        except OccIngestError as err:
            failed(outcomes[name], err)
    total = sum(len(output_frames(len(s), config.stride, config.frames)) for s in sources.values())
    if on_total is not None:
        on_total(total)
    order = list(sources)

    def opener(name: str) -> SequenceOpener:
        def report(stage: str, done: int, total: int) -> None:
            if progress is not None:
                progress(name, stage, done, total)

        return lambda stack: guarded_sequence(
            stack,
            sources[name],
            out_root,
            config,
            name=name,
            force=force,
            command=command,
            progress=report,
            cameras=cameras[name],
        )

    # One executor for the run: a process pool or Ray starts once, not per sequence, and the frames
    # of one sequence follow the previous one's in its one stream of tasks.
    with contextlib.closing(make_executor(execution, n_jobs=total, preload=PRELOAD)) as executor:
        for k, result, seconds in run_sequences([opener(name) for name in order], executor):
            outcome = outcomes[order[k]]
            outcome.seconds = seconds
            if isinstance(result, OccIngestError):
                failed(outcome, result)
            else:
                outcome.result = result
    write_manifest(
        Path(out_root) / "run_summary.json",
        command=command,
        config=config,
        inputs={"sequences": list(names)},
        failed=[o.seq for o in outcomes.values() if o.error is not None],
        sequences=[
            {
                "sequence": o.seq,
                "status": "failed" if o.error is not None else "ok",
                "error": o.error,
                "written": o.result.written if o.result else 0,
                "kept": o.result.reused if o.result else 0,
                "skipped_unlabelled": len(o.result.skipped_unlabelled) if o.result else 0,
                "seconds": round(o.seconds, 3),
            }
            for o in outcomes.values()
        ],
    )
    return list(outcomes.values())
