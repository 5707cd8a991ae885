"""Every bad-input branch of ``occ-ingest stu`` through the CLI: exit code 1 and one ``error:`` line
naming the file and what was expected. NaN/inf points are not an error: dropped and counted."""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from occ_ingest.formats.poses import write_poses
from occ_ingest.formats.scan import write_labels, write_scan
from occ_ingest.formats.times import write_times
from tests.stu.helpers import pose, ring, written_frames

RunCli = Callable[..., tuple[int, str, str]]
SEQ = "1"
N = 3


def make(root: Path, n: int = N) -> Path:
    """A valid labelled sequence of ``n`` scans (200 points each) with poses.txt and no calib."""
    seq = root / SEQ
    for i in range(n):
        write_scan(seq / "velodyne" / f"{i:06d}.bin", np.c_[ring(200, 6.0 + i), np.zeros(200)])
        write_labels(seq / "labels" / f"{i:06d}.label", np.ones(200, dtype=np.uint32))
    write_poses(seq / "poses.txt", np.stack([pose(0, (0.2 * i, 0, 0)) for i in range(n)]))
    return seq


def one_error(run_cli: RunCli, root: Path, *args: object) -> str:
    """Run ``stu`` on ``root`` and return its single error line (asserting exit code 1)."""
    out = root.parent / "out"
    code, _, err = run_cli("stu", "--root", root, "--seq", SEQ, "--out", out, *args)
    lines = [line for line in err.splitlines() if line.strip()]
    errors = [line for line in lines if line.startswith("error: ")]
    assert code == 1, err
    assert len(errors) == 1 and errors == [line for line in lines if "error" in line.lower()], err
    return errors[0].removeprefix("error: ")


@pytest.fixture
def root(tmp_path: Path) -> Path:
    make(tmp_path / "in")
    return tmp_path / "in"


def test_scan_size_not_a_multiple_of_16(run_cli: RunCli, root: Path) -> None:
    scan = root / SEQ / "velodyne" / "000001.bin"
    scan.write_bytes(scan.read_bytes()[:-4])
    assert one_error(run_cli, root) == (
        f"{scan}: size 3196 bytes is not a multiple of 16 (float32 x, y, z, intensity per point)"
    )


def test_label_count_differs_from_the_scan(run_cli: RunCli, root: Path) -> None:
    label = root / SEQ / "labels" / "000002.label"
    write_labels(label, np.ones(199, dtype=np.uint32))
    assert one_error(run_cli, root) == f"{label}: 199 labels, expected 200 (one uint32 per point)"


def test_label_size_not_a_multiple_of_4(run_cli: RunCli, root: Path) -> None:
    label = root / SEQ / "labels" / "000000.label"
    label.write_bytes(label.read_bytes() + b"\x00\x00")
    message = one_error(run_cli, root)
    assert message.startswith(f"{label}: ")
    assert "not a multiple of 4" in message


def test_missing_label_file(run_cli: RunCli, root: Path) -> None:
    label = root / SEQ / "labels" / "000001.label"
    label.unlink()
    assert one_error(run_cli, root) == f"{label}: missing (one label file per scan)"


def test_gap_in_scan_numbering(run_cli: RunCli, root: Path) -> None:
    (root / SEQ / "velodyne" / "000001.bin").unlink()
    assert one_error(run_cli, root) == (
        f"{root / SEQ / 'velodyne'}: scan numbering has gaps (missing 000001); expected 000000..000002"
    )


@pytest.mark.parametrize("name", ["00003.bin", "scan_000003.bin", "0000003.bin"])
def test_misnamed_scan_file(run_cli: RunCli, root: Path, name: str) -> None:
    bad = root / SEQ / "velodyne" / name
    bad.write_bytes(b"")
    assert one_error(run_cli, root) == f"{bad}: name is not a 6-digit frame number + .bin"


def test_misnamed_label_file(run_cli: RunCli, root: Path) -> None:
    bad = root / SEQ / "labels" / "1.label"
    bad.write_bytes(b"")
    assert one_error(run_cli, root) == f"{bad}: name is not a 6-digit frame number + .label"


def test_poses_row_count_differs_from_the_scans(run_cli: RunCli, root: Path) -> None:
    poses = root / SEQ / "poses.txt"
    write_poses(poses, np.tile(np.eye(4), (N + 1, 1, 1)))
    assert one_error(run_cli, root) == f"{poses}: 4 poses, expected 3 (one per scan)"
    assert not (root.parent / "out" / SEQ / "manifest.json").exists()  # nothing recorded: rerun is free


def test_times_count_differs_from_the_scans(run_cli: RunCli, root: Path) -> None:
    times = root / SEQ / "times.txt"
    write_times(times, np.array([0.0, 0.1]))
    assert one_error(run_cli, root) == f"{times}: 2 times, expected 3 (one per scan)"


def test_poses_file_requested_but_missing(run_cli: RunCli, root: Path) -> None:
    (root / SEQ / "poses.txt").unlink()
    assert one_error(run_cli, root, "--poses", "file") == (
        f"{root / SEQ / 'poses.txt'}: missing (--poses file needs it; or use --poses kiss-icp)"
    )


def test_empty_scan(run_cli: RunCli, root: Path) -> None:
    scan = root / SEQ / "velodyne" / "000002.bin"
    scan.write_bytes(b"")
    assert one_error(run_cli, root) == f"{scan}: empty scan (0 points)"


def test_scan_without_a_finite_point(run_cli: RunCli, root: Path) -> None:
    scan = root / SEQ / "velodyne" / "000000.bin"
    write_scan(scan, np.full((200, 4), np.nan))
    assert one_error(run_cli, root, "--future", "0") == f"{scan}: no finite points"


def test_empty_velodyne_folder(run_cli: RunCli, tmp_path: Path) -> None:
    (tmp_path / "in" / SEQ / "velodyne").mkdir(parents=True)
    assert one_error(run_cli, tmp_path / "in") == f"{tmp_path / 'in' / SEQ / 'velodyne'}: no NNNNNN.bin scans"


def test_unknown_sequence_lists_the_sequences_found(run_cli: RunCli, root: Path) -> None:
    make(root / "sequences", n=1)  # also found under ROOT/sequences/
    (root / "sequences" / SEQ).rename(root / "sequences" / "144")
    (root / "notaseq").mkdir()
    code, _, err = run_cli("stu", "--root", root, "--seq", "125", "--out", root.parent / "out")
    assert code == 1
    assert err.strip() == f"error: {root}: no sequence '125' (sequences with velodyne/ found: 1, 144)"


def test_missing_root(run_cli: RunCli, tmp_path: Path) -> None:
    assert one_error(run_cli, tmp_path / "nope") == f"{tmp_path / 'nope'}: dataset root not found"


def test_missing_camera_config(run_cli: RunCli, root: Path) -> None:
    missing = root / "no_camera_config"
    assert one_error(run_cli, root, "--camera-config", missing) == (
        f"{missing}: camera configuration folder not found"
    )


def test_unknown_label_map(run_cli: RunCli, root: Path) -> None:
    message = one_error(run_cli, root, "--label-map", root / "map.yaml")
    names = "occood, stu, semantic-kitti, geometry"
    assert message == f"{root / 'map.yaml'}: label map not found (built-in names: {names})"


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["--frames", "abc"], "--frames 'abc': expected START:END frame numbers, e.g. 0:50 or 10:"),
        (["--frames", "7:"], "--frames 7: selects no output frame of 3 scans (stride 5)"),
        (["--frames", "5:2"], "--frames '5:2': END must be greater than START"),
        (["--frames", "-1:2"], "--frames '-1:2': frame numbers must not be negative"),
        (["--frames", "100:200"], "--frames 100:200 selects no output frame of 3 scans (stride 5)"),
        (["--ego-box", "1,2"], "--ego-box must be X_MIN,X_MAX,Y_ABS or none, got '1,2'"),
        (["--ego-box", "a,b,c"], "--ego-box must be X_MIN,X_MAX,Y_ABS or none, got 'a,b,c'"),
        (["--ego-box", "3,-2,2"], "ego box must be (x_min < x_max, |y| > 0), got (3.0, -2.0, 2.0)"),
        (["--poses", "gps"], "--poses must be kiss-icp, file or tf, got 'gps'"),
        (["--visibility", "fast"], "--visibility must be one of reference, exact"),
        (["--bin-occupancy", "some"], "--bin-occupancy must be label or any, got 'some'"),
        (["--stride", "0"], "--stride must be >= 1, got 0"),
        (["--future", "-1"], "--future must be >= 0, got -1"),
        (["--min-range", "80"], "range gate must satisfy 0 <= min < max, got 80.0, 70.0"),
    ],
)
def test_bad_option_values(run_cli: RunCli, root: Path, args: list[str], expected: str) -> None:
    assert one_error(run_cli, root, *args) == expected
    assert not (root.parent / "out" / SEQ / "voxels").exists()


def test_kiss_icp_on_a_too_sparse_scan_names_the_scan(run_cli: RunCli, root: Path) -> None:
    (root / SEQ / "poses.txt").unlink()
    scan = root / SEQ / "velodyne" / "000000.bin"
    write_scan(scan, np.c_[ring(50, 6.0), np.zeros(50)])
    write_labels(root / SEQ / "labels" / "000000.label", np.ones(50, dtype=np.uint32))
    message = one_error(run_cli, root, "--poses", "kiss-icp")
    assert message.startswith(f"{scan}: ")
    assert re.search(r"only 50 points between 2\.5 and 100\.0 m, too few to register", message)


def test_nonfinite_points_are_dropped_and_counted(run_cli: RunCli, root: Path) -> None:
    for index, bad_rows in ((0, [np.nan, 1.0, 1.0, 0.0]), (1, [1.0, np.inf, 0.0, 0.0])):
        scan = root / SEQ / "velodyne" / f"{index:06d}.bin"
        points = np.fromfile(scan, dtype="<f4").reshape(-1, 4)
        points[:2] = bad_rows  # two bad rows per scan (their labels stay 1)
        points[2, 2] = -np.inf if index == 0 else np.nan
        write_scan(scan, points)
    out = root.parent / "out"
    code, _, err = run_cli(
        "stu", "--root", root, "--seq", SEQ, "--out", out, "--future", "2", "--frames", "0:1"
    )
    assert code == 0, err
    assert written_frames(out, SEQ) == [0]
    manifest = json.loads((out / SEQ / "manifest.json").read_text())
    assert manifest["nonfinite_points_dropped"] == 6
    assert manifest["frames"][0]["points"] == 200  # raw points of scan 0, bad rows included
    assert not any("error" in line for line in err.splitlines())


def test_cli_refuses_another_config_and_redoes_it_with_force(run_cli: RunCli, root: Path) -> None:
    out = root.parent / "out"
    base = ["stu", "--root", root, "--seq", SEQ, "--out", out, "--frames", "0:1"]
    assert run_cli(*base, "--future", "0")[0] == 0
    label = out / SEQ / "voxels" / "000000.label"
    mtime = label.stat().st_mtime_ns
    code, _, err = run_cli(*base, "--future", "1")
    assert code == 1
    assert err.strip().startswith(
        f"error: {out / SEQ / 'manifest.json'}: output was made with another config"
    )
    assert label.stat().st_mtime_ns == mtime
    code, _, err = run_cli(*base, "--future", "1", "--force")
    assert code == 0, err
    assert label.stat().st_mtime_ns != mtime
    manifest = json.loads((out / SEQ / "manifest.json").read_text())
    assert manifest["config"]["config"]["future"] == 1 and manifest["frames"][0]["scans"] == 2
