"""``occ-ingest view`` end to end on datasets of the three layouts (built with the project's writers)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tests.conftest import fixture_path
from tests.view.conftest import build_raw, build_stereo, build_vaa_stu, read_rrd

VOX = "/world/ego/voxels"


def test_view_vaa_stu(tmp_path: Path, run_cli, monkeypatch: pytest.MonkeyPatch) -> None:  # type: ignore[no-untyped-def]
    truth = build_vaa_stu(tmp_path / "out")
    monkeypatch.chdir(tmp_path)
    before = sorted(p.name for p in (tmp_path / "out").rglob("*"))
    code, out, err = run_cli("view", tmp_path / "out")
    assert code == 0, err
    rrd = tmp_path / "out_01.rrd"
    assert f"wrote {rrd}" in out
    assert f"open it with: rerun {rrd}" in out
    assert sorted(p.name for p in (tmp_path / "out").rglob("*")) == before  # inputs untouched
    c = read_rrd(rrd)
    assert c.frames(f"{VOX}/semantic") == [0, 5, 10]
    for f, t in truth.items():
        ids = c.column(f"{VOX}/semantic", f, "Points3D:class_ids")
        assert len(ids) == int(np.count_nonzero(t.raw))
        assert ids.count(20) == len(t.anomaly_index)
        assert len(c.column(f"{VOX}/anomaly", f, "Boxes3D:centers")) == len(t.anomaly_index)
    # Poses: one row per input scan (here +1 m per scan); frame 5 is scan 5.
    assert c.column("/world/ego", 5, "Transform3D:translation") == [pytest.approx([5.0, 0.0, 0.0])]
    assert len(c.column("/world/trajectory", None, "LineStrips3D:strips")[0]) == 12
    assert c.frames("/world/ego/cam/projected") == [0, 5, 10]
    assert "vaa-stu" in c.column("/description", None, "TextDocument:text")[0]


def test_view_frame_range_and_manifest_label_map(tmp_path: Path, run_cli) -> None:  # type: ignore[no-untyped-def]
    build_vaa_stu(tmp_path / "out", manifest_map="stu")
    rrd = tmp_path / "r.rrd"
    code, _, err = run_cli("view", tmp_path / "out", "--frames", "5:11", "--save", rrd, "--masks", "off")
    assert code == 0, err
    c = read_rrd(rrd)
    assert c.frames(f"{VOX}/semantic") == [5, 10]
    assert sorted(set(c.column(f"{VOX}/semantic", 5, "Points3D:class_ids"))) == [1, 2]  # stu map
    assert f"{VOX}/invalid" not in c.entities


def test_view_npy_labels_only(tmp_path: Path, run_cli) -> None:  # type: ignore[no-untyped-def]
    truth = build_vaa_stu(tmp_path / "out", frames=(0,))
    (tmp_path / "out" / "01" / "voxels" / "000000.label").unlink()
    rrd = tmp_path / "n.rrd"
    code, _, err = run_cli("view", tmp_path / "out" / "01", "--save", rrd)
    assert code == 0, err
    c = read_rrd(rrd)
    ids = c.column(f"{VOX}/semantic", 0, "Points3D:class_ids")
    assert ids == [20] * len(truth[0].anomaly_index)  # 255 (ignored or invalid) goes to 'invalid'


def test_view_raw_sequence(tmp_path: Path, run_cli) -> None:  # type: ignore[no-untyped-def]
    build_raw(tmp_path / "raw")
    rrd = tmp_path / "raw.rrd"
    code, _, err = run_cli("view", tmp_path / "raw", "--save", rrd)
    assert code == 0, err
    c = read_rrd(rrd)
    assert c.frames("/world/ego/lidar/points") == [0, 1, 2, 3]
    ids = c.column("/world/ego/lidar/points", 2, "Points3D:class_ids")
    assert (ids.count(1), ids.count(2), ids.count(0)) == (150, 40, 10)
    assert c.frames("/world/ego/cam/image") == [0, 1, 2, 3]
    assert c.frames("/world/ego/cam/projected") == [0, 1, 2, 3]
    assert "time" in c.timelines


def test_view_stereo_folder(tmp_path: Path, run_cli) -> None:  # type: ignore[no-untyped-def]
    build_stereo(tmp_path / "kitti")
    rrd = tmp_path / "st.rrd"
    code, _, err = run_cli("view", tmp_path / "kitti", "--save", rrd, "--jpeg-quality", "0")
    assert code == 0, err
    c = read_rrd(rrd)
    for entity in (
        "/world/ego/cam/image",
        "/world/ego/cam_right/image",
        "/world/ego/cam/depth",
        "/world/ego/lidar/points",
        "/world/ego/cam/projected",
    ):
        assert c.frames(entity) == [0, 1, 2], entity
    assert c.column("/world/ego/cam/image", 1, "EncodedImage:media_type") == ["image/png"]
    assert c.column("/metrics/depth_valid_px", 0, "Scalars:scalars") == [30000.0]
    assert len(c.column("/world/ego/lidar/points", 0, "Points3D:positions")) == 200


def test_view_real_ouster_sequence(tmp_path: Path, run_cli) -> None:  # type: ignore[no-untyped-def]
    root = fixture_path("ouster-sdk/derived_kitti")
    rrd = tmp_path / "ouster.rrd"
    code, _, err = run_cli("view", root, "--save", rrd)
    assert code == 0, err
    c = read_rrd(rrd)
    scans = sorted((root / "sequences" / "00" / "velodyne").glob("*.bin"))
    assert c.frames("/world/ego/lidar/points") == list(range(len(scans)))
    for k, scan in enumerate(scans):
        assert len(c.column("/world/ego/lidar/points", k, "Points3D:positions")) == scan.stat().st_size // 16


def test_view_bad_inputs(tmp_path: Path, run_cli) -> None:  # type: ignore[no-untyped-def]
    (tmp_path / "empty").mkdir()
    code, _, err = run_cli("view", tmp_path / "empty")
    assert code == 1
    assert err.startswith("error: ") and "not a dataset occ-ingest view knows" in err
    assert len(err.strip().splitlines()) == 1

    code, _, err = run_cli("view", tmp_path / "missing")
    assert (code, err.strip()) == (1, f"error: {tmp_path / 'missing'}: no such file or folder")

    build_vaa_stu(tmp_path / "out")
    code, _, err = run_cli("view", tmp_path / "out", "--frames", "100:200", "--save", tmp_path / "a.rrd")
    assert code == 1
    assert "--frames 100:200 is outside the data" in err and "000000..000010" in err
    assert not (tmp_path / "a.rrd").exists()

    code, _, err = run_cli("view", tmp_path / "out", "--frames", "9:3")
    assert (code, "END must be greater than START" in err) == (1, True)

    code, _, err = run_cli("view", tmp_path / "out", "--seq", "07")
    assert (code, "no sequence '07' (found: 01)" in err) == (1, True)

    code, _, err = run_cli("view", tmp_path / "out", "--save", tmp_path / "a.txt")
    assert (code, "must end in .rrd" in err) == (1, True)

    (tmp_path / "b.rrd").write_bytes(b"x")
    code, _, err = run_cli("view", tmp_path / "out", "--save", tmp_path / "b.rrd")
    assert (code, "exists; rerun with --force" in err) == (1, True)
    code, _, err = run_cli("view", tmp_path / "out", "--save", tmp_path / "b.rrd", "--force", "--frames", "0")
    assert code == 0, err

    build_raw(tmp_path / "out", n=1)  # a second sequence (00) next to 01
    code, _, err = run_cli("view", tmp_path / "out")
    assert (code, "holds 2 sequences (00, 01); choose one with --seq" in err) == (1, True)
