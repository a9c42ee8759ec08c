"""Points -> voxels (numba): the preprocessing of the voxel variants, SECOND and VoxelNet
(trainer/voxel_model.py). The pillar variants' is runtime/pipeline/pillars.py; both assign points
with runtime/pipeline/grid_cells.py.

Voxel cells over grid's ranges at network.voxel.size_m = (sx, sy, sz): ix = floor((x - x_lo) / sx),
iy = floor((y - y_lo) / sy), iz = floor((z - z_lo) / sz), computed in float64 from the float32
point and each clamped to n - 1 where rounding would put a point just below the upper edge one
cell out. A point belongs to the grid when lo <= p < hi on all three axes (half-open).

Voxels come in first-point order and points in input order: a voxel keeps its first T points
(x, y, z, r) as they are; what each model encodes from them is its VFE's business. Slots past a
voxel's n_points are zero. A non-empty cell met after max_voxels voxels is dropped with its
points, and counted.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from agopp.runtime.config import GridConfig, VoxelConfig
from agopp.runtime.pipeline.grid_cells import (N_DROPPED_POINTS, N_DROPPED_SLOTS, N_OUTSIDE_POINTS,
                                               N_POINTS_IN_DROPPED_SLOTS, N_SLOTS, assign_points_to_slots,
                                               flat_cells_of_points)

N_POINT_VALUES = 4  # x, y, z, r


@dataclass(frozen=True)
class VoxelBuffers:
    """Reused between frames: allocated once for a grid and voxel config, written by every voxelize()."""

    points: np.ndarray  # (max_voxels, T, 4) float32
    coords: np.ndarray  # (max_voxels, 3) int32 (iz, iy, ix)
    n_points: np.ndarray  # (max_voxels,) int32
    voxel_of_cell: np.ndarray  # (nz, ny, nx) int32: voxel index, -1 empty, -2 past max_voxels

    @classmethod
    def allocate(cls, grid: GridConfig, voxel: VoxelConfig) -> "VoxelBuffers":
        return cls(np.zeros((voxel.max_voxels, voxel.max_points_per_voxel, N_POINT_VALUES), np.float32),
                   np.zeros((voxel.max_voxels, 3), np.int32), np.zeros(voxel.max_voxels, np.int32),
                   np.full(voxel.shape(grid), -1, np.int32))


@dataclass(frozen=True)
class Voxels:
    """voxelize() output, voxels in first-point order; the arrays are views into the buffers.

    points     (V, T, 4) float32 x, y, z, r of each kept point, vehicle frame; slots past n_points are zero
    coords     (V, 3) int32 (iz, iy, ix) voxel cell
    n_points   (V,) int32 points kept in each voxel, 1..T
    n_dropped_points   points not kept because their voxel already held T
    n_dropped_voxels   distinct non-empty cells not made voxels because max_voxels were taken
    n_points_in_dropped_voxels  points that fell in those cells
    n_outside_points   points outside the grid's x, y or z range (skipped)
    """

    points: np.ndarray
    coords: np.ndarray
    n_points: np.ndarray
    n_dropped_points: int
    n_dropped_voxels: int
    n_points_in_dropped_voxels: int
    n_outside_points: int


@njit(cache=True)
def _voxelize_kernel(points, lo, hi, size, voxel_of_cell, cell_of_point, out_points, coords, n_points):
    nz, ny, nx = voxel_of_cell.shape
    T = out_points.shape[1]
    # 1. Clear the cell map at the start: it holds the last frame's voxels.
    voxel_of_cell[:, :, :] = -1
    # 2. Assign points to voxels in input order, keeping the first T of each (grid_cells, as the
    #    pillarizer). A voxel's flat cell goes to coords[:, 0] and is split into (iz, iy, ix) below.
    counts = np.zeros(5, np.int64)
    flat_cells_of_points(points, 0, points.shape[0], lo, hi, size, np.array([nz, ny, nx], np.int64), cell_of_point)
    assign_points_to_slots(points, 0, cell_of_point, voxel_of_cell.reshape(-1), out_points, coords[:, 0], n_points,
                           counts)
    n_voxels = counts[N_SLOTS]
    for v in range(n_voxels):
        cell = coords[v, 0]
        coords[v, 0] = cell // (ny * nx)
        coords[v, 1] = (cell // nx) % ny
        coords[v, 2] = cell % nx
    # 3. Zero each voxel's padding (the last frame's points may be there).
    for v in range(n_voxels):
        for k in range(n_points[v], T):
            for c in range(4):
                out_points[v, k, c] = 0.0
    return (n_voxels, counts[N_DROPPED_POINTS], counts[N_DROPPED_SLOTS], counts[N_POINTS_IN_DROPPED_SLOTS],
            counts[N_OUTSIDE_POINTS])


def voxelize(points: np.ndarray, grid: GridConfig, voxel: VoxelConfig, buffers: VoxelBuffers) -> Voxels:
    """(N, 4) float32 vehicle-frame points (x, y, z, r) -> Voxels, views into `buffers` (allocated
    for this grid and voxel config) that last until the next call."""
    if points.dtype != np.float32 or points.ndim != 2 or points.shape[1] != N_POINT_VALUES:
        raise ValueError(f"points must be (N, 4) float32, got {points.dtype} {points.shape}")
    want = (voxel.max_voxels, voxel.max_points_per_voxel, N_POINT_VALUES)
    if buffers.points.shape != want or buffers.voxel_of_cell.shape != voxel.shape(grid):
        raise ValueError(f"buffers are for points {buffers.points.shape} on a {buffers.voxel_of_cell.shape} grid, "
                         f"this config needs {want} on {voxel.shape(grid)}: allocate them for it")
    points = np.ascontiguousarray(points)
    lo = np.array([grid.x_range_m[0], grid.y_range_m[0], grid.z_range_m[0]], np.float64)
    hi = np.array([grid.x_range_m[1], grid.y_range_m[1], grid.z_range_m[1]], np.float64)
    V, n_drop_pts, n_drop_vox, n_in_drop, n_out = _voxelize_kernel(
        points, lo, hi, np.array(voxel.size_m, np.float64), buffers.voxel_of_cell,
        np.empty(points.shape[0], np.int32), buffers.points,
        buffers.coords, buffers.n_points)
    return Voxels(buffers.points[:V], buffers.coords[:V], buffers.n_points[:V], int(n_drop_pts), int(n_drop_vox),
                  int(n_in_drop), int(n_out))
