"""What ``occ-ingest view --pred`` and ``occ-ingest render --pred`` show of a model's prediction:
scores as ``occ-ingest eval`` reads them, the OccOoD display convention, thresholded errors and
per-frame metrics. Pure numpy on top of ``occ_ingest.formats.predictions`` and
``occ_ingest.evaluation.metrics``.

Predictions: ``PRED/<seq>/NNNNNN.npz|.npy`` (``occ_ingest.formats.predictions``); ground truth:
``labels/<seq>/NNNNNN_1_1.npy`` and ``<seq>/voxels/NNNNNN.invalid`` of the VAA-STU dataset.
Grids are (X, Y, Z) in the LiDAR frame.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from occ_ingest.errors import ConfigError, InputError
from occ_ingest.grid import SEMANTIC_KITTI_GRID, VoxelGridSpec
from occ_ingest.kernel.labelmap import EMPTY_LABEL, LabelMap

if TYPE_CHECKING:
    from occ_ingest.evaluation.ood_score import OodScoreConfig
    from occ_ingest.view.sources import ViewSource

DEFAULT_TPR = 0.95


@dataclass(frozen=True)
class PredictionInputs:
    """Where one sequence's predictions and ground truth are, frame by frame."""

    predictions: dict[int, Path]
    gt_labels: dict[int, Path]
    gt_invalid: dict[int, Path]


def _name_frames(frames: Sequence[int], limit: int = 5) -> str:
    shown = ", ".join(f"{f:06d}" for f in frames[:limit])
    return shown + (f" and {len(frames) - limit} more" if len(frames) > limit else "")


def find_prediction_inputs(
    pred_root: Path, seq: str, frames: Sequence[int], labels_dir: Path | None, seq_dir: Path
) -> PredictionInputs:
    """Pair each selected frame with ``pred_root/<seq>/NNNNNN.npz|npy`` and its ground truth.

    Raises:
        InputError: the prediction folder is missing, frames lack a prediction (named) or the
            dataset has no ``labels/<seq>/NNNNNN_1_1.npy`` / ``.invalid`` for them.
    """
    from occ_ingest.formats.predictions import list_prediction_frames

    folder = Path(pred_root) / seq
    if not folder.is_dir():
        raise InputError(f"{folder}: prediction folder not found (expected PRED/<seq>/NNNNNN.npz|npy)")
    found = list_prediction_frames(folder)
    missing = [f for f in frames if f not in found]
    if missing:
        raise InputError(
            f"{folder}: no prediction for frame(s) {_name_frames(missing)} ({len(missing)} of {len(frames)})"
        )
    labels: dict[int, Path] = {}
    invalid: dict[int, Path] = {}
    labels_dir = labels_dir if labels_dir is not None else seq_dir.parent / "labels" / seq
    for f in frames:
        labels[f] = labels_dir / f"{f:06d}_1_1.npy"
        invalid[f] = seq_dir / "voxels" / f"{f:06d}.invalid"
        for path in (labels[f], invalid[f]):
            if not path.is_file():
                raise InputError(f"{path}: ground truth missing (--pred needs a VAA-STU dataset)")
    return PredictionInputs(predictions={f: found[f] for f in frames}, gt_labels=labels, gt_invalid=invalid)


def load_scores(
    path: Path,
    *,
    from_logits: bool,
    score_config: OodScoreConfig | None = None,
    grid: VoxelGridSpec = SEMANTIC_KITTI_GRID,
) -> tuple[NDArray[np.float64], NDArray[np.uint8] | None]:
    """(X, Y, Z) float64 anomaly score and uint8 semantic classes (None when absent) of one file,
    as ``occ-ingest eval`` scores it (``from_logits``: OccOoD's anomaly-sensitive score of ``logits``).

    Raises:
        FormatError: wrong shape, dtype, NaN (``read_prediction``); InputError: the array is absent.
    """
    from occ_ingest.evaluation.ood_score import CLASS_SPLITS, anomaly_score_from_logits
    from occ_ingest.formats.predictions import read_prediction

    pred = read_prediction(path, grid)
    if from_logits:
        if pred.logits is None:
            raise InputError(f"{path}: --from-logits needs a 'logits' array")
        cfg = score_config if score_config is not None else CLASS_SPLITS["semantickitti"]
        try:
            score = anomaly_score_from_logits(pred.logits, cfg)
        except ConfigError as err:
            raise ConfigError(f"{path}: {err}") from err
    elif pred.anomaly_score is None:
        raise InputError(f"{path}: no 'anomaly_score' (use --from-logits to score logits)")
    else:
        score = pred.anomaly_score
    return np.asarray(score, dtype=np.float64), pred.semantic_classes()


def threshold_at_tpr(scores_pos: NDArray[np.floating], scores_neg: NDArray[np.floating], tpr: float) -> float:
    """The largest score threshold t whose TPR (share of positives with score >= t) reaches ``tpr``
    (the threshold ``eval``'s FPR95 is read at); NaN without positives."""
    from occ_ingest.evaluation.metrics import binary_counts

    pos = np.asarray(scores_pos, dtype=np.float64).reshape(-1)
    neg = np.asarray(scores_neg, dtype=np.float64).reshape(-1)
    counts = binary_counts(np.concatenate([pos, neg]), np.r_[np.ones(pos.size), np.zeros(neg.size)])
    keep = (counts.pos + counts.neg) > 0
    tp = np.cumsum(counts.pos[keep])
    if tp.size == 0 or tp[-1] == 0:
        return float("nan")
    return float(counts.thresholds[keep][int(np.argmax(tp >= tpr * tp[-1] - 1e-9))])


@dataclass(frozen=True)
class ScoreSummary:
    """Scores over all shown frames: range and the threshold used for the error voxels."""

    lo: float
    hi: float
    threshold: float
    threshold_source: str


@dataclass(frozen=True)
class FrameTruth:
    """A frame's ground truth: (X, Y, Z) classes (0 empty, 255 ignored) and the .invalid mask."""

    labels: NDArray[np.uint8]
    invalid: NDArray[np.bool_]


def read_truth(inputs: PredictionInputs, frame: int, grid: VoxelGridSpec = SEMANTIC_KITTI_GRID) -> FrameTruth:
    """Read the ``_1_1.npy`` classes and ``.invalid`` bits of ``frame``."""
    from occ_ingest.dataset.vaa_stu import read_gt_labels
    from occ_ingest.formats.voxels import read_voxel_bits

    return FrameTruth(
        read_gt_labels(inputs.gt_labels[frame], grid), read_voxel_bits(inputs.gt_invalid[frame], grid)
    )


def summarise_scores(
    inputs: PredictionInputs,
    label_map: LabelMap,
    load: Callable[[Path], tuple[NDArray[np.float64], NDArray[np.uint8] | None]],
    threshold: float | None,
    progress: Callable[[], None] | None = None,
) -> ScoreSummary:
    """Pass over every frame: score range and the threshold (``threshold``, else the one at 95 % TPR
    of all frames pooled, as eval pools them).

    Raises:
        ConfigError: ``threshold`` outside the scores' range.
    """
    from occ_ingest.evaluation.metrics import ood_masks

    lo, hi = math.inf, -math.inf
    pos: list[NDArray[np.float64]] = []
    neg: list[NDArray[np.float64]] = []
    for frame, path in inputs.predictions.items():
        score, _ = load(path)
        lo, hi = min(lo, float(score.min())), max(hi, float(score.max()))
        if threshold is None:
            truth = read_truth(inputs, frame)
            masks = ood_masks(truth.labels, truth.invalid, label_map.anomaly_classes)
            pos.append(score[masks.positive])
            neg.append(score[masks.negative])
        if progress is not None:
            progress()
    if threshold is not None:
        if not (math.isfinite(threshold) and lo <= threshold <= hi):
            raise ConfigError(f"--threshold {threshold:g} is outside the scores' range [{lo:g}, {hi:g}]")
        return ScoreSummary(lo, hi, float(threshold), "--threshold")
    t = threshold_at_tpr(np.concatenate(pos), np.concatenate(neg), DEFAULT_TPR)
    if not math.isfinite(t):
        return ScoreSummary(lo, hi, hi, "no anomaly voxels in the ground truth: the maximum score")
    return ScoreSummary(lo, hi, t, f"{DEFAULT_TPR:.0%} TPR over {len(inputs.predictions)} frames")


@dataclass(frozen=True)
class PredictionFrame:
    """One frame as shown: all grids (X, Y, Z).

    Attributes:
        semantics: predicted classes (None without semantics / logits).
        shown: voxels the score is drawn on: predicted occupied (semantics != 0), else GT occupied.
        score: the score as evaluated; display_score: predicted-empty voxels set to the minimum score.
        false_positive, false_negative: score >= threshold on an in-distribution voxel / < threshold
            on an anomaly voxel (ignored and invalid voxels excluded, as in eval).
        auroc, ap: of this frame alone (NaN when it has no anomaly or no in-distribution voxel).
    """

    semantics: NDArray[np.uint8] | None
    shown: NDArray[np.bool_]
    score: NDArray[np.float64]
    display_score: NDArray[np.float64]
    false_positive: NDArray[np.bool_]
    false_negative: NDArray[np.bool_]
    auroc: float
    ap: float


def prediction_frame(
    score: NDArray[np.float64],
    semantics: NDArray[np.uint8] | None,
    truth: FrameTruth,
    label_map: LabelMap,
    summary: ScoreSummary,
) -> PredictionFrame:
    """Everything shown of one frame's prediction against its ground truth."""
    from occ_ingest.evaluation.metrics import auroc, average_precision, binary_counts, ood_masks

    masks = ood_masks(truth.labels, truth.invalid, label_map.anomaly_classes)
    evaluated = masks.positive | masks.negative
    counts = binary_counts(score[evaluated], masks.positive[evaluated])
    if semantics is not None:
        shown = semantics != EMPTY_LABEL
    else:
        shown = (truth.labels != EMPTY_LABEL) & ~truth.invalid
    above = score >= summary.threshold
    return PredictionFrame(
        semantics=semantics,
        shown=shown,
        score=score,
        display_score=np.where(shown, score, summary.lo),
        false_positive=above & masks.negative,
        false_negative=~above & masks.positive,
        auroc=auroc(counts),
        ap=average_precision(counts),
    )


@dataclass(frozen=True)
class ShownPredictions:
    """The predictions of one viewed sequence, checked and summarised (score range, threshold)."""

    inputs: PredictionInputs
    summary: ScoreSummary
    source: ViewSource
    from_logits: bool
    pred: Path
    score_config: OodScoreConfig | None = None

    @classmethod
    def open(
        cls,
        pred: Path,
        source: ViewSource,
        *,
        from_logits: bool = False,
        threshold: float | None = None,
        progress: Callable[[str, int, int], None] | None = None,
        score_config: OodScoreConfig | None = None,
    ) -> ShownPredictions:
        """Find and read every selected frame's prediction and ground truth once, so bad input
        fails before any output (``progress("predictions", read, total)`` after each frame)."""
        if source.layout != "vaa-stu":
            raise InputError(f"{source.seq_dir}: --pred needs a VAA-STU dataset (written by occ-ingest stu)")
        inputs = find_prediction_inputs(pred, source.seq, source.frames, source.labels_dir, source.seq_dir)

        def load(path: Path) -> tuple[NDArray[np.float64], NDArray[np.uint8] | None]:
            return load_scores(path, from_logits=from_logits, score_config=score_config, grid=source.grid)

        read = 0

        def advance() -> None:
            nonlocal read
            read += 1
            if progress is not None:
                progress("predictions", read, len(source.frames))

        summary = summarise_scores(inputs, source.label_map, load, threshold, progress=advance)
        return cls(
            inputs=inputs,
            summary=summary,
            source=source,
            from_logits=from_logits,
            pred=pred,
            score_config=score_config,
        )

    def frame(self, index: int) -> PredictionFrame:
        """The shown prediction of frame ``index`` (read again: one frame in memory at a time)."""
        path = self.inputs.predictions[index]
        score, semantics = load_scores(
            path, from_logits=self.from_logits, score_config=self.score_config, grid=self.source.grid
        )
        truth = read_truth(self.inputs, index, self.source.grid)
        return prediction_frame(score, semantics, truth, self.source.label_map, self.summary)

    def describe(self) -> str:
        """Markdown lines for the description view."""
        s = self.summary
        return (
            f"\n## Prediction\n\n- predictions: `{self.pred}`"
            f"{' (scored from logits)' if self.from_logits else ''}\n"
            f"- score range: {s.lo:.4g} .. {s.hi:.4g} (blue .. red; predicted-empty voxels get {s.lo:.4g})\n"
            f"- error voxels at threshold {s.threshold:.4g} ({s.threshold_source}): "
            "false positives orange, false negatives purple (hidden at first)\n"
        )
