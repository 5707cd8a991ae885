"""Cameras in a batch of sequences (``voxelize ROOT --seq A,B``) and from Python
(``oi.voxelize(..., cameras=...)``), with the command's defaults, on real KITTI sequences."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest

import occ_ingest as oi
from occ_ingest.calib.kitti import read_calib
from tests.conftest import fixture_path
from tests.pipeline.camerabags import link_kitti_sequence
from tests.test_api import assert_same_tree

RunCli = Callable[..., tuple[int, str, str]]
FAST = ("--frames", ":1", "--future", "1", "-j", "1")


def _kitti_dataset(root: Path, names: tuple[str, ...]) -> Path:
    """``root/sequences/<name>`` for each name: mini-kitti-05's scans, labels, image_2 and calib."""
    for seq in names:
        link_kitti_sequence(root / "sequences" / seq, fixture_path("mini-kitti-05"))
    return root


def test_several_sequences_carry_their_cameras(run_cli: RunCli, tmp_path: Path) -> None:
    """--seq 05,06 of a KITTI dataset: each sequence gets its image_2 and calib as one --seq does;
    --camera none leaves them out."""
    root = _kitti_dataset(tmp_path / "in", ("05", "06"))
    source = fixture_path("mini-kitti-05")
    code, _, err = run_cli("voxelize", root, "--seq", "05,06", "--out", tmp_path / "out", *FAST)
    assert code == 0, err
    assert "sequence 05: cameras: 05/image_2" in " ".join(err.split())
    code, _, err = run_cli("voxelize", root, "--seq", "05", "--out", tmp_path / "one", *FAST)
    assert code == 0, err
    for seq in ("05", "06"):
        out = tmp_path / "out" / seq
        written = cv2.imread(str(out / "image_2" / "000000.png"), cv2.IMREAD_UNCHANGED)
        np.testing.assert_array_equal(written, cv2.imread(str(source / "image_2" / "000000.png"), -1))
        np.testing.assert_array_equal(read_calib(out / "calib.txt").projections["P2"][:, 3], 0.0)
        assert json.loads((out / "manifest.json").read_text())["cameras"]["image_folders"] == {
            "image_2": "image_2"
        }
    for name in ("calib.txt", "poses.txt", "times.txt", "voxels/000000.bin", "image_2/000000.png"):
        assert (tmp_path / "out" / "05" / name).read_bytes() == (tmp_path / "one" / "05" / name).read_bytes()
    summary = json.loads((tmp_path / "out" / "run_summary.json").read_text())
    assert summary["failed"] == []
    code, _, err = run_cli(
        "voxelize", root, "--seq", "05,06", "--camera", "none", "--out", tmp_path / "lidar", *FAST
    )
    assert code == 0, err
    assert not (tmp_path / "lidar" / "05" / "image_2").exists()
    # A camera option the sequences cannot serve fails each sequence alone, with one error line each.
    code, _, err = run_cli(
        "voxelize", root, "--seq", "05,06", "--camera", "image_3", "--out", tmp_path / "bad", *FAST
    )
    assert code == 1
    lines = [line for line in err.splitlines() if line.startswith("error: ")]
    assert len(lines) == 2 and all("--camera 'image_3': no such camera folder" in line for line in lines)


def test_python_voxelize_takes_cameras_with_the_commands_defaults(run_cli: RunCli, tmp_path: Path) -> None:
    seq_in = _kitti_dataset(tmp_path / "in", ("05",)) / "sequences" / "05"
    config = oi.VoxelizeConfig(frames=(0, 1), future=1)
    code, _, err = run_cli("voxelize", seq_in, "--out", tmp_path / "cli", *FAST)
    assert code == 0, err
    result = oi.voxelize(seq_in, tmp_path / "api", config=config, execution=oi.ExecutionConfig(jobs=1))
    assert json.loads((result.out_dir / "manifest.json").read_text())["cameras"]["tr_source"].endswith(
        "calib.txt"
    )
    assert_same_tree(tmp_path / "cli", tmp_path / "api")  # the same default: image_2 carried along
    with oi.open_source(seq_in) as source:  # named (the manifest records the option: its digest differs)
        oi.voxelize(source, tmp_path / "named", config=config, cameras="image_2")
    written = sorted(p.relative_to(tmp_path / "cli") for p in (tmp_path / "cli").rglob("*.*"))
    assert Path("05/image_2/000000.png") in written
    for relative in written:
        if relative.name != "manifest.json":
            assert (tmp_path / "named" / relative).read_bytes() == (tmp_path / "cli" / relative).read_bytes()
    code, _, err = run_cli("voxelize", seq_in, "--camera", "none", "--out", tmp_path / "cli-none", *FAST)
    assert code == 0, err
    oi.voxelize(seq_in, tmp_path / "none", config=config, cameras="none")
    assert_same_tree(tmp_path / "cli-none", tmp_path / "none")
    assert not (tmp_path / "none" / "05" / "image_2").exists()
    from occ_ingest.pipeline.cameras import CameraConfig

    with pytest.raises(oi.ConfigError, match="need a camera"):
        oi.voxelize(
            seq_in, tmp_path / "x", config=config, cameras=CameraConfig(cameras=("none",), kitti_size=True)
        )
