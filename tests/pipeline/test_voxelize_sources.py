"""``occ-ingest voxelize`` / ``extract`` on the real Ouster pcap, OSF and raw ouster_ros bag and on a
PointCloud2 bag written here: source detection, pickling for process workers, deskew wiring,
outputs ``occ-ingest check`` accepts, and the CLI's bad-input lines."""

from __future__ import annotations

import json
import pickle
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from occ_ingest.converters.lidar.registry import SOURCES, detect_source, open_source
from occ_ingest.errors import InputError
from occ_ingest.formats.scan import read_scan, write_labels
from occ_ingest.formats.times import read_times
from occ_ingest.kernel.aggregation import ScanFilter
from occ_ingest.kernel.odometry import OdometryConfig, deskew
from occ_ingest.pipeline.voxelize import KissIcpDeskew, VoxelizeConfig, gate_scan, load_or_estimate_poses
from occ_ingest.scan_source import Scan, ScanSource
from tests.pipeline.test_voxelize_cli import contents
from tests.sources.cloudbags import LAYOUTS, Messages, cloud_records, real_clouds, write_bag

from ..conftest import FIXTURES, fixture_path

RunCli = Callable[..., tuple[int, str, str]]
PCAP = "ouster-sdk/tests/pcaps/OS-1-128_v2.3.0_1024x10_lb_n3.pcap"
OSF = "ouster-sdk/tests/osfs/OS-1-128_v2.3.0_1024x10_lb_n3.osf"
RAW_BAG = "ouster-sdk/tests/bags/512x10_raw.bag"
SEQ = "OS-1-128_v2.3.0_1024x10_lb_n3"  # the recordings' stem: the output sequence name
FAST = ("--future", "2", "--stride", "2")  # 3 scans: frames 0 (window 0, 1, 2) and 2


@pytest.fixture
def sdk() -> None:
    pytest.importorskip("ouster.sdk", reason="ouster-sdk is not installed (the ouster extra)")


@pytest.fixture
def cloud_bag(tmp_path: Path) -> Path:
    """A ROS 1 bag of 3 ouster_ros-layout PointCloud2 clouds (real points, per-point ``t``)."""
    fixture_path("ouster-sdk/derived_kitti/sequences/00/velodyne")
    clouds = real_clouds(FIXTURES, stride=4)
    return write_bag(tmp_path / "drive.bag", "ros1", cloud_records(clouds, LAYOUTS["ouster"], True))


def _manifest(out: Path, seq: str) -> dict:
    return json.loads((out / seq / "manifest.json").read_text())


def _one_error_line(code: int, err: str, expected: str) -> None:
    assert code == 1, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and expected in lines[0], err


def test_detect_source_by_suffix_and_contents(tmp_path: Path) -> None:
    assert set(SOURCES) == {"folder", "ouster", "rosbag"}
    for name, expected in [("a.pcap", "ouster"), ("a.osf", "ouster")] + [
        (f"a{suffix}", "rosbag") for suffix in (".bag", ".db3", ".mcap")
    ]:
        (tmp_path / name).write_bytes(b"")
        assert detect_source(tmp_path / name) == expected, name
    for folder, marker, expected in [
        ("ros2", "metadata.yaml", "rosbag"),
        ("split", "run_0.bag", "rosbag"),
        ("seq", "velodyne/", "folder"),
        ("kitti", "sequences/", "folder"),
        ("root", "07/velodyne/", "folder"),
    ]:
        path = tmp_path / folder / marker
        if marker.endswith("/"):
            path.mkdir(parents=True)
        else:
            path.parent.mkdir(parents=True)
            path.write_bytes(b"")
        assert detect_source(tmp_path / folder) == expected, folder
    (tmp_path / "empty").mkdir()
    for unknown in ("empty", "a.pcapng"):
        (tmp_path / "a.pcapng").write_bytes(b"")
        with pytest.raises(
            InputError, match=rf"{unknown}: not a recording .*sources: folder, ouster, rosbag"
        ):
            detect_source(tmp_path / unknown)


def _assert_same_scans(a: ScanSource, b: ScanSource) -> None:
    assert len(a) == len(b) and a.name == b.name and a.describe() == b.describe()
    for index in reversed(range(len(a))):  # backwards: the copy seeks
        scan_a, scan_b = a.scan(index), b.scan(index)
        np.testing.assert_array_equal(scan_a.points, scan_b.points)
        np.testing.assert_array_equal(scan_a.point_times, scan_b.point_times)  # type: ignore[arg-type]
        assert scan_a.time_s == scan_b.time_s


@pytest.mark.usefixtures("sdk")
@pytest.mark.parametrize("relative", [PCAP, OSF, RAW_BAG])
def test_ouster_sources_survive_pickling(relative: str) -> None:
    source = open_source(fixture_path(relative))
    _assert_same_scans(source, pickle.loads(pickle.dumps(source)))


def test_pointcloud2_source_survives_pickling(cloud_bag: Path) -> None:
    source = open_source(cloud_bag)
    assert source.name == "drive"
    source.scan(1)  # the messages seen travel with the copy
    _assert_same_scans(source, pickle.loads(pickle.dumps(source)))


def test_gate_scan_deskews_the_gated_points_with_the_scans_motion() -> None:
    rng = np.random.default_rng(3)
    points = rng.uniform(-30, 30, size=(500, 3)).astype(np.float32)
    points[7] = np.nan
    times = np.linspace(0.0, 0.1, 500)
    scan = Scan(
        points=points, intensity=np.zeros(500, np.float32), labels=None, time_s=0.0, point_times=times
    )
    motion = np.eye(4)
    motion[:3, 3] = (1.0, 0.2, 0.0)
    gates = ScanFilter()
    gated = gate_scan(scan, gates, "scan", motion)
    finite = np.isfinite(points).all(axis=1)
    moved = np.full_like(points, np.nan)
    moved[finite] = deskew(points[finite], times[finite], motion)  # times normalised over the scan
    np.testing.assert_array_equal(gated.xyz_rows.T, moved[gates.keep(points)])  # gates on raw points
    np.testing.assert_array_equal(gate_scan(scan, gates, "scan").xyz_rows.T, points[gates.keep(points)])


class _Scans:
    """An in-memory source (name, len, scan, describe)."""

    def __init__(self, scans: list[Scan]) -> None:
        self.name = "memory"
        self._scans = scans

    def __len__(self) -> int:
        return len(self._scans)

    def scan(self, index: int) -> Scan:
        return self._scans[index]

    def describe(self) -> dict[str, object]:
        return {}


def test_deskew_follows_scan_0_and_refuses_a_later_scan_without_times() -> None:
    rng = np.random.default_rng(4)
    points = rng.uniform(-30, 30, size=(2000, 3)).astype(np.float32)
    timed = Scan(points, np.zeros(2000, np.float32), None, 0.0, np.linspace(0, 0.1, 2000))
    untimed = Scan(points, np.zeros(2000, np.float32), None, 0.1)
    config = VoxelizeConfig(odometry=OdometryConfig(deskew=True))
    poses, pose_source, deskewing = load_or_estimate_poses(_Scans([timed, timed]), config, 2)
    assert (
        np.isfinite(poses).all()
        and pose_source == "kiss-icp"
        and isinstance(deskewing, KissIcpDeskew)
        and deskewing.motions.shape == (2, 4, 4)
    )
    assert load_or_estimate_poses(_Scans([untimed, untimed]), config, 2)[2] is None  # nothing to deskew
    no_deskew = VoxelizeConfig(odometry=OdometryConfig(deskew=False))
    assert load_or_estimate_poses(_Scans([timed, timed]), no_deskew, 2)[2] is None
    with pytest.raises(InputError, match=r"^memory scan 1: no per-point times \(scan 0 has them\)"):
        load_or_estimate_poses(_Scans([timed, untimed]), config, 2)


@pytest.mark.usefixtures("sdk")
def test_pcap_and_osf_voxelize_to_the_same_checked_output(run_cli: RunCli, tmp_path: Path) -> None:
    pcap_out, osf_out = tmp_path / "pcap", tmp_path / "osf"
    code, _, err = run_cli(
        "voxelize", fixture_path(PCAP), "--out", pcap_out, "--executor", "processes", *FAST
    )
    assert code == 0, err
    code, _, err = run_cli("voxelize", fixture_path(OSF), "--out", osf_out, "--executor", "inline", *FAST)
    assert code == 0, err
    written = contents(pcap_out)
    assert len([k for k in written if k.startswith(f"{SEQ}/voxels/")]) == 8  # frames 0 and 2
    assert written == contents(osf_out)  # the same scans, another container and executor
    manifest = _manifest(pcap_out, SEQ)
    assert manifest["deskewed"] and manifest["pose_source"] == "kiss-icp"
    assert any(note.startswith("deskewed: ") for note in manifest["notes"])
    assert manifest["inputs"]["kind"] == "ouster-pcap" and manifest["frames"][0]["scans"] == 3
    _assert_scan_times(pcap_out / SEQ, manifest)
    for out in (pcap_out, osf_out):
        code, _, err = run_cli("check", out)
        assert code == 0, err
    code, _, err = run_cli("voxelize", fixture_path(PCAP), "--out", tmp_path / "raw", "--no-deskew", *FAST)
    assert code == 0, err
    assert not _manifest(tmp_path / "raw", SEQ)["deskewed"]
    assert contents(tmp_path / "raw") != written  # deskewing moved points


@pytest.mark.usefixtures("sdk")
def test_raw_ouster_bag_voxelizes(run_cli: RunCli, tmp_path: Path) -> None:
    code, _, err = run_cli("voxelize", fixture_path(RAW_BAG), "--out", tmp_path / "out")
    assert code == 0, err
    manifest = _manifest(tmp_path / "out", "512x10_raw")
    assert manifest["inputs"]["kind"] == "ouster-packets-bag" and len(manifest["frames"]) == 1
    code, _, err = run_cli("check", tmp_path / "out")
    assert code == 0, err


def test_pointcloud2_bag_voxelizes_with_any_executor(
    run_cli: RunCli, cloud_bag: Path, tmp_path: Path
) -> None:
    outputs = []
    for executor in ("inline", "processes"):
        out = tmp_path / executor
        code, _, err = run_cli(
            "voxelize", cloud_bag, "--out", out, "--executor", executor, "--jobs", "2", *FAST
        )
        assert code == 0, err
        outputs.append(contents(out))
        code, _, err = run_cli("check", out)
        assert code == 0, err
    assert outputs[0] == outputs[1] and len(outputs[0]) > 8
    manifest = _manifest(tmp_path / "inline", "drive")
    assert manifest["deskewed"] and manifest["inputs"]["kind"] == "pointcloud2-bag"
    _assert_scan_times(tmp_path / "inline" / "drive", manifest)


def _assert_scan_times(seq_dir: Path, manifest: dict) -> None:  # type: ignore[type-arg]
    """times.txt of a source without one: the scans' own stamps, seconds from the first (10 Hz)."""
    times = read_times(seq_dir / "times.txt")
    assert len(times) == manifest["poses_written"] and times[0] == 0.0
    np.testing.assert_allclose(np.diff(times), 0.1, atol=0.01)


@pytest.mark.parametrize("kind", ["pcap", "pointcloud2"])
def test_extract_writes_the_source_points_and_voxelize_reads_them(
    request: pytest.FixtureRequest, run_cli: RunCli, tmp_path: Path, kind: str
) -> None:
    if kind == "pcap":
        request.getfixturevalue("sdk")
        path = fixture_path(PCAP)
    else:
        path = request.getfixturevalue("cloud_bag")
    source = open_source(path)
    labels = tmp_path / "labels"  # a labelled recording: anomaly (2) ahead, inlier (1) elsewhere
    for index in range(len(source)):
        points = source.scan(index).points
        write_labels(labels / f"{index:06d}.label", np.where(points[:, 0] > 10, 2, 1).astype(np.uint32))
    code, _, err = run_cli("extract", path, "--out", tmp_path / "kitti", "--seq", "00", "--labels", labels)
    assert code == 0, err
    seq = tmp_path / "kitti" / "00"
    velodyne = sorted((seq / "velodyne").glob("*.bin"))
    assert [p.name for p in velodyne] == [f"{i:06d}.bin" for i in range(len(source))]
    for index, bin_file in enumerate(velodyne):
        scan, written = source.scan(index), read_scan(bin_file)
        np.testing.assert_array_equal(written[:, :3], scan.points)
        np.testing.assert_array_equal(written[:, 3], scan.intensity)
        label_file = f"{index:06d}.label"
        assert (seq / "labels" / label_file).read_bytes() == (labels / label_file).read_bytes()
    out = tmp_path / "vaa"
    code, _, err = run_cli("voxelize", seq, "--out", out, *FAST)
    assert code == 0, err
    manifest = _manifest(out, "00")
    assert not manifest["deskewed"]  # the folder layout has no per-point times
    assert all(frame["anomaly"] > 0 for frame in manifest["frames"])
    code, _, err = run_cli("check", out)
    assert code == 0, err


# ---- bad input -------------------------------------------------------------------------------


def test_bag_without_point_cloud_topics_is_one_error_line(run_cli: RunCli, tmp_path: Path) -> None:
    m = Messages(True)
    records = [("/chatter", 1_000 + i, m.string("hi"), "std_msgs/msg/String") for i in range(2)]
    bag = write_bag(tmp_path / "talk.bag", "ros1", records)
    for command in ("voxelize", "extract"):
        code, _, err = run_cli(command, bag, "--out", tmp_path / "out")
        _one_error_line(code, err, "talk.bag: no point-cloud topic")
        assert "topics found: /chatter (std_msgs/msg/String, 2 msgs)" in err
    assert not (tmp_path / "out").exists()


@pytest.mark.usefixtures("sdk")
def test_pcap_without_metadata_is_one_error_line(run_cli: RunCli, tmp_path: Path) -> None:
    pcap = tmp_path / "drive.pcap"
    shutil.copy(fixture_path(PCAP), pcap)
    code, _, err = run_cli("voxelize", pcap, "--out", tmp_path / "out")
    _one_error_line(code, err, "drive.pcap: no sensor metadata JSON beside it")
    code, _, err = run_cli("voxelize", pcap, "--out", tmp_path / "out", "--source", "velodyne")
    _one_error_line(code, err, "unknown source 'velodyne' (known: folder, ouster, rosbag)")
    assert not (tmp_path / "out").exists()
