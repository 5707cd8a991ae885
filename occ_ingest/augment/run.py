"""``occ-ingest augment`` as one call: :func:`run_augment` computes every frame, stages the new
dataset in a temporary folder beside OUT (under OUT's lock) and renames it into place with its
manifest when everything succeeded."""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from occ_ingest.augment.config import AugmentConfig, AugmentRow, read_rows
from occ_ingest.augment.dataset import manifest_config, sequence_paths
from occ_ingest.augment.frame import FrameEdit, augment_frame
from occ_ingest.errors import ConfigError, InputError
from occ_ingest.io.locking import output_lock
from occ_ingest.io.outputs import check_folder_output

if TYPE_CHECKING:
    from occ_ingest.view.live import RerunTargets
    from occ_ingest.view.viewer import RerunRecorder


def check_out(dataset: Path, out: Path, force: bool) -> None:
    data, target = dataset.resolve(), out.resolve()
    if target == data or data in target.parents:
        raise ConfigError(
            f"{out}: the output is inside the input dataset {dataset}; choose a folder outside it"
        )
    if target in data.parents:
        raise ConfigError(f"{out}: the output folder contains the input dataset {dataset}")
    check_folder_output(out, force=force, what="the augmented dataset")


def mirror_files(src: Path, dst: Path, copy: bool) -> None:
    """Every file under ``src`` at the same place under ``dst``: hard links (copies with ``copy`` or
    across file systems)."""
    for folder, _, files in os.walk(src):
        target = dst / Path(folder).relative_to(src)
        target.mkdir(parents=True, exist_ok=True)
        for name in files:
            source = Path(folder) / name
            if not copy:
                try:
                    os.link(source, target / name)
                    continue
                except OSError:
                    pass
            shutil.copy2(source, target / name)


def output_image(dataset: Path, edit: FrameEdit) -> bytes:
    """The bytes of the frame's new image file: the edited image, re-encoded only when its format
    is not the one of the file it replaces (PNG or JPEG)."""
    from occ_ingest.io import imagecodec

    data = edit.image_src.read_bytes()
    if imagecodec.media_type(data) != ("image/png" if edit.image_dst.suffix == ".png" else "image/jpeg"):
        image = imagecodec.decode(data)
        data = (
            imagecodec.encode_png(image)
            if edit.image_dst.suffix == ".png"
            else imagecodec.encode_jpeg(image, 95)
        )
    return data


def write_frame(root: Path, dataset: Path, edit: FrameEdit, image: bytes) -> None:
    """The new files of one edited frame under the staging folder ``root``; ``image``: its
    :func:`output_image`."""
    from occ_ingest.formats import voxels
    from occ_ingest.io import atomic

    stem = root / edit.paths.rel_seq / "voxels" / f"{edit.frame:06d}"
    for suffix, bits in (
        (".invalid", edit.invalid),
        (".occluded", edit.occluded),
        (".bin", edit.occupied_bin),
    ):
        if bits is not None:
            voxels.write_voxel_bits(stem.with_suffix(suffix), bits)
    if edit.labels is not None:  # written last, as occ-ingest stu does (a frame is complete with it)
        voxels.write_voxel_labels(stem.with_suffix(".label"), edit.labels)
    for name, array in edit.targets.items():
        atomic.save_npy(root / edit.paths.rel_labels / f"{edit.frame:06d}_{name}.npy", array)
    atomic.write_bytes(root / edit.image_dst.relative_to(dataset), image)


def log_edit(recorder: RerunRecorder, edit: FrameEdit, image: bytes) -> None:
    """Log one augmented frame: its voxels (the edited grid, its masks, bird's-eye view), the image
    with the pasted object and, per inserted object, its voxels and a box captioned with how it
    was placed (:func:`~occ_ingest.augment.frame.placement_note`)."""
    from occ_ingest.augment.frame import placement_note
    from occ_ingest.calib.kitti import read_calib

    calib = read_calib(edit.paths.seq_dir / "calib.txt")
    voxel_mode = edit.labels is not None
    recorder.log_voxel_frame(
        edit.frame,
        edit.labels if edit.labels is not None else edit.targets["1_1"],
        edit.invalid,
        edit.occluded,
        None,
        image=image,
        calib=calib,
        labels_are_classes=not voxel_mode,
        camera=edit.camera,
    )
    recorder.log_inserted(
        edit.frame,
        [
            (voxels, f"{record['class']} ({record['voxels']} voxels): {placement_note(record['lifting'])}")
            for voxels, record in zip(edit.inserted, edit.objects, strict=True)
        ],
    )


def open_recorder(
    dataset: Path, out: Path, rerun: RerunTargets, label_map: str, force: bool
) -> RerunRecorder:
    """A recorder logging to ``rerun`` (``--rerun``) with the dataset's ``label_map`` (a name or
    file); an ``.rrd`` inside OUT is refused (OUT is replaced as a whole)."""
    from occ_ingest.kernel.labelmap import load_label_map
    from occ_ingest.view.viewer import CAM, RerunRecorder

    if rerun.path is not None:
        target = Path(rerun.path).resolve()
        if out.resolve() in target.parents:
            raise ConfigError(
                f"--rerun {rerun.path}: inside the output dataset {out}; choose a path outside it"
            )
    return RerunRecorder.for_targets(
        rerun,
        load_label_map(label_map),
        force=force,
        description=f"# occ-ingest augment\n\n- input: `{dataset}`\n- output: `{out}`\n",
        app_id="occ_ingest_augment",
        cameras=(CAM,),
    )


def run_augment(
    dataset: Path,
    out: Path,
    rows: Sequence[AugmentRow] | Path,
    config: AugmentConfig,
    *,
    force: bool = False,
    progress: Callable[[int, int], None] | None = None,
    rerun: RerunTargets | None = None,
    recorder: RerunRecorder | None = None,
) -> list[dict[str, Any]]:
    """Augment ``dataset`` into ``out``; returns the records of the inserted objects (as in the
    manifest). ``rows`` are the objects to insert, or a ``--batch`` file (:func:`read_rows`);
    ``progress(done, total)`` is called after each frame. Each frame is logged as it is computed
    to the ``rerun`` targets (``occ_ingest.view.live.parse_targets``; the recording is closed
    after OUT is in place) or to a ``recorder`` of the caller's (:func:`log_edit`).

    Everything is computed before anything is written; the output is built in a temporary folder
    beside ``out`` and renamed into place, under ``out``'s lock, so a failure leaves nothing behind
    and two runs never write one output. Raises OccIngestError subclasses for bad input.
    """
    dataset, out = Path(dataset), Path(out)
    if isinstance(rows, Path):
        rows = read_rows(rows)
    if not dataset.is_dir():
        raise InputError(f"{dataset}: not a folder")
    check_out(dataset, out, force)
    if not rows:
        raise ConfigError("nothing to insert: give --image/--mask/--depth/--depth-edited or --batch")
    groups: dict[tuple[str, int], list[AugmentRow]] = {}
    for row in rows:
        groups.setdefault((row.seq, row.frame), []).append(row)
    with contextlib.ExitStack() as stack:
        if recorder is None and rerun is not None:
            first = sequence_paths(dataset, min(groups)[0])
            label_map = config.label_map or manifest_config(first.seq_dir).get("label_map") or "occood"
            recorder = stack.enter_context(open_recorder(dataset, out, rerun, label_map, force))
        objects = _augment(dataset, out, rows, groups, config, force, progress, recorder)
    return objects


def _augment(
    dataset: Path,
    out: Path,
    rows: Sequence[AugmentRow],
    groups: dict[tuple[str, int], list[AugmentRow]],
    config: AugmentConfig,
    force: bool,
    progress: Callable[[int, int], None] | None,
    recorder: RerunRecorder | None,
) -> list[dict[str, Any]]:
    from occ_ingest.io.manifest import file_sha256, write_manifest

    edits, images = [], []
    for done, ((seq, frame), group) in enumerate(sorted(groups.items())):
        edit = augment_frame(sequence_paths(dataset, seq), frame, group, config)
        edits.append(edit)
        images.append(output_image(dataset, edit))
        if recorder is not None:
            log_edit(recorder, edit, images[-1])
        if progress is not None:
            progress(done + 1, len(groups))
    objects = [record for edit in edits for record in edit.objects]
    out.parent.mkdir(parents=True, exist_ok=True)
    with output_lock(out):
        check_out(dataset, out, force)  # again under the lock: another run may have finished it
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
        try:
            for paths in {edit.paths.seq: edit.paths for edit in edits}.values():
                mirror_files(paths.seq_dir, tmp / paths.rel_seq, config.copy)
                if paths.labels_dir.is_dir():
                    mirror_files(paths.labels_dir, tmp / paths.rel_labels, config.copy)
            for edit, image in zip(edits, images, strict=True):
                write_frame(tmp, dataset, edit, image)
            inputs = {
                "dataset": str(dataset),
                "files": {
                    str(p): file_sha256(p)
                    for row in rows
                    for p in (row.image, row.mask, row.depth, row.depth_edited)
                },
            }
            write_manifest(
                tmp / "manifest.json",
                command="augment",
                config=config,
                inputs=inputs,
                conventions={
                    "objects": "one record per inserted object; centroid_lidar_m = mean of its voxel centres "
                    "in the frame's LiDAR frame; depth_fit residuals on the LiDAR points the fit used",
                    "voxels": ".label: anomaly voxels = raw_id, voxels on the camera rays before them = 0; "
                    ".bin likewise (set / cleared); .invalid/.occluded: the pipeline's visibility recomputed "
                    "before and after the edit from the frame's and its future scans' origins, and only the "
                    "voxels whose state the edit changes are changed",
                    "unchanged files": "copies"
                    if config.copy
                    else "hard links to the input's (copies across file systems)",
                    "sequences": "only the augmented sequences are in the output",
                },
                objects=objects,
            )
            if out.exists():
                shutil.rmtree(out)
            os.replace(tmp, out)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
    return objects
