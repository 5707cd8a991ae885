"""The voxel ray caster, bird's-eye views and ``occ-ingest render`` on small built datasets."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from occ_ingest.grid import SEMANTIC_KITTI_GRID
from occ_ingest.kernel.labelmap import load_label_map
from occ_ingest.view.colormaps import anomaly_color, class_height_table, grid_colors, height_colors
from occ_ingest.view.render import (
    BACKGROUND,
    EDGE_SHADE,
    FACE_SHADE,
    RenderCamera,
    birds_eye,
    birds_eye_columns,
    chase_camera,
    column_tops,
    render_voxels,
    top_voxels,
)
from tests.view.conftest import build_vaa_stu
from tests.view.test_prediction_view import write_predictions

LM = load_label_map("occood")


def shaded(rgb: tuple[int, int, int]) -> np.ndarray:
    """Every colour a face of a voxel of colour ``rgb`` can take in a render."""
    factors = [f * e for f in FACE_SHADE for e in (1.0, EDGE_SHADE)]
    return np.array([[min(255, int(c * f + 0.5)) for c in rgb] for f in factors], dtype=np.uint8)


def colour_mask(image: np.ndarray, rgb: tuple[int, int, int]) -> np.ndarray:
    levels = shaded(rgb)
    return (image[:, :, None, :] == levels[None, None]).all(axis=-1).any(axis=-1)


def scene() -> tuple[np.ndarray, np.ndarray]:
    """A ground layer of ignored voxels (z index 8) and a 3 x 3 x 4 anomaly block on it at x 20 m, y +6 m."""
    classes = np.zeros(SEMANTIC_KITTI_GRID.dims, np.uint8)
    classes[:, :, 8] = 255
    classes[99:102, 157:160, 9:13] = 20
    return classes, np.argwhere(classes == 20)


def test_render_shows_the_anomaly_where_it_projects() -> None:
    classes, anomaly_index = scene()
    camera = chase_camera(width=320, height=180)
    image = render_voxels(classes != 0, grid_colors(classes, LM), camera)
    assert image.shape == (180, 320, 3)
    red = colour_mask(image, anomaly_color(LM))
    centre = SEMANTIC_KITTI_GRID.voxel_centers(anomaly_index).mean(axis=0)
    (u, v), depth = (a[0] for a in camera.project(centre[None]))
    assert depth > 0
    ys, xs = np.nonzero(red)
    assert len(xs) > 10
    # Every anomaly-coloured pixel lies close to the projected centre (block ~0.8 m wide).
    assert np.abs(xs - u).max() < 12 and np.abs(ys - v).max() < 16
    # The anomaly is at +y (left): left of the image centre. The sky is empty.
    assert u < 160
    assert (image[:20] == BACKGROUND).all()
    # The ground is drawn in height colours, never in the anomaly colour.
    assert not red[:, 200:].any()


def test_empty_grid_and_camera_checks() -> None:
    camera = chase_camera(width=64, height=48)
    empty = np.zeros(SEMANTIC_KITTI_GRID.dims, bool)
    image = render_voxels(empty, np.zeros((*SEMANTIC_KITTI_GRID.dims, 3), np.uint8), camera)
    assert (image == BACKGROUND).all()
    with pytest.raises(Exception, match="not parallel"):
        RenderCamera(position=(0, 0, 10), look_at=(0, 0, 0), width=10, height=10)


def test_birds_eye_orientation() -> None:
    occupied = np.zeros(SEMANTIC_KITTI_GRID.dims, bool)
    colors = np.zeros((*SEMANTIC_KITTI_GRID.dims, 3), np.uint8)
    occupied[255, 255, 31] = True  # farthest forward, leftmost, top layer
    colors[255, 255, 31] = (200, 100, 50)
    occupied[0, 0, 0] = True  # nearest, rightmost, bottom layer (darker)
    colors[0, 0, 0] = (200, 100, 50)
    bev = birds_eye(occupied, colors, scale=2)
    assert bev.shape == (512, 512, 3)
    assert tuple(bev[0, 0]) == (200, 100, 50)
    assert tuple(bev[511, 511]) == (103, 52, 26)  # shade 0.5 + 0.5 / 32
    assert (bev[10:500, 10:500] == BACKGROUND).all()


def test_column_tops_from_the_occupied_voxels_alone() -> None:
    # The recorder's bird's-eye view reads only the occupied voxels: the same image as the grid's.
    dims = (8, 6, 5)
    occupied = np.random.default_rng(0).random(dims) > 0.8
    colors = np.random.default_rng(1).integers(0, 255, (*dims, 3), dtype=np.uint8)
    flat = np.flatnonzero(occupied)
    tops = column_tops(flat, dims)
    column, z = np.divmod(flat[tops], dims[2])
    xs, ys = np.divmod(column, dims[1])
    assert (z == top_voxels(occupied)[xs, ys]).all()
    assert len(tops) == int(occupied.any(axis=2).sum())
    sparse = birds_eye_columns(dims, xs, ys, z, colors[xs, ys, z], scale=3)
    assert (sparse == birds_eye(occupied, colors, scale=3)).all()
    assert column_tops(np.zeros(0, np.int64), dims).size == 0


def test_class_height_table() -> None:
    table = class_height_table(LM, 32)
    assert table.shape == (256, 32, 3)
    assert (table[255] == height_colors(np.arange(32), 32)).all()  # ignored: by height
    anomaly = LM.anomaly_classes[0]
    assert (table[anomaly] == anomaly_color(LM)).all()  # a class of its own: one colour
    classes = np.zeros((4, 4, 32), np.uint8)
    classes[1, 2, :] = 255
    classes[3, 3, 5] = anomaly
    z = np.arange(32)
    assert (grid_colors(classes, LM)[classes != 0] == table[classes, z][classes != 0]).all()


def test_render_command_panels_and_video(tmp_path: Path, run_cli) -> None:  # type: ignore[no-untyped-def]
    build_vaa_stu(tmp_path / "out")
    write_predictions(tmp_path / "out", tmp_path / "pred")
    out = tmp_path / "pics"
    video = tmp_path / "v.mp4"
    args = ["--width", 128, "--height", 96, "--frames", "0:6"]
    code, stdout, err = run_cli(
        "render", tmp_path / "out", "--out", out, "--pred", tmp_path / "pred", "--video", video, *args
    )
    assert code == 0, err
    assert "wrote 2 pictures" in stdout
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert pngs == ["000000.png", "000005.png"]
    panel = cv2.imread(str(out / "000005.png"))
    assert panel.shape == (2 * 96, 4 * 128, 3)
    cap = cv2.VideoCapture(str(video))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 2
    assert (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))) == (512, 192)
    cap.release()
    assert (out / "manifest.json").is_file()
    assert not list(tmp_path.glob(".*tmp*"))

    # Without predictions: [3D | bird's-eye]; existing pictures need --force.
    code, _, err = run_cli("render", tmp_path / "out", "--out", out, *args)
    assert code == 1 and err.startswith("error: ") and "000000.png exists" in err
    code, _, err = run_cli("render", tmp_path / "out", "--out", out, "--force", *args)
    assert code == 0, err
    assert cv2.imread(str(out / "000000.png")).shape == (96, 256, 3)


def test_render_refuses_existing_video(tmp_path: Path, run_cli) -> None:  # type: ignore[no-untyped-def]
    build_vaa_stu(tmp_path / "out", frames=(0,))
    video = tmp_path / "v.mp4"
    video.write_bytes(b"old")
    code, _, err = run_cli("render", tmp_path / "out", "--out", tmp_path / "pics", "--video", video)
    assert code == 1
    assert err.strip() == f"error: {video} exists; rerun with --force to overwrite it"
    assert video.read_bytes() == b"old"
    assert not (tmp_path / "pics").exists()
    code, _, err = run_cli(
        "render", tmp_path / "out", "--out", tmp_path / "pics", "--video", tmp_path / "v.avi"
    )
    assert (code, "must be an .mp4 file" in err) == (1, True)
