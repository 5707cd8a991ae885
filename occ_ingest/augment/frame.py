"""One augmented frame: insert its rows' objects into the voxel grid (phases 2 and 3,
``occ_ingest.augment.placement``), recompute ``.invalid``/``.occluded`` and the completion targets."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from occ_ingest.augment.config import DEFAULT_FUTURE, AugmentConfig, AugmentRow
from occ_ingest.augment.dataset import (
    SequencePaths,
    decode_image,
    image_path,
    manifest_config,
    read_depth,
    read_mask,
    read_target,
    require_size,
    scan_path,
)
from occ_ingest.augment.lifting import THICKNESS_CAP_M
from occ_ingest.errors import ConfigError, InputError


@dataclass
class FrameEdit:
    """The new files of one augmented frame (grids (X, Y, Z)) and what was inserted."""

    paths: SequencePaths
    frame: int
    labels: NDArray[np.uint16] | None
    invalid: NDArray[np.bool_] | None
    occluded: NDArray[np.bool_] | None
    occupied_bin: NDArray[np.bool_] | None
    image_src: Path
    image_dst: Path
    targets: dict[str, NDArray[Any]]
    objects: list[dict[str, Any]]
    inserted: list[NDArray[np.int64]]
    """(N, 3) voxel indices of each inserted object, in the order of ``objects``."""
    camera: str
    """The calib.txt projection of the frame's image (P2 or P0)."""


def class_id(label_map: Any, name: str) -> int:
    """Raw id of a class given by name (case-insensitive, in the map's ``labels``) or as a number."""
    if name.strip().isdigit():
        return int(name)
    for raw, label in sorted(label_map.labels.items()):
        if label.lower() == name.strip().lower():
            return int(raw)
    raise ConfigError(
        f"class {name!r} is not in label map {label_map.name} "
        f"(names: {', '.join(sorted(label_map.labels.values()))})"
    )


def insert_object(
    row: AugmentRow,
    config: AugmentConfig,
    *,
    image_size: tuple[int, int],
    scan: NDArray[np.floating],
    K: NDArray[np.float64],
    T_cam_lidar: NDArray[np.float64],
    labels: NDArray[Any],
    occupied_bin: NDArray[np.bool_] | None,
    value: int,
) -> tuple[dict[str, Any], NDArray[np.int64]]:
    """Phases 2 and 3 for one row on ``labels`` (raw ids of ``.label``, or the classes of a 1_1
    target) and ``occupied_bin`` in place: the object's voxels get ``value``, the voxels on the
    camera rays before them 0. Returns the row's record and the object's (N, 3) voxel indices."""
    from occ_ingest.augment import placement as aug
    from occ_ingest.grid import SEMANTIC_KITTI_GRID as grid

    hw = (image_size[1], image_size[0])
    edited = decode_image(row.image)
    require_size(row.image, edited.shape, hw, "the edited image")
    mask = read_mask(row.mask)
    require_size(row.mask, mask.shape, hw, "the mask")
    depth = read_depth(row.depth)
    require_size(row.depth, depth.shape, hw, "the depth map")
    depth_edited = read_depth(row.depth_edited)
    require_size(row.depth_edited, depth_edited.shape, hw, "the edited depth map")
    kind = row.depth_kind or config.depth_kind
    method = row.method or config.method
    placed = aug.place_object(
        scan,
        K,
        T_cam_lidar,
        mask,
        depth,
        depth_edited,
        grid,
        kind=kind,  # type: ignore[arg-type]
        method=method,  # type: ignore[arg-type]
        samples=config.samples,
        seed=config.seed,
        lifting=config.lifting,  # type: ignore[arg-type]
        names=(str(row.mask), str(row.depth), str(row.depth_edited)),
    )
    anomaly, aligned, fit = placed.voxels, placed.distance, placed.fit
    # The camera sees the visible surface: its rays end there; the solid behind it is never freed.
    free = aug.march_free(placed.surface_voxels, aug.camera_centre(T_cam_lidar), grid, config.step_scale)
    if len(anomaly) > len(placed.surface_voxels):
        free = free[~np.isin(grid.flat_index(free), grid.flat_index(anomaly))]
    cleared = int(np.count_nonzero(labels[tuple(free.T)]))
    labels[tuple(free.T)] = 0
    labels[tuple(anomaly.T)] = value
    if occupied_bin is not None:
        occupied_bin[tuple(free.T)] = False
        occupied_bin[tuple(anomaly.T)] = True
    centroid = grid.voxel_centers(anomaly).mean(axis=0)
    record = {
        "seq": row.seq,
        "frame": row.frame,
        "class": config.class_name if row.class_name is None else row.class_name,
        "image": str(row.image),
        "mask": str(row.mask),
        "mask_area_px": int(np.count_nonzero(mask)),
        "voxels": len(anomaly),
        "centroid_lidar_m": [round(float(v), 4) for v in centroid],
        "distance_m": {
            "median": round(float(np.median(aligned)), 4),
            "min": round(float(aligned.min()), 4),
            "max": round(float(aligned.max()), 4),
        },
        "freed_voxels": len(free),
        "freed_occupied_voxels": cleared,
        "depth_fit": {
            "method": fit.method,
            "depth_kind": kind,
            "points_projected": placed.projected,
            "points_in_mask": placed.in_mask,
            "points_used": fit.points_used,
            "abs_rel": round(fit.abs_rel, 5),
            "median_abs_rel": round(fit.median_abs_rel, 5),
            "rmse_m": round(fit.rmse_m, 4),
            "lidar_range_m": [round(v, 3) for v in fit.range_m],
        },
        "lifting": _lifting_record(placed),
    }
    return record, np.asarray(anomaly, dtype=np.int64)


def visibility_and_target(
    paths: SequencePaths,
    frame: int,
    labels0: NDArray[np.uint16],
    bin0: NDArray[np.bool_] | None,
    labels: NDArray[np.uint16],
    occupied_bin: NDArray[np.bool_] | None,
    T_cam_lidar: NDArray[np.float64],
    manifest: dict[str, Any],
    config: AugmentConfig,
    label_map: Any,
) -> tuple[NDArray[np.bool_], NDArray[np.bool_] | None, NDArray[np.float32], int]:
    """New ``.invalid``, ``.occluded`` (None without the input file), the 1_1 target and the number
    of sensor origins: the pipeline's visibility of the grid before and after the edit from the same
    origins; only the voxels whose state the edit changes are changed, so the rest keeps the input's
    values exactly."""
    from occ_ingest.augment import placement as aug
    from occ_ingest.formats import voxels
    from occ_ingest.formats.poses import read_poses
    from occ_ingest.grid import SEMANTIC_KITTI_GRID as grid
    from occ_ingest.kernel.labelmap import remap_completion
    from occ_ingest.kernel.visibility import occluded_and_invalid

    stem = paths.seq_dir / "voxels" / f"{frame:06d}"
    invalid0 = voxels.read_voxel_bits(stem.with_suffix(".invalid"), grid)
    occluded_path = stem.with_suffix(".occluded")
    occluded0 = voxels.read_voxel_bits(occluded_path, grid) if occluded_path.is_file() else None
    future = config.future if config.future is not None else int(manifest.get("future", DEFAULT_FUTURE))
    if (paths.seq_dir / "poses.txt").is_file():
        poses = np.linalg.inv(T_cam_lidar) @ read_poses(paths.seq_dir / "poses.txt") @ T_cam_lidar
        origins = aug.future_origins(poses, frame, future)
    else:
        origins = np.zeros((1, 3))
    mode = manifest.get("visibility", "reference")
    before = (labels0 != 0) | (bin0 if bin0 is not None else False)
    after = (labels != 0) | (occupied_bin if occupied_bin is not None else False)
    occ_b, inv_b = occluded_and_invalid(before, origins, grid, mode)
    occ_a, inv_a = occluded_and_invalid(after, origins, grid, mode)
    invalid = np.where(inv_a != inv_b, inv_a, invalid0)
    occluded = None if occluded0 is None else np.where(occ_a != occ_b, occ_a, occluded0)
    return invalid, occluded, remap_completion(labels, invalid, label_map), len(origins)


def augment_frame(
    paths: SequencePaths, frame: int, rows: list[AugmentRow], config: AugmentConfig
) -> FrameEdit:
    """Read one frame, insert its rows' objects in order, recompute visibility and the targets.

    A frame with ``voxels/NNNNNN.label`` is edited there (and its targets remade from it); a frame
    with only ``labels/<seq>/NNNNNN_1_1.npy`` is edited in that grid directly (README).
    """
    from occ_ingest.augment import placement as aug
    from occ_ingest.calib.kitti import read_calib
    from occ_ingest.formats import voxels
    from occ_ingest.formats.scan import read_scan
    from occ_ingest.grid import SEMANTIC_KITTI_GRID as grid
    from occ_ingest.io import imagecodec
    from occ_ingest.kernel.labelmap import IGNORE_LABEL, downsample_labels, load_label_map

    stem = paths.seq_dir / "voxels" / f"{frame:06d}"
    target_path = paths.labels_dir / f"{frame:06d}_1_1.npy"
    voxel_mode = stem.with_suffix(".label").is_file()
    if not voxel_mode and not target_path.is_file():
        raise InputError(
            f"{stem.with_suffix('.label')}: frame {frame:06d} is not in the dataset "
            f"(no voxel labels, no {target_path.name})"
        )
    image, key = image_path(paths, frame)
    size = imagecodec.image_size(image.read_bytes())
    calib = read_calib(paths.seq_dir / "calib.txt")
    if key not in calib.projections:
        raise InputError(f"{paths.seq_dir / 'calib.txt'}: no {key} line for the images of {image.parent}")
    K, T_cam_lidar = aug.camera_of_projection(calib.projections[key], calib.T_cam_lidar)
    scan = read_scan(scan_path(paths, frame, config.scans))
    manifest = manifest_config(paths.seq_dir)
    label_map = load_label_map(config.label_map or manifest.get("label_map") or "occood")
    lut = label_map.completion_lut()
    if voxel_mode:
        labels0 = voxels.read_voxel_labels(stem.with_suffix(".label"), grid)
        bin_path = stem.with_suffix(".bin")
        bin0 = voxels.read_voxel_bits(bin_path, grid) if bin_path.is_file() else None
        values = labels0.copy()
    else:
        values = read_target(target_path, grid.dims)
        bin0 = None
    occupied_bin = None if bin0 is None else bin0.copy()
    objects, inserted = [], []
    for row in rows:
        raw_id = class_id(label_map, row.class_name or config.class_name)
        if not voxel_mode and lut[raw_id] in (0, IGNORE_LABEL):
            raise ConfigError(f"class raw id {raw_id} is empty or ignored in label map {label_map.name}")
        record, voxels_of_object = insert_object(
            row,
            config,
            image_size=size,
            scan=scan,
            K=K,
            T_cam_lidar=T_cam_lidar,
            labels=values,
            occupied_bin=occupied_bin,
            value=raw_id if voxel_mode else int(lut[raw_id]),
        )
        record["raw_id"] = raw_id
        objects.append(record)
        inserted.append(voxels_of_object)
    invalid: NDArray[np.bool_] | None = None
    occluded: NDArray[np.bool_] | None = None
    labels: NDArray[np.uint16] | None = None
    target, n_origins = values, 0
    if voxel_mode:
        invalid, occluded, target, n_origins = visibility_and_target(
            paths, frame, labels0, bin0, values, occupied_bin, calib.T_cam_lidar, manifest, config, label_map
        )
        labels = values
    targets: dict[str, NDArray[Any]] = {"1_1": target}
    scales = {"1_2": 2, "1_8": 8}
    if any(paths.labels_dir.glob("*_1_4.npy")):
        scales["1_4"] = 4
    for name, factor in scales.items():
        targets[name] = downsample_labels(target, factor)
    for record in objects:
        record["label_map"] = label_map.name
        record["visibility_origins"] = n_origins
    return FrameEdit(
        paths=paths,
        frame=frame,
        labels=labels,
        invalid=invalid,
        occluded=occluded,
        occupied_bin=occupied_bin,
        image_src=rows[-1].image,
        image_dst=image,
        targets=targets,
        objects=objects,
        inserted=inserted,
        camera=key,
    )


def placement_note(lifting: dict[str, Any]) -> str:
    """How an object was placed, in a few words, from its manifest record's ``lifting``:
    ``ground-anchored (scale 1.012)``, ``depth-fit scale (<reason>)`` or ``per-pixel lifting``."""
    placement = lifting.get("placement")
    if not isinstance(placement, dict):
        return "per-pixel lifting"
    if placement["path"] == "ground":
        return f"ground-anchored (scale {placement['scale']:.3f})"
    return f"depth-fit scale ({placement['reason']})"


def _lifting_record(placed: Any) -> dict[str, Any]:
    """How the object was lifted (manifest): the surface model, the depth-scale path, the thickness."""
    record: dict[str, Any] = {"method": placed.lifting, "surface_voxels": len(placed.surface_voxels)}
    if placed.surface is None or placed.anchor is None or placed.local is None:
        return record
    surface, anchor = placed.surface, placed.anchor
    edge = placed.edge
    record["surface_model"] = {
        "model": "local planes of the interior pixels",
        "edge_px": None if edge is None else edge.px,
        "edge_profiles": 0 if edge is None else edge.profiles,
        "erode_px": surface.erode_px,
        "interior_px": surface.interior_px,
        "replaced_px": surface.outliers_px,
        "sigma_m": round(surface.sigma_m, 4),
    }
    record["placement"] = {
        "path": anchor.path,
        "scale": round(anchor.scale, 5),
        "measured_scale": None if anchor.measured_scale is None else round(anchor.measured_scale, 5),
        "measured_scale_sigma": None if anchor.scale_sigma is None else round(anchor.scale_sigma, 5),
        "fit_sigma": None if anchor.fit_sigma is None else round(anchor.fit_sigma, 5),
        "reason": anchor.reason,
        "contact_px": anchor.contact_px,
        "ground_points": anchor.ground_points,
        "ground_inliers": anchor.ground_inliers,
    }
    local = placed.local
    record["local_correction"] = {
        "applied": local.applied,
        "lidar_points": local.points,
        "factor_at_centre": round(local.centre, 5),
        "log_gradient_per_100px": [round(v, 5) for v in local.gradient],
    }
    record["thickness"] = {"visible_width_m": round(float(placed.width_m), 4), "cap_m": THICKNESS_CAP_M}
    return record
