"""Every bad-input branch of occ-ingest augment: exit 1, one ``error:`` line, nothing written."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.augment.conftest import EditedCase


def _write_mask(path: Path, mask: np.ndarray) -> Path:
    cv2.imwrite(str(path), mask.astype(np.uint8) * 255)
    return path


def _shrunk_mask(case: EditedCase, tmp: Path) -> dict[str, Path]:
    mask = cv2.imread(str(case.inputs[0]["mask"]), cv2.IMREAD_GRAYSCALE)
    return {"mask": _write_mask(tmp / "mask.png", cv2.resize(mask, (960, 604)) > 0)}


def _empty_mask(case: EditedCase, tmp: Path) -> dict[str, Path]:
    return {"mask": _write_mask(tmp / "mask.png", np.zeros((1208, 1920), bool))}


def _sky_mask(case: EditedCase, tmp: Path) -> dict[str, Path]:
    mask = np.zeros((1208, 1920), bool)
    mask[:40, 900:1000] = True  # the sky above the buildings: no LiDAR point lands there
    return {"mask": _write_mask(tmp / "mask.png", mask)}


def _depth_like(case: EditedCase, tmp: Path, edit: Callable[[np.ndarray], np.ndarray]) -> dict[str, Path]:
    path = tmp / "depth.npy"
    np.save(path, edit(np.load(case.inputs[0]["depth"]).copy()))
    return {"depth": path}


def _set(value: float) -> Callable[[np.ndarray], np.ndarray]:
    def edit(depth: np.ndarray) -> np.ndarray:
        depth[600, 960] = value
        return depth

    return edit


CASES: dict[str, tuple[Callable[[EditedCase, Path], dict[str, Path]], str]] = {
    "mask of another size": (_shrunk_mask, "the mask is 960 x 604, expected 1920 x 1208"),
    "empty mask": (_empty_mask, "the mask is empty"),
    "mask without LiDAR": (_sky_mask, "touches no LiDAR-covered region"),
    "depth of another size": (
        lambda c, t: _depth_like(c, t, lambda d: d[:100, :200]),
        "the depth map is 200 x 100, expected 1920 x 1208",
    ),
    "NaN depth": (lambda c, t: _depth_like(c, t, _set(np.nan)), "1 NaN/inf value(s)"),
    "negative depth": (lambda c, t: _depth_like(c, t, _set(-1.0)), "1 negative value(s)"),
    "constant depth": (lambda c, t: _depth_like(c, t, np.ones_like), "degenerate depth fit"),
}


def _expect_error(run_cli, args: list[object], out: Path, expected: str) -> None:  # type: ignore[no-untyped-def]
    code, _, err = run_cli("augment", *args, "--out", out)
    lines = err.strip().splitlines()
    assert code == 1 and len(lines) == 1 and lines[0].startswith("error: "), err
    assert expected in lines[0], lines[0]
    assert not out.exists() and not list(out.parent.glob(f".{out.name}.tmp-*"))


@pytest.mark.parametrize("name", list(CASES))
def test_bad_input_files(edited_case: EditedCase, tmp_path: Path, run_cli, name: str) -> None:  # type: ignore[no-untyped-def]
    make, expected = CASES[name]
    replaced = make(edited_case, tmp_path)
    args = edited_case.args(0)
    for key, path in replaced.items():
        args[args.index(edited_case.inputs[0][key])] = path
    _expect_error(run_cli, [edited_case.vaa, *args], tmp_path / "out", expected)


def test_frame_not_in_the_dataset(edited_case: EditedCase, tmp_path: Path, run_cli) -> None:  # type: ignore[no-untyped-def]
    args = edited_case.args(0)
    args[args.index("--frame") + 1] = 3
    _expect_error(run_cli, [edited_case.vaa, *args], tmp_path / "out", "frame 000003 is not in the dataset")


def test_output_inside_the_input(edited_case: EditedCase, run_cli) -> None:  # type: ignore[no-untyped-def]
    out = edited_case.vaa / "1" / "augmented"
    _expect_error(run_cli, [edited_case.vaa, *edited_case.args(0)], out, "inside the input dataset")


def test_scale_shift_with_the_wrong_depth_kind_is_degenerate(
    edited_case: EditedCase, tmp_path: Path, run_cli
) -> None:  # type: ignore[no-untyped-def]
    args = [edited_case.vaa, *edited_case.args(0), "--method", "scale-shift", "--depth-kind", "depth"]
    _expect_error(run_cli, args, tmp_path / "out", "not increasing in the pseudo inverse depth")


def test_existing_output_needs_force(edited_case: EditedCase, tmp_path: Path, run_cli) -> None:  # type: ignore[no-untyped-def]
    out = tmp_path / "out"
    out.mkdir()
    code, _, err = run_cli("augment", edited_case.vaa, *edited_case.args(0), "--out", out)
    assert code == 1 and "use --force" in err and not any(out.iterdir())


def test_missing_options_and_bad_batch(edited_case: EditedCase, tmp_path: Path, run_cli) -> None:  # type: ignore[no-untyped-def]
    _expect_error(run_cli, [edited_case.vaa, "--seq", "1"], tmp_path / "out", "missing --frame")
    batch = tmp_path / "rows.csv"
    batch.write_text("seq,frame,image\n1,0,x.png\n")
    _expect_error(run_cli, [edited_case.vaa, "--batch", batch], tmp_path / "out", "row 1 lacks mask")
