"""Ouster sources on the real OS-1-128 pcap / OSF and the real raw ouster_ros bag (ouster-sdk)."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

from occ_ingest.converters.lidar.ouster import (
    OusterPacketBagSource,
    OusterRecordingSource,
    find_metadata,
    open_ouster,
)
from occ_ingest.converters.lidar.pcap import check_records
from occ_ingest.converters.lidar.pointcloud2 import open_rosbag_lidar
from occ_ingest.errors import DependencyError, FormatError, InputError
from occ_ingest.formats.poses import read_poses
from occ_ingest.formats.scan import read_scan, write_labels
from occ_ingest.kernel.odometry import OdometryConfig, estimate_poses
from occ_ingest.scan_source import ScanSource, SourceOptions

from ..conftest import fixture_path

PCAP = "ouster-sdk/tests/pcaps/OS-1-128_v2.3.0_1024x10_lb_n3.pcap"
META = "ouster-sdk/tests/pcaps/OS-1-128_v2.3.0_1024x10.json"
OSF = "ouster-sdk/tests/osfs/OS-1-128_v2.3.0_1024x10_lb_n3.osf"
RAW_BAG = "ouster-sdk/tests/bags/512x10_raw.bag"
DERIVED = "ouster-sdk/derived_kitti/sequences/00"
SDK_POSES = "ouster-sdk/tests/pcaps/OS-1-128_v2.3.0_1024x10_lb_n3_poses_kitti.txt"


@pytest.fixture(autouse=True)
def _sdk() -> None:
    pytest.importorskip("ouster.sdk", reason="ouster-sdk is not installed (the ouster extra)")


@pytest.fixture(scope="module")
def pcap_source() -> OusterRecordingSource:
    return open_ouster(fixture_path(PCAP), SourceOptions())


def test_pcap_points_equal_the_derived_kitti_scans(pcap_source: OusterRecordingSource) -> None:
    assert isinstance(pcap_source, ScanSource)
    assert len(pcap_source) == 3
    assert pcap_source.describe()["metadata"] == str(fixture_path(META))  # found beside the pcap
    starts = []
    for index in range(3):
        scan = pcap_source.scan(index)
        reference = read_scan(fixture_path(DERIVED) / "velodyne" / f"{index:06d}.bin")
        assert len(scan) == reference.shape[0]
        assert np.abs(scan.points - reference[:, :3]).max() <= 1e-3
        np.testing.assert_allclose(scan.intensity, reference[:, 3], atol=1e-6)  # reflectivity / 255
        assert scan.labels is None and scan.point_times is not None
        assert scan.point_times.min() == 0.0 and 0.09 < scan.point_times.max() < 0.1  # one 10 Hz sweep
        starts.append(scan.time_s)
    np.testing.assert_allclose(np.diff(starts), 0.1, atol=1e-3)


def test_kiss_icp_poses_from_the_pcap_match_the_sdk(pcap_source: OusterRecordingSource) -> None:
    scans = [pcap_source.scan(i) for i in range(3)]
    sdk = read_poses(fixture_path(SDK_POSES))
    sdk = np.linalg.inv(sdk[0]) @ sdk
    poses = estimate_poses(scans, OdometryConfig())
    assert np.linalg.norm(poses[:, :3, 3] - sdk[:, :3, 3], axis=1).max() < 0.05
    # Deskewed, kiss-icp's pose is that of the sweep's last point: within one frame's motion
    # (~0.25 m here) of the undeskewed one, not an estimate of the same instant as the SDK's.
    deskewed = estimate_poses(scans, OdometryConfig(deskew=True))
    assert np.all(np.isfinite(deskewed))
    assert np.linalg.norm(deskewed[:, :3, 3] - poses[:, :3, 3], axis=1).max() < 0.25


def test_osf_gives_the_same_scans_as_the_pcap(pcap_source: OusterRecordingSource) -> None:
    osf = open_ouster(fixture_path(OSF), SourceOptions())
    assert len(osf) == 3 and osf.describe()["kind"] == "ouster-osf"
    for index in range(3):
        a, b = osf.scan(index), pcap_source.scan(index)
        np.testing.assert_array_equal(a.points, b.points)
        np.testing.assert_array_equal(a.intensity, b.intensity)
        assert a.time_s == b.time_s
    osf.close()


def test_raw_ouster_ros_bag_decodes_to_scans() -> None:
    source = open_rosbag_lidar(fixture_path(RAW_BAG), SourceOptions())
    assert isinstance(source, OusterPacketBagSource)
    described = source.describe()
    assert described["topic"] == "/os_node0/lidar_packets"
    assert described["sensor"]["lidar_mode"] == "512x10"  # type: ignore[index]
    # 32 packets of 16 columns: exactly one complete 512-column frame, recorded indoors.
    assert len(source) == 1 and described["incomplete_frames"] == 0
    scan = source.scan(0)
    ranges = np.linalg.norm(scan.points, axis=1)
    assert len(scan) == 28751
    assert ranges.min() > 0.2 and ranges.max() < 12.0
    assert scan.point_times is not None and 0.09 < scan.point_times.max() < 0.1
    assert scan.intensity.min() >= 0.0 and scan.intensity.max() <= 1.0
    source.close()


def test_labels_folder_for_a_labelled_recording(tmp_path: Path) -> None:
    counts = [read_scan(fixture_path(DERIVED) / "velodyne" / f"{i:06d}.bin").shape[0] for i in range(3)]
    for index, count in enumerate(counts):
        write_labels(tmp_path / f"{index:06d}.label", np.full(count, 40 + index))
    source = open_ouster(fixture_path(PCAP), SourceOptions(labels=tmp_path))
    labels = source.scan(2).labels
    assert labels is not None and labels.shape == (counts[2],) and set(labels.tolist()) == {42}


# ---- bad input -------------------------------------------------------------------------------


def test_pcap_without_metadata(tmp_path: Path) -> None:
    pcap = tmp_path / "drive.pcap"
    shutil.copy(fixture_path(PCAP), pcap)
    with pytest.raises(InputError, match=r"drive.pcap: no sensor metadata JSON beside it"):
        open_ouster(pcap, SourceOptions())
    with pytest.raises(InputError, match=r"nope.json: sensor metadata file not found"):
        open_ouster(pcap, SourceOptions(meta=tmp_path / "nope.json"))
    (tmp_path / "drive_a.json").write_text("{}")
    (tmp_path / "drive_b.json").write_text("{}")
    with pytest.raises(
        InputError, match=r"several metadata files match equally \(drive_a.json, drive_b.json\)"
    ):
        find_metadata(pcap)
    (tmp_path / "drive.json").write_text("not json")
    with pytest.raises(FormatError, match=r"drive.json: not valid Ouster sensor metadata"):
        open_ouster(pcap, SourceOptions())


def _bag_metadata(tmp_path: Path) -> Path:
    """The 512x10 OS-0-128 metadata of the raw bag, as a JSON file."""
    from occ_ingest.converters.ros.bag import BagSource

    with BagSource([fixture_path(RAW_BAG)]) as bag:
        message = bag.first_message("/os_node0/metadata")
    path = tmp_path / "os0_512x10.json"
    path.write_text(message.data)
    return path


def test_metadata_of_another_sensor_mode(tmp_path: Path) -> None:
    with pytest.raises(
        FormatError,
        match=r"no lidar packet matches the metadata .*os0_512x10.json \(OS-0-128 992108000265 512x10",
    ):
        open_ouster(fixture_path(PCAP), SourceOptions(meta=_bag_metadata(tmp_path)))
    # and the other way round: the bag's packets with the pcap's 1024x10 metadata
    with pytest.raises(
        FormatError,
        match=r"512x10_raw.bag /os_node0/lidar_packets: lidar packets do not match the metadata "
        r"\(OS-1-128 .*1024x10",
    ):
        open_rosbag_lidar(fixture_path(RAW_BAG), SourceOptions(meta=fixture_path(META)))


def test_packets_of_another_udp_profile(tmp_path: Path) -> None:
    import json

    metadata = json.loads(_bag_metadata(tmp_path).read_text())
    metadata["lidar_data_format"]["udp_profile_lidar"] = "RNG19_RFL8_SIG16_NIR16"
    metadata["config_params"]["udp_profile_lidar"] = "RNG19_RFL8_SIG16_NIR16"
    (tmp_path / "other.json").write_text(json.dumps(metadata))
    with pytest.raises(FormatError, match=r"a lidar packet of 8448 bytes, but the metadata .*expects 24832"):
        open_rosbag_lidar(fixture_path(RAW_BAG), SourceOptions(meta=tmp_path / "other.json"))


def test_truncated_pcap(tmp_path: Path) -> None:
    data = fixture_path(PCAP).read_bytes()
    cut = tmp_path / "cut.pcap"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(FormatError, match=r"cut.pcap: truncated: the file ends inside packet record \d+"):
        open_ouster(cut, SourceOptions(meta=fixture_path(META)))
    assert check_records(fixture_path(PCAP)) == 222
    osf = fixture_path(OSF).read_bytes()
    (tmp_path / "cut.osf").write_bytes(osf[: len(osf) * 9 // 10])
    with pytest.raises(FormatError, match=r"cut.osf: no sensor metadata in it \(a truncated"):
        open_ouster(tmp_path / "cut.osf", SourceOptions())
    junk = tmp_path / "junk.pcap"
    junk.write_bytes(b"\x0a\x0d\x0d\x0a" + bytes(60))
    with pytest.raises(FormatError, match=r"junk.pcap: not a pcap file"):
        open_ouster(junk, SourceOptions(meta=fixture_path(META)))
    with pytest.raises(InputError, match=r"expected an Ouster .pcap or .osf file"):
        open_ouster(fixture_path(META), SourceOptions())


def test_missing_sdk_gives_the_install_hint(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "ouster.sdk", None)
    with pytest.raises(
        DependencyError, match=r"ouster-sdk is not installed .*pip install 'occ-ingest\[ouster\]'"
    ):
        open_ouster(fixture_path(OSF), SourceOptions())
