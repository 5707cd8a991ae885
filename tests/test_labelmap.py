from pathlib import Path

import numpy as np
import pytest

from occ_ingest.errors import FormatError, InputError
from occ_ingest.labelmap import downsample_labels, load_label_map, remap_completion


def test_builtin_maps() -> None:
    stu = load_label_map("stu")
    assert stu.class_names() == {0: "unlabeled", 1: "inlier", 2: "anomaly", 255: "ignored"}
    lut = stu.completion_lut()
    assert lut[[0, 1, 2, 7, 40000]].tolist() == [0, 1, 2, 1, 1]
    occood = load_label_map("occood")
    assert occood.completion_lut()[[0, 1, 2, 9]].tolist() == [0, 255, 20, 255]
    assert occood.anomaly_classes == (20,)
    assert occood.class_colors_rgb()[20] == (255, 0, 0)


def test_remap_completion_invalid_becomes_255() -> None:
    raw = np.array([[[0, 1, 2, 2]]], dtype=np.uint16)
    invalid = np.array([[[True, False, False, True]]])
    out = remap_completion(raw, invalid, load_label_map("occood"))
    assert out.dtype == np.float32 and out.tolist() == [[[255, 255, 20, 255]]]


def test_label_map_file_and_bad_files(tmp_path: Path) -> None:
    good = tmp_path / "mine.yaml"
    good.write_text("labels: {0: a, 5: b}\nlearning_map: {0: 0, 5: 3}\nlearning_map_inv: {0: 0, 3: 5}\n")
    assert load_label_map(good).completion_lut()[5] == 3
    bad = tmp_path / "bad.yaml"
    bad.write_text("labels: {0: a}\n")
    with pytest.raises(FormatError, match="learning_map"):
        load_label_map(bad)
    with pytest.raises(InputError, match="built-in names"):
        load_label_map(tmp_path / "missing.yaml")


def _reference_downsample(label: np.ndarray, ds: int) -> np.ndarray:
    """The MonoScene/SGN per-block loop, restated for the test."""
    sx, sy, sz = (n // ds for n in label.shape)
    out = np.zeros((sx, sy, sz), np.uint8)
    for x in range(sx):
        for y in range(sy):
            for z in range(sz):
                block = label[x * ds : (x + 1) * ds, y * ds : (y + 1) * ds, z * ds : (z + 1) * ds].ravel()
                n0, n255 = (block == 0).sum(), (block == 255).sum()
                if n0 + n255 > 0.95 * ds**3:
                    out[x, y, z] = 0 if n0 > n255 else 255
                else:
                    out[x, y, z] = np.argmax(np.bincount(block[(block > 0) & (block < 255)].astype(int)))
    return out


@pytest.mark.parametrize("factor", [2, 4, 8])
def test_downsample_matches_reference_loop(factor: int) -> None:
    rng = np.random.default_rng(factor)
    label = rng.choice([0, 0, 0, 255, 1, 2, 20], size=(32, 16, 16)).astype(np.float32)
    label[:8, :8, :8] = 0
    label[8:16, :8, :8] = 255
    np.testing.assert_array_equal(downsample_labels(label, factor), _reference_downsample(label, factor))


def test_downsample_tie_rules() -> None:
    block = np.array([1, 1, 2, 2, 0, 0, 0, 0], dtype=np.float32).reshape(2, 2, 2)
    assert downsample_labels(block, 2).item() == 1  # tie between classes -> smaller id
    block = np.array([0, 0, 0, 0, 255, 255, 255, 255], dtype=np.float32).reshape(2, 2, 2)
    assert downsample_labels(block, 2).item() == 255  # tie between empty and ignored -> 255


def test_downsample_ignores_values_outside_0_255() -> None:
    block = np.array([300, 300, 300, 300, 300, 300, 300, 7], dtype=np.uint16).reshape(2, 2, 2)
    assert downsample_labels(block, 2).item() == 7  # 300 is no class; 7 is the only one
    block = np.full((2, 2, 2), 300, dtype=np.uint16)
    assert downsample_labels(block, 2).item() == 255  # nothing counted: 0 empty vs 0 ignored -> 255
