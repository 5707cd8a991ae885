"""Cameras in the LiDAR pipeline (``voxelize --camera``): pairing at the camera's stamp, the pose
of each grid interpolated on SE(3), image_2 and calib.txt in the networks' projection convention,
``--grid-frame camera``, and every bad-input branch (one error line, exit 1, nothing written)."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from occ_ingest.calib.kitti import KittiCalib, image_2_camera, read_calib
from occ_ingest.errors import InputError
from occ_ingest.pipeline.cameras import grid_rotation, pair_frames, pose_at
from tests.conftest import FIXTURES, fixture_path
from tests.pipeline.camerabags import DOTS, PERIOD_NS, RigBag, T_cam_lidar, link_kitti_sequence, write_rig_bag

MS = 1_000_000
FAST = ("--future", "1", "--stride", "2", "-j", "1")
VOXEL_SIZE, VOX_ORIGIN, DIMS = 0.2, np.array([0.0, -25.6, -2.0]), (256, 256, 32)


# --- pure functions ---------------------------------------------------------------------------------


def test_pair_frames_takes_the_nearest_camera_frame_within_half_its_period() -> None:
    cameras = np.array([30, 130, 330, 430], np.int64) * MS  # the frame at 230 ms was dropped
    pairing = pair_frames({0: 0, 1: 100 * MS, 2: 200 * MS, 3: 300 * MS, 4: 400 * MS}, cameras, None)
    assert pairing.max_offset_s == pytest.approx(0.05)  # half the median period (100 ms)
    assert pairing.camera_of == {0: 0, 1: 1, 3: 2, 4: 3}
    assert pairing.offsets_s[3] == pytest.approx(0.03)
    assert [frame for frame, _ in pairing.skipped] == [2]  # never given a neighbour's image
    assert "no camera frame within 50.0 ms (nearest -70.0 ms)" in pairing.skipped[0][1]


def test_pair_frames_gives_a_camera_frame_to_one_output_frame_only() -> None:
    pairing = pair_frames({0: 0, 1: 40 * MS}, np.array([25, 300], np.int64) * MS, 0.05)
    assert pairing.camera_of == {1: 0}
    assert pairing.skipped[0][0] == 0


def test_pair_frames_refuses_clocks_apart_and_a_camera_slower_than_the_frames() -> None:
    frames = {f: f * 100 * MS for f in range(10)}
    with pytest.raises(InputError, match=r"clocks are apart.*median offset .* \+4.550 s"):
        pair_frames(frames, np.arange(10, dtype=np.int64) * 100 * MS + 5_000 * MS, None)
    with pytest.raises(InputError, match=r"camera rate 2\.00 Hz is below the output frame rate 5\.00 Hz"):
        pair_frames(frames, np.arange(3, dtype=np.int64) * 500 * MS, None, stride_period_s=0.2)


def _pose(yaw_deg: float, xyz: tuple[float, float, float]) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("z", yaw_deg, degrees=True).as_matrix()
    T[:3, 3] = xyz
    return T


def test_pose_at_interpolates_between_the_scans_on_either_side() -> None:
    poses = np.stack([_pose(0, (0, 0, 0)), _pose(10, (1, 0, 0)), _pose(30, (3, 1, 0))])
    stamps = np.array([0, 100, 200], np.int64) * MS
    after = pose_at(stamps, poses, 1, 150 * MS)  # between scans 1 and 2
    np.testing.assert_allclose(after[:3, 3], [2.0, 0.5, 0.0])
    assert Rotation.from_matrix(after[:3, :3]).as_euler("zyx", degrees=True)[0] == pytest.approx(20.0)
    before = pose_at(stamps, poses, 1, 75 * MS)  # between scans 0 and 1
    np.testing.assert_allclose(before[:3, 3], [0.75, 0.0, 0.0])
    np.testing.assert_allclose(pose_at(stamps, poses, 2, 230 * MS), poses[2])  # held after the last


def test_grid_rotation_lays_x_along_the_camera_and_keeps_z_up() -> None:
    forward = T_cam_lidar()
    T, yaw = grid_rotation(forward)
    assert yaw == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(T, np.eye(4), atol=1e-12)
    backward = T_cam_lidar(RigBag(lidar_yaw_deg=180.0))  # LiDAR x points backwards
    T, yaw = grid_rotation(backward)
    assert abs(yaw) == pytest.approx(180.0)
    optical_axis_in_grid = (T @ np.linalg.inv(backward))[:3, 2]
    np.testing.assert_allclose(optical_axis_in_grid, [1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(T[2], [0, 0, 1, 0], atol=1e-12)


# --- the networks' projection conventions -----------------------------------------------------------


def _voxel_centres() -> np.ndarray:
    """Every 7th voxel centre of the 256 x 256 x 32 grid, LiDAR frame (the networks' vox2pix)."""
    index = np.stack(np.meshgrid(*(np.arange(d) for d in DIMS), indexing="ij"), -1).reshape(-1, 3)[::7]
    return VOX_ORIGIN + (index + 0.5) * VOXEL_SIZE


def _monoscene_pixels(calib: KittiCalib, points: np.ndarray) -> np.ndarray:
    """MonoScene's vox2pix (helpers.py / fusion.py): Tr as cam_E, cam_k = P2[0:3, 0:3], rounded."""
    K, Tr = calib.projections["P2"][:3, :3], calib.T_cam_lidar
    cam = points @ Tr[:3, :3].T + Tr[:3, 3]
    return np.round(
        np.c_[cam[:, 0] * K[0, 0] / cam[:, 2] + K[0, 2], cam[:, 1] * K[1, 1] / cam[:, 2] + K[1, 2]]
    )


def _sgn_pixels(calib: KittiCalib, points: np.ndarray) -> np.ndarray:
    """SGN's lidar2img = viewpad(P2[0:3, 0:3]) @ T_velo_2_cam on homogeneous points, divided by z."""
    viewpad = np.eye(4)
    viewpad[:3, :3] = calib.projections["P2"][:3, :3]
    image = (viewpad @ calib.T_cam_lidar @ np.c_[points, np.ones(len(points))].T).T
    return np.round(image[:, :2] / image[:, 2:3])


def _occood_pixels(calib: KittiCalib, points: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """OccOoD's STU loader: cam_k = P0[0:3, 0:3] rescaled to 1220 x 370, pixels mapped back."""
    sx, sy = 1220 / size[0], 370 / size[1]
    K = np.diag([sx, sy, 1.0]) @ calib.projections["P0"][:3, :3]
    cam = points @ calib.T_cam_lidar[:3, :3].T + calib.T_cam_lidar[:3, 3]
    uv = (K @ cam.T).T
    return np.round((uv[:, :2] / uv[:, 2:3]) / [sx, sy])


def _full_pixels(calib: KittiCalib, points: np.ndarray, key: str = "P2") -> np.ndarray:
    """Our own projection: the whole P (translation column included) times Tr."""
    image = (calib.projections[key] @ calib.T_cam_lidar @ np.c_[points, np.ones(len(points))].T).T
    return np.round(image[:, :2] / image[:, 2:3])


def test_written_calib_makes_the_networks_projection_exact() -> None:
    source = read_calib(fixture_path("mini-kitti-05/calib.txt"))
    K, Tr, P3 = image_2_camera(source)
    assert P3 is not None
    ours = KittiCalib.from_camera(np.c_[K, np.zeros(3)], Tr, P3)
    points = _voxel_centres()
    in_front = (points @ ours.T_cam_lidar[:3, :3].T + ours.T_cam_lidar[:3, 3])[:, 2] > 1.0
    points = points[in_front]
    truth = _full_pixels(source, points)  # where KITTI's own P2 (with camera 2's offset) projects
    for pixels in (
        _full_pixels(ours, points),
        _monoscene_pixels(ours, points),
        _sgn_pixels(ours, points),
        _occood_pixels(ours, points, (1226, 370)),
    ):
        assert np.mean(np.all(pixels == truth, axis=1)) > 0.999  # rounding ties aside: the same pixel
    # The source calib itself, read the networks' way, lands off: P2's translation column is dropped.
    assert np.abs(_monoscene_pixels(source, points) - truth).max() >= 3
    np.testing.assert_allclose(_full_pixels(ours, points, "P3"), _full_pixels(source, points, "P3"), atol=1)


# --- the CLI on multi-sensor bags -------------------------------------------------------------------


@pytest.fixture(scope="module")
def good_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    fixture_path("mini-kitti-05/velodyne")
    return write_rig_bag(tmp_path_factory.mktemp("bags") / "drive", FIXTURES)


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _dot_centroids(image: np.ndarray, expected: np.ndarray) -> np.ndarray:
    grey = image.astype(np.float64) if image.ndim == 2 else image[..., 0].astype(np.float64)
    out = []
    for u, v in expected:
        u0, v0 = round(u), round(v)
        window = np.clip(grey[v0 - 5 : v0 + 6, u0 - 5 : u0 + 6] - 30.0, 0, None)
        ys, xs = np.mgrid[v0 - 5 : v0 + 6, u0 - 5 : u0 + 6]
        out.append([np.sum(window * xs) / window.sum(), np.sum(window * ys) / window.sum()])
    return np.array(out)


def test_mono_bag_gives_images_calib_and_times_at_the_camera_stamp(
    good_bag: Path, tmp_path: Path, run_cli
) -> None:  # type: ignore[no-untyped-def]
    out = tmp_path / "out"
    code, _, err = run_cli("voxelize", good_bag, "--out", out, *FAST)
    assert code == 0, err
    assert "camera: /camera/image_raw (the bag's only image topic) -> image_2" in err
    seq = out / "drive"
    assert sorted(p.name for p in (seq / "image_2").iterdir()) == ["000000.png", "000002.png", "000004.png"]
    assert sorted(p.name for p in (seq / "voxels").glob("*.label")) == [
        "000000.label",
        "000002.label",
        "000004.label",
    ]
    calib = read_calib(seq / "calib.txt")
    P2 = calib.projections["P2"]
    np.testing.assert_array_equal(P2[:, 3], 0.0)  # P2 = [K | 0]: image_2's camera is Tr's
    np.testing.assert_allclose(calib.T_cam_lidar, T_cam_lidar(), atol=1e-9)  # from /tf_static
    # Undistorted to P2: the dots drawn at the distorted pixels sit at P2's pinhole pixels.
    expected = (P2[:, :3] @ DOTS.T).T
    expected = expected[:, :2] / expected[:, 2:]
    image = cv2.imread(str(seq / "image_2" / "000002.png"), cv2.IMREAD_UNCHANGED)
    assert image.shape[:2] == (480, 640)
    np.testing.assert_allclose(_dot_centroids(image, expected), expected, atol=0.1)
    manifest = json.loads((seq / "manifest.json").read_text())
    # Deskewed kiss-icp poses are of each sweep's last point (100 ms after its start); the camera
    # fires 30 ms after each start, so the nearest frame is 30 ms after that point.
    assert [f["camera_offset_s"] for f in manifest["frames"]] == pytest.approx([0.03] * 3, abs=1e-4)
    assert manifest["cameras"]["max_camera_offset_s"] == pytest.approx(0.05)
    assert manifest["cameras"]["tr_source"].startswith("TF lidar -> camera_optical")
    times = np.loadtxt(seq / "times.txt")
    assert len(times) == len(np.loadtxt(seq / "poses.txt")) == 6  # one row per scan
    stamps = [f["camera_stamp_ns"] for f in manifest["frames"]]
    np.testing.assert_allclose(times[[0, 2, 4]], (np.array(stamps) - stamps[0]) * 1e-9, atol=1e-6)
    # A rerun of the finished output changes no file.
    before = _files(seq)
    code, _, err = run_cli("voxelize", good_bag, "--out", out, *FAST)
    assert code == 0, err
    after = _files(seq)
    assert {k: v for k, v in after.items() if k != "manifest.json"} == {
        k: v for k, v in before.items() if k != "manifest.json"
    }


def test_a_dropped_camera_frame_skips_its_voxel_frame(tmp_path: Path, run_cli) -> None:  # type: ignore[no-untyped-def]
    fixture_path("mini-kitti-05/velodyne")
    bag = write_rig_bag(tmp_path / "drive", FIXTURES, RigBag(drop=(3,)))  # the image of frame 2
    code, _, err = run_cli("voxelize", bag, "--out", tmp_path / "out", *FAST)
    assert code == 0, err
    seq = tmp_path / "out" / "drive"
    assert sorted(p.name for p in (seq / "image_2").iterdir()) == ["000000.png", "000004.png"]
    assert not (seq / "voxels" / "000002.label").exists()
    manifest = json.loads((seq / "manifest.json").read_text())
    skipped = manifest["cameras"]["frames_skipped_no_camera"]
    assert [s["frame"] for s in skipped] == [2] and "no camera frame within 50.0 ms" in skipped[0]["reason"]
    assert "1 frames skipped without an image: 2: no camera frame" in " ".join(err.split())


@pytest.mark.parametrize(
    ("options", "args", "message"),
    [
        (
            RigBag(),
            ("--camera", "/nope"),
            r"'/nope' is not an image topic of the bag; image topics: "
            r"/camera/image_raw \(sensor_msgs/msg/Image, 7 msgs, 10\.0 Hz\)",
        ),
        (RigBag(info=False), (), "no CameraInfo topic beside it"),
        (RigBag(K=np.zeros((3, 3))), (), "camera is uncalibrated \\(K is all zero\\)"),
        (RigBag(encoding="nv24"), (), "unsupported image encoding 'nv24'; expected one of mono8, "),
        (
            RigBag(compressed="jpg", corrupt=(3,)),
            (),
            r"/camera/image_raw/compressed message 3 \(stamp "
            r"1700000000\.453457 s\): compressed image .* could not be decoded",
        ),
        (RigBag(tf=False), (), "frame 'lidar' is not in the bag's TF .* TF tree: no transforms"),
        (
            RigBag(),
            ("--tf-camera-frame", "base_link", "--tf-lidar-frame", "camera_optical"),
            "drive: TF frame base_link: camera looks right but its y axis points backward, expected vertical",
        ),
        (RigBag(clock_shift_ns=3_000_000_000), (), "camera and LiDAR clocks are apart"),
        (
            RigBag(camera_period_ns=5 * PERIOD_NS),
            ("--stride", "1"),
            "camera rate 2.00 Hz is below the output",
        ),
    ],
    ids=[
        "missing-topic",
        "no-camera-info",
        "zero-K",
        "encoding",
        "corrupt-jpeg",
        "no-tf",
        "body-frame",
        "clocks-apart",
        "slow-camera",
    ],
)
def test_bad_camera_input_is_one_error_line_and_nothing_written(  # type: ignore[no-untyped-def]
    tmp_path: Path, run_cli, options: RigBag, args: tuple[str, ...], message: str
) -> None:
    fixture_path("mini-kitti-05/velodyne")
    bag = write_rig_bag(tmp_path / "drive", FIXTURES, options)
    out = tmp_path / "out"
    code, _, err = run_cli("voxelize", bag, "--out", out, *FAST, *args)
    assert code == 1, err
    lines = [line for line in err.splitlines() if line.strip()]
    errors = [line for line in lines if line.startswith("error:")]
    assert len(errors) == 1 and "Traceback" not in err, err
    assert re.search(message, " ".join(err.split())), err
    written = [p for p in out.rglob("*") if p.is_file()] if out.exists() else []
    assert not [p for p in written if p.suffix in (".png", ".label", ".bin", ".json", ".txt", ".npy")], (
        written
    )


def test_grid_frame_camera_turns_a_backward_lidar_forward(tmp_path: Path, run_cli) -> None:  # type: ignore[no-untyped-def]
    fixture_path("mini-kitti-05/velodyne")
    fast = ("--future", "1", "--stride", "4", "--frames", ":1", "-j", "1", "--bin-occupancy", "any")
    forward = write_rig_bag(tmp_path / "forward", FIXTURES)
    backward = write_rig_bag(tmp_path / "backward", FIXTURES, RigBag(lidar_yaw_deg=180.0))
    code, _, err = run_cli("voxelize", backward, "--out", tmp_path / "warned", *fast)
    assert code == 0, err
    text = " ".join(err.split())
    assert "the camera looks 180 deg away from the grid's x axis" in text
    assert "--grid-frame camera lays the grid along it" in text
    for bag, extra in ((forward, ()), (backward, ("--grid-frame", "camera"))):
        code, _, err = run_cli("voxelize", bag, "--out", tmp_path / bag.name, *fast, *extra)
        assert code == 0, err
    grids = []
    for name in ("forward", "backward"):
        seq = tmp_path / name / name
        bits = np.unpackbits(np.fromfile(seq / "voxels" / "000000.bin", np.uint8)).astype(bool)
        grids.append(bits)
        calib = read_calib(seq / "calib.txt")
        np.testing.assert_allclose(calib.T_cam_lidar, T_cam_lidar(), atol=1e-9)  # Tr in the grid frame
    iou = np.count_nonzero(grids[0] & grids[1]) / np.count_nonzero(grids[0] | grids[1])
    assert iou > 0.99 and np.count_nonzero(grids[0]) > 1000


def test_kitti_folder_keeps_its_images_and_moves_tr_to_image_2(tmp_path: Path, run_cli) -> None:  # type: ignore[no-untyped-def]
    source = fixture_path("mini-kitti-05")
    seq_in = link_kitti_sequence(tmp_path / "in" / "05", source)
    code, _, err = run_cli(
        "voxelize", seq_in, "--out", tmp_path / "out", "--frames", ":1", "--future", "1", "-j", "1"
    )
    assert code == 0, err
    assert "cameras: 05/image_2" in err
    seq = tmp_path / "out" / "05"
    assert (seq / "image_2" / "000000.png").is_file()
    written = cv2.imread(str(seq / "image_2" / "000000.png"), cv2.IMREAD_UNCHANGED)
    original = cv2.imread(str(source / "image_2" / "000000.png"), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(written, original)  # pixel-identical
    ours, theirs = read_calib(seq / "calib.txt"), read_calib(source / "calib.txt")
    np.testing.assert_array_equal(ours.projections["P2"][:, 3], 0.0)
    scan = (
        np.fromfile(source / "velodyne" / "000000.bin", np.float32).reshape(-1, 4)[:, :3].astype(np.float64)
    )
    cam = scan @ ours.T_cam_lidar[:3, :3].T + ours.T_cam_lidar[:3, 3]
    front = cam[:, 2] > 1.0

    def exact(calib: KittiCalib, P: np.ndarray) -> np.ndarray:
        image = (P @ calib.T_cam_lidar @ np.c_[scan[front], np.ones(int(front.sum()))].T).T
        return image[:, :2] / image[:, 2:3]

    networks = exact(ours, np.c_[ours.projections["P2"][:, :3], np.zeros(3)])  # they drop P2[:, 3]
    np.testing.assert_allclose(networks, exact(theirs, theirs.projections["P2"]), atol=0.01)
    assert math.isclose(float(np.loadtxt(seq / "times.txt")[0]), 0.0)


def test_stereo_pair_is_rectified_into_image_2_and_image_3(tmp_path: Path, run_cli) -> None:  # type: ignore[no-untyped-def]
    fixture_path("mini-kitti-05/velodyne")
    bag = write_rig_bag(tmp_path / "drive", FIXTURES, RigBag(stereo=True))
    fast = ("--future", "1", "--stride", "4", "--frames", ":1", "-j", "1")
    code, _, err = run_cli("voxelize", bag, "--out", tmp_path / "out", *fast)  # the pair is found
    assert code == 0, err
    assert "/camera/image_raw -> image_2, /camera/right/image_raw -> image_3 (stereo pair)" in err
    seq = tmp_path / "out" / "drive"
    left = cv2.imread(str(seq / "image_2" / "000000.png"))
    right = cv2.imread(str(seq / "image_3" / "000000.png"))
    assert left.shape == right.shape
    calib = read_calib(seq / "calib.txt")
    P2, P3 = calib.projections["P2"], calib.projections["P3"]
    np.testing.assert_array_equal(P2[:, 3], 0.0)
    assert -P3[0, 3] / P3[0, 0] == pytest.approx(0.5, rel=1e-6)  # the baseline only in P3
    # Tr maps into the rectified left camera: the dots (camera-frame points of the raw left camera)
    # land where P2 Tr puts them, in both rectified images one row apart at most.
    T_rect_raw = calib.T_cam_lidar @ np.linalg.inv(T_cam_lidar())
    dots_rect = DOTS @ T_rect_raw[:3, :3].T + T_rect_raw[:3, 3]
    expected = (P2[:, :3] @ dots_rect.T).T
    expected = expected[:, :2] / expected[:, 2:]
    np.testing.assert_allclose(_dot_centroids(left, expected), expected, atol=0.15)
    manifest = json.loads((seq / "manifest.json").read_text())
    assert manifest["cameras"]["image_folders"] == {
        "image_2": "/camera/image_raw",
        "image_3": "/camera/right/image_raw",
    }


def test_export_and_depth2lidar_carry_image_2(good_bag: Path, tmp_path: Path, run_cli) -> None:  # type: ignore[no-untyped-def]
    out = tmp_path / "dataset"
    code, _, err = run_cli("voxelize", good_bag, "--out", out, "--frames", ":1", "--future", "1", "-j", "1")
    assert code == 0, err
    code, _, err = run_cli("export", out, "--layout", "semantickitti", "--out", tmp_path / "sk")
    assert code == 0, err
    exported = tmp_path / "sk" / "sequences" / "00" / "image_2" / "000000.png"
    assert exported.read_bytes() == (out / "drive" / "image_2" / "000000.png").read_bytes()
    depth = tmp_path / "depth"
    depth.mkdir()
    cv2.imwrite(str(depth / "000000.png"), np.full((480, 640), 2560, dtype=np.uint16))  # 10 m
    args = ("--seq", "drive", "--depth", depth, "--name", "mono", "--depth-scale", "256")
    code, _, err = run_cli("depth2lidar", out, *args)
    assert code == 0, err
    link = out / "dataset" / "sequences" / "drive" / "image_2"
    assert link.is_symlink() and not Path(link.readlink()).is_absolute()
    assert (link / "000000.png").read_bytes() == (out / "drive" / "image_2" / "000000.png").read_bytes()
    assert (out / "dataset" / "sequences_mono_lidar" / "sequences" / "drive" / "000000.bin").is_file()


def test_kitti_size_moves_the_projection_with_the_window() -> None:
    from occ_ingest.converters.stereo.rig import mono_geometry
    from tests.pipeline.camerabags import camera_model, dot_image

    camera = camera_model(RigBag())
    geometry = mono_geometry(camera, rectified=False, kitti_size=True)
    assert geometry.size == (1220, 370) and geometry.P0[0, 0] == pytest.approx(707.0912)
    image = geometry.apply(dot_image(camera))
    assert image.shape[:2] == (370, 1220)
    expected = (geometry.P0[:, :3] @ DOTS.T).T
    expected = expected[:, :2] / expected[:, 2:]
    inside = (expected[:, 1] > 6) & (expected[:, 1] < 364)
    np.testing.assert_allclose(_dot_centroids(image, expected[inside]), expected[inside], atol=0.15)


def test_stu_front_camera_as_image_2_when_asked(tmp_path: Path, run_cli) -> None:  # type: ignore[no-untyped-def]
    from occ_ingest.calib.stu import load_stu_camera

    kitti = fixture_path("mini-kitti-05")
    camera_config = fixture_path("stu_dataset/camera_config")
    seq_in = tmp_path / "stu" / "0001"
    (seq_in / "velodyne").mkdir(parents=True)
    (seq_in / "port_a_cam_0").mkdir()
    rng = np.random.default_rng(0)
    for index in range(2):
        (seq_in / "velodyne" / f"{index:06d}.bin").symlink_to(kitti / "velodyne" / f"{index:06d}.bin")
        noise = (rng.random((1208, 1920, 3)) * 255).astype(np.uint8)
        cv2.imwrite(str(seq_in / "port_a_cam_0" / f"{index:06d}.png"), noise)
    (tmp_path / "stu" / "camera_config").symlink_to(camera_config)
    args = (
        "--out",
        tmp_path / "out",
        "--future",
        "1",
        "--frames",
        ":1",
        "-j",
        "1",
        "--camera",
        "port_a_cam_0",
    )
    code, _, err = run_cli("voxelize", seq_in, *args)
    assert code == 0, err
    seq = tmp_path / "out" / "0001"
    assert cv2.imread(str(seq / "image_2" / "000000.png")).shape == (1208, 1920, 3)
    assert not (seq / "image").exists()
    calib = read_calib(seq / "calib.txt")
    np.testing.assert_array_equal(calib.projections["P2"][:, 3], 0.0)
    np.testing.assert_allclose(calib.T_cam_lidar, load_stu_camera(camera_config).T_cam_lidar, atol=1e-12)
    code, _, err = run_cli("voxelize", seq_in, *args[:-1], "image_2")
    assert code == 1 and "no such camera folder with images (camera folders: port_a_cam_0)" in err


def test_several_image_topics_are_listed_with_type_count_and_rate(tmp_path: Path) -> None:
    from occ_ingest.converters.ros.bag import BagSource
    from occ_ingest.converters.ros.camera import choose_camera_topics
    from tests.sources.cloudbags import Messages, write_bag

    m = Messages(ros1=False)
    image = np.zeros((4, 6, 3), np.uint8)
    records = []
    for k in range(5):
        for topic, period in (("/front/image_raw", 100), ("/rear/image_raw", 200)):
            stamp = k * period * MS + 10**18
            records.append(
                (topic, stamp, m.image(m.header(stamp, "cam"), image, "bgr8"), "sensor_msgs/msg/Image")
            )
    bag = write_bag(tmp_path / "two", "mcap", records)
    with BagSource([bag]) as source:
        with pytest.raises(InputError) as raised:
            choose_camera_topics(source, ())
        assert choose_camera_topics(source, ("/rear/image_raw",)) == (["/rear/image_raw"], None)
        assert choose_camera_topics(source, ("none",)) == ([], None)
    assert (
        "several image topics, choose with --camera TOPIC (a second --camera for the right camera of a "
        "stereo pair, or --camera none): /front/image_raw (sensor_msgs/msg/Image, 5 msgs, 10.0 Hz); "
        "/rear/image_raw (sensor_msgs/msg/Image, 5 msgs, 5.0 Hz)"
    ) in str(raised.value)
