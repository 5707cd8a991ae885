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
One frame's walks run on one thread, in the reference's order (each origin's pass depends on the
walk cache of its own visits and on the voxels left hidden by the earlier origins); converters run
frames in parallel instead.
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
# A walk's result: not walked yet, reached the origin (free), stopped by an occupied voxel.
_UNKNOWN, _FREE, _BLOCKED = 0, 1, 2


@nb.njit(cache=True)
def _fill_shell_visits(nx: int, ny: int, nz: int) -> NDArray[np.uint32]:
    """The visits of :func:`_shell_visits`, written in place (no (N, 3) index arrays: those cost
    ~100 MB at the first frame, which then set the process's peak memory)."""
    nby, nbz = _padded_bricks(ny), _padded_bricks(nz)
    shells = min(nx, (ny + 1) // 2)
    n = 0
    for o in range(shells):
        sides = 1 if ny - o - 1 == o else 2
        n += (ny + sides * (nx - o - 1)) * nz
    visits = np.empty(n, dtype=np.uint32)
    i = 0
    for o in range(shells):
        for y in range(ny):
            for z in range(nz):
                visits[i] = _brick(nx - o - 1 + _PAD, y + _PAD, z + _PAD, nby, nbz)
                i += 1
        for side in range(1 if ny - o - 1 == o else 2):
            y = o if side == 0 else ny - o - 1
            for x in range(nx - o - 1):
                for z in range(nz):
                    visits[i] = _brick(x + _PAD, y + _PAD, z + _PAD, nby, nbz)
                    i += 1
    return visits


@cache
def _shell_visits(nx: int, ny: int, nz: int) -> NDArray[np.uint32]:
    """Brick offsets of the padded grid (a visit then loads one number, not three coordinates to
    combine) of the voxels in the reference's order: per shell o, slab x = nx-1-o, then the side
    slabs y = o and y = ny-1-o (x < nx-1-o), each in (x, y, z) C order."""
    visits = _fill_shell_visits(nx, ny, nz)
    visits.setflags(write=False)
    return visits


_PAD = 4  # one brick of padding on every side of the grid: a walk entering it has left the grid
# Bits of the walk's cell array: occupied; "stop, seeing the origin" (padding, the origin's voxel);
# per axis the index-0 slab, which stops only a walk that enters it along that axis; and, for the
# invalid passes, "hidden from every origin so far" (walks ignore it; visits read it).
_OCCUPIED, _STOP, _SLAB0_X, _SLAB0_Y, _SLAB0_Z, _HIDDEN = 1, 2, 4, 8, 16, 32
# Bits of a brick offset holding the inner x, y and z coordinates (unsigned, as the walk's offsets).
_INNER_X, _INNER_Y, _INNER_Z = np.uint64(0x30), np.uint64(0x0C), np.uint64(0x03)


@nb.njit(cache=True, inline="always")
def _brick(x: int, y: int, z: int, nby: int, nbz: int) -> int:
    """Offset of padded voxel (x, y, z) in the brick layout: 4 x 4 x 4 bricks of 64 bytes."""
    return ((((x >> 2) * nby + (y >> 2)) * nbz + (z >> 2)) << 6) | ((x & 3) << 4) | ((y & 3) << 2) | (z & 3)


@nb.njit(cache=True, inline="always")
def _voxel(offset: int, nby: int, nbz: int) -> tuple[int, int, int]:
    """Grid voxel (x, y, z) of a brick offset of the padded grid (inverse of :func:`_brick`)."""
    at = np.int64(offset)
    brick = at >> 6
    bx, rest = divmod(brick, nby * nbz)
    by, bz = divmod(rest, nbz)
    return 4 * bx + ((at >> 4) & 3) - _PAD, 4 * by + ((at >> 2) & 3) - _PAD, 4 * bz + (at & 3) - _PAD


@nb.njit(cache=True, inline="always")
def _padded_bricks(n: int) -> int:
    """Bricks along an axis of ``n`` voxels with :data:`_PAD` voxels on each side."""
    return (n + 2 * _PAD + 3) // 4


def _padded(dims: tuple[int, int, int]) -> tuple[int, int, int]:
    """Grid dims with :data:`_PAD` voxels on each side, rounded up to multiples of 4."""
    return tuple(4 * _padded_bricks(n) for n in dims)  # type: ignore[return-value]


def _to_bricks(grid: NDArray[Any], fill: int = 0) -> NDArray[Any]:
    """(X, Y, Z) array -> flat brick layout of the padded grid (padding set to ``fill``). Walks touch
    neighbours along every axis; in C order an x step is a new cache line and page, in bricks it
    mostly is not."""
    pads = [(_PAD, p - n - _PAD) for n, p in zip(grid.shape, _padded(grid.shape), strict=True)]
    padded = np.pad(grid, pads, constant_values=fill)
    bx, by, bz = (n // 4 for n in padded.shape)
    return np.ascontiguousarray(padded.reshape(bx, 4, by, 4, bz, 4).transpose(0, 2, 4, 1, 3, 5)).reshape(-1)


def _from_bricks(flat: NDArray[Any], dims: tuple[int, int, int]) -> NDArray[Any]:
    """Inverse of :func:`_to_bricks` (padding dropped)."""
    bx, by, bz = (n // 4 for n in _padded(dims))
    grid = flat.reshape(bx, by, bz, 4, 4, 4).transpose(0, 3, 1, 4, 2, 5).reshape(4 * bx, 4 * by, 4 * bz)
    return np.ascontiguousarray(grid[_PAD : _PAD + dims[0], _PAD : _PAD + dims[1], _PAD : _PAD + dims[2]])


def _cells(occupied: NDArray[np.bool_], exit_at_zero: bool) -> NDArray[np.uint8]:
    """The walk's cell array (brick layout): occupancy, padding as stop, index-0 slab bits."""
    cells = occupied.astype(np.uint8)
    if exit_at_zero:
        cells[0, :, :] |= _SLAB0_X
        cells[:, 0, :] |= _SLAB0_Y
        cells[:, :, 0] |= _SLAB0_Z
    return _to_bricks(cells, fill=_STOP)


@nb.njit(cache=True, inline="always")
def _padded_dims_yz(dims: tuple[int, int, int]) -> tuple[int, int]:
    """Bricks along y and z of the padded grid."""
    return _padded_bricks(dims[1]), _padded_bricks(dims[2])


_U64 = NDArray[np.uint64]


@nb.njit(cache=True, nogil=True)
def _axis_steps(
    n: int, origin: np.float32, inner: int, brick: int, shift: int, slab_bit: int
) -> tuple[NDArray[np.float32], _U64, _U64, _U64, NDArray[np.uint8]]:
    """A walk's set-up along one axis, per start index 0..n-1 towards ``origin`` (voxel units):
    the t increment (1 / |d|, float32 as the reference), the offset step inside a brick (inner
    stride ``inner``) and across its edge (brick stride ``brick``), the inner coordinate (shifted
    by ``shift``) at which the step crosses the edge, and the slab-0 stop bit.

    A step moves the offset by the inner stride, or to the neighbouring brick when the inner
    coordinate is at the brick's edge. Offsets are unsigned (steps add their two's complement), so
    array accesses skip numba's negative-index wraparound. Stepping towards negative indices,
    entering the index-0 slab stops the walk (the reference's quirk): a walk meets a slab-0 cell of
    an axis it steps down only by entering it along that axis (unless it starts in it: then any
    step down that axis leaves the grid anyway), so one stop mask serves every step.
    """
    one, inf = np.float32(1.0), np.float32(np.inf)
    td = np.empty(n, dtype=np.float32)
    step = np.empty(n, dtype=np.uint64)
    wrap = np.empty(n, dtype=np.uint64)
    edge = np.empty(n, dtype=np.uint64)
    slab = np.zeros(n, dtype=np.uint8)
    for i in range(n):
        d = origin - np.float32(i + 0.5)
        td[i] = one / abs(d) if d != 0 else inf
        if d >= 0:
            step[i], wrap[i], edge[i] = np.uint64(inner), np.uint64(brick - 3 * inner), np.uint64(3 << shift)
        else:
            step[i], wrap[i], edge[i] = np.uint64(-inner), np.uint64(3 * inner - brick), np.uint64(0)
            if i > 0:
                slab[i] = slab_bit
    return td, step, wrap, edge, slab


@nb.njit(cache=True, nogil=True)
def _pass(
    cells: NDArray[np.uint8],
    stamp: NDArray[np.int32],
    results: NDArray[np.int8],
    first_walk: int,
    dims: tuple[int, int, int],
    visits: NDArray[np.uint32],
    origin: NDArray[np.float32],
    seen: NDArray[np.bool_],
    inherit: bool,
    occlusion: bool,
) -> int:
    """One origin (voxel units): visit, in order, the voxels at brick offsets ``visits`` (M,).

    A visited voxel without a result walks from its centre towards the origin, stamping the walk's
    number on the voxels it passes before the end. Walks are numbered from ``first_walk`` (their
    results in ``results``, M long); a voxel stamped by one of them inherits its result (the
    reference's walk cache), anything older is unknown. ``cells`` and ``stamp`` are in (padded)
    brick layout. Occlusion pass: ``seen`` (flat, brick layout) becomes "sees the origin" (the
    reference's order visits some voxels twice; the later visit decides). Invalid pass: the voxels
    whose cell has the hidden bit (hidden from every origin so far) are walked, and one seeing this
    origin loses it (as the reference's ``invalid_ = min(invalid_, occludedBy_)``). Returns how
    many lost it.
    """
    nx, ny, nz = dims
    nby, nbz = _padded_dims_yz(dims)
    ex, ey, ez = int(origin[0]), int(origin[1]), int(origin[2])  # truncated, as the reference
    end = -1
    if 0 <= ex < nx and 0 <= ey < ny and 0 <= ez < nz:  # reaching the origin's voxel sees it
        end = _brick(ex + _PAD, ey + _PAD, ez + _PAD, nby, nbz)
        cells[end] |= _STOP  # inside the grid no cell has it otherwise
    # Everything a walk needs from its start's x (y, z) index, per index (no 1 / |d| per walk):
    # inner strides 16, 4, 1; brick strides nby*nbz*64, nbz*64, 64.
    tdx_of, ix_of, wx_of, mx_of, slab_x = _axis_steps(nx, origin[0], 16, nby * nbz * 64, 4, _SLAB0_X)
    tdy_of, iy_of, wy_of, my_of, slab_y = _axis_steps(ny, origin[1], 4, nbz * 64, 2, _SLAB0_Y)
    tdz_of, iz_of, wz_of, mz_of, slab_z = _axis_steps(nz, origin[2], 1, 64, 0, _SLAB0_Z)
    half = np.float32(0.5)
    walk = first_walk
    left = 0
    for i in range(visits.shape[0]):
        here = np.uint64(visits[i])
        if not occlusion and not cells[here] & _HIDDEN:
            continue
        result = _UNKNOWN
        if inherit and stamp[here] >= first_walk:
            result = results[np.uint64(stamp[here] - first_walk)]
        if result == _UNKNOWN:
            # The walk, written out here: as a function of its own it ran ~5 % slower.
            result = _BLOCKED
            if not cells[here] & _OCCUPIED:
                x, y, z = _voxel(here, nby, nbz)
                tdx, tdy, tdz = tdx_of[x], tdy_of[y], tdz_of[z]
                tx, ty, tz = half * tdx, half * tdy, half * tdz
                uix, uwx, umx = ix_of[x], wx_of[x], mx_of[x]
                uiy, uwy, umy = iy_of[y], wy_of[y], my_of[y]
                uiz, uwz, umz = iz_of[z], wz_of[z], mz_of[z]
                stop = _STOP | slab_x[x] | slab_y[y] | slab_z[z]
                ends = stop | _OCCUPIED
                at = here
                while True:
                    stamp[at] = walk
                    # Ties step z before y before x, as the reference's comparison table does.
                    # Each branch tests its own cell: one shared test after them ran ~10 % slower.
                    if tx < ty and tx < tz:
                        tx += tdx
                        at += uwx if (at & _INNER_X) == umx else uix
                        cell = cells[at]
                        if cell & ends:
                            result = _FREE if cell & stop else _BLOCKED
                            break
                    elif ty < tz:
                        ty += tdy
                        at += uwy if (at & _INNER_Y) == umy else uiy
                        cell = cells[at]
                        if cell & ends:
                            result = _FREE if cell & stop else _BLOCKED
                            break
                    else:
                        tz += tdz
                        at += uwz if (at & _INNER_Z) == umz else uiz
                        cell = cells[at]
                        if cell & ends:
                            result = _FREE if cell & stop else _BLOCKED
                            break
            results[walk - first_walk] = result
            walk += 1
        if occlusion:
            seen[here] = result == _FREE
        elif result == _FREE:
            cells[here] &= np.uint8(0xFF ^ _HIDDEN)
            left += 1
    if end >= 0:
        cells[end] &= np.uint8(0xFF ^ _STOP)
    return left


@nb.njit(cache=True, nogil=True)
def _hidden(visits: NDArray[np.uint32], cells: NDArray[np.uint8]) -> NDArray[np.uint32]:
    """The brick offsets ``visits`` whose cell has the hidden bit, in order (counted first, so the
    list lives at its own size: it is held through every pass)."""
    n = 0
    for i in range(visits.shape[0]):
        if cells[np.uint64(visits[i])] & _HIDDEN:
            n += 1
    out = np.empty(n, dtype=visits.dtype)
    n = 0
    for i in range(visits.shape[0]):
        if cells[np.uint64(visits[i])] & _HIDDEN:
            out[n] = visits[i]
            n += 1
    return out


@nb.njit(cache=True, nogil=True)
def _mark_hidden(cells: NDArray[np.uint8], seen: NDArray[np.bool_]) -> None:
    """Set the hidden bit of the cells (brick layout) that do not see the origin (``seen``), are not
    occupied and are not padding, in place (as numpy expressions this took ~11 MB of temporaries)."""
    for i in range(cells.shape[0]):
        if not seen[i] and not cells[i] & (_OCCUPIED | _STOP):
            cells[i] |= _HIDDEN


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
    dims = grid.dims
    cells = _cells(occ, exit_at_zero)
    stamp = np.zeros(cells.size, dtype=np.int32)
    order = _shell_visits(*dims)
    results = np.empty(order.shape[0], dtype=np.int8)
    first_walk = 1
    seen = np.zeros(cells.size, dtype=bool)
    inherit = mode == "reference"
    _pass(
        cells, stamp, results, first_walk, dims, order, origins_vox[0].astype(np.float32), seen, inherit, True
    )
    occluded = ~_from_bricks(seen, dims)
    _mark_hidden(cells, seen)
    seen = np.zeros(0, dtype=bool)  # the invalid passes do not write it
    remaining = _hidden(order, cells)
    n_hidden = n_listed = remaining.shape[0]
    # A repeated origin is traced again, as the reference does: its walks start only from the hidden
    # voxels, so the walk cache can differ from the first pass and reveal a few more voxels.
    for origin in origins_vox[1:]:
        if n_hidden == 0:
            break
        first_walk += order.shape[0]  # walks of earlier passes read as unknown
        if first_walk > np.iinfo(np.int32).max - order.shape[0]:
            stamp[:] = 0
            first_walk = 1
        n_hidden -= _pass(
            cells,
            stamp,
            results,
            first_walk,
            dims,
            remaining,
            origin.astype(np.float32),
            seen,
            inherit,
            False,
        )
        if n_hidden < 0.75 * n_listed:  # drop the voxels that left once enough have
            remaining = _hidden(remaining, cells)
            n_listed = remaining.shape[0]
    return occluded, _from_bricks((cells & _HIDDEN) != 0, dims)
