"""Colours for looking at grids: class palettes, height colours, the anomaly colour and the
blue-to-red score map shared by the Rerun viewer and the offline renderer (pure numpy, RGB uint8)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from occ_ingest.kernel.labelmap import IGNORE_LABEL, LabelMap

# Blue (low) to red (high) through pale yellow: the OccOoD figures' convention for anomaly scores.
_SCORE_ANCHORS = np.array(
    [
        (49, 54, 149),
        (69, 117, 180),
        (116, 173, 209),
        (224, 243, 248),
        (254, 224, 144),
        (244, 109, 67),
        (165, 0, 38),
    ],
    dtype=np.float64,
)
# Dark blue -> teal -> pale green: heights of "inlier"/ignored voxels; no red, so anomalies stand out.
_HEIGHT_ANCHORS = np.array([(45, 55, 110), (50, 120, 150), (90, 175, 140), (205, 225, 150)], dtype=np.float64)
ANOMALY_CANDIDATES = ((255, 30, 30), (255, 0, 255), (0, 255, 255))
MIN_COLOR_DISTANCE = 120
"""An anomaly colour must differ from every other class colour by this much (sum of |dR|+|dG|+|dB|)."""


def _ramp(anchors: NDArray[np.float64], t: NDArray[np.floating]) -> NDArray[np.uint8]:
    x = np.clip(np.asarray(t, dtype=np.float64), 0.0, 1.0) * (len(anchors) - 1)
    grid = np.arange(len(anchors))
    out = np.stack([np.interp(x, grid, anchors[:, c]) for c in range(3)], axis=-1)
    return np.rint(out).astype(np.uint8)


def score_colors(score: NDArray[np.floating], lo: float, hi: float) -> NDArray[np.uint8]:
    """(..., 3) RGB of scores on the blue-to-red map; ``lo`` -> blue, ``hi`` -> red (clipped)."""
    span = hi - lo if hi > lo else 1.0
    return _ramp(_SCORE_ANCHORS, (np.asarray(score, dtype=np.float64) - lo) / span)


def height_colors(z_index: NDArray[np.integer], n_z: int) -> NDArray[np.uint8]:
    """(..., 3) RGB of voxel layers 0..n_z-1 (bottom dark blue, top pale green)."""
    return _ramp(_HEIGHT_ANCHORS, np.asarray(z_index, dtype=np.float64) / max(n_z - 1, 1))


def display_colors(label_map: LabelMap) -> dict[int, tuple[int, int, int]]:
    """Class id -> RGB for display: the map's colours, with near-black lifted so it shows on black."""
    out = {}
    for cls, rgb in label_map.class_colors_rgb().items():
        out[cls] = (110, 110, 110) if max(rgb) < 40 else rgb
    out[IGNORE_LABEL] = (165, 165, 165)
    return out


def anomaly_color(label_map: LabelMap) -> tuple[int, int, int]:
    """A bright colour no non-anomaly class of ``label_map`` (nor the height ramp) comes close to."""
    others = [rgb for cls, rgb in display_colors(label_map).items() if cls not in label_map.anomaly_classes]
    others += [(int(r), int(g), int(b)) for r, g, b in _HEIGHT_ANCHORS]
    for cand in ANOMALY_CANDIDATES:
        if all(
            sum(abs(a - b) for a, b in zip(cand, rgb, strict=True)) >= MIN_COLOR_DISTANCE for rgb in others
        ):
            return cand
    return ANOMALY_CANDIDATES[0]


def _fallback_color(cid: int) -> tuple[int, int, int]:
    """A muted colour of its own for a class id the label map has no colour for (golden-ratio hues)."""
    import colorsys

    r, g, b = colorsys.hsv_to_rgb((cid * 0.618034) % 1.0, 0.5, 0.85)
    return round(r * 255), round(g * 255), round(b * 255)


def class_palette(label_map: LabelMap) -> NDArray[np.uint8]:
    """(256, 3) RGB per class id: display colours (others of their own), anomaly classes in
    :func:`anomaly_color`."""
    palette = np.array([_fallback_color(c) for c in range(256)], dtype=np.uint8)
    for cid, rgb in display_colors(label_map).items():
        if 0 <= cid < 256:
            palette[cid] = rgb
    palette[list(label_map.anomaly_classes)] = anomaly_color(label_map)
    return palette


def plain_classes(label_map: LabelMap) -> list[int]:
    """The classes that say nothing about a voxel: 255 'ignored' and the map's 'inlier' class."""
    return [IGNORE_LABEL, *(c for c, name in label_map.class_names().items() if name == "inlier")]


def mostly_plain(classes: NDArray[np.integer], label_map: LabelMap) -> bool:
    """True when most occupied (non-zero) entries are :func:`plain_classes` (STU/OccOoD maps)."""
    cls = np.asarray(classes)
    occupied = np.count_nonzero(cls)
    return bool(occupied > 0 and np.count_nonzero(np.isin(cls, plain_classes(label_map))) * 2 > occupied)


def class_height_table(label_map: LabelMap, n_z: int) -> NDArray[np.uint8]:
    """(256, n_z, 3) RGB of class c in layer z as :func:`voxel_colors` gives it with ``by_height``:
    the height colour of the layer for the plain classes, :func:`class_palette` for the others
    (look up many voxels at once; build it once per label map)."""
    table = np.repeat(class_palette(label_map)[:, None, :], n_z, axis=1)
    plain = [c for c in plain_classes(label_map) if 0 <= c < 256]
    table[plain] = height_colors(np.arange(n_z), n_z)
    return table


def voxel_colors(
    classes: NDArray[np.integer],
    z_index: NDArray[np.integer],
    n_z: int,
    label_map: LabelMap,
    *,
    by_height: bool,
) -> NDArray[np.uint8]:
    """(..., 3) RGB of voxels' classes (:func:`class_palette`); with ``by_height`` the plain
    (ignored / inlier) voxels take the height colour of their layer ``z_index`` instead."""
    cls = np.asarray(classes).astype(np.uint8, copy=False)
    if not by_height:
        return class_palette(label_map)[cls]
    return class_height_table(label_map, n_z)[cls, np.broadcast_to(z_index, cls.shape)]


def grid_colors(classes: NDArray[np.integer], label_map: LabelMap) -> NDArray[np.uint8]:
    """(X, Y, Z, 3) RGB of a class grid, by height when :func:`mostly_plain`."""
    cls = np.asarray(classes)
    z = np.arange(cls.shape[2])
    return voxel_colors(cls, z, cls.shape[2], label_map, by_height=mostly_plain(cls, label_map))
