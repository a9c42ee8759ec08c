"""Points -> voxels (numba): the preprocessing of the voxel variants, SECOND and VoxelNet
(trainer/voxel_model.py). The pillar variants' is runtime/pipeline/pillars.py, which this mirrors.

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
def _voxelize_kernel(points, lo, hi, size, voxel_of_cell, out_points, coords, n_points):
    nz, ny, nx = voxel_of_cell.shape
    max_voxels, T, _ = out_points.shape
    # 1. Clear the cell map at the start: it holds the last frame's voxels.
    voxel_of_cell[:, :, :] = -1
    n_voxels = 0
    n_dropped_points = 0
    n_dropped_voxels = 0
    n_in_dropped = 0
    n_outside = 0
    # 2. Assign points to voxels in input order, keeping the first T of each.
    for i in range(points.shape[0]):
        x = np.float64(points[i, 0])
        y = np.float64(points[i, 1])
        z = np.float64(points[i, 2])
        if not (lo[0] <= x < hi[0] and lo[1] <= y < hi[1] and lo[2] <= z < hi[2]):
            n_outside += 1
            continue
        ix = min(int(np.floor((x - lo[0]) / size[0])), nx - 1)
        iy = min(int(np.floor((y - lo[1]) / size[1])), ny - 1)
        iz = min(int(np.floor((z - lo[2]) / size[2])), nz - 1)
        v = voxel_of_cell[iz, iy, ix]
        if v == -2:
            n_in_dropped += 1
            continue
        if v == -1:
            if n_voxels >= max_voxels:
                voxel_of_cell[iz, iy, ix] = -2
                n_dropped_voxels += 1
                n_in_dropped += 1
                continue
            v = n_voxels
            n_voxels += 1
            voxel_of_cell[iz, iy, ix] = v
            coords[v, 0] = iz
            coords[v, 1] = iy
            coords[v, 2] = ix
            n_points[v] = 0
        k = n_points[v]
        if k >= T:
            n_dropped_points += 1
            continue
        for c in range(4):
            out_points[v, k, c] = points[i, c]
        n_points[v] = k + 1
    # 3. Zero each voxel's padding (the last frame's points may be there).
    for v in range(n_voxels):
        for k in range(n_points[v], T):
            for c in range(4):
                out_points[v, k, c] = 0.0
    return n_voxels, n_dropped_points, n_dropped_voxels, n_in_dropped, n_outside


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
        points, lo, hi, np.array(voxel.size_m, np.float64), buffers.voxel_of_cell, buffers.points,
        buffers.coords, buffers.n_points)
    return Voxels(buffers.points[:V], buffers.coords[:V], buffers.n_points[:V], int(n_drop_pts), int(n_drop_vox),
                  int(n_in_drop), int(n_out))
