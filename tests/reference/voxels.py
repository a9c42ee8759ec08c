"""Voxelization point by point, from the definitions trainer/voxels.py states: half-open ranges,
floor((p - lo) / size) per axis clamped to n - 1, voxels in first-point order, the first T
points of each kept as they are, no new voxel after max_voxels."""

import math

import numpy as np


def voxelize(points, grid, voxel):
    """Returns (points (V, T, 4) float32, coords (V, 3) int32 (iz, iy, ix), n_points (V,) int32,
    n_dropped_points, n_dropped_voxels, n_points_in_dropped_voxels, n_outside_points)."""
    lo = (grid.x_range_m[0], grid.y_range_m[0], grid.z_range_m[0])
    hi = (grid.x_range_m[1], grid.y_range_m[1], grid.z_range_m[1])
    nz, ny, nx = (round((h - l) / s) for l, h, s in zip(lo[::-1], hi[::-1], voxel.size_m[::-1]))
    T = voxel.max_points_per_voxel
    kept = {}  # (iz, iy, ix) -> points, insertion order = first-point order
    dropped_cells = set()
    full_drops = in_dropped = outside = 0
    for p in np.asarray(points, dtype=np.float32):
        xyz = [float(v) for v in p[:3]]
        if not all(l <= v < h for l, v, h in zip(lo, xyz, hi)):
            outside += 1
            continue
        ix, iy, iz = (math.floor((v - l) / s) for v, l, s in zip(xyz, lo, voxel.size_m))
        cell = (min(iz, nz - 1), min(iy, ny - 1), min(ix, nx - 1))
        if cell in dropped_cells:
            in_dropped += 1
        elif cell in kept:
            if len(kept[cell]) < T:
                kept[cell].append(p)
            else:
                full_drops += 1
        elif len(kept) < voxel.max_voxels:
            kept[cell] = [p]
        else:
            dropped_cells.add(cell)
            in_dropped += 1
    out = np.zeros((len(kept), T, 4), np.float32)
    coords = np.zeros((len(kept), 3), np.int32)
    n_points = np.zeros(len(kept), np.int32)
    for v, (cell, pts) in enumerate(kept.items()):
        out[v, :len(pts)] = pts
        coords[v] = cell
        n_points[v] = len(pts)
    return out, coords, n_points, full_drops, len(dropped_cells), in_dropped, outside
