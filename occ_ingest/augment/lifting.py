"""Edge-robust, ground-anchored lifting of a painted object (``occ-ingest augment --lifting robust``).

Monocular depth networks smear depth across object boundaries by a few pixels ("flying pixels"):
a mask's border pixels get depths between the object and the background far behind it. Lifted one
by one they give the object a tail metres long. Here no border pixel places a voxel on its own:

0. Local correction. The global depth fit leaves a low-frequency error that varies across the
   image (at the object's bottom it is small: the road at the object's distance is seen in the
   same rows, and the fit learnt it there; at its top it is not). The ratio LiDAR distance /
   fitted distance at the projected LiDAR points around the mask (up to max(object size,
   ``LOCAL_MARGIN_PX``) pixels from it, in the original image) is fitted as a plane of
   log(ratio) over (u, v) by Tukey IRLS (outliers: parallax, object edges) and multiplies the
   mask pixels' aligned distances (by at most 20 %).
1. Edge width and surface model. How many of the mask's border pixels are mixed with the
   background is measured on the edited pseudo-depth (:func:`edge_width`): along the outward
   normal of every border pixel (the four image axes) the profile of the pseudo inverse depth
   from :data:`EDGE_PROBE_PX` pixels inside to as many outside is normalised to the fraction f of
   the jump between its two ends (0 deep inside, 1 outside; profiles whose ends differ by less
   than :data:`EDGE_JUMP` carry no edge: the object's foot on the road); the edge width is the
   number of consecutive border pixels, from the mask's edge inwards, whose median fraction over
   all profiles exceeds :data:`MIXED_FRACTION`. A sharp edge (rendered or LiDAR-completed depth)
   measures 0, a network that blurs over a (2k + 1) px window k. The mask is eroded by that width
   (:data:`ERODE_PX` when fewer than :data:`MIN_EDGE_PROFILES` profiles cross an edge; fewer steps
   when the object is too small to keep :data:`MIN_INTERIOR_PX` pixels), so on sharp depth no
   pixel loses its own distance (a box's top seen at a grazing angle, a few pixels high, stays).
   Every mask pixel gets a local plane of the
   aligned distance d over the image coordinates, d = a + b u + c v, fitted by least squares to
   the interior pixels within :data:`WINDOW_PX` pixels of it (box-filtered moments, so the whole
   mask costs a few image filters): the interior pixels' own distances, never the border's
   (flying pixels), so a local plane follows a box's faces and a sphere's curvature where one
   global plane or quadric does not. Interior pixels keep their own distance; a border pixel
   keeps its own unless it is more than max(:data:`OWN_SIGMAS` robust sigmas (1.4826 MAD of the
   interior residuals), :data:`MIN_JUMP_M`) off its plane; then it takes the plane's. A flying
   pixel, mixed with a background metres behind, is far off; a pixel mixed with the road just
   below the object is not (measured: docs, "Augmentation under monocular depth").
2. Ground anchoring. The road around the object is fitted from the frame's LiDAR points: points
   within :data:`GROUND_RADIUS_M` (horizontally) of the mask's bottom edge lifted with the model
   and lower than :data:`GROUND_BAND_M` above it, a quadratic surface z = f(x, y) by RANSAC
   (scikit-learn, residual threshold :data:`GROUND_RESIDUAL_M`). The mask's bottom edge pixels
   (the pixel below is outside the mask) are cast through their lower pixel edge (v + 1/2) to that
   surface. The contact pixels are those whose contact scale, (distance to the road) / (model
   distance), is within :data:`CONTACT_MARGIN` of its 5th percentile (for a box the whole bottom
   edge, for a sphere the pixels around its lowest point). The object's scale is the median over
   the contact pixels of (distance to the road) / (the pixel's own aligned distance, extrapolated
   half a row down to the lower pixel edge with the object's median relative slope between the
   contact row and the row above, at most :data:`MAX_CONTACT_SLOPE`: a sphere's underside leans
   towards the camera, so its pixel centres are nearer than the contact by 0.2-0.4 %; a vertical
   face has no slope): where an object stands on the road, depth is continuous across its bottom
   edge, so even smeared pixels are right there, and the ratio removes the depth fit's
   low-frequency error at the object.
   All model distances are multiplied by it. An object whose scale is off by more than
   :data:`ANCHOR_TOLERANCE` (flying, or its contact hidden), or without enough ground points or
   bottom pixels, keeps the depth fit's scale ("depth-fit" path, with the reason).
   The contact's scale has its own uncertainty (:func:`_contact_sigma`: the contact row's
   quantisation, the object ending anywhere between two pixel centres, 0.1-0.2 % at 10-20 m; the
   road fit's prediction error; the contact pixels' spread; the half-row extrapolation, exact for a
   plane, off by up to its size on a curved underside). :func:`anchored_surface` measures it
   first against the depth fit as it is: where the two agree within :data:`AGREE_SIGMAS` of
   that uncertainty, the contact cannot tell the fit wrong and the fit is kept untouched (steps
   0 and 2 not applied; on sharp depth the surface is then the per-pixel lifting's, voxel for
   voxel); where they disagree the fit is wrong at the object and steps 0 and 2 fix it. The depth fit's own
   uncertainty at the object (:attr:`LocalCorrection.sigma`) is recorded beside it.
3. Thickness. The visible surface is one side of a solid: each pixel's ray is filled from its
   distance d to the mirror image of the surface about the plane at d_near + w / 2, i.e. to
   2 (d_near + w / 2) - d (never beyond :data:`THICKNESS_CAP_M`), where d_near is the 2nd
   percentile of the distances and w the object's visible width (horizontal extent across the
   viewing direction, 1st-99th percentile, capped at :data:`THICKNESS_CAP_M`). A sphere gets its
   chords back, a box seen on a corner its far corner.

Frames and units as in :mod:`occ_ingest.augment.placement`: LiDAR frame (x forward, y left, z up),
camera optical frame, metres; pixels (u, v) with (0, 0) the centre of the top-left pixel.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]
Lifting = Literal["robust", "per-pixel"]
LIFTINGS = ("robust", "per-pixel")
ERODE_PX = 4
"""Interior erosion when the edge width cannot be measured: more than the 1-3 px monocular
networks smear across object edges."""
EDGE_PROBE_PX = 6
"""Edge profiles reach this many pixels inside and outside the mask (edge widths up to 4 px)."""
EDGE_JUMP = 0.05
"""A profile crosses a depth edge when its ends differ by more than 5 % in pseudo inverse depth."""
MIXED_FRACTION = 0.1
"""A border pixel whose median profile carries more than 10 % of the edge's jump is mixed."""
MIN_EDGE_PROFILES = 10
MIN_INTERIOR_PX = 30
MIN_LOCAL_POINTS = 30
TUKEY_C = 4.685
MAX_LOCAL_LOG = float(np.log(1.2))
"""The local correction never moves a pixel by more than 20 %."""
WINDOW_PX = 10
"""Half-size of the square window of interior pixels a pixel's local plane is fitted on."""
OWN_SIGMAS = 4.0
MIN_JUMP_M = 0.2
"""Pixels farther from their local plane than OWN_SIGMAS robust sigmas and this (one voxel) are
flying pixels or discontinuities: they take the plane's distance."""
GROUND_RADIUS_M = 2.5
GROUND_BAND_M = 0.5
GROUND_RESIDUAL_M = 0.04
MIN_GROUND_POINTS = 30
MIN_CONTACT_PX = 3
CONTACT_MARGIN = 0.01
ANCHOR_TOLERANCE = 0.10
THICKNESS_CAP_M = 2.0
MAX_CONTACT_SLOPE = 0.02
AGREE_SIGMAS = 2.0
"""The depth fit is kept when the road contact's scale is within this many combined sigmas of it."""


@dataclass(frozen=True)
class SurfaceFit:
    """The robust surface of the visible object: ``distance`` (N,) metres of every mask pixel (its
    own, or its local plane's where it is off that plane), ``interior_px`` pixels after eroding by
    ``erode_px``, ``outliers_px`` pixels that took their plane's distance, ``sigma_m`` the robust
    sigma of the interior residuals."""

    distance: F64
    interior_px: int
    erode_px: int
    outliers_px: int
    sigma_m: float


@dataclass(frozen=True)
class Anchor:
    """How the object's depth scale was fixed: ``path`` ``ground`` or ``depth-fit``; ``scale`` the
    factor applied to the model distances (1 on the fallback); ``reason`` why the fallback was
    taken (None on the ground path); ``contact_px`` contact pixels, ``ground_points`` LiDAR points
    of the local road fit and ``ground_inliers`` its RANSAC inliers; ``measured_scale`` the contact
    scale found even when it was refused (None if none was measured); ``scale_sigma`` its relative
    uncertainty (contact row quantisation, road fit, contact pixels' spread) and ``fit_sigma`` the
    depth fit's at the object (:class:`LocalCorrection`), None where not measured."""

    path: Literal["ground", "depth-fit"]
    scale: float
    reason: str | None
    contact_px: int
    ground_points: int
    ground_inliers: int
    measured_scale: float | None
    scale_sigma: float | None = None
    fit_sigma: float | None = None


def unit_rays(pixels: NDArray[Any], K: NDArray[np.floating]) -> F64:
    """Unit viewing rays (N, 3), camera optical frame, of pixels (N, 2) (u, v)."""
    pix = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
    rays = np.c_[pix, np.ones(len(pix))] @ np.linalg.inv(np.asarray(K, dtype=np.float64)).T
    return rays / np.linalg.norm(rays, axis=1, keepdims=True)


@dataclass(frozen=True)
class EdgeWidth:
    """How far the depth edge around a mask is smeared into it: ``px`` mixed border pixels (None:
    unmeasured, fewer than :data:`MIN_EDGE_PROFILES` profiles cross an edge), ``profiles`` the
    profiles that do, ``fraction`` the median fraction of the jump at the border pixels 0, 1, ...
    (0: the mask's outermost pixel) up to :data:`EDGE_PROBE_PX` inside."""

    px: int | None
    profiles: int
    fraction: tuple[float, ...]


def edge_width(
    mask: NDArray[np.bool_], pseudo_inverse: NDArray[np.floating], *, probe_px: int = EDGE_PROBE_PX
) -> EdgeWidth:
    """Step 1 of the module docs: the edge width of ``mask`` (H, W) in the pseudo inverse depth
    (H, W) (any affine function of 1 / distance, NaN allowed) of the image the mask is drawn on."""
    mask = np.asarray(mask, dtype=bool)
    values = np.asarray(pseudo_inverse, dtype=np.float64)
    h, w = mask.shape
    offsets = np.arange(-probe_px, probe_px + 1)
    profiles = []
    rows, cols = np.nonzero(mask)
    for du, dv in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        u = cols[:, None] + offsets[None, :] * du
        v = rows[:, None] + offsets[None, :] * dv
        inside = np.all((u >= 0) & (u < w) & (v >= 0) & (v < h), axis=1)
        u, v = u[inside], v[inside]
        # A border pixel (its neighbour outward is outside) with probe_px mask pixels behind it.
        border = ~mask[v[:, probe_px + 1], u[:, probe_px + 1]] & np.all(
            mask[v[:, : probe_px + 1], u[:, : probe_px + 1]], axis=1
        )
        profiles.append(values[v[border], u[border]])
    profile = np.concatenate(profiles)
    deep = np.median(profile[:, :2], axis=1)
    jump = np.median(profile[:, -2:], axis=1) - deep
    edge = (
        np.isfinite(jump) & np.all(np.isfinite(profile), axis=1) & (np.abs(jump) > EDGE_JUMP * np.abs(deep))
    )
    if edge.sum() < MIN_EDGE_PROFILES:
        return EdgeWidth(None, int(edge.sum()), ())
    fraction = (profile[edge] - deep[edge, None]) / jump[edge, None]
    median = np.median(fraction[:, : probe_px + 1], axis=0)[::-1]  # border pixel 0 (outermost), 1, ...
    mixed = 0  # the two deepest pixels are the reference: at most probe_px - 2 can be mixed
    while mixed < probe_px - 2 and median[mixed] > MIXED_FRACTION:
        mixed += 1
    return EdgeWidth(mixed, int(edge.sum()), tuple(round(float(f), 3) for f in median))


def interior(mask: NDArray[np.bool_], erode_px: int = ERODE_PX) -> tuple[NDArray[np.bool_], int]:
    """The mask (H, W) eroded by ``erode_px`` pixels (3 x 3 steps), or by fewer while fewer than
    max(:data:`MIN_INTERIOR_PX`, 10 % of the mask) pixels would remain; returns it and the steps used."""
    import cv2

    mask8 = np.asarray(mask, dtype=np.uint8)
    need = max(MIN_INTERIOR_PX, 0.1 * int(mask8.sum()))
    for steps in range(erode_px, 0, -1):
        inner = cv2.erode(mask8, np.ones((3, 3), np.uint8), iterations=steps) > 0
        if inner.sum() >= need:
            return inner, steps
    return np.asarray(mask, dtype=bool), 0


@dataclass(frozen=True)
class LocalCorrection:
    """The depth fit's low-frequency error around the object, from the LiDAR points near it:
    ``factor`` (N,) multiplying the mask pixels' aligned distances, ``points`` used (0: none, the
    factor is 1), ``gradient`` (per 100 px in u and v) and ``centre`` factor at the mask's centre;
    ``sigma`` the relative uncertainty of the corrected fit at the object: the part of the residual
    spread that is smooth over the image (total minus the pixel-to-pixel part, from nearest-neighbour
    differences) plus the centre's standard error (None without points); ``applied`` False where
    the depth fit was kept as it is (:func:`anchored_surface`)."""

    factor: F64
    points: int
    centre: float
    gradient: tuple[float, float]
    sigma: float | None = None
    applied: bool = True


def local_correction(
    pixels: NDArray[np.integer],
    lidar_pixels: NDArray[np.integer] | None,
    lidar_ratio: NDArray[np.floating] | None,
    *,
    iterations: int = 10,
) -> LocalCorrection:
    """Step 0 of the module docs: log(LiDAR / fitted distance) at the LiDAR points around the mask
    as a plane over (u, v) (Tukey IRLS), evaluated at the mask ``pixels`` (N, 2); factor 1 with
    fewer than :data:`MIN_LOCAL_POINTS` points."""
    pix = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
    ones = np.ones(len(pix))
    if lidar_pixels is None or lidar_ratio is None:
        return LocalCorrection(ones, 0, 1.0, (0.0, 0.0))
    ratio = np.asarray(lidar_ratio, dtype=np.float64)
    ok = np.isfinite(ratio) & (ratio > 0)
    if ok.sum() < MIN_LOCAL_POINTS:
        return LocalCorrection(ones, 0, 1.0, (0.0, 0.0))
    centre = pix.mean(axis=0)
    uv = (np.asarray(lidar_pixels, dtype=np.float64)[ok] - centre) / 100.0
    target = np.log(ratio[ok])
    A = np.c_[np.ones(len(uv)), uv]
    weight = np.ones(len(target))
    coef = np.zeros(3)
    for _ in range(iterations):
        coef = np.linalg.lstsq(A * weight[:, None], target * weight, rcond=None)[0]
        residual = target - A @ coef
        sigma = float(1.4826 * np.median(np.abs(residual))) + 1e-9
        scaled = residual / (TUKEY_C * sigma)
        weight = np.where(np.abs(scaled) < 1, (1 - scaled**2) ** 2, 0.0)
    coef[0] = np.clip(coef[0], -MAX_LOCAL_LOG, MAX_LOCAL_LOG)
    log_factor = np.clip(np.c_[ones, (pix - centre) / 100.0] @ coef, -MAX_LOCAL_LOG, MAX_LOCAL_LOG)
    return LocalCorrection(
        np.exp(log_factor),
        int(ok.sum()),
        float(np.exp(coef[0])),
        (float(coef[1]), float(coef[2])),
        _fit_sigma(uv[weight > 0], residual[weight > 0]),
    )


def _fit_sigma(uv: F64, residual: F64) -> float | None:
    """Relative uncertainty of the locally corrected depth fit at the object from its log
    residuals (K,) at the inlier LiDAR points ``uv`` (K, 2): sqrt(smooth^2 + total^2 / K), the
    smooth part being what of the total (1.4826 MAD) variance the nearest-neighbour differences
    (the pixel-to-pixel noise, twice its variance) do not explain."""
    from scipy.spatial import cKDTree

    if len(residual) < MIN_LOCAL_POINTS:
        return None
    total = (1.4826 * float(np.median(np.abs(residual - np.median(residual))))) ** 2
    _, nearest = cKDTree(uv).query(uv, k=2)
    diff = residual - residual[nearest[:, 1]]
    noise = (1.4826 * float(np.median(np.abs(diff)))) ** 2 / 2
    return float(np.sqrt(max(total - noise, 0.0) + total / len(residual)))


def _box_sums(values: F64, radius: int) -> F64:
    import cv2

    size = 2 * radius + 1
    return np.asarray(
        cv2.boxFilter(values, -1, (size, size), normalize=False, borderType=cv2.BORDER_CONSTANT), np.float64
    )


def fit_surface(
    mask: NDArray[np.bool_],
    pixels: NDArray[np.integer],
    distance: NDArray[np.floating],
    *,
    erode_px: int = ERODE_PX,
    window_px: int = WINDOW_PX,
    min_jump_m: float = MIN_JUMP_M,
) -> SurfaceFit:
    """Step 1 of the module docs: the distance (N,) metres of every mask pixel (N, 2) (u, v) from
    the aligned per-pixel ``distance`` (N,) (NaN allowed) of the interior pixels."""
    pix = np.asarray(pixels, dtype=np.int64).reshape(-1, 2)
    d = np.asarray(distance, dtype=np.float64)
    inner, steps = interior(mask, erode_px)
    use = inner[pix[:, 1], pix[:, 0]] & np.isfinite(d)
    if not use.any():
        use = np.isfinite(d)
    # The mask's bounding box (plus the window) as a small image: box sums of the plane moments.
    low = np.maximum(pix.min(axis=0) - window_px - 1, 0)
    local = pix - low
    w, h = local.max(axis=0) + window_px + 2
    col, row = local[:, 0].astype(np.float64), local[:, 1].astype(np.float64)
    ox, oy = float(col.mean()), float(row.mean())
    x, y = col - ox, row - oy
    terms = {"1": np.ones(len(d)), "x": x, "y": y, "xx": x * x, "xy": x * y, "yy": y * y}
    terms |= {"d": np.nan_to_num(d), "xd": x * np.nan_to_num(d), "yd": y * np.nan_to_num(d)}
    sums = {}
    for name, value in terms.items():
        image = np.zeros((h, w), np.float64)
        image[local[use, 1], local[use, 0]] = value[use]
        sums[name] = _box_sums(image, window_px)[local[:, 1], local[:, 0]]
    A = np.stack(
        [
            np.stack([sums["1"], sums["x"], sums["y"]], -1),
            np.stack([sums["x"], sums["xx"], sums["xy"]], -1),
            np.stack([sums["y"], sums["xy"], sums["yy"]], -1),
        ],
        axis=1,
    )
    b = np.stack([sums["d"], sums["xd"], sums["yd"]], -1)
    count = sums["1"]
    # Conditioned windows get their local plane; thin or empty ones the mean, then the nearest.
    well = (count >= 6) & (np.abs(np.linalg.det(A)) > 1e-6 * np.maximum(count, 1.0) ** 3)
    plane = np.full(len(d), np.nan)
    if well.any():
        coef = np.linalg.solve(A[well], b[well][:, :, None])[:, :, 0]
        plane[well] = coef[:, 0] + coef[:, 1] * x[well] + coef[:, 2] * y[well]
    thin = ~well & (count > 0)
    plane[thin] = sums["d"][thin] / count[thin]
    empty = ~np.isfinite(plane)
    if empty.any():
        known = np.flatnonzero(~empty)
        nearest = np.argmin(
            (col[empty, None] - col[None, known]) ** 2 + (row[empty, None] - row[None, known]) ** 2, axis=1
        )
        plane[empty] = plane[known[nearest]]
    residual = d[use] - plane[use]
    sigma = float(1.4826 * np.median(np.abs(residual))) if len(residual) else 0.0
    own = np.isfinite(d) & ((np.abs(d - plane) <= max(OWN_SIGMAS * sigma, min_jump_m)) | use)
    out = plane.copy()
    out[own] = d[own]
    return SurfaceFit(out, int(use.sum()), steps, int(len(d) - own.sum()), sigma)


def _ground_model(points: F64, origin: F64) -> tuple[object, int]:
    from sklearn.linear_model import LinearRegression, RANSACRegressor
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import PolynomialFeatures

    model = RANSACRegressor(
        make_pipeline(PolynomialFeatures(2), LinearRegression()),
        min_samples=12,
        residual_threshold=GROUND_RESIDUAL_M,
        max_trials=100,
        random_state=0,
    )
    model.fit(points[:, :2] - origin, points[:, 2])
    return model, int(np.count_nonzero(model.inlier_mask_))


def ground_anchor(
    scan: NDArray[np.floating],
    mask: NDArray[np.bool_],
    pixels: NDArray[np.integer],
    model_distance: NDArray[np.floating],
    measured_distance: NDArray[np.floating],
    K: NDArray[np.floating],
    T_cam_lidar: NDArray[np.floating],
) -> Anchor:
    """Step 2 of the module docs for the mask pixels (N, 2) with their model and aligned per-pixel
    distances (N,) metres, against the frame's LiDAR points ``scan`` (M, >=3): the contact's
    scale and its uncertainty (path ``ground``), or the fallback (``depth-fit``)."""
    pix = np.asarray(pixels, dtype=np.int64).reshape(-1, 2)
    model_d = np.asarray(model_distance, dtype=np.float64)
    measured = np.asarray(measured_distance, dtype=np.float64)
    mask = np.asarray(mask, dtype=bool)
    edge = np.zeros_like(mask)
    edge[:-1] = mask[:-1] & ~mask[1:]
    bottom = edge[pix[:, 1], pix[:, 0]] & np.isfinite(model_d) & np.isfinite(measured)

    def fallback(
        reason: str, points: int = 0, inliers: int = 0, scale: float | None = None, sigma: float | None = None
    ) -> Anchor:
        return Anchor("depth-fit", 1.0, reason, 0, points, inliers, scale, sigma)

    if bottom.sum() < MIN_CONTACT_PX:
        return fallback("no bottom edge in the image (the mask touches the image's lower border)")
    T_lidar_cam = np.linalg.inv(np.asarray(T_cam_lidar, dtype=np.float64))
    centre_cam = T_lidar_cam[:3, 3]
    rays = unit_rays(pix[bottom] + np.array([0.0, 0.5]), K) @ T_lidar_cam[:3, :3].T
    feet = centre_cam + rays * model_d[bottom][:, None]
    origin = np.median(feet, axis=0)
    reach = GROUND_RADIUS_M + float(np.ptp(feet[:, :2], axis=0).max()) / 2
    points = np.asarray(scan, dtype=np.float64)[:, :3]
    near = (np.linalg.norm(points[:, :2] - origin[:2], axis=1) < reach) & (
        points[:, 2] < origin[2] + GROUND_BAND_M
    )  # below the foot (a flying object's foot is high above the road) but not the object's top
    n_near = int(near.sum())
    if n_near < MIN_GROUND_POINTS:
        return fallback(
            f"{n_near} LiDAR points on the ground around the object (< {MIN_GROUND_POINTS})", n_near
        )
    road, inliers = _ground_model(points[near], origin[:2])
    if inliers < MIN_GROUND_POINTS:
        return fallback(f"no road surface around the object ({inliers} RANSAC inliers)", n_near, inliers)
    # Each bottom ray sampled at 0.05 % steps of its model distance; the first sample below the road.
    factors = np.arange(0.5, 1.5, 0.0005)
    samples = centre_cam + (factors[None, :, None] * model_d[bottom][:, None, None]) * rays[:, None, :]
    road_z = road.predict((samples[..., :2] - origin[:2]).reshape(-1, 2)).reshape(samples.shape[:2])  # type: ignore[attr-defined]
    under = samples[..., 2] < road_z
    first = np.argmax(under, axis=1)
    hit = under.any(axis=1) & (first > 0)
    if hit.sum() < MIN_CONTACT_PX:
        return fallback(
            "the bottom edge's rays meet no road within 50 % of the object's distance "
            "(flying, or its contact hidden)",
            n_near,
            inliers,
        )
    ratio = factors[first[hit]]
    contact = ratio <= np.quantile(ratio, 0.05) + CONTACT_MARGIN
    road_distance = ratio[contact] * model_d[bottom][hit][contact]
    own = measured[bottom][hit][contact]
    # The road is met at the pixel's lower edge (v + 1/2), the object's distance is its centre's:
    # the object's surface is extrapolated half a row down with its median slope over the row above.
    image = np.full(mask.shape, np.nan)
    image[pix[:, 1], pix[:, 0]] = measured
    at = pix[bottom][hit][contact]
    above = image[np.maximum(at[:, 1] - 1, 0), at[:, 0]]
    slope = float(np.nanmedian((own - above) / own)) if np.isfinite(above).any() else 0.0
    extrapolation = 0.5 * float(np.clip(slope, -MAX_CONTACT_SLOPE, MAX_CONTACT_SLOPE))
    own = own * (1 + extrapolation)
    per_pixel = road_distance / own
    scale = float(np.median(per_pixel))
    sigma = _contact_sigma(
        at, road_distance, per_pixel, road, points[near], origin[:2], K, T_lidar_cam, extrapolation
    )
    if not abs(np.log(scale)) <= np.log1p(ANCHOR_TOLERANCE):
        return fallback(
            f"the road contact would move the object by a factor {scale:.3f} "
            f"(beyond {1 + ANCHOR_TOLERANCE:g}: flying, or its contact hidden)",
            n_near,
            inliers,
            scale,
            sigma,
        )
    return Anchor("ground", scale, None, int(contact.sum()), n_near, inliers, scale, sigma)


def _contact_sigma(
    contact: NDArray[np.int64],
    road_distance: F64,
    per_pixel: F64,
    road: Any,
    ground: F64,
    origin: F64,
    K: NDArray[np.floating],
    T_lidar_cam: F64,
    extrapolation: float = 0.0,
) -> float:
    """Relative uncertainty of the contact scale from the contact pixels (C, 2), their road
    distances (C,) metres and contact scales (C,), the road model and its LiDAR points (G, 3):
    the contact row's quantisation (the object ends somewhere between the pixel centres v and
    v + 1: uniform over half the relative change of a flat road's distance between those rows,
    over sqrt(distinct contact rows)), the road fit's prediction error (its inliers' robust sigma
    times sqrt(6 / inliers), over the camera's height above the road along the ray) and the
    contact pixels' spread (1.4826 MAD / sqrt(C)) and the half-row ``extrapolation`` of the
    contact pixels' distance (relative; uniform over +- its size), added in quadrature."""
    fall = [-(unit_rays(contact + np.array([0.0, dv]), K) @ T_lidar_cam[:3, :3].T)[:, 2] for dv in (0.0, 1.0)]
    step = float(np.median(np.abs(np.log(fall[1] / fall[0]))))  # a flat road's distance is h / fall
    quantisation = step / 2 / np.sqrt(3) / np.sqrt(len(np.unique(contact[:, 1])))
    inlier = np.asarray(road.inlier_mask_, dtype=bool)
    residual = ground[inlier, 2] - road.predict(ground[inlier, :2] - origin)
    prediction = 1.4826 * float(np.median(np.abs(residual))) * np.sqrt(6 / max(int(inlier.sum()), 1))
    height = float(np.median(road_distance * 0.5 * (fall[0] + fall[1])))
    spread = 1.4826 * float(np.median(np.abs(per_pixel - np.median(per_pixel)))) / np.sqrt(len(per_pixel))
    # The half-row extrapolation is exact for a plane, off by up to its own size on a curved underside.
    shape = abs(extrapolation) / np.sqrt(3)
    return float(np.sqrt(quantisation**2 + (prediction / height) ** 2 + spread**2 + shape**2))


def anchored_surface(
    scan: NDArray[np.floating],
    mask: NDArray[np.bool_],
    pixels: NDArray[np.integer],
    aligned: NDArray[np.floating],
    lidar_pixels: NDArray[np.integer] | None,
    lidar_ratio: NDArray[np.floating] | None,
    K: NDArray[np.floating],
    T_cam_lidar: NDArray[np.floating],
    *,
    erode_px: int = ERODE_PX,
) -> tuple[SurfaceFit, Anchor, LocalCorrection]:
    """Steps 0-2 of the module docs and the choice between the depth fit and the road contact, for
    the mask pixels (N, 2) with their aligned distances (N,) metres; returns the surface (its
    distances at the chosen scale), the anchor and the local correction.

    The contact's scale is first measured against the depth fit as it is. Where they agree within
    :data:`AGREE_SIGMAS` of the contact's own uncertainty (:attr:`Anchor.scale_sigma`), the contact
    cannot tell the fit wrong and the fit is kept untouched (path ``depth-fit``, neither the local
    correction nor the contact applied; keeping it costs at most that many sigmas of scale). Where
    they disagree, the fit is wrong at the object: the local correction is applied and the contact
    fixes the scale (path ``ground``), unless the contact is refused (fallback ``depth-fit``)."""
    local = local_correction(pixels, lidar_pixels, lidar_ratio)
    surface = fit_surface(mask, pixels, aligned, erode_px=erode_px)
    check = ground_anchor(scan, mask, pixels, surface.distance, aligned, K, T_cam_lidar)
    sigma = check.scale_sigma
    if check.path == "ground" and sigma is not None and abs(np.log(check.scale)) <= AGREE_SIGMAS * sigma:
        reason = (
            f"the depth fit agrees with the road contact (scale {check.scale:.4f} +- {sigma:.4f}, "
            f"within {AGREE_SIGMAS:g} sigma): the fit is kept"
        )
        kept = replace(check, path="depth-fit", scale=1.0, reason=reason, fit_sigma=local.sigma)
        return surface, kept, replace(local, factor=np.ones(len(surface.distance)), applied=False)
    corrected = np.asarray(aligned, dtype=np.float64) * local.factor
    surface = fit_surface(mask, pixels, corrected, erode_px=erode_px)
    anchor = replace(
        ground_anchor(scan, mask, pixels, surface.distance, corrected, K, T_cam_lidar), fit_sigma=local.sigma
    )
    return replace(surface, distance=surface.distance * anchor.scale), anchor, local


def solid_distances(
    pixels: NDArray[np.integer], distance: NDArray[np.floating], K: NDArray[np.floating], step: float
) -> tuple[NDArray[np.int64], F64, float]:
    """Step 3 of the module docs: samples filling the solid behind the visible surface, every
    ``step`` metres along each pixel's ray. Returns the pixel (S, 2) and distance (S,) of each
    sample (the surface itself excluded) and the visible width w in metres (capped)."""
    pix = np.asarray(pixels, dtype=np.int64).reshape(-1, 2)
    d = np.asarray(distance, dtype=np.float64)
    rays = unit_rays(pix, K)
    surface = rays * d[:, None]
    view = surface.mean(axis=0)
    across = np.cross(view, [0.0, 1.0, 0.0])  # horizontal (camera y is down), across the view
    across /= max(float(np.linalg.norm(across)), 1e-12)
    extent = surface @ across
    width = min(float(np.quantile(extent, 0.99) - np.quantile(extent, 0.01)), THICKNESS_CAP_M)
    mirror = float(np.quantile(d, 0.02)) + width / 2
    thickness = np.clip(2 * (mirror - d), 0.0, THICKNESS_CAP_M)
    counts = np.floor(thickness / step).astype(np.int64)
    which = np.repeat(np.arange(len(d)), counts)
    offsets = (np.arange(len(which)) - np.repeat(np.cumsum(counts) - counts, counts) + 1) * step
    return pix[which], d[which] + offsets, width
