"""Pictures of voxel grids without a display: voxels as shaded cubes (a numba ray caster), a
bird's-eye view, and the paper-style panel (image | semantic prediction | anomaly score | OoD GT).

The ray caster walks each pixel's ray through the grid (Amanatides-Woo traversal) and colours the
first occupied voxel by the face it enters: top faces full brightness, faces seen along x / y
darker, cube edges darker still. Exact cubes, exact occlusion, no GPU, no OpenGL: open3d 0.20's
OffscreenRenderer fails on this machine ("Failed to load vulkan library"), and this costs well
under a second per picture (bench/bench_render.py).

Frames: grid / LiDAR frame (x forward, y left, z up, metres); cameras look along their +z with
x right and y down (OpenCV). Images are (H, W, 3) uint8 RGB.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import NDArray

from occ_ingest.errors import ConfigError, FormatError
from occ_ingest.grid import SEMANTIC_KITTI_GRID, VoxelGridSpec

FACE_SHADE = (0.70, 0.55, 1.0)
"""Brightness of faces entered along x, y and z (top and bottom)."""
EDGE_SHADE = 0.6
EDGE_WIDTH = 0.07
"""Fraction of a face's width, at each border, drawn as the cube's edge."""
EDGE_MIN_PX = 6.0
"""Edges are drawn only on voxels at least this many pixels wide (far away they only make moire)."""
BACKGROUND = (255, 255, 255)


@dataclass(frozen=True)
class RenderCamera:
    """A pinhole camera in the grid frame: ``position`` and ``look_at`` in metres, ``up`` the world
    direction shown upwards, vertical field of view in degrees, image size in pixels."""

    position: tuple[float, float, float]
    look_at: tuple[float, float, float]
    width: int
    height: int
    fov_y_deg: float = 50.0
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)

    def __post_init__(self) -> None:
        if self.width < 1 or self.height < 1:
            raise ConfigError(f"image size must be positive, got {self.width} x {self.height}")
        if not 1.0 <= self.fov_y_deg <= 170.0:
            raise ConfigError(f"field of view must be in 1..170 degrees, got {self.fov_y_deg}")
        forward = np.subtract(self.look_at, self.position)
        if np.linalg.norm(forward) < 1e-9 or np.linalg.norm(np.cross(forward, self.up)) < 1e-9:
            raise ConfigError("camera must look somewhere not parallel to its up direction")

    @property
    def R_world_cam(self) -> NDArray[np.float64]:
        """(3, 3) rotation whose columns are the camera's x (right), y (down), z (forward) axes."""
        z = np.subtract(self.look_at, self.position).astype(np.float64)
        z /= np.linalg.norm(z)
        x = np.cross(z, self.up)
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        return np.stack([x, y, z], axis=1)

    @property
    def focal_px(self) -> float:
        """Focal length in pixels (square pixels)."""
        return 0.5 * self.height / np.tan(np.radians(self.fov_y_deg) / 2.0)

    def project(self, points: NDArray[np.floating]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(N, 3) grid-frame points -> (N, 2) pixel coordinates (u right, v down) and (N,) depth (m)."""
        cam = (np.asarray(points, dtype=np.float64) - np.asarray(self.position)) @ self.R_world_cam
        f = self.focal_px
        depth = cam[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = np.stack(
                [f * cam[:, 0] / depth + self.width / 2.0, f * cam[:, 1] / depth + self.height / 2.0], axis=1
            )
        return uv, depth


def chase_camera(
    grid: VoxelGridSpec = SEMANTIC_KITTI_GRID, width: int = 960, height: int = 540
) -> RenderCamera:
    """Behind and above the ego vehicle (the grid's y centre), looking forward over the grid."""
    x0, y0, z0 = grid.min_corner
    nx, ny, nz = (n * grid.voxel_size for n in grid.dims)
    y_mid = y0 + ny / 2.0
    return RenderCamera(
        position=(x0 - 0.25 * nx, y_mid, z0 + nz + 0.35 * nx),
        look_at=(x0 + 0.45 * nx, y_mid, z0),
        width=width,
        height=height,
        fov_y_deg=50.0,
    )


@numba.njit(parallel=True, cache=True)
def _raycast(
    occupied: NDArray[np.bool_],
    colors: NDArray[np.uint8],
    origin_vox: NDArray[np.float64],
    R: NDArray[np.float64],
    focal: float,
    width: int,
    height: int,
    face_shade: NDArray[np.float64],
    edge_shade: float,
    edge_width: float,
    edge_min_px: float,
    background: NDArray[np.uint8],
) -> NDArray[np.uint8]:
    nx, ny, nz = occupied.shape
    dims = np.array([nx, ny, nz], dtype=np.float64)
    image = np.empty((height, width, 3), dtype=np.uint8)
    for v in numba.prange(height):
        for u in range(width):
            image[v, u, 0] = background[0]
            image[v, u, 1] = background[1]
            image[v, u, 2] = background[2]
            dc0 = (u + 0.5 - width / 2.0) / focal
            dc1 = (v + 0.5 - height / 2.0) / focal
            d = np.empty(3)
            for a in range(3):
                d[a] = R[a, 0] * dc0 + R[a, 1] * dc1 + R[a, 2]
            # Entry into the box [0, dims] (grid units), slab method.
            t_in, t_out, axis_in = 0.0, 1e30, -1
            hit_box = True
            for a in range(3):
                if abs(d[a]) < 1e-12:
                    if origin_vox[a] < 0.0 or origin_vox[a] > dims[a]:
                        hit_box = False
                    continue
                t0 = (0.0 - origin_vox[a]) / d[a]
                t1 = (dims[a] - origin_vox[a]) / d[a]
                if t0 > t1:
                    t0, t1 = t1, t0
                if t0 > t_in:
                    t_in, axis_in = t0, a
                t_out = min(t_out, t1)
            if not hit_box or t_in > t_out:
                continue
            idx = np.empty(3, dtype=np.int64)
            step = np.empty(3, dtype=np.int64)
            t_max = np.empty(3)
            t_delta = np.empty(3)
            for a in range(3):
                p = origin_vox[a] + t_in * d[a]
                i = int(np.floor(p))
                if d[a] < 0.0 and axis_in == a:
                    i = int(np.ceil(p)) - 1
                idx[a] = min(max(i, 0), int(dims[a]) - 1)
                if d[a] > 0.0:
                    step[a] = 1
                    t_max[a] = (idx[a] + 1 - origin_vox[a]) / d[a]
                    t_delta[a] = 1.0 / d[a]
                elif d[a] < 0.0:
                    step[a] = -1
                    t_max[a] = (idx[a] - origin_vox[a]) / d[a]
                    t_delta[a] = -1.0 / d[a]
                else:
                    step[a] = 0
                    t_max[a] = 1e30
                    t_delta[a] = 1e30
            t = t_in
            axis = axis_in if axis_in >= 0 else 2
            while True:
                if occupied[idx[0], idx[1], idx[2]]:
                    shade = face_shade[axis]
                    # t is the depth in voxels (the ray's camera z is 1): a voxel spans focal / t pixels.
                    near = focal > edge_min_px * t
                    # Distance of the hit point to the face's border, in the face's two directions.
                    for a in range(3):
                        if near and a != axis:
                            f = origin_vox[a] + t * d[a] - idx[a]
                            if f < edge_width or f > 1.0 - edge_width:
                                shade *= edge_shade
                                break
                    for c in range(3):
                        image[v, u, c] = np.uint8(min(255.0, colors[idx[0], idx[1], idx[2], c] * shade + 0.5))
                    break
                axis = 0
                if t_max[1] < t_max[axis]:
                    axis = 1
                if t_max[2] < t_max[axis]:
                    axis = 2
                t = t_max[axis]
                idx[axis] += step[axis]
                if idx[axis] < 0 or idx[axis] >= dims[axis]:
                    break
                t_max[axis] += t_delta[axis]
    return image


def render_voxels(
    occupied: NDArray[np.bool_],
    colors: NDArray[np.uint8],
    camera: RenderCamera,
    grid: VoxelGridSpec = SEMANTIC_KITTI_GRID,
    background: tuple[int, int, int] = BACKGROUND,
) -> NDArray[np.uint8]:
    """Draw the ``occupied`` voxels of an (X, Y, Z) grid as shaded cubes of their (X, Y, Z, 3) RGB
    ``colors``, seen by ``camera``; returns an (H, W, 3) uint8 RGB image."""
    occ = np.ascontiguousarray(occupied, dtype=bool)
    rgb = np.ascontiguousarray(colors, dtype=np.uint8)
    if occ.shape != grid.dims or rgb.shape != (*grid.dims, 3):
        raise FormatError(
            f"render needs a {grid.dims} grid and {(*grid.dims, 3)} colours, got {occ.shape}, {rgb.shape}"
        )
    origin_vox = (
        np.asarray(camera.position, dtype=np.float64) - np.asarray(grid.min_corner)
    ) / grid.voxel_size
    return _raycast(
        occ,
        rgb,
        origin_vox,
        np.ascontiguousarray(camera.R_world_cam),
        camera.focal_px,
        camera.width,
        camera.height,
        np.asarray(FACE_SHADE, dtype=np.float64),
        EDGE_SHADE,
        EDGE_WIDTH,
        EDGE_MIN_PX,
        np.asarray(background, dtype=np.uint8),
    )


def top_voxels(occupied: NDArray[np.bool_]) -> NDArray[np.intp]:
    """(X, Y) z index of each column's highest occupied voxel (0 for an empty column)."""
    occ = np.asarray(occupied, dtype=bool)
    return occ.shape[2] - 1 - np.argmax(occ[:, :, ::-1], axis=2)


def column_tops(flat: NDArray[np.integer], dims: tuple[int, int, int]) -> NDArray[np.intp]:
    """Positions in ``flat`` (sorted C-order linear ids of the occupied voxels of a ``dims`` grid)
    of each occupied column's highest voxel: what :func:`top_voxels` finds, from the occupied
    voxels alone."""
    column = np.asarray(flat) // dims[2]
    last = np.ones(column.size, dtype=bool)
    last[:-1] = column[1:] != column[:-1]
    return np.flatnonzero(last)


def birds_eye(
    occupied: NDArray[np.bool_],
    colors: NDArray[np.uint8],
    scale: int = 2,
    background: tuple[int, int, int] = BACKGROUND,
) -> NDArray[np.uint8]:
    """Top-down view of an (X, Y, Z) grid: each column's highest occupied voxel, darker the lower it
    is. ``colors``: (X, Y, Z, 3) RGB of the voxels, or (X, Y, 3) RGB of each column's highest
    occupied voxel (:func:`top_voxels`; no colours of the whole grid needed). Returns
    (X * scale, Y * scale, 3) RGB with +x (forward) up and +y (left) to the left."""
    occ = np.asarray(occupied, dtype=bool)
    top = top_voxels(occ)
    xs, ys = np.nonzero(occ.any(axis=2))
    z = top[xs, ys]
    rgb = colors[xs, ys] if colors.ndim == 3 else colors[xs, ys, z]
    return birds_eye_columns(occ.shape, xs, ys, z, rgb, scale, background)


def birds_eye_columns(
    dims: tuple[int, ...],
    xs: NDArray[np.integer],
    ys: NDArray[np.integer],
    z: NDArray[np.integer],
    rgb: NDArray[np.uint8],
    scale: int = 2,
    background: tuple[int, int, int] = BACKGROUND,
) -> NDArray[np.uint8]:
    """:func:`birds_eye` of the occupied columns given as their (N,) x, y indices, (N,) top z index
    and (N, 3) RGB of that voxel (in a grid of ``dims`` voxels)."""
    nx, ny, nz = dims
    image = np.empty((nx, ny, 3), dtype=np.uint8)
    image[:] = background
    shade = 0.5 + 0.5 * (np.asarray(z) + 1) / nz
    image[xs, ys] = np.rint(rgb * shade[:, None]).astype(np.uint8)
    image = image[::-1, ::-1]  # row 0 = farthest forward, column 0 = leftmost
    if scale == 1:
        return image
    return np.repeat(np.repeat(image, scale, axis=0), scale, axis=1)


def score_legend(
    lo: float, hi: float, threshold: float | None = None, width: int = 360, height: int = 64
) -> NDArray[np.uint8]:
    """(height, width, 3) RGB colour bar of the blue-to-red score map from ``lo`` to ``hi``, labelled,
    with a tick at ``threshold``."""
    import cv2

    from occ_ingest.view.colormaps import score_colors

    image = np.full((height, width, 3), 255, dtype=np.uint8)
    margin = 12
    bar = score_colors(np.linspace(lo, hi, width - 2 * margin), lo, hi)
    image[8 : height // 2, margin : width - margin] = bar[None]
    font = cv2.FONT_HERSHEY_SIMPLEX
    for value, x in ((lo, margin), (hi, width - margin)):
        text = f"{value:.3g}"
        size = cv2.getTextSize(text, font, 0.45, 1)[0][0]
        cv2.putText(
            image,
            text,
            (int(min(max(x - size // 2, 0), width - size)), height - 8),
            font,
            0.45,
            (0, 0, 0),
            1,
            cv2.LINE_AA,
        )
    if threshold is not None and hi > lo:
        x = margin + round((threshold - lo) / (hi - lo) * (width - 2 * margin - 1))
        cv2.line(image, (x, 4), (x, height // 2 + 4), (0, 0, 0), 2)
    return image


def fit_tile(
    image: NDArray[np.uint8], width: int, height: int, background: tuple[int, int, int] = BACKGROUND
) -> NDArray[np.uint8]:
    """``image`` (H, W, 3) scaled to fit a (height, width) tile, centred on ``background``."""
    import cv2

    h, w = image.shape[:2]
    scale = min(width / w, height / h)
    size = (max(1, round(w * scale)), max(1, round(h * scale)))
    interp = cv2.INTER_AREA if scale < 1 else cv2.INTER_NEAREST
    scaled = cv2.resize(np.ascontiguousarray(image), size, interpolation=interp)
    tile = np.empty((height, width, 3), dtype=np.uint8)
    tile[:] = background
    y0, x0 = (height - size[1]) // 2, (width - size[0]) // 2
    tile[y0 : y0 + size[1], x0 : x0 + size[0]] = scaled
    return tile


def caption(tile: NDArray[np.uint8], text: str) -> NDArray[np.uint8]:
    """A copy of ``tile`` with ``text`` written at its top left (black on a white box)."""
    import cv2

    out = tile.copy()
    font = cv2.FONT_HERSHEY_SIMPLEX
    (w, h), base = cv2.getTextSize(text, font, 0.55, 1)
    cv2.rectangle(out, (0, 0), (w + 10, h + base + 8), (255, 255, 255), -1)
    cv2.putText(out, text, (5, h + 4), font, 0.55, (0, 0, 0), 1, cv2.LINE_AA)
    return out
