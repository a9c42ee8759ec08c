"""pillarize() and scatter() against their numpy twins, plus fixed edge cases."""

import dataclasses

import numpy as np
import pytest

from agopp.runtime.pipeline.pillars import PillarBuffers, pillarize, scatter, scatter_with_mirrored
from reference import pillars as reference


def random_points(seed, n, grid, outside_fraction=0.1):
    """Clustered points (so some pillars overflow M) plus a few outside the grid."""
    rng = np.random.default_rng(seed)
    lo = np.array([grid.x_range_m[0], grid.y_range_m[0], grid.z_range_m[0]])
    hi = np.array([grid.x_range_m[1], grid.y_range_m[1], grid.z_range_m[1]])
    centres = rng.uniform(lo, hi, size=(20, 3))
    pts = centres[rng.integers(0, 20, n)] + rng.normal(0, 0.05, (n, 3))
    n_out = int(n * outside_fraction)
    pts[:n_out] = rng.uniform(lo - 1.0, hi + 1.0, size=(n_out, 3))
    rng.shuffle(pts)
    r = rng.uniform(0, 1, (n, 1))
    return np.hstack([pts, r]).astype(np.float32)


def run(points, grid, use_zp=True):
    buf = PillarBuffers.allocate(grid, 10 if use_zp else 9)
    return pillarize(points, grid, buf, use_zp)


def assert_matches_reference(got, points, grid, use_zp=True):
    f, cells, n, drop_pts, drop_pil, in_drop, outside = reference.pillarize(points, grid, use_zp)
    np.testing.assert_array_equal(got.cells, cells)
    np.testing.assert_array_equal(got.n_points, n)
    np.testing.assert_allclose(got.features, f, atol=1e-6)
    assert (got.n_dropped_points, got.n_dropped_pillars, got.n_points_in_dropped_pillars, got.n_outside_points) == (
        drop_pts, drop_pil, in_drop, outside)


@pytest.mark.parametrize("seed", range(10))
def test_pillarize_matches_reference(seed, small_grid):
    points = random_points(seed, 3000, small_grid)
    got = run(points, small_grid)
    assert got.n_dropped_points > 0  # clusters overflow M = 16
    assert_matches_reference(got, points, small_grid)


@pytest.mark.parametrize("seed", range(3))
def test_pillarize_nine_features_matches_reference(seed, small_grid):
    points = random_points(seed, 2000, small_grid)
    got = run(points, small_grid, use_zp=False)
    assert got.features.shape[2] == 9
    assert_matches_reference(got, points, small_grid, use_zp=False)


@pytest.mark.parametrize("max_points", [1, 700, 3000])
def test_a_cloud_larger_than_max_points_gives_the_same_pillars(max_points, small_grid):
    """The cells are found a scratch buffer (grid.max_points) at a time; an augmented cloud can be
    larger, and every point must still count, in order."""
    points = random_points(4, 3000, small_grid)
    grid = dataclasses.replace(small_grid, max_points=max_points)
    got = run(points, grid)
    assert got.n_outside_points > 0 and got.n_dropped_points > 0
    assert_matches_reference(got, points, grid)


def test_nan_points_are_outside(small_grid):
    points = random_points(5, 500, small_grid)
    points[::7, 0] = np.nan
    points[3::11, 2] = np.inf
    got = run(points, small_grid)
    assert_matches_reference(got, points, small_grid)
    assert got.n_outside_points >= len(points[::7])


def test_empty_cloud(small_grid):
    got = run(np.zeros((0, 4), np.float32), small_grid)
    assert got.features.shape == (0, 16, 10) and got.cells.shape == (0, 2) and got.n_points.shape == (0,)
    assert (got.n_dropped_points, got.n_dropped_pillars, got.n_outside_points) == (0, 0, 0)


def float32_below(v):
    """The largest float32 strictly below the float64 v."""
    f = np.float32(v)
    return f if float(f) < v else np.nextafter(f, np.float32(-np.inf))


def float32_at_or_above(v):
    f = np.float32(v)
    return f if float(f) >= v else np.nextafter(f, np.float32(np.inf))


def test_points_on_range_edges(small_grid):
    """Edges compare the float32 point with the float64 range (2.56 as float32 is just below 2.56)."""
    g = small_grid
    pts = np.array([
        [g.x_range_m[0], float32_at_or_above(g.y_range_m[0]), g.z_range_m[0], 0.5],  # low corner: cell (0, 0)
        [float32_below(g.x_range_m[1]), float32_below(g.y_range_m[1]), 0.0, 0.0],  # just below the top: last cell
        [float32_at_or_above(g.x_range_m[1]), 0.0, 0.0, 0.0],   # x at x_hi: outside
        [1.0, float32_at_or_above(g.y_range_m[1]), 0.0, 0.0],   # y at y_hi: outside
        [1.0, 0.0, g.z_range_m[1], 0.0],                        # z = z_hi: outside
        [1.0, 0.0, float32_below(g.z_range_m[0]), 0.0],         # just below z_lo: outside
        [float32_at_or_above(0.08), 0.0, 0.0, 0.0],             # on a pillar boundary: the upper pillar
    ], np.float32)
    got = run(pts, g)
    ny, nx = g.shape
    assert got.n_outside_points == 4
    np.testing.assert_array_equal(got.cells, [[0, 0], [ny - 1, nx - 1], [ny // 2, 1]])
    assert_matches_reference(got, pts, g)


def test_more_than_M_points_keeps_the_first_M(small_grid):
    M = small_grid.max_points_per_pillar
    pts = np.zeros((M + 5, 4), np.float32)
    pts[:, 0] = 1.01
    pts[:, 1] = 0.01
    pts[:, 2] = np.arange(M + 5) * 0.01
    got = run(pts, small_grid)
    assert got.n_pillars == 1 and got.n_points[0] == M and got.n_dropped_points == 5
    np.testing.assert_allclose(got.features[0, :, 2], pts[:M, 2])
    # xc, yc, zc are from the mean of the kept points only
    np.testing.assert_allclose(got.features[0, :, 6], pts[:M, 2] - pts[:M, 2].astype(np.float64).mean(), atol=1e-6)
    # xp from the pillar centre: x cell 12 of 8 cm has its centre at 1.0 m
    np.testing.assert_allclose(got.features[0, :, 7], 1.01 - 1.0, atol=1e-6)
    # zp from the z range centre (-0.5 + 2.5) / 2 = 1.0
    np.testing.assert_allclose(got.features[0, :, 9], pts[:M, 2] - 1.0, atol=1e-6)


def test_more_than_max_pillars(small_grid):
    g = dataclasses.replace(small_grid, max_pillars=5)
    # 8 distinct cells along x, two points each, then one more point in a dropped cell
    xs = np.repeat(0.04 + 0.08 * np.arange(8), 2)
    pts = np.zeros((17, 4), np.float32)
    pts[:16, 0] = xs
    pts[16, 0] = xs[-1]
    got = run(pts, g)
    assert got.n_pillars == 5 and got.n_dropped_pillars == 3 and got.n_points_in_dropped_pillars == 7
    np.testing.assert_array_equal(got.cells[:, 1], np.arange(5))
    assert_matches_reference(got, pts, g)


def test_padding_is_zero_after_reuse(small_grid):
    """A buffer reused for a sparser frame holds no stale values in padded slots."""
    buf = PillarBuffers.allocate(small_grid, 10)
    pillarize(random_points(0, 3000, small_grid), small_grid, buf, True)
    pts = np.array([[1.0, 0.0, 0.0, 0.3]], np.float32)
    got = pillarize(pts, small_grid, buf, True)
    assert got.n_pillars == 1
    assert np.all(got.features[0, 1:] == 0)


def test_bad_inputs_refused(small_grid):
    buf = PillarBuffers.allocate(small_grid, 10)
    with pytest.raises(ValueError, match="float32"):
        pillarize(np.zeros((3, 4)), small_grid, buf, True)
    with pytest.raises(ValueError, match="allocate them"):
        pillarize(np.zeros((3, 4), np.float32), small_grid, buf, False)


@pytest.mark.parametrize("seed", range(3))
def test_scatter_matches_reference(seed, small_grid):
    points = random_points(seed, 2000, small_grid)
    pil = run(points, small_grid)
    vectors = np.random.default_rng(seed).normal(size=(pil.n_pillars, 8)).astype(np.float32)
    ny, nx = small_grid.shape
    out = np.full((1, 8, ny, nx), 7.0, np.float32)  # stale values must be cleared
    got = scatter(vectors, pil.cells, small_grid, out)
    assert got is out
    np.testing.assert_array_equal(got, reference.scatter(vectors, pil.cells, small_grid))


@pytest.mark.parametrize("seed", range(3))
def test_scatter_with_mirrored_is_two_reference_scatters(seed, small_grid):
    points = random_points(seed, 2000, small_grid)
    pil = run(points, small_grid)
    rng = np.random.default_rng(seed)
    vectors, vectors_m = rng.normal(size=(2, pil.n_pillars, 8)).astype(np.float32)
    ny, nx = small_grid.shape
    out = np.full((2, 8, ny, nx), 7.0, np.float32)  # stale values must be cleared
    assert scatter_with_mirrored(vectors, vectors_m, pil.cells, small_grid, out) is out
    cells_m = pil.cells.copy()
    cells_m[:, 0] = ny - 1 - cells_m[:, 0]
    np.testing.assert_array_equal(out[:1], reference.scatter(vectors, pil.cells, small_grid))
    np.testing.assert_array_equal(out[1:], reference.scatter(vectors_m, cells_m, small_grid))
    with pytest.raises(ValueError, match="out must be"):
        scatter_with_mirrored(vectors, vectors_m, pil.cells, small_grid, out[:1])
    with pytest.raises(ValueError, match="vectors_mirrored"):
        scatter_with_mirrored(vectors, vectors_m[:-1], pil.cells, small_grid, out)


def test_scatter_refuses_wrong_shapes(small_grid):
    ny, nx = small_grid.shape
    with pytest.raises(ValueError, match="out must be"):
        scatter(np.zeros((2, 8), np.float32), np.zeros((2, 2), np.int32), small_grid, np.zeros((1, 4, ny, nx), np.float32))
    with pytest.raises(ValueError, match="outside"):
        scatter(np.zeros((1, 8), np.float32), np.array([[ny, 0]], np.int32), small_grid, np.zeros((1, 8, ny, nx), np.float32))
