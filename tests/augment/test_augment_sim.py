"""occ-ingest augment against simulated ground truth: depth alignment, voxels, carving, check, eval."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from occ_ingest.augment import placement as aug
from occ_ingest.augment.frame import placement_note
from occ_ingest.calib.kitti import read_calib
from occ_ingest.formats import voxels
from occ_ingest.formats.scan import read_scan
from occ_ingest.grid import SEMANTIC_KITTI_GRID as GRID
from occ_ingest.kernel.labelmap import downsample_labels
from occ_ingest.simulation.edited import centroid_error, read_object_voxels, voxel_iou
from tests.augment.conftest import EDITED_FRAMES, EditedCase

ANOMALY_RAW = 2  # occood / stu label maps: raw 2 = anomaly
ANOMALY_CLASS = 20  # occood's completion class of raw 2


def _placement(case: EditedCase, frame: int, method: aug.Method) -> aug.Placement:
    import cv2

    calib = read_calib(case.vaa / "1" / "calib.txt")
    K, T_cam_lidar = aug.camera_of_projection(calib.P0, calib.T_cam_lidar)
    files = case.inputs[frame]
    mask = cv2.imread(str(files["mask"]), cv2.IMREAD_GRAYSCALE) > 0
    scan = read_scan(case.sim / "1" / "velodyne" / f"{frame:06d}.bin")
    return aug.place_object(
        scan,
        K,
        T_cam_lidar,
        mask,
        np.load(files["depth"]),
        np.load(files["depth_edited"]),
        GRID,
        method=method,
    )


@pytest.mark.parametrize("frame", EDITED_FRAMES)
def test_svr_places_the_object_where_the_truth_is(edited_case: EditedCase, frame: int) -> None:
    info = edited_case.object_info(frame)
    assert 10.0 <= float(info["distance_m"]) <= 25.0  # type: ignore[arg-type]
    placed = _placement(edited_case, frame, "svr")
    truth = np.load(edited_case.truth[frame] / "depth_edited.npy")[placed.pixels[:, 1], placed.pixels[:, 0]]
    abs_rel = float(np.mean(np.abs(placed.distance - truth) / truth))
    assert abs_rel <= 0.05
    visible, solid = read_object_voxels(edited_case.truth[frame])
    assert voxel_iou(placed.surface_voxels, visible) >= 0.5
    assert centroid_error(placed.surface_voxels, visible) <= 0.3
    assert voxel_iou(placed.voxels, solid) >= 0.5  # the thickness fill: the solid object
    # The road contact is measured; on this accurate fit it agrees (the fit kept) or fixes the scale.
    anchor = placed.anchor
    assert anchor is not None and anchor.measured_scale is not None and anchor.scale_sigma is not None
    assert anchor.path == "ground" or "agrees with the road contact" in str(anchor.reason)
    assert placed.fit.points_used == 2000 and placed.in_mask > 0


def test_scale_shift_baseline_runs_and_is_reported(edited_case: EditedCase) -> None:
    placed = _placement(edited_case, 0, "scale-shift")
    assert placed.fit.method == "scale-shift"
    assert placed.fit.abs_rel > _placement(edited_case, 0, "svr").fit.abs_rel  # gamma: not affine in 1/d


def _digests(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="module")
def augmented(edited_case: EditedCase, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """OUT of a batch run inserting the objects of both edited frames (a CSV, relative paths)."""
    from occ_ingest.cli import main

    out = tmp_path_factory.mktemp("augmented") / "out"
    batch = edited_case.vaa.parent / "inputs" / "rows.csv"
    lines = ["seq,frame,image,mask,depth,depth_edited"]
    for frame in EDITED_FRAMES:
        f = edited_case.inputs[frame]
        rel = [str(Path("..") / Path(f[k]).relative_to(edited_case.vaa.parent)) for k in ("image", "mask")]
        lines.append(f"1,{frame},{rel[0]},{rel[1]},{f['depth'].name},{f['depth_edited'].name}")
    batch.write_text("\n".join(lines) + "\n")
    before = _digests(edited_case.vaa)
    assert main(["augment", str(edited_case.vaa), "--batch", str(batch), "--out", str(out)]) == 0
    assert _digests(edited_case.vaa) == before  # the input is never modified
    return out


def test_output_has_the_objects_and_passes_check(edited_case: EditedCase, augmented: Path, run_cli) -> None:  # type: ignore[no-untyped-def]
    code, _, err = run_cli("check", augmented)
    assert code == 0, err
    manifest = json.loads((augmented / "manifest.json").read_text())
    assert [o["frame"] for o in manifest["objects"]] == list(EDITED_FRAMES)
    for record in manifest["objects"]:
        assert record["class"] == "anomaly" and record["raw_id"] == ANOMALY_RAW
        assert record["voxels"] > 0 and record["mask_area_px"] > 0
        assert record["depth_fit"]["points_used"] == 2000 and record["depth_fit"]["abs_rel"] < 0.05
        lifting = record["lifting"]
        placement = lifting["placement"]
        assert lifting["method"] == "robust" and placement["path"] in ("ground", "depth-fit")
        # The contact and both uncertainties are recorded whichever scale was taken.
        assert 0.9 < placement["measured_scale"] < 1.1 and 0 < placement["measured_scale_sigma"] < 0.01
        assert 0 < placement["fit_sigma"] < 0.05
        assert (placement["path"] == "ground") == lifting["local_correction"]["applied"]
        # Rendered depth has sharp edges: nothing eroded.
        assert lifting["surface_model"]["edge_px"] == 0 and lifting["surface_model"]["erode_px"] == 0
        assert 0.9 < lifting["placement"]["scale"] < 1.1 and lifting["surface_voxels"] < record["voxels"]
    # The edited image replaced the original; other files are hard links to the input's.
    image = augmented / "1" / "image" / "port_a_cam_0" / "000000.png"
    assert image.read_bytes() == edited_case.inputs[0]["image"].read_bytes()
    assert (augmented / "1" / "calib.txt").stat().st_ino == (
        edited_case.vaa / "1" / "calib.txt"
    ).stat().st_ino


@pytest.mark.parametrize("frame", EDITED_FRAMES)
def test_voxels_targets_and_visibility_of_the_frame(
    edited_case: EditedCase, augmented: Path, frame: int
) -> None:
    stem = f"{frame:06d}"
    labels_in = voxels.read_voxel_labels(edited_case.vaa / "1" / "voxels" / f"{stem}.label")
    labels = voxels.read_voxel_labels(augmented / "1" / "voxels" / f"{stem}.label")
    inserted = np.argwhere((labels == ANOMALY_RAW) & (labels_in != ANOMALY_RAW))
    visible, solid = read_object_voxels(edited_case.truth[frame])
    placed = _placement(edited_case, frame, "svr")  # what augment placed (same inputs and defaults)
    flat = set(GRID.flat_index(placed.voxels).tolist())
    assert set(GRID.flat_index(inserted).tolist()) <= flat and voxel_iou(inserted, solid) >= 0.5
    assert voxel_iou(placed.surface_voxels, visible) >= 0.5
    assert centroid_error(placed.surface_voxels, visible) <= 0.3
    # No voxel on the camera's rays to the visible surface (the march, default s) stays occupied.
    calib = read_calib(augmented / "1" / "calib.txt")
    _, T_cam_lidar = aug.camera_of_projection(calib.P0, calib.T_cam_lidar)
    on_rays = aug.march_free(placed.surface_voxels, aug.camera_centre(T_cam_lidar), GRID)
    on_rays = on_rays[~np.isin(GRID.flat_index(on_rays), list(flat))]
    assert len(on_rays) and not np.any(labels[tuple(on_rays.T)])
    bin_grid = voxels.read_voxel_bits(augmented / "1" / "voxels" / f"{stem}.bin")
    assert bin_grid[tuple(inserted.T)].all() and not bin_grid[tuple(on_rays.T)].any()
    invalid = voxels.read_voxel_bits(augmented / "1" / "voxels" / f"{stem}.invalid")
    occluded = voxels.read_voxel_bits(augmented / "1" / "voxels" / f"{stem}.occluded")
    assert not invalid[tuple(inserted.T)].any() and occluded[tuple(inserted.T)].all()
    target = np.load(augmented / "labels" / "1" / f"{stem}_1_1.npy")
    assert np.all(target[tuple(inserted.T)] == ANOMALY_CLASS)
    assert np.all(target[invalid] == 255)
    for name, factor in (("1_2", 2), ("1_8", 8)):
        assert np.array_equal(
            np.load(augmented / "labels" / "1" / f"{stem}_{name}.npy"), downsample_labels(target, factor)
        )


def test_eval_sees_the_inserted_objects_as_positives(
    edited_case: EditedCase, augmented: Path, tmp_path: Path, run_cli
) -> None:  # type: ignore[no-untyped-def]
    def positives(gt: Path) -> tuple[int, float]:
        pred = tmp_path / gt.name / "pred"
        for path in sorted((gt / "labels" / "1").glob("*_1_1.npy")):
            target = np.load(path)
            (pred / "1").mkdir(parents=True, exist_ok=True)
            np.save(pred / "1" / f"{path.name[:6]}.npy", (target == ANOMALY_CLASS).astype(np.float32))
        report = tmp_path / f"{gt.name}.json"
        code, _, err = run_cli("eval", "--gt", gt, "--pred", pred, "--json", report)
        assert code == 0, err
        ood = json.loads(report.read_text())["metrics"]["ood"]
        return int(ood["positives"]), float(ood["auroc"])

    n_in, _ = positives(edited_case.vaa)
    n_out, auroc = positives(augmented)
    manifest = json.loads((augmented / "manifest.json").read_text())
    added = sum(o["voxels"] for o in manifest["objects"])
    assert n_out >= n_in + 0.9 * added and auroc == 1.0


def test_python_call_gives_the_cli_bytes(edited_case: EditedCase, augmented: Path, tmp_path: Path) -> None:
    """``occ_ingest.augment_dataset`` (``run_augment`` with the command's defaults) and the same batch file
    writes what the command wrote (the manifest's creation time aside), and a second run into the
    same OUT is refused."""
    import occ_ingest as oi
    from occ_ingest.errors import OutputExistsError

    batch = edited_case.vaa.parent / "inputs" / "rows.csv"
    out = tmp_path / "out"
    objects = oi.augment_dataset(edited_case.vaa, out, batch)
    assert [o["frame"] for o in objects] == list(EDITED_FRAMES)
    python, cli = _digests(out), _digests(augmented)
    assert python.keys() == cli.keys()
    assert {k for k in python if python[k] != cli[k]} == {"manifest.json"}
    strip = [
        {k: v for k, v in json.loads((root / "manifest.json").read_text()).items() if k != "created"}
        for root in (out, augmented)
    ]
    assert strip[0] == strip[1]
    with pytest.raises(OutputExistsError, match="use --force"):
        oi.augment_dataset(edited_case.vaa, out, batch)
    assert not list(tmp_path.glob(".out.*"))  # no lock file or staging folder left behind


def test_rerun_logs_each_augmented_frame_and_changes_no_output(  # type: ignore[no-untyped-def]
    edited_case: EditedCase, augmented: Path, tmp_path: Path, run_cli
) -> None:
    """``augment --rerun FILE.rrd``: a complete recording (``rerun rrd verify``) with every augmented
    frame in the curated layout (the edited voxels, the image with the pasted object, each object's
    voxels and its captioned box), and the dataset byte for byte the one written without it."""
    from tests.conftest import verify_rrd
    from tests.view.conftest import read_rrd

    batch = edited_case.vaa.parent / "inputs" / "rows.csv"
    out, rrd = tmp_path / "out", tmp_path / "aug.rrd"
    code, _, err = run_cli("augment", edited_case.vaa, "--batch", batch, "--out", out, "--rerun", rrd)
    assert code == 0, err
    with_rerun, without = _digests(out), _digests(augmented)
    assert with_rerun.keys() == without.keys()
    assert {k for k in with_rerun if with_rerun[k] != without[k]} == {"manifest.json"}  # its created
    verify_rrd(rrd)
    c = read_rrd(rrd)
    assert c.blueprints == 1
    for entity in (
        "voxels/semantic",
        "voxels/anomaly",
        "voxels/invalid",
        "cam/image",
        "inserted",
        "inserted/voxels",
    ):
        assert c.frames(f"/world/ego/{entity}") == list(EDITED_FRAMES), entity
    records = json.loads((out / "manifest.json").read_text())["objects"]
    for frame, record in zip(EDITED_FRAMES, records, strict=True):
        image = out / "1" / "image" / "port_a_cam_0" / f"{frame:06d}.png"
        assert bytes(c.column("/world/ego/cam/image", frame, "EncodedImage:blob")[0]) == image.read_bytes()
        assert len(c.column("/world/ego/inserted/voxels", frame, "Points3D:positions")) == record["voxels"]
        [caption] = c.column("/world/ego/inserted", frame, "Boxes3D:labels")
        # How it was placed (ground-anchored, or the depth fit kept where the road contact agrees).
        note = placement_note(record["lifting"])
        assert caption == f"anomaly ({record['voxels']} voxels): {note}"
        assert c.column("/metrics/inserted_voxels", frame, "Scalars:scalars") == [float(record["voxels"])]
        assert c.column("/metrics/anomaly", frame, "Scalars:scalars")[0] >= record["voxels"]

    # A recording inside OUT would go with the staging folder: refused before any work.
    inside = tmp_path / "out2"
    code, _, err = run_cli(
        "augment", edited_case.vaa, "--batch", batch, "--out", inside, "--rerun", inside / "a.rrd"
    )
    assert code == 1 and "inside the output dataset" in err and len(err.strip().splitlines()) == 1, err
    assert not inside.exists()
