"""Line-of-sight visibility of voxels from sensor origins: the ``.occluded`` and ``.invalid`` grids.

Definitions (jbehley/voxelizer ``gen_data``): a voxel is *occluded* when the walk from its centre to
the current sensor origin meets an occupied voxel of the aggregated grid, the walk starting at the
voxel itself (so occupied voxels are always occluded). A voxel is *invalid* when it is not occupied
and is occluded from the current origin and from every future origin.

The walk is the reference's 3D DDA in voxel units: ties between axes step z before y before x; it
stops, seeing the origin, on reaching the origin's voxel (never tested) or on leaving the grid, and
(``exit_at_zero``, the reference's behaviour) on reaching index 0 while stepping towards negative
indices, so that slab is never tested. Voxels are visited in the reference's order, outer shells
first, and every voxel a walk passes through takes that walk's result (the reference's cache).

Modes:
- ``reference`` (default): as ``gen_data``, every voxel a walk passes through before its end takes
  that walk's result, and a voxel that already has a result from this origin is not walked again.
- ``exact``: every voxel is walked from its own centre (the clean definition; slower).
The two halves of the grid either side of the origin's y row run on two threads (walks never cross
that row; the row is walked last), so results do not depend on thread timing.
"""

from __future__ import annotations

from functools import cache
from typing import Any, Literal

import numba as nb
import numpy as np
from numpy.typing import NDArray

from occ_ingest.errors import ConfigError
from occ_ingest.grid import VoxelGridSpec

VisibilityMode = Literal["reference", "exact"]
VISIBILITY_MODES = ("reference", "exact")
_UNKNOWN, _FREE, _HIDDEN = 0, 1, 2


@cache
def _shell_order(nx: int, ny: int, nz: int) -> NDArray[np.int16]:
    """(N, 3) voxel indices in the reference's order: per shell o, slab x = nx-1-o, then the side
    slabs y = o and y = ny-1-o (x < nx-1-o), each in (x, y, z) C order."""
    index = np.stack(np.meshgrid(*(np.arange(n, dtype=np.int16) for n in (nx, ny, nz)), indexing="ij"), -1)
    parts = []
    for o in range(min(nx, int(np.ceil(0.5 * ny)))):
        parts.append(index[nx - o - 1].reshape(-1, 3))
        parts.append(index[: nx - o - 1, o].reshape(-1, 3))
        if ny - o - 1 != o:
            parts.append(index[: nx - o - 1, ny - o - 1].reshape(-1, 3))
    order = np.concatenate(parts)
    order.setflags(write=False)
    return order


@nb.njit(cache=True, inline="always")
def _brick(x: int, y: int, z: int, nby: int, nbz: int) -> int:
    """Offset of voxel (x, y, z) in the brick layout: 4 x 4 x 4 bricks of 64 bytes (one cache line)."""
    return ((((x >> 2) * nby + (y >> 2)) * nbz + (z >> 2)) << 6) | ((x & 3) << 4) | ((y & 3) << 2) | (z & 3)


def _to_bricks(grid: NDArray[Any]) -> NDArray[Any]:
    """(X, Y, Z) array -> flat brick layout, padded to multiples of 4 (walks touch neighbours along
    every axis; in C order an x step is a new cache line and page, in bricks it mostly is not)."""
    padded = np.pad(grid, [(0, -n % 4) for n in grid.shape])
    bx, by, bz = (n // 4 for n in padded.shape)
    return np.ascontiguousarray(padded.reshape(bx, 4, by, 4, bz, 4).transpose(0, 2, 4, 1, 3, 5)).reshape(-1)


def _from_bricks(flat: NDArray[Any], dims: tuple[int, int, int]) -> NDArray[Any]:
    """Inverse of :func:`_to_bricks`."""
    bx, by, bz = ((n + 3) // 4 for n in dims)
    grid = flat.reshape(bx, by, bz, 4, 4, 4).transpose(0, 3, 1, 4, 2, 5).reshape(4 * bx, 4 * by, 4 * bz)
    return np.ascontiguousarray(grid[: dims[0], : dims[1], : dims[2]])


@nb.njit(cache=True)
def _walk(
    occ: NDArray[np.uint8],
    state: NDArray[np.int8],
    path: NDArray[np.int64],
    dims: tuple[int, int, int],
    x: int,
    y: int,
    z: int,
    origin: NDArray[np.float32],
    row: int,
    exit_at_zero: bool,
) -> int:
    """Walk from voxel (x, y, z) to ``origin`` (voxel units); cache the result on the voxels
    passed (except those in y row ``row``); return it. ``occ`` and ``state`` are in brick layout."""
    nx, ny, nz = dims
    nby, nbz = (ny + 3) // 4, (nz + 3) // 4
    here = _brick(x, y, z, nby, nbz)
    if occ[here]:
        return _HIDDEN
    dx = origin[0] - np.float32(x + 0.5)
    dy = origin[1] - np.float32(y + 0.5)
    dz = origin[2] - np.float32(z + 0.5)
    ex, ey, ez = int(origin[0]), int(origin[1]), int(origin[2])  # truncated, as the reference
    inf = np.float32(np.inf)
    one = np.float32(1.0)
    half = np.float32(0.5)
    # Stepping towards negative indices the reference stops on reaching index 0 (exit_at_zero); a
    # walk starting in slab 0 leaves at -1.
    low = 0 if exit_at_zero else -1
    sx, outx = (-1, low) if dx < 0 else (1, nx)
    sy, outy = (-1, low) if dy < 0 else (1, ny)
    sz, outz = (-1, low) if dz < 0 else (1, nz)
    tdx = one / abs(dx) if dx != 0 else inf
    tdy = one / abs(dy) if dy != 0 else inf
    tdz = one / abs(dz) if dz != 0 else inf
    tx, ty, tz = half * tdx, half * tdy, half * tdz
    # The brick offset moves by the inner stride, or to the neighbouring brick when the step
    # crosses a multiple of 4 (inner strides 16, 4, 1; brick strides nby*nbz*64, nbz*64, 64).
    bx, by, bz = nby * nbz * 64, nbz * 64, 64
    ix, wx, mx = (16, bx - 48, 0) if sx > 0 else (-16, 48 - bx, 3)
    iy, wy, my = (4, by - 12, 0) if sy > 0 else (-4, 12 - by, 3)
    iz, wz, mz = (1, bz - 3, 0) if sz > 0 else (-1, 3 - bz, 3)
    in_grid = 0 <= ex < nx and 0 <= ey < ny and 0 <= ez < nz
    end = _brick(ex, ey, ez, nby, nbz) if in_grid else -1
    n = 0
    result = _FREE
    while True:
        if y != row:
            path[n] = here
            n += 1
        # Ties step z before y before x, as the reference's comparison table does.
        if tx < ty and tx < tz:
            x += sx
            tx += tdx
            if x == outx or x < 0:
                break
            here += wx if (x & 3) == mx else ix
        elif ty < tz:
            y += sy
            ty += tdy
            if y == outy or y < 0:
                break
            here += wy if (y & 3) == my else iy
        else:
            z += sz
            tz += tdz
            if z == outz or z < 0:
                break
            here += wz if (z & 3) == mz else iz
        if here == end:
            break
        if occ[here]:
            result = _HIDDEN
            break
    for i in range(n):
        state[path[i]] = result
    return result


@nb.njit(cache=True)
def _visit_part(
    occ: NDArray[np.uint8],
    state: NDArray[np.int8],
    marks: NDArray[np.bool_],
    dims: tuple[int, int, int],
    coords: NDArray[np.int16],
    origin: NDArray[np.float32],
    part: int,
    inherit: bool,
    exit_at_zero: bool,
    occlusion: bool,
) -> int:
    """Visit, in order, the voxels of ``coords`` with y < row (part 0), y > row (1) or y == row (2).

    Occlusion pass: ``marks`` becomes "sees the origin" (the reference's order visits some voxels
    twice; the later visit decides). Invalid pass: ``marks`` holds the voxels hidden from every
    origin so far; those are walked, and one seeing this origin leaves (as the reference's
    ``invalid_ = min(invalid_, occludedBy_)``). Returns how many left.
    """
    nx, ny, nz = dims
    nby, nbz = (ny + 3) // 4, (nz + 3) // 4
    row = int(np.floor(origin[1]))
    walk_row = row if part != 2 else -1
    path = np.empty(nx + ny + nz + 4, dtype=np.int64)
    left = 0
    for i in range(coords.shape[0]):
        x, y, z = coords[i, 0], coords[i, 1], coords[i, 2]
        if (part == 0 and y >= row) or (part == 1 and y <= row) or (part == 2 and y != row):
            continue
        here = _brick(x, y, z, nby, nbz)
        if not occlusion and not marks[here]:
            continue
        cached = state[here] if inherit else _UNKNOWN
        if cached == _UNKNOWN:
            cached = _walk(occ, state, path, dims, x, y, z, origin, walk_row, exit_at_zero)
        if occlusion:
            marks[here] = cached == _FREE
        elif cached == _FREE:
            marks[here] = False
            left += 1
    return left


@nb.njit(parallel=True, cache=True)
def _pass(
    occ: NDArray[np.uint8],
    dims: tuple[int, int, int],
    coords: NDArray[np.int16],
    origin: NDArray[np.float32],
    marks: NDArray[np.bool_],
    inherit: bool,
    exit_at_zero: bool,
    occlusion: bool,
) -> int:
    """One origin (voxel units) over the voxels ``coords`` ((M, 3), visiting order), updating
    ``marks`` (flat, brick layout; see :func:`_visit_part`). The halves either side of the origin's
    y row run in parallel (their walks never enter each other), then the row."""
    state = np.zeros(occ.size, dtype=np.int8)
    left = np.zeros(2, dtype=np.int64)
    for part in nb.prange(2):
        left[part] = _visit_part(
            occ, state, marks, dims, coords, origin, part, inherit, exit_at_zero, occlusion
        )
    return left.sum() + _visit_part(
        occ, state, marks, dims, coords, origin, 2, inherit, exit_at_zero, occlusion
    )


@nb.njit(cache=True)
def _marked(coords: NDArray[np.int16], marks: NDArray[np.bool_], ny: int, nz: int) -> NDArray[np.int16]:
    """The rows of ``coords`` ((M, 3) indices) whose voxel is marked (brick layout), in order."""
    nby, nbz = (ny + 3) // 4, (nz + 3) // 4
    out = np.empty_like(coords)
    n = 0
    for i in range(coords.shape[0]):
        if marks[_brick(coords[i, 0], coords[i, 1], coords[i, 2], nby, nbz)]:
            out[n] = coords[i]
            n += 1
    return out[:n]


def occluded_and_invalid(
    occupied: NDArray[np.bool_],
    origins: NDArray[np.floating],
    grid: VoxelGridSpec,
    mode: VisibilityMode = "reference",
    exit_at_zero: bool = True,
) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """The ``.occluded`` and ``.invalid`` grids of one output frame.

    Args:
        occupied: (X, Y, Z) bool, voxels holding at least one aggregated point (any label).
        origins: (K, 3) sensor positions in metres in the grid frame (LiDAR frame of the output
            scan); row 0 is the current scan's origin, the others the future scans' origins.
        grid: the grid geometry.
        mode: ``reference`` or ``exact`` (see the module docstring).
        exit_at_zero: stop walks at index 0 when stepping towards negative indices (reference).

    Returns:
        occluded (X, Y, Z) bool (hidden from origin 0, or occupied) and invalid (X, Y, Z) bool
        (not occupied and hidden from every origin).
    """
    if mode not in VISIBILITY_MODES:
        raise ConfigError(f"visibility mode must be one of {', '.join(VISIBILITY_MODES)}, got {mode!r}")
    occ = np.ascontiguousarray(occupied, dtype=np.bool_)
    if occ.shape != grid.dims:
        raise ConfigError(f"occupancy shape {occ.shape} does not match the grid {grid.dims}")
    origins_vox = (
        np.atleast_2d(np.asarray(origins, dtype=np.float64))[:, :3] - np.asarray(grid.min_corner)
    ) / (grid.voxel_size)
    inherit = mode == "reference"
    dims = grid.dims
    occ_bricks = _to_bricks(occ.astype(np.uint8))
    order = _shell_order(*dims)
    seen = np.zeros(occ_bricks.size, dtype=bool)
    _pass(occ_bricks, dims, order, origins_vox[0].astype(np.float32), seen, inherit, exit_at_zero, True)
    occluded = ~_from_bricks(seen, dims)
    hidden = _to_bricks(occluded & ~occ)
    remaining = _marked(order, hidden, dims[1], dims[2])
    n_hidden = n_listed = remaining.shape[0]
    # A repeated origin is traced again, as the reference does: its walks start only from the hidden
    # voxels, so the walk cache can differ from the first pass and reveal a few more voxels.
    for origin in origins_vox[1:]:
        if n_hidden == 0:
            break
        n_hidden -= _pass(
            occ_bricks, dims, remaining, origin.astype(np.float32), hidden, inherit, exit_at_zero, False
        )
        if n_hidden < 0.75 * n_listed:  # drop the voxels that left once enough have
            remaining = _marked(remaining, hidden, dims[1], dims[2])
            n_listed = remaining.shape[0]
    invalid = _from_bricks(hidden, dims)
    return occluded, invalid
