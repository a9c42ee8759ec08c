"""grid_cells' two kernels against numpy: the flat cell of each point, and slot assignment done in
chunks (as pillarize does past grid.max_points) equal to one pass over all points."""

import numpy as np
import pytest

from agopp.runtime.pipeline.grid_cells import (N_DROPPED_POINTS, N_DROPPED_SLOTS, N_OUTSIDE_POINTS,
                                               N_POINTS_IN_DROPPED_SLOTS, N_SLOTS, assign_points_to_slots,
                                               flat_cells_of_points)

LO = np.array([0.0, -1.0, -0.5])
HI = np.array([2.0, 1.0, 1.5])


def points(seed, n):
    rng = np.random.default_rng(seed)
    xyz = rng.uniform(LO - 0.3, HI + 0.3, (n, 3))
    # on the edges: x = x_hi (out), the low corner, the largest float32 below x_hi, y = y_hi, z = z_hi (out)
    xyz[:5] = [HI[0], 0, 0], [LO[0], LO[1], LO[2]], [0, 0, 0], [1, 1, 0], [1, 0, HI[2]]
    out = np.hstack([xyz, rng.uniform(0, 1, (n, 1))]).astype(np.float32)
    out[2, 0] = np.nextafter(np.float32(HI[0]), np.float32(0))
    return out


@pytest.mark.parametrize("shape", [(1, 10, 8), (4, 10, 8)])
def test_flat_cells_match_numpy(shape):
    pts = points(0, 3000)
    size = (HI - LO) / np.array(shape[::-1], np.float64)
    out = np.empty(len(pts), np.int32)
    flat_cells_of_points(pts, 0, len(pts), LO, HI, size, np.array(shape, np.int64), out)
    p = pts[:, :3].astype(np.float64)
    inside = np.all((p >= LO) & (p < HI), axis=1)
    idx = np.minimum(np.floor((p - LO) / size).astype(np.int64), np.array(shape[::-1]) - 1)  # ix, iy, iz
    if shape[0] == 1:
        idx[:, 2] = 0
    want = np.where(inside, (idx[:, 2] * shape[1] + idx[:, 1]) * shape[2] + idx[:, 0], -1)
    np.testing.assert_array_equal(out, want)
    nz, ny, nx = shape
    iz_of_z0 = 0 if nz == 1 else int(0.5 / ((HI[2] - LO[2]) / nz))  # z = 0 is 0.5 above z_lo
    assert list(out[:5]) == [-1, 0, (iz_of_z0 * ny + ny // 2) * nx + nx - 1, -1, -1]


def assign(pts, cells, n_cells, max_slots, K, chunk):
    slot_of_cell = np.full(n_cells, -1, np.int32)
    values = np.zeros((max_slots, K, 6), np.float32)
    slot_cell = np.zeros(max_slots, np.int32)
    n_points = np.zeros(max_slots, np.int32)
    counts = np.zeros(5, np.int64)
    for start in range(0, len(pts), chunk):
        assign_points_to_slots(pts, start, cells[start:start + chunk], slot_of_cell, values, slot_cell, n_points,
                               counts)
    return values, slot_cell, n_points, counts


def test_assignment_by_chunks_equals_numpy_first_points():
    rng = np.random.default_rng(1)
    pts = points(1, 2000)
    cells = rng.integers(-1, 60, len(pts)).astype(np.int32)
    max_slots, K = 40, 3
    values, slot_cell, n_points, counts = assign(pts, cells, 60, max_slots, K, len(pts))
    # numpy: slots in first-point order, the first max_slots cells only, the first K points of each
    inside = cells >= 0
    first_seen = [c for i, c in enumerate(cells) if c >= 0 and c not in cells[:i]]
    kept = first_seen[:max_slots]
    assert counts[N_SLOTS] == len(kept) and list(slot_cell[:len(kept)]) == kept
    for s, c in enumerate(kept):
        mine = pts[cells == c][:K, :4]
        assert n_points[s] == len(mine)
        np.testing.assert_array_equal(values[s, :len(mine), :4], mine)
        assert not values[s, :, 4:].any()
    in_kept = np.isin(cells, kept)
    assert counts[N_OUTSIDE_POINTS] == (~inside).sum()
    assert counts[N_DROPPED_SLOTS] == len(first_seen) - len(kept)
    assert counts[N_POINTS_IN_DROPPED_SLOTS] == (inside & ~in_kept).sum()
    assert counts[N_DROPPED_POINTS] == sum(max(0, (cells == c).sum() - K) for c in kept)
    for chunk in (1, 7, 333):
        again = assign(pts, cells, 60, max_slots, K, chunk)
        for a, b in zip(again, (values, slot_cell, n_points, counts)):
            np.testing.assert_array_equal(a, b)
