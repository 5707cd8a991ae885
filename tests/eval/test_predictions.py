"""Reader and writer of PRED/<seq>/NNNNNN.npz|.npy prediction files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from occ_ingest.errors import FormatError, InputError
from occ_ingest.formats.predictions import list_prediction_frames, read_prediction, write_prediction
from occ_ingest.grid import VoxelGridSpec

SMALL = VoxelGridSpec(dims=(8, 6, 4))


@pytest.mark.parametrize("compressed", [False, True])
def test_npz_round_trip(tmp_path: Path, compressed: bool) -> None:
    rng = np.random.default_rng(0)
    score = rng.random((8, 6, 4)).astype(np.float32)
    sem = rng.integers(0, 20, (8, 6, 4)).astype(np.uint8)
    logits = rng.normal(size=(3, 8, 6, 4)).astype(np.float16)
    path = tmp_path / "000005.npz"
    write_prediction(
        path, anomaly_score=score, semantics=sem, logits=logits, compressed=compressed, grid=SMALL
    )
    pred = read_prediction(path, SMALL)
    assert pred.anomaly_score is not None and pred.anomaly_score.dtype == np.float32
    np.testing.assert_array_equal(pred.anomaly_score, score)
    np.testing.assert_array_equal(pred.semantics, sem)
    np.testing.assert_array_equal(pred.logits, logits)
    np.testing.assert_array_equal(pred.semantic_classes(), sem)


def test_npy_round_trip_and_argmax_semantics(tmp_path: Path) -> None:
    score = np.linspace(0, 1, 8 * 6 * 4).reshape(8, 6, 4)
    write_prediction(tmp_path / "000000.npy", anomaly_score=score, grid=SMALL)
    pred = read_prediction(tmp_path / "000000.npy", SMALL)
    assert pred.anomaly_score is not None and pred.anomaly_score.dtype == np.float64
    assert pred.semantics is None and pred.semantic_classes() is None
    logits = np.zeros((3, 8, 6, 4), dtype=np.float32)
    logits[2, 1, 1, 1] = 1
    write_prediction(tmp_path / "000001.npz", logits=logits, grid=SMALL)
    sem = read_prediction(tmp_path / "000001.npz", SMALL).semantic_classes()
    assert sem is not None and sem[1, 1, 1] == 2 and sem.sum() == 2


def test_bad_prediction_files(tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r"000000\.npz: prediction file not found"):
        read_prediction(tmp_path / "000000.npz", SMALL)
    np.save(tmp_path / "a.npy", np.zeros((8, 6, 5), dtype=np.float32))
    with pytest.raises(FormatError, match=r"'anomaly_score' has shape \(8, 6, 5\), expected \(8, 6, 4\)"):
        read_prediction(tmp_path / "a.npy", SMALL)
    np.savez(tmp_path / "b.npz", anomaly_score=np.zeros((8, 6, 4)), extra=np.zeros(2))
    with pytest.raises(FormatError, match="unknown array"):
        read_prediction(tmp_path / "b.npz", SMALL)
    np.savez(tmp_path / "c.npz", semantics=np.zeros((8, 6, 4), dtype=np.uint8))
    with pytest.raises(FormatError, match="needs 'anomaly_score'"):
        read_prediction(tmp_path / "c.npz", SMALL)
    nan = np.zeros((8, 6, 4), dtype=np.float32)
    nan[0, 0, 0] = np.nan
    np.save(tmp_path / "d.npy", nan)
    with pytest.raises(FormatError, match="NaN"):
        read_prediction(tmp_path / "d.npy", SMALL)
    np.savez(tmp_path / "e.npz", anomaly_score=np.zeros((8, 6, 4)), semantics=np.zeros((8, 6, 4), np.int32))
    with pytest.raises(FormatError, match="expected uint8"):
        read_prediction(tmp_path / "e.npz", SMALL)
    (tmp_path / "f.npz").write_bytes(b"not a zip")
    with pytest.raises(FormatError, match=r"not a readable \.npz"):
        read_prediction(tmp_path / "f.npz", SMALL)
    with pytest.raises(FormatError, match="holds only anomaly_score"):
        write_prediction(tmp_path / "g.npy", anomaly_score=nan, semantics=np.zeros((8, 6, 4)), grid=SMALL)


def test_list_prediction_frames(tmp_path: Path) -> None:
    (tmp_path / "000000.npz").write_bytes(b"")
    (tmp_path / "000005.npy").write_bytes(b"")
    assert sorted(list_prediction_frames(tmp_path)) == [0, 5]
    (tmp_path / "000005.npz").write_bytes(b"")
    with pytest.raises(InputError, match="frame 000005 has both"):
        list_prediction_frames(tmp_path)
    (tmp_path / "000005.npz").unlink()
    (tmp_path / "frame1.npz").write_bytes(b"")
    with pytest.raises(InputError, match=r"must be named NNNNNN\.npz"):
        list_prediction_frames(tmp_path)
    with pytest.raises(InputError, match="prediction folder not found"):
        list_prediction_frames(tmp_path / "nope")
