"""Edge-robust, ground-anchored lifting (issue 27) on the simulator's edited frames, under a
degraded pseudo-depth (edges smeared over 2 px, 2 % low-frequency error, 0.3 % noise) and an ideal
one (0.3 % noise only); the measured edge width; the fallback paths; the thickness fill;
zero-valued batch rows."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from occ_ingest.augment import lifting
from occ_ingest.augment import placement as aug
from occ_ingest.augment.config import read_rows
from occ_ingest.calib.kitti import read_calib
from occ_ingest.errors import FormatError
from occ_ingest.formats.scan import read_scan
from occ_ingest.grid import SEMANTIC_KITTI_GRID as GRID
from occ_ingest.simulation.edited import (
    centroid_error,
    pseudo_inverse_depth,
    read_object_voxels,
    smear_edges,
    voxel_iou,
)
from tests.augment.conftest import EDITED_FRAMES, EditedCase


@dataclasses.dataclass(frozen=True)
class Degraded:
    alignment: aug.Alignment
    mask: np.ndarray
    scan: np.ndarray
    K: np.ndarray
    T_cam_lidar: np.ndarray
    visible: np.ndarray
    solid: np.ndarray

    def lift(
        self,
        lifting: aug.Lifting = "robust",
        *,
        pixels: np.ndarray | None = None,
        mask: np.ndarray | None = None,
        scan: np.ndarray | None = None,
    ) -> aug.Placement:
        alignment = self.alignment if pixels is None else dataclasses.replace(self.alignment, pixels=pixels)
        return aug.lift_object(
            alignment,
            self.scan if scan is None else scan,
            self.K,
            self.T_cam_lidar,
            self.mask if mask is None else mask,
            GRID,
            lifting=lifting,
        )


def _pseudo_depth(
    folder: Path, name: str, frame: int, rng: np.random.Generator, bias: float, smear: int
) -> np.ndarray:
    """The tests' network: affine in inverse depth, 0.3 % noise, ``bias`` low-frequency error and
    edges smeared over ``smear`` px."""
    truth = np.load(folder / name)
    pseudo = pseudo_inverse_depth(truth, rng, gamma=1.0, bias=bias, noise=0.003, field_seed=frame)
    return smear_edges(pseudo, truth, smear)


def _aligned(edited_case: EditedCase, bias: float, smear: int) -> dict[int, Degraded]:
    calib = read_calib(edited_case.vaa / "1" / "calib.txt")
    K, T_cam_lidar = aug.camera_of_projection(calib.P0, calib.T_cam_lidar)
    out = {}
    for frame in EDITED_FRAMES:
        folder = edited_case.truth[frame]
        mask = np.asarray(cv2.imread(str(folder / "mask.png"), cv2.IMREAD_GRAYSCALE)) > 0
        rng = np.random.default_rng(frame)
        maps = [
            _pseudo_depth(folder, name, frame, rng, bias, smear) for name in ("depth.npy", "depth_edited.npy")
        ]
        scan = read_scan(edited_case.sim / "1" / "velodyne" / f"{frame:06d}.bin")
        visible, solid = read_object_voxels(folder)
        alignment = aug.align_object(scan, K, T_cam_lidar, mask, maps[0], maps[1])
        out[frame] = Degraded(alignment, mask, scan, K, T_cam_lidar, visible, solid)
    return out


@pytest.fixture(scope="module")
def degraded(edited_case: EditedCase) -> dict[int, Degraded]:
    """Per edited frame: the SVR alignment of a pseudo-depth with 2 px edge smearing and a 2 %
    low-frequency error (affine in inverse depth, 0.3 % noise), and what lifting needs."""
    return _aligned(edited_case, 0.02, 2)


@pytest.fixture(scope="module")
def ideal(edited_case: EditedCase) -> dict[int, Degraded]:
    """The same with an ideal network: affine in inverse depth, 0.3 % noise, sharp edges."""
    return _aligned(edited_case, 0.0, 0)


@pytest.mark.parametrize("frame", EDITED_FRAMES)
def test_ground_anchored_robust_lifting_survives_smeared_depth(
    degraded: dict[int, Degraded], frame: int
) -> None:
    case = degraded[frame]
    per_pixel = case.lift("per-pixel")
    assert centroid_error(per_pixel.voxels, case.visible) > 0.5  # the tail of flying pixels
    placed = case.lift("robust")
    # The road contact is measured; the depth fit is kept only where it agrees with it.
    anchor = placed.anchor
    assert anchor is not None and anchor.contact_px >= 3 and anchor.ground_inliers >= 30
    assert anchor.path == "ground" or "agrees with the road contact" in str(anchor.reason)
    # The 2 px smearing is measured (a sphere's curved rim may read one pixel more) and eroded.
    assert placed.edge is not None and placed.surface is not None
    assert placed.edge.px in (2, 3) and placed.surface.erode_px == placed.edge.px
    assert centroid_error(placed.surface_voxels, case.visible) <= 0.3
    iou = voxel_iou(placed.surface_voxels, case.visible)
    assert iou >= 0.5 and iou > 1.5 * voxel_iou(per_pixel.voxels, case.visible)


@pytest.mark.parametrize("frame", EDITED_FRAMES)
def test_robust_lifting_is_no_worse_than_per_pixel_on_ideal_depth(
    ideal: dict[int, Degraded], frame: int
) -> None:
    """Sharp edges measure an edge width of 0: nothing is eroded, every pixel keeps its own
    distance (frame 5's box top, a few pixels high at a grazing angle, included); the ground
    road contact agrees with the depth fit, which is kept as it is: the visible surface is the
    per-pixel lifting's, voxel for voxel."""
    case = ideal[frame]
    per_pixel, placed = case.lift("per-pixel"), case.lift("robust")
    assert placed.edge is not None and placed.edge.px == 0 and placed.surface is not None
    assert placed.surface.erode_px == 0 and placed.surface.outliers_px == 0
    assert placed.anchor is not None and placed.anchor.path == "depth-fit" and placed.anchor.scale == 1.0
    assert placed.local is not None and not placed.local.applied
    assert np.array_equal(placed.surface_voxels, per_pixel.voxels)
    assert voxel_iou(placed.surface_voxels, case.visible) >= 0.5
    assert centroid_error(placed.surface_voxels, case.visible) <= 0.15


@pytest.mark.parametrize("frame", EDITED_FRAMES)
def test_the_depth_fit_is_kept_only_where_the_road_contact_agrees(
    ideal: dict[int, Degraded], frame: int
) -> None:
    """On ideal depth the contact's scale is within 2 of its own sigmas (the contact row's
    quantisation, the road fit, the contact pixels' spread: 0.1-0.3 %) of the fit: the fit is kept.
    The same fit 2 % too far (a scale error of the depth network) disagrees by ~10 sigma: the
    contact's scale is taken and undoes it."""
    case = ideal[frame]
    kept = case.lift("robust").anchor
    assert kept is not None and kept.path == "depth-fit" and kept.measured_scale is not None
    assert kept.scale_sigma is not None and 0.0005 < kept.scale_sigma < 0.004
    assert abs(np.log(kept.measured_scale)) <= lifting.AGREE_SIGMAS * kept.scale_sigma
    assert kept.fit_sigma is not None and 0 < kept.fit_sigma < 0.01
    assert "agrees with the road contact" in str(kept.reason)
    off = dataclasses.replace(case.alignment, distance=case.alignment.distance * 1.02)
    placed = aug.lift_object(off, case.scan, case.K, case.T_cam_lidar, case.mask, GRID)
    anchor = placed.anchor
    assert anchor is not None and anchor.path == "ground" and anchor.reason is None
    assert placed.local is not None and placed.local.applied
    assert (
        anchor.scale_sigma is not None
        and abs(np.log(anchor.scale)) > lifting.AGREE_SIGMAS * anchor.scale_sigma
    )
    # The local correction does not see the 2 % (the LiDAR ratio is of the unscaled fit): the
    # contact alone takes the object back to within half a percent of where the fit had it.
    assert abs(anchor.scale * 1.02 / kept.measured_scale - 1) < 0.005
    assert centroid_error(placed.surface_voxels, case.visible) <= 0.3


def test_edge_width_measures_the_smearing(edited_case: EditedCase) -> None:
    """Frame 5's box: straight edges, the box blur of k px mixes exactly k border pixels."""
    frame = EDITED_FRAMES[1]
    folder = edited_case.truth[frame]
    mask = np.asarray(cv2.imread(str(folder / "mask.png"), cv2.IMREAD_GRAYSCALE)) > 0
    for smear in (0, 1, 2, 3):
        pseudo = _pseudo_depth(folder, "depth_edited.npy", frame, np.random.default_rng(0), 0.0, smear)
        edge = lifting.edge_width(mask, pseudo)
        assert edge.px == smear and edge.profiles > 100, (smear, edge)
    flat = lifting.edge_width(mask, np.ones(mask.shape))  # no depth edge around the mask: unmeasured
    assert flat.px is None and flat.profiles == 0


def test_unmeasured_edge_width_erodes_the_default_band(degraded: dict[int, Degraded]) -> None:
    case = degraded[EDITED_FRAMES[1]]
    placed = aug.lift_object(
        dataclasses.replace(case.alignment, edge=None), case.scan, case.K, case.T_cam_lidar, case.mask, GRID
    )
    assert placed.surface is not None and placed.surface.erode_px == lifting.ERODE_PX


def test_flying_object_falls_back_to_the_depth_fit(degraded: dict[int, Degraded]) -> None:
    """The same object drawn 80 px higher in the image (at the same depths): it floats above the
    road, its bottom edge's rays meet the road far behind it, so it keeps the depth fit's scale."""
    case = degraded[EDITED_FRAMES[0]]
    lifted = np.roll(case.mask, -80, axis=0)
    pixels = case.alignment.pixels - np.array([0, 80])
    placed = case.lift("robust", pixels=pixels, mask=lifted)
    assert placed.anchor is not None and placed.anchor.path == "depth-fit" and placed.anchor.scale == 1.0
    assert "flying" in str(placed.anchor.reason) and placed.anchor.ground_inliers >= 30
    assert placed.anchor.measured_scale is None or placed.anchor.measured_scale > 1.1


def test_object_without_ground_points_falls_back(
    degraded: dict[int, Degraded], edited_case: EditedCase
) -> None:
    frame = EDITED_FRAMES[0]
    case = degraded[frame]
    centre = np.asarray(edited_case.object_info(frame)["centre_lidar"], dtype=np.float64)
    far = np.linalg.norm(case.scan[:, :2] - centre[:2], axis=1) > 6.0
    placed = case.lift("robust", scan=case.scan[far])
    assert placed.anchor is not None and placed.anchor.path == "depth-fit"
    assert "LiDAR points on the ground around the object" in str(placed.anchor.reason)
    # The edge-robust surface still holds the object together at the depth fit's scale.
    assert centroid_error(placed.surface_voxels, case.visible) <= 0.5


@pytest.mark.parametrize("frame", EDITED_FRAMES)
def test_thickness_fills_the_solid_behind_the_surface(degraded: dict[int, Degraded], frame: int) -> None:
    case = degraded[frame]
    placed = case.lift("robust")
    surface = set(map(tuple, placed.surface_voxels.tolist()))
    solid = set(map(tuple, placed.voxels.tolist()))
    assert surface < solid and placed.width_m is not None and 0.5 < placed.width_m <= 2.0
    assert voxel_iou(placed.voxels, case.solid) > voxel_iou(placed.surface_voxels, case.solid)
    # The fill is behind the surface as the camera sees it: farther from the camera centre.
    camera = aug.camera_centre(case.T_cam_lidar)
    hidden = np.array(sorted(solid - surface))
    depth = np.linalg.norm(GRID.voxel_centers(hidden) - camera, axis=1)
    assert np.median(depth) > np.median(
        np.linalg.norm(GRID.voxel_centers(placed.surface_voxels) - camera, axis=1)
    )


def _write_rows(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_batch_rows_with_zero_and_false_looking_values(tmp_path: Path) -> None:
    files = {"image": "0", "mask": "0.png", "depth": "0.npy", "depth_edited": "False.npy"}
    row = {"seq": 0, "frame": 0, **files, "class": 0, "depth_kind": "inverse", "method": "svr"}
    (parsed,) = read_rows(_write_rows(tmp_path, "rows.json", json.dumps([row])))
    assert (parsed.seq, parsed.frame, parsed.class_name) == ("0", 0, "0")
    assert parsed.image == tmp_path / "0" and parsed.depth_edited == tmp_path / "False.npy"
    csv = "seq,frame,image,mask,depth,depth_edited,class\n00,0,0,0.png,0.npy,0.npy,0\n"
    (parsed,) = read_rows(_write_rows(tmp_path, "rows.csv", csv))
    assert (parsed.seq, parsed.frame, parsed.class_name) == ("00", 0, "0")
    for key in ("seq", "frame", "image", "mask", "depth", "depth_edited"):
        for missing in (None, "", "  "):
            bad = {**row, key: missing}
            with pytest.raises(FormatError, match=f"row 1 lacks {key}"):
                read_rows(_write_rows(tmp_path, "bad.json", json.dumps([bad])))
    (parsed,) = read_rows(
        _write_rows(tmp_path, "opt.json", json.dumps([{**row, "class": None, "method": ""}]))
    )
    assert parsed.class_name is None and parsed.method is None
    with pytest.raises(FormatError, match="frame False is not a number"):
        read_rows(_write_rows(tmp_path, "f.json", json.dumps([{**row, "frame": False}])))
