"""Realistic Anomaly Augmentation, phases 2 and 3 (OccOoD): place an object painted into a camera
image into the scene's voxel grid. Pure geometry; the files are read and written by
``occ_ingest.augment.run`` (``frame``, ``dataset``).

Frames and units: LiDAR frame (x forward, y left, z up) and camera optical frame (z forward, x right,
y down), metres. Pixels follow OpenCV ((0, 0) is the centre of the top-left pixel). A pseudo-depth
map is any monotone function of the distance (``depth``) or of its inverse (``inverse``: Depth
Anything's relative inverse depth); the *distance* of a pixel is the Euclidean distance from the
camera centre along its ray, d = ||R p + t|| (what the method fits).

Phase 2: LiDAR points of the frame's scan are projected, u = K (R p + t) / [R p + t]_z, and a map
from the original image's pseudo-depth at u to d is fitted (``svr``: scikit-learn ``SVR`` with an
RBF kernel on standardised values; ``scale-shift``: least squares of 1/d as an affine function of the
pseudo inverse depth). It is applied to the edited image's pseudo-depth in the mask, and the pixels
are lifted, p_cam = d K^-1 [u, v, 1] / ||K^-1 [u, v, 1]||, then moved to the LiDAR frame.

Phase 3: the lifted points are voxelized; for each anomaly voxel A the ray from the camera centre C
is marched in voxel units, c_k = C + k (A - C) / ||A - C|| / s (k = 0, 1, ...), and every voxel
round(c_k) whose sample lies more than one step before A is set free, unless it is an anomaly voxel
of the same insertion; the anomaly voxels are set last.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from occ_ingest.augment.lifting import (
    ERODE_PX,
    LIFTINGS,
    Anchor,
    EdgeWidth,
    Lifting,
    LocalCorrection,
    SurfaceFit,
    anchored_surface,
    edge_width,
    solid_distances,
)
from occ_ingest.errors import CalibrationError, InputError
from occ_ingest.grid import VoxelGridSpec

F64 = NDArray[np.float64]
Method = Literal["svr", "scale-shift"]
DepthKind = Literal["depth", "inverse"]
METHODS = ("svr", "scale-shift")
DEPTH_KINDS = ("depth", "inverse")
LOCAL_MARGIN_PX = 60
"""The fit's residual is sampled at LiDAR points up to max(object size, this) pixels around the mask."""
MIN_FIT_POINTS = 30
"""Fewer projected LiDAR points than this (with a valid pseudo-depth) refuse the fit."""
SVR_C = 10.0
SVR_EPSILON = 0.002
"""SVR penalty and tube half-width, in units of the standard deviation of log d (the fit's target)."""


def camera_of_projection(P: NDArray[np.floating], T_cam0_lidar: NDArray[np.floating]) -> tuple[F64, F64]:
    """K (3, 3) and T_cam_lidar (4, 4) of the camera of a KITTI projection P = K [I | t] (3, 4).

    ``T_cam0_lidar`` is calib.txt's ``Tr`` (LiDAR -> camera 0); the camera of P sits at
    t = K^-1 P[:, 3] from camera 0 (the stereo baseline of KITTI's P2/P3; zero for VAA-STU's P0).
    """
    proj = np.asarray(P, dtype=np.float64).reshape(3, 4)
    K = proj[:, :3].copy()
    if not (
        abs(K[1, 0]) < 1e-9 and abs(K[2, 0]) < 1e-9 and abs(K[2, 1]) < 1e-9 and K[0, 0] > 0 and K[1, 1] > 0
    ):
        raise CalibrationError(f"projection {proj.tolist()} is not K [I | t] with an upper triangular K")
    K = K / K[2, 2]
    offset = np.eye(4)
    offset[:3, 3] = np.linalg.solve(proj[:, :3], proj[:, 3])
    return K, offset @ np.asarray(T_cam0_lidar, dtype=np.float64)


def project_points(
    points_lidar: NDArray[np.floating],
    K: NDArray[np.floating],
    T_cam_lidar: NDArray[np.floating],
    size: tuple[int, int],
) -> tuple[NDArray[np.int64], F64]:
    """Pixels and distances of the LiDAR points (N, >=3) that land in an image of ``size`` (w, h).

    Returns (M, 2) int64 pixel (u, v) (rounded) and (M,) distance ||R p + t|| in metres, for the
    points in front of the camera (z > 0.1 m) whose rounded pixel is inside the image.
    """
    pts = np.asarray(points_lidar, dtype=np.float64)[:, :3]
    T = np.asarray(T_cam_lidar, dtype=np.float64)
    cam = pts @ T[:3, :3].T + T[:3, 3]
    front = cam[:, 2] > 0.1
    cam = cam[front & np.all(np.isfinite(cam), axis=1)]
    uvw = cam @ np.asarray(K, dtype=np.float64).T
    uv = np.rint(uvw[:, :2] / uvw[:, 2:3]).astype(np.int64)
    w, h = size
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
    return uv[inside], np.linalg.norm(cam[inside], axis=1)


@dataclass(frozen=True)
class DepthFit:
    """A fitted map pseudo-depth -> distance (metres) and its residuals on the fit points.

    Attributes:
        method: ``svr`` or ``scale-shift``.
        points_used: LiDAR points the map was fitted on.
        abs_rel: mean |d_fit - d| / d on those points; ``median_abs_rel`` their median.
        rmse_m: root mean square of d_fit - d, metres.
        range_m: (min, max) LiDAR distance of the fit points.
    """

    method: str
    points_used: int
    abs_rel: float
    median_abs_rel: float
    rmse_m: float
    range_m: tuple[float, float]
    _model: Any
    _mean: tuple[float, float]
    _std: tuple[float, float]

    def distance(self, pseudo: NDArray[np.floating]) -> F64:
        """Distances (N,) in metres of pseudo-depth values (N,) (already in the fit's kind: see
        :func:`fit_depth`); NaN where the map gives no positive distance."""
        x = np.asarray(pseudo, dtype=np.float64).reshape(-1)
        if self.method == "svr":
            z = (x - self._mean[0]) / self._std[0]
            log_d = self._model.predict(z[:, None]) * self._std[1] + self._mean[1]
            out = np.exp(np.asarray(log_d, dtype=np.float64))
        else:
            a, b = self._model
            inverse = a * x + b
            with np.errstate(divide="ignore"):
                out = np.where(inverse > 0, 1.0 / np.where(inverse > 0, inverse, 1.0), np.nan)
        out[~(out > 0)] = np.nan
        return out


def as_inverse(pseudo: NDArray[np.floating], kind: DepthKind) -> F64:
    """Pseudo inverse depth: the values themselves (``inverse``) or 1 / value (``depth``; 0 -> inf)."""
    x = np.asarray(pseudo, dtype=np.float64)
    if kind == "inverse":
        return x
    with np.errstate(divide="ignore"):
        return 1.0 / x


def fit_depth(
    pseudo: NDArray[np.floating],
    distance: NDArray[np.floating],
    method: Method,
    *,
    samples: int = 2000,
    seed: int = 0,
) -> DepthFit:
    """Fit distance (N,) metres from pseudo inverse depth values (N,) (see :func:`as_inverse`).

    At most ``samples`` of the pairs (chosen at random with ``seed``) are used. ``svr``: RBF
    ``SVR(C=10, epsilon=0.01, gamma="scale")`` from the standardised value to the standardised
    distance. ``scale-shift``: 1/d = a x + b by least squares (a > 0 required). Raises InputError
    when fewer than :data:`MIN_FIT_POINTS` pairs are finite, or the fit is degenerate (constant
    pseudo-depth, a non-increasing inverse map, or non-positive distances on the fit points).
    """
    x = np.asarray(pseudo, dtype=np.float64).reshape(-1)
    d = np.asarray(distance, dtype=np.float64).reshape(-1)
    ok = np.isfinite(x) & np.isfinite(d) & (d > 0)
    x, d = x[ok], d[ok]
    if len(x) < MIN_FIT_POINTS:
        raise InputError(
            f"only {len(x)} LiDAR points project into the image with a valid pseudo-depth "
            f"(at least {MIN_FIT_POINTS} needed for the depth fit)"
        )
    if len(x) > samples:
        pick = np.random.default_rng(seed).choice(len(x), size=samples, replace=False)
        x, d = x[pick], d[pick]
    std_x = float(np.std(x))
    if not std_x > 1e-9 * max(1.0, float(np.max(np.abs(x)))):
        raise InputError("degenerate depth fit: the pseudo-depth is constant at the projected LiDAR points")
    model: Any
    if method == "svr":
        from sklearn.svm import SVR

        # Fitted to log d: the epsilon tube is then a relative error, the same at 5 m and at 50 m.
        log_d = np.log(d)
        mean = (float(np.mean(x)), float(np.mean(log_d)))
        std = (std_x, max(float(np.std(log_d)), 1e-6))
        model = SVR(kernel="rbf", C=SVR_C, epsilon=SVR_EPSILON, gamma="scale")
        model.fit(((x - mean[0]) / std[0])[:, None], (log_d - mean[1]) / std[1])
    elif method == "scale-shift":
        A = np.stack([x, np.ones_like(x)], axis=1)
        (a, b) = np.linalg.lstsq(A, 1.0 / d, rcond=None)[0]
        if not a > 0:
            raise InputError(
                f"degenerate depth fit: scale-shift gives 1/d = {a:.4g} x + {b:.4g}, not increasing in the "
                "pseudo inverse depth (is --depth-kind right?)"
            )
        model, mean, std = (float(a), float(b)), (0.0, 0.0), (1.0, 1.0)
    else:
        raise InputError(f"unknown depth fit method {method!r} (expected one of {', '.join(METHODS)})")
    fit = DepthFit(method, len(x), 0.0, 0.0, 0.0, (float(d.min()), float(d.max())), model, mean, std)
    predicted = fit.distance(x)
    if np.isnan(predicted).mean() > 0.05:
        raise InputError(f"degenerate depth fit: {method} gives no positive distance for most fit points")
    rel = np.abs(predicted - d) / d
    good = np.isfinite(rel)
    return DepthFit(
        method,
        len(x),
        float(np.mean(rel[good])),
        float(np.median(rel[good])),
        float(np.sqrt(np.mean((predicted[good] - d[good]) ** 2))),
        fit.range_m,
        model,
        mean,
        std,
    )


def lift_pixels(
    uv: NDArray[Any],
    distance: NDArray[np.floating],
    K: NDArray[np.floating],
    T_cam_lidar: NDArray[np.floating],
) -> F64:
    """LiDAR-frame points (N, 3) of pixels (N, 2) at Euclidean distances (N,) metres from the camera."""
    pix = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    rays = np.c_[pix, np.ones(len(pix))] @ np.linalg.inv(np.asarray(K, dtype=np.float64)).T
    cam = rays / np.linalg.norm(rays, axis=1, keepdims=True) * np.asarray(distance, dtype=np.float64)[:, None]
    T_lidar_cam = np.linalg.inv(np.asarray(T_cam_lidar, dtype=np.float64))
    return cam @ T_lidar_cam[:3, :3].T + T_lidar_cam[:3, 3]


def voxelize(points: NDArray[np.floating], grid: VoxelGridSpec) -> NDArray[np.int64]:
    """Distinct voxel indices (M, 3) of the points (N, 3) (LiDAR frame) that fall in the grid."""
    index, inside = grid.point_to_index(points)
    return np.unique(index[inside], axis=0).reshape(-1, 3)


def march_free(
    anomaly: NDArray[np.integer],
    camera_lidar: NDArray[np.floating],
    grid: VoxelGridSpec,
    scale: float = 2.0,
    chunk: int = 256,
) -> NDArray[np.int64]:
    """Voxels (F, 3) the camera's rays to the ``anomaly`` voxels (M, 3) pass before them.

    In voxel units (voxel i has its centre at i), from the camera centre C (LiDAR frame, metres) to
    each anomaly voxel centre A: samples c_k = C + k (A - C) / ||A - C|| / ``scale`` for k = 0, 1,
    ... while ||c_k - A|| > 1 / ``scale`` (one step); round(c_k) inside the grid is traversed.
    Anomaly voxels themselves are never returned. ``scale`` s > 0 is the number of samples per
    voxel edge (step 1/s voxel).
    """
    index = np.asarray(anomaly, dtype=np.int64).reshape(-1, 3)
    if not len(index):
        return np.zeros((0, 3), np.int64)
    step = 1.0 / float(scale)
    start = (np.asarray(camera_lidar, dtype=np.float64) - np.asarray(grid.min_corner)) / grid.voxel_size - 0.5
    dims = np.asarray(grid.dims)
    flat_anomaly = np.unique(grid.flat_index(index))
    out: list[NDArray[np.int64]] = []
    for first in range(0, len(index), chunk):
        target = index[first : first + chunk].astype(np.float64)
        ray = target - start
        length = np.linalg.norm(ray, axis=1)
        steps = np.floor((length - 1e-9) / step).astype(np.int64)  # samples k with ||c_k - A|| > step
        k = np.arange(int(steps.max()) if len(steps) else 0)
        live = k[None, :] < steps[:, None]
        unit = ray / np.maximum(length, 1e-12)[:, None]
        samples = start + (k[None, :, None] * step) * unit[:, None, :]
        vox = np.rint(samples[live]).astype(np.int64)
        vox = vox[np.all((vox >= 0) & (vox < dims), axis=1)]
        out.append(np.unique(grid.flat_index(vox)))
    flat = np.unique(np.concatenate(out))
    flat = flat[~np.isin(flat, flat_anomaly)]
    _, ny, nz = grid.dims
    return np.stack([flat // (ny * nz), (flat // nz) % ny, flat % nz], axis=1)


def camera_centre(T_cam_lidar: NDArray[np.floating]) -> F64:
    """Camera centre (3,) in the LiDAR frame, metres."""
    return np.linalg.inv(np.asarray(T_cam_lidar, dtype=np.float64))[:3, 3]


def future_origins(poses_lidar: NDArray[np.floating], frame: int, future: int) -> F64:
    """Sensor origins (K, 3) in the LiDAR frame of ``frame``: the frame's own, then scans
    frame+1 .. frame+future (as ``occ-ingest stu`` uses for ``.invalid``); poses (N, 4, 4) T_k."""
    poses = np.asarray(poses_lidar, dtype=np.float64)
    if not 0 <= frame < len(poses):
        raise InputError(f"frame {frame} has no pose (poses.txt has {len(poses)} rows)")
    window = [frame, *range(frame + 1, min(len(poses), frame + future + 1))]
    T_frame_world = np.linalg.inv(poses[frame])
    return np.stack([(T_frame_world @ poses[s])[:3, 3] for s in window])


@dataclass(frozen=True)
class Alignment:
    """Phase 2 for one object: the mask ``pixels`` (N, 2) (u, v) with a positive aligned
    ``distance`` (N,) metres, the ``fit``, how many LiDAR points project into the image
    (``projected``) and into the mask (``in_mask``), and the fit's residual around the object:
    ``lidar_pixels`` (M, 2) of the projected points near the mask and ``lidar_ratio`` (M,) their
    LiDAR distance over the fitted one (the robust lifting's local correction), and the ``edge``
    width of the mask in the edited pseudo-depth (the robust lifting's erosion)."""

    pixels: NDArray[np.int64]
    distance: F64
    fit: DepthFit
    projected: int
    in_mask: int
    lidar_pixels: NDArray[np.int64] | None = None
    lidar_ratio: F64 | None = None
    edge: EdgeWidth | None = None


@dataclass(frozen=True)
class Placement:
    """An object placed in 3D: ``voxels`` (M, 3) grid indices of the inserted solid,
    ``surface_voxels`` (V, 3) those of its visible surface (the camera's rays end there; the same
    as ``voxels`` for ``per-pixel`` lifting), the mask ``pixels`` (N, 2) (u, v) that were lifted,
    their final ``distance`` (N,) metres and LiDAR-frame surface ``points`` (N, 3), the ``fit``,
    how many LiDAR points project into the image (``projected``) and into the mask (``in_mask``),
    the ``lifting`` used and, for ``robust`` lifting, the ``surface`` model, the ``anchor``, the
    visible ``width_m`` that set the thickness, the ``local`` correction of the depth fit and the
    measured ``edge`` width that set the erosion."""

    voxels: NDArray[np.int64]
    surface_voxels: NDArray[np.int64]
    pixels: NDArray[np.int64]
    distance: F64
    points: F64
    fit: DepthFit
    projected: int
    in_mask: int
    lifting: Lifting = "per-pixel"
    surface: SurfaceFit | None = None
    anchor: Anchor | None = None
    width_m: float | None = None
    local: LocalCorrection | None = None
    edge: EdgeWidth | None = None


def align_object(
    scan: NDArray[np.floating],
    K: NDArray[np.floating],
    T_cam_lidar: NDArray[np.floating],
    mask: NDArray[np.bool_],
    depth: NDArray[np.floating],
    depth_edited: NDArray[np.floating],
    *,
    kind: DepthKind = "inverse",
    method: Method = "svr",
    samples: int = 2000,
    seed: int = 0,
    names: tuple[str, str, str] = ("mask", "depth", "edited depth"),
) -> Alignment:
    """Phase 2: fit on ``depth`` at the projected ``scan`` points (N, >=3, LiDAR frame), apply to
    ``depth_edited`` in ``mask`` (all (H, W)).

    Raises InputError, naming ``names`` (mask, depth, edited depth: e.g. their files), for an empty
    mask, too few projected points, a mask no LiDAR point falls in, zero depth in the mask
    (``kind="depth"``) or a degenerate fit.
    """
    mask = np.asarray(mask, dtype=bool)
    h, w = mask.shape
    rows, cols = np.nonzero(mask)
    if not len(rows):
        raise InputError(f"{names[0]}: the mask is empty (no non-zero pixel)")
    if kind == "depth" and not np.all(np.asarray(depth_edited)[rows, cols] > 0):
        raise InputError(f"{names[2]}: zero depth inside the mask")
    uv, dist = project_points(scan, K, T_cam_lidar, (w, h))
    if len(uv) < MIN_FIT_POINTS:
        raise InputError(
            f"{names[1]}: only {len(uv)} LiDAR points project into the image (at least {MIN_FIT_POINTS} "
            "needed for the depth fit; are calib.txt and the scan right?)"
        )
    in_mask = int(np.count_nonzero(mask[uv[:, 1], uv[:, 0]]))
    if in_mask == 0:
        raise InputError(f"{names[0]}: the mask touches no LiDAR-covered region of the image")
    pseudo = as_inverse(np.asarray(depth)[uv[:, 1], uv[:, 0]], kind)
    try:
        fit = fit_depth(pseudo, dist, method, samples=samples, seed=seed)
    except InputError as err:
        raise InputError(f"{names[1]}: {err}") from err
    aligned = fit.distance(as_inverse(np.asarray(depth_edited)[rows, cols], kind))
    good = np.isfinite(aligned)
    if good.mean() < 0.95:
        raise InputError(f"{names[2]}: the {method} fit gives no positive distance for most mask pixels")
    margin = max(int(np.ptp(rows)), int(np.ptp(cols)), LOCAL_MARGIN_PX)
    near = (
        (uv[:, 0] >= cols.min() - margin)
        & (uv[:, 0] <= cols.max() + margin)
        & (uv[:, 1] >= rows.min() - margin)
        & (uv[:, 1] <= rows.max() + margin)
    )
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = dist[near] / fit.distance(pseudo[near])
        edge = edge_width(mask, as_inverse(np.asarray(depth_edited), kind))
    return Alignment(np.c_[cols, rows][good], aligned[good], fit, len(uv), in_mask, uv[near], ratio, edge)


def lift_object(
    alignment: Alignment,
    scan: NDArray[np.floating],
    K: NDArray[np.floating],
    T_cam_lidar: NDArray[np.floating],
    mask: NDArray[np.bool_],
    grid: VoxelGridSpec,
    *,
    lifting: Lifting = "robust",
    name: str = "mask",
) -> Placement:
    """Lifting and voxelization of an aligned object. ``per-pixel``: every mask pixel is lifted at
    its own aligned distance (the surface only). ``robust``: the edge-robust surface model, ground
    anchoring against ``scan`` and the thickness fill of :mod:`occ_ingest.augment.lifting`.

    Raises InputError (naming ``name``) for an object outside the grid.
    """
    pixels, distance = alignment.pixels, alignment.distance
    surface = anchor = width = local = edge = None
    if lifting == "robust":
        edge = alignment.edge
        erode = ERODE_PX if edge is None or edge.px is None else edge.px
        surface, anchor, local = anchored_surface(
            scan, mask, pixels, distance, alignment.lidar_pixels, alignment.lidar_ratio, K, T_cam_lidar,
            erode_px=erode,
        )  # fmt: skip
        distance = surface.distance
        keep = distance > 0
        pixels, distance = pixels[keep], distance[keep]
    elif lifting != "per-pixel":
        raise InputError(f"unknown lifting {lifting!r} (expected one of {', '.join(LIFTINGS)})")
    points = lift_pixels(pixels, distance, K, T_cam_lidar)
    surface_voxels = voxelize(points, grid)
    if not len(surface_voxels):
        raise InputError(f"{name}: the object lies outside the voxel grid (no lifted point in it)")
    voxels = surface_voxels
    if lifting == "robust":
        fill_pixels, fill_distance, width = solid_distances(pixels, distance, K, grid.voxel_size / 2)
        behind = voxelize(lift_pixels(fill_pixels, fill_distance, K, T_cam_lidar), grid)
        voxels = np.unique(np.concatenate([surface_voxels, behind]), axis=0)
    return Placement(
        voxels,
        surface_voxels,
        pixels,
        distance,
        points,
        alignment.fit,
        alignment.projected,
        alignment.in_mask,
        lifting,
        surface,
        anchor,
        width,
        local,
        edge,
    )


def place_object(
    scan: NDArray[np.floating],
    K: NDArray[np.floating],
    T_cam_lidar: NDArray[np.floating],
    mask: NDArray[np.bool_],
    depth: NDArray[np.floating],
    depth_edited: NDArray[np.floating],
    grid: VoxelGridSpec,
    *,
    kind: DepthKind = "inverse",
    method: Method = "svr",
    samples: int = 2000,
    seed: int = 0,
    lifting: Lifting = "robust",
    names: tuple[str, str, str] = ("mask", "depth", "edited depth"),
) -> Placement:
    """Phase 2 (:func:`align_object`), lifting and voxelization (:func:`lift_object`) of one object:
    ``scan`` (N, >=3) LiDAR frame; ``mask``, ``depth``, ``depth_edited`` (H, W). Raises InputError
    as those two do."""
    alignment = align_object(
        scan, K, T_cam_lidar, mask, depth, depth_edited,
        kind=kind, method=method, samples=samples, seed=seed, names=names,
    )  # fmt: skip
    return lift_object(alignment, scan, K, T_cam_lidar, mask, grid, lifting=lifting, name=names[0])
