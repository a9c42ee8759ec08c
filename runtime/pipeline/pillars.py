"""Points -> pillars, and pillar vectors -> pseudo-image (numba). Shared by training and inference.

Grid cells: ix = floor((x - x_lo) / s), iy = floor((y - y_lo) / s), computed in float64 from
the float32 point, s = grid.pillar_size_m, clamped to nx-1 / ny-1 where rounding would put a
point just below the upper edge one cell out. A point belongs to the grid when
x_lo <= x < x_hi, y_lo <= y < y_hi and z_lo <= z < z_hi (half-open, as GridConfig says).
The assignment is grid_cells', which the voxel variants' voxelizer shares.

Per kept point the features are (DESIGN.md's 9, OpenPCDet's zp for 10):

    x, y, z, r                  the point, vehicle frame
    xc, yc, zc                  the point minus the mean of its pillar's KEPT points (<= M)
    xp, yp                      the point minus its pillar's centre: x_lo + (ix + 0.5) s, likewise y
    zp                          z minus the grid's vertical centre (z_lo + z_hi) / 2: a pillar
                                spans the whole z range, so this is its vertical centre

Pillars come in first-point order and points in input order: a pillar keeps the first M
points that fall in it. Slots past a pillar's n_points are zero.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from ..arrays import Pillars
from ..config import GridConfig
from .grid_cells import (N_DROPPED_POINTS, N_DROPPED_SLOTS, N_OUTSIDE_POINTS, N_POINTS_IN_DROPPED_SLOTS, N_SLOTS,
                         assign_points_to_slots, flat_cells_of_points)

# The features that change sign when the cloud is mirrored in y (y, yc, yp): the rest keep theirs.
Y_FEATURES = (1, 5, 8)  # spelt out in pillar_net._pillar_vectors_mirrored_kernel


@dataclass(frozen=True)
class PillarBuffers:
    """Reused between frames: allocated once for a grid, written by every pillarize()."""

    features: np.ndarray  # (max_pillars, M, F) float32
    cells: np.ndarray  # (max_pillars, 2) int32
    n_points: np.ndarray  # (max_pillars,) int32
    pillar_of_cell: np.ndarray  # (ny, nx) int32: pillar index, -1 empty, -2 past max_pillars
    cell_of_point: np.ndarray  # (max_points,) int32 scratch: a point's flat cell iy * nx + ix, -1 outside

    @classmethod
    def allocate(cls, grid: GridConfig, n_point_features: int) -> "PillarBuffers":
        if n_point_features not in (9, 10):
            raise ValueError(f"n_point_features must be 9 or 10, got {n_point_features}")
        ny, nx = grid.shape
        return cls(
            np.zeros((grid.max_pillars, grid.max_points_per_pillar, n_point_features), np.float32),
            np.zeros((grid.max_pillars, 2), np.int32),
            np.zeros(grid.max_pillars, np.int32),
            np.full((ny, nx), -1, np.int32),
            np.empty(max(grid.max_points, 1), np.int32),
        )


# nogil, as the back-projection's: Detector.front may run in a thread of its own
@njit(cache=True, nogil=True)
def _pillarize_kernel(points, lo, hi, size, use_zp, pillar_of_cell, cell_of_point, features, cells, n_points):
    ny, nx = pillar_of_cell.shape
    _, M, F = features.shape
    pillar_of_cell[:, :] = -1
    # 1. Assign points to pillars in input order, keeping the first M of each (grid_cells: a pillar is
    #    a voxel one cell tall); the cells come a scratch-full at a time (a cloud larger than
    #    grid.max_points, as augmentation may make, too). A pillar's flat cell goes to cells[:, 0]
    #    and is split into (iy, ix) below.
    shape = np.array([1, ny, nx], np.int64)
    sizes = np.array([size, size, hi[2] - lo[2]], np.float64)
    counts = np.zeros(5, np.int64)
    N = points.shape[0]
    chunk = cell_of_point.shape[0]
    for start in range(0, N, chunk):
        stop = min(N, start + chunk)
        flat_cells_of_points(points, start, stop, lo, hi, sizes, shape, cell_of_point)
        assign_points_to_slots(points, start, cell_of_point[:stop - start], pillar_of_cell.reshape(-1), features,
                               cells[:, 0], n_points, counts)
    n_pillars = counts[N_SLOTS]
    for p in range(n_pillars):
        cell = cells[p, 0]
        cells[p, 0] = cell // nx
        cells[p, 1] = cell % nx
    # 2. Offsets from the kept points' mean and from the pillar's centre; zero the padding.
    z_centre = 0.5 * (lo[2] + hi[2])
    for p in range(n_pillars):
        n = n_points[p]
        sx = 0.0
        sy = 0.0
        sz = 0.0
        for k in range(n):
            sx += np.float64(features[p, k, 0])
            sy += np.float64(features[p, k, 1])
            sz += np.float64(features[p, k, 2])
        mx = sx / n
        my = sy / n
        mz = sz / n
        cx = lo[0] + (cells[p, 1] + 0.5) * size
        cy = lo[1] + (cells[p, 0] + 0.5) * size
        for k in range(n):
            x = np.float64(features[p, k, 0])
            y = np.float64(features[p, k, 1])
            z = np.float64(features[p, k, 2])
            features[p, k, 4] = x - mx
            features[p, k, 5] = y - my
            features[p, k, 6] = z - mz
            features[p, k, 7] = x - cx
            features[p, k, 8] = y - cy
            if use_zp:
                features[p, k, 9] = z - z_centre
        for k in range(n, M):
            for c in range(F):
                features[p, k, c] = 0.0
    return (n_pillars, counts[N_DROPPED_POINTS], counts[N_DROPPED_SLOTS], counts[N_POINTS_IN_DROPPED_SLOTS],
            counts[N_OUTSIDE_POINTS])


def pillarize(points: np.ndarray, grid: GridConfig, buffers: PillarBuffers, use_pillar_z_offset: bool) -> Pillars:
    """(N, 4) float32 vehicle-frame points (x, y, z, r) -> Pillars, views into `buffers`.

    Feature count F is 10 with use_pillar_z_offset (OpenPCDet's zp) else 9; the buffers
    must have been allocated with the same F for this grid.
    """
    if points.dtype != np.float32 or points.ndim != 2 or points.shape[1] != 4:
        raise ValueError(f"points must be (N, 4) float32, got {points.dtype} {points.shape}")
    n_features = 10 if use_pillar_z_offset else 9
    want = (grid.max_pillars, grid.max_points_per_pillar, n_features)
    if buffers.features.shape != want or buffers.pillar_of_cell.shape != grid.shape:
        raise ValueError(f"buffers are for features {buffers.features.shape} on a {buffers.pillar_of_cell.shape} grid, "
                         f"this grid needs {want} on {grid.shape}: allocate them for this grid")
    points = np.ascontiguousarray(points)
    lo = np.array([grid.x_range_m[0], grid.y_range_m[0], grid.z_range_m[0]], np.float64)
    hi = np.array([grid.x_range_m[1], grid.y_range_m[1], grid.z_range_m[1]], np.float64)
    P, n_drop_pts, n_drop_pil, n_in_drop, n_out = _pillarize_kernel(
        points, lo, hi, float(grid.pillar_size_m), bool(use_pillar_z_offset),
        buffers.pillar_of_cell, buffers.cell_of_point, buffers.features, buffers.cells, buffers.n_points)
    return Pillars(buffers.features[:P], buffers.cells[:P], buffers.n_points[:P],
                   int(n_drop_pts), int(n_drop_pil), int(n_in_drop), int(n_out))


@njit(cache=True)
def _scatter_kernel(vectors, cells, out):
    out[:, :, :, :] = 0.0
    P, C = vectors.shape
    for p in range(P):
        iy = cells[p, 0]
        ix = cells[p, 1]
        for c in range(C):
            out[0, c, iy, ix] = vectors[p, c]


def _check_scatter(vectors: np.ndarray, cells: np.ndarray, grid: GridConfig, out: np.ndarray, n_images: int) -> None:
    ny, nx = grid.shape
    if vectors.dtype != np.float32 or vectors.ndim != 2:
        raise ValueError(f"vectors must be (P, C) float32, got {vectors.dtype} {vectors.shape}")
    if cells.dtype != np.int32 or cells.shape != (vectors.shape[0], 2):
        raise ValueError(f"cells must be ({vectors.shape[0]}, 2) int32, got {cells.dtype} {cells.shape}")
    if out.dtype != np.float32 or out.shape != (n_images, vectors.shape[1], ny, nx) or not out.flags.c_contiguous:
        raise ValueError(f"out must be a C-contiguous ({n_images}, {vectors.shape[1]}, {ny}, {nx}) float32 buffer, "
                         f"got {out.dtype} {out.shape}")
    if len(cells) and (cells[:, 0].min() < 0 or cells[:, 0].max() >= ny or cells[:, 1].min() < 0 or cells[:, 1].max() >= nx):
        raise ValueError(f"cells outside the {ny}x{nx} grid")


def scatter(vectors: np.ndarray, cells: np.ndarray, grid: GridConfig, out: np.ndarray) -> np.ndarray:
    """Pillar vectors (P, C) float32 at cells (P, 2) int32 (iy, ix) -> pseudo-image `out`
    (1, C, ny, nx) float32, cleared first; cells without a pillar are zero. Returns `out`."""
    _check_scatter(vectors, cells, grid, out, 1)
    _scatter_kernel(np.ascontiguousarray(vectors), np.ascontiguousarray(cells), out)
    return out


@njit(cache=True)
def _scatter_with_mirrored_kernel(vectors, vectors_mirrored, cells, out):
    out[:, :, :, :] = 0.0
    P, C = vectors.shape
    ny = out.shape[2]
    for p in range(P):
        iy = cells[p, 0]
        ix = cells[p, 1]
        for c in range(C):
            out[0, c, iy, ix] = vectors[p, c]
            out[1, c, ny - 1 - iy, ix] = vectors_mirrored[p, c]


def scatter_with_mirrored(vectors: np.ndarray, vectors_mirrored: np.ndarray, cells: np.ndarray, grid: GridConfig,
                          out: np.ndarray) -> np.ndarray:
    """Both passes' pseudo-images on a grid symmetric in y, in one loop over the cells: out (2, C, ny, nx)
    float32, cleared first; out[0] is scatter(vectors, cells), out[1] scatter(vectors_mirrored, the
    cells mirrored iy -> ny - 1 - iy) (pillar_net.mirror_cells), without the mirrored cells' array
    or a second check of the cells. Returns `out`."""
    _check_scatter(vectors, cells, grid, out, 2)
    if vectors_mirrored.dtype != np.float32 or vectors_mirrored.shape != vectors.shape:
        raise ValueError(f"vectors_mirrored must be float32 {vectors.shape}, got {vectors_mirrored.dtype} "
                         f"{vectors_mirrored.shape}")
    _scatter_with_mirrored_kernel(np.ascontiguousarray(vectors), np.ascontiguousarray(vectors_mirrored),
                                  np.ascontiguousarray(cells), out)
    return out
