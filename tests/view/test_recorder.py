"""RerunRecorder: log frames, read the .rrd back with rerun's own reader, check what is in it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from occ_ingest.errors import ConfigError, OutputExistsError
from occ_ingest.kernel.labelmap import load_label_map
from occ_ingest.view.geometry import block_any, mask_surface
from occ_ingest.view.viewer import RerunRecorder
from tests.conftest import verify_rrd
from tests.view.conftest import calib_mono, calib_stereo, png, read_rrd, scan_frame, voxel_frame

VOX = "/world/ego/voxels"


def _record_voxels(path: Path, n: int = 3, **kwargs: object) -> list:
    truths = [voxel_frame(k) for k in range(n)]
    with RerunRecorder(path, load_label_map("occood"), **kwargs) as rec:  # type: ignore[arg-type]
        for k, t in enumerate(truths):
            T = np.eye(4)
            T[0, 3] = 2.0 * k
            rec.log_voxel_frame(
                5 * k, t.raw, t.invalid, t.occluded, T, image=png(k), calib=calib_mono(), time_s=0.5 * k
            )
    return truths


def test_voxel_frames_read_back(tmp_path: Path) -> None:
    path = tmp_path / "v.rrd"
    truths = _record_voxels(path, jpeg_quality=85)
    c = read_rrd(path)
    assert c.timelines == {"frame", "time"}
    assert c.blueprints == 1
    for entity in ("semantic", "anomaly", "invalid", "occluded"):
        assert c.frames(f"{VOX}/{entity}") == [0, 5, 10]
    assert c.frames("/world/ego/cam/image") == [0, 5, 10]
    for k, t in enumerate(truths):
        f = 5 * k
        ids = c.column(f"{VOX}/semantic", f, "Points3D:class_ids")
        # occood: inliers (raw 1) -> 255 ignored, anomaly (raw 2) -> 20.
        assert len(ids) == int(np.count_nonzero(t.raw))
        assert sorted(set(ids)) == [20, 255]
        boxes = c.column(f"{VOX}/anomaly", f, "Boxes3D:class_ids")
        assert boxes == [20] * len(t.anomaly_index) == [20] * 9 * (2 + k)
        centers = np.asarray(c.column(f"{VOX}/anomaly", f, "Boxes3D:centers"))
        np.testing.assert_allclose(
            centers.min(axis=0), (0.0, -25.6, -2.0) + (t.anomaly_index.min(axis=0) + 0.5) * 0.2, atol=1e-5
        )
        # The masks are drawn as the surface of their 2x2x2 blocks; the metrics count the whole mask.
        for name, mask in (("invalid", t.invalid), ("occluded", t.occluded)):
            drawn = np.asarray(c.column(f"{VOX}/{name}", f, "Points3D:positions"))
            assert len(drawn) == int(mask_surface(block_any(mask, 2)).sum())
            # Centres of 0.4 m blocks from the grid's min corner.
            np.testing.assert_allclose((drawn - (0.0, -25.6, -2.0)) % 0.4, 0.2, atol=1e-4)
        assert c.column("/metrics/invalid", f, "Scalars:scalars") == [float(t.invalid.sum())]
        assert c.column("/metrics/anomaly", f, "Scalars:scalars") == [float(9 * (2 + k))]
        assert c.column("/metrics/occupied", f, "Scalars:scalars") == [float(np.count_nonzero(t.raw))]
        assert c.column("/world/ego", f, "Transform3D:translation") == [pytest.approx([2.0 * k, 0.0, 0.0])]
        projected = c.column("/world/ego/cam/projected", f, "Points2D:positions")
        assert 0 < len(projected) == c.column("/metrics/projected", f, "Scalars:scalars")[0]
        assert c.column("/world/ego/cam/image", f, "EncodedImage:media_type") == ["image/jpeg"]
    context = c.column("/world", None, "AnnotationContext:context")[0]
    by_id = {e["class_id"]: e["class_description"]["info"]["label"] for e in context}
    assert by_id[20] == "anomaly"
    assert by_id[255] == "ignored"
    strips = c.column("/world/trajectory", None, "LineStrips3D:strips")
    np.testing.assert_allclose(np.asarray(strips[0])[:, 0], [0.0, 2.0, 4.0])
    resolution = c.column("/world/ego/cam", None, "Pinhole:resolution")
    assert resolution == [[1242.0, 375.0]]


def test_masks_all_and_cubes_and_png_passthrough(tmp_path: Path) -> None:
    path = tmp_path / "c.rrd"
    truths = _record_voxels(path, n=1, masks="all", voxel_style="cubes")  # images: bytes as given
    c = read_rrd(path)
    t = truths[0]
    assert len(c.column(f"{VOX}/invalid", 0, "VoxelGridMap:voxel_indices")) == int(t.invalid.sum())
    assert len(c.column(f"{VOX}/semantic", 0, "VoxelGridMap:voxel_indices")) == int(np.count_nonzero(t.raw))
    assert c.column("/world/ego/cam/image", 0, "EncodedImage:media_type") == ["image/png"]
    assert bytes(c.column("/world/ego/cam/image", 0, "EncodedImage:blob")[0]) == png(0)


def test_masks_full_resolution_surface(tmp_path: Path) -> None:
    path = tmp_path / "m.rrd"
    t = _record_voxels(path, n=1, masks="surface")[0]
    c = read_rrd(path)
    assert len(c.column(f"{VOX}/invalid", 0, "Points3D:positions")) == int(mask_surface(t.invalid).sum())
    assert len(c.column(f"{VOX}/occluded", 0, "Points3D:positions")) == int(mask_surface(t.occluded).sum())


def test_masks_off(tmp_path: Path) -> None:
    path = tmp_path / "o.rrd"
    _record_voxels(path, n=1, masks="off")
    c = read_rrd(path)
    assert f"{VOX}/invalid" not in c.entities
    assert c.column("/metrics/occluded", 0, "Scalars:scalars") == [float(voxel_frame(0).occluded.sum())]


def test_scan_and_stereo_frames(tmp_path: Path) -> None:
    path = tmp_path / "s.rrd"
    pts, labels = scan_frame(0)
    depth = np.zeros((375, 1242), np.uint16)
    depth[:10, :10] = 1234
    with RerunRecorder(path, load_label_map("stu")) as rec:
        rec.log_scan(0, pts, labels, np.eye(4))
        rec.log_scan(1, pts, None, None)
        rec.log_stereo_frame(
            2, png(2), calib_stereo(), depth=depth, T_world_cam=np.eye(4), right_png_bytes=png(3), points=pts
        )
    c = read_rrd(path)
    ids = c.column("/world/ego/lidar/points", 0, "Points3D:class_ids")
    assert (ids.count(1), ids.count(2), ids.count(0)) == (150, 40, 10)
    assert "Points3D:class_ids" not in c.entities["/world/ego/lidar/points"][1]
    assert c.column("/metrics/anomaly_points", 0, "Scalars:scalars") == [40.0]
    assert c.frames("/world/ego/cam_right/image") == [2]
    assert c.column("/metrics/depth_valid_px", 2, "Scalars:scalars") == [100.0]
    right = c.column("/world/ego/cam_right", None, "Transform3D:translation")
    left = c.column("/world/ego/cam", None, "Transform3D:translation")
    assert right[0][0] - left[0][0] == pytest.approx(-0.12)


def test_recorder_refuses_existing_and_bad_options(tmp_path: Path) -> None:
    path = tmp_path / "x.rrd"
    path.write_bytes(b"old")
    lm = load_label_map("occood")
    with pytest.raises(OutputExistsError, match="exists; rerun with --force"):
        RerunRecorder(path, lm)
    assert path.read_bytes() == b"old"
    with pytest.raises(ConfigError, match=r"must end in \.rrd"):
        RerunRecorder(tmp_path / "x.txt", lm)
    with pytest.raises(ConfigError, match="voxel style"):
        RerunRecorder(tmp_path / "y.rrd", lm, voxel_style="blobs")
    with pytest.raises(ConfigError, match="nothing to log to"):
        RerunRecorder(None, lm)


def test_failed_recording_leaves_no_file(tmp_path: Path) -> None:
    path = tmp_path / "f.rrd"
    with pytest.raises(ZeroDivisionError), RerunRecorder(path, load_label_map("occood")):
        _ = 1 / 0
    assert list(tmp_path.iterdir()) == []


def test_rerun_cli_verifies_the_file(tmp_path: Path) -> None:
    path = tmp_path / "v.rrd"
    _record_voxels(path, n=2)
    assert "verified without error" in verify_rrd(path)


@pytest.mark.parametrize("failure", [RuntimeError("codec bug"), OSError(28, "No space left on device")])
def test_any_writer_failure_is_raised_and_never_blocks(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, failure: BaseException
) -> None:
    """The .rrd writer thread stops on any exception, not only OSError: it keeps draining the pipe
    (rerun's flush would block forever otherwise), raises at the next frame or at close, and leaves
    no file."""
    from occ_ingest.errors import OccIngestError
    from occ_ingest.view import viewer

    class Failing:
        def __init__(self, path: Path) -> None:
            self.handle = open(path, "wb")  # noqa: SIM115

        def __enter__(self) -> Failing:
            return self

        def __exit__(self, *exc: object) -> None:
            self.handle.close()

        def write(self, data: bytes) -> int:
            raise failure

    monkeypatch.setattr(viewer, "open", lambda path, mode: Failing(path), raising=False)
    path = tmp_path / "f.rrd"
    expected = OSError if isinstance(failure, OSError) else OccIngestError
    with pytest.raises(expected) as info:
        _record_voxels(path, n=40)
    assert str(path) in str(info.value)
    if not isinstance(failure, OSError):
        assert "codec bug" in str(info.value)
    assert list(tmp_path.iterdir()) == []
