"""Points -> grid cells -> slots (numba): the assignment step that pillars (runtime/pipeline/pillars.py)
and voxels (trainer/voxels.py) share. A pillar is a voxel grid one cell tall.

A point's cell, in float64 from the float32 point, clamped to n - 1 where rounding would put a point
just below an upper edge one cell out:

    ix = floor((x - x_lo) / sx), iy = floor((y - y_lo) / sy), iz = floor((z - z_lo) / sz)

flattened to (iz * ny + iy) * nx + ix. A point belongs to the grid when lo <= p < hi on all three
axes (half-open); a grid of nz = 1 tests z against its range and puts every point in iz = 0.

Slots (pillars, voxels) come in first-point order and points in input order: a slot keeps its
first K points (x, y, z, r, copied into values[slot, k, :4]). A non-empty cell met after every
slot is taken is dropped with its points, and counted.
"""

from __future__ import annotations

import numpy as np
from numba import njit

# counts[] written by assign_points_to_slots, carried from one chunk of points to the next
N_SLOTS, N_DROPPED_POINTS, N_DROPPED_SLOTS, N_POINTS_IN_DROPPED_SLOTS, N_OUTSIDE_POINTS = range(5)


# A point's cell in a loop of its own, before the loop that assigns points to slots in order: with
# no dependence from one point to the next it vectorizes (the float64 divisions were most of the old
# single loop's time). nogil, as the back-projection's: Detector.front may run in a thread of its own.
@njit(cache=True, nogil=True)
def flat_cells_of_points(points, start, stop, lo, hi, size, shape, out):
    """out[i - start] = the flat cell of points[i] for i in [start, stop), or -1 outside the grid.
    lo, hi, size: (3,) float64 x, y, z; shape: (3,) int64 (nz, ny, nx)."""
    nz, ny, nx = shape[0], shape[1], shape[2]
    for i in range(start, stop):
        x = np.float64(points[i, 0])
        y = np.float64(points[i, 1])
        z = np.float64(points[i, 2])
        if lo[0] <= x < hi[0] and lo[1] <= y < hi[1] and lo[2] <= z < hi[2]:
            ix = min(int(np.floor((x - lo[0]) / size[0])), nx - 1)
            iy = min(int(np.floor((y - lo[1]) / size[1])), ny - 1)
            # pillars (nz = 1): no third division (LLVM takes the loop-invariant test out of the loop)
            iz = 0 if nz == 1 else min(int(np.floor((z - lo[2]) / size[2])), nz - 1)
            out[i - start] = (iz * ny + iy) * nx + ix
        else:
            out[i - start] = -1


@njit(cache=True, nogil=True)
def assign_points_to_slots(points, start, cell_of_point, slot_of_cell, values, slot_cell, n_points, counts):
    """Assign points[start + j] (j < len(cell_of_point), their flat cells from flat_cells_of_points)
    to slots. slot_of_cell (flat): slot index, -1 empty, -2 dropped; cleared by the caller once a frame.
    values (S, K, F >= 4): a kept point's x, y, z, r go to values[slot, k, :4]. slot_cell[slot] = its
    flat cell; n_points[slot] = points kept. counts: the N_* totals above, updated in place."""
    max_slots, K = values.shape[0], values.shape[1]
    for j in range(cell_of_point.shape[0]):
        cell = cell_of_point[j]
        if cell < 0:
            counts[N_OUTSIDE_POINTS] += 1
            continue
        s = slot_of_cell[cell]
        if s == -2:
            counts[N_POINTS_IN_DROPPED_SLOTS] += 1
            continue
        if s == -1:
            if counts[N_SLOTS] >= max_slots:
                slot_of_cell[cell] = -2
                counts[N_DROPPED_SLOTS] += 1
                counts[N_POINTS_IN_DROPPED_SLOTS] += 1
                continue
            s = counts[N_SLOTS]
            counts[N_SLOTS] = s + 1
            slot_of_cell[cell] = s
            slot_cell[s] = cell
            n_points[s] = 0
        k = n_points[s]
        if k >= K:
            counts[N_DROPPED_POINTS] += 1
            continue
        for c in range(4):
            values[s, k, c] = points[start + j, c]
        n_points[s] = k + 1
