"""Rotated BEV and 3D IoU against shapely (tests/reference/iou.py), fixed geometric cases
with hand values, and points-in-box counts against geometry.points_in_boxes_mask."""

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from agopp.runtime.errors import AgoppError
from agopp.runtime.geometry.frames import box_corners, points_in_boxes_mask
from agopp.runtime.geometry.iou import (
    bev_corners,
    bev_intersection_matrix,
    bev_iou_matrix,
    iou3d_matrix,
    points_in_boxes_count,
)
from reference import iou as ref


def random_boxes(rng, n, spread=2.0, size=(0.05, 3.0), offset=(0.0, 0.0, 0.0)):
    """Centres within `spread` of `offset`, so that about half the pairs overlap."""
    centres = rng.uniform(-spread, spread, (n, 3)) + np.asarray(offset)
    sizes = rng.uniform(size[0], size[1], (n, 3))
    heading = rng.uniform(-math.pi, math.pi, n)
    return np.column_stack([centres, sizes, heading])


def box(x=0.0, y=0.0, z=0.0, dx=1.0, dy=1.0, dz=1.0, heading=0.0):
    return np.array([[x, y, z, dx, dy, dz, heading]], dtype=np.float64)


def bev_iou(a, b):
    return bev_iou_matrix(a, b)[0, 0]


def iou3d(a, b):
    return iou3d_matrix(a, b)[0, 0]


# --- against shapely ---------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(8))
def test_random_pairs_match_shapely(seed):
    rng = np.random.default_rng(seed)
    a, b = random_boxes(rng, 45), random_boxes(rng, 45)  # 2025 pairs a seed
    got_bev = bev_iou_matrix(a, b)
    want_bev = ref.bev_iou_matrix(a, b)
    assert 0.2 < (want_bev > 0).mean() < 0.9  # the case mix really overlaps
    np.testing.assert_allclose(got_bev, want_bev, rtol=0, atol=1e-6)
    np.testing.assert_allclose(iou3d_matrix(a, b), ref.iou3d_matrix(a, b), rtol=0, atol=1e-6)
    np.testing.assert_allclose(bev_intersection_matrix(a, b), ref.bev_intersection_matrix(a, b), rtol=0, atol=1e-6)


@pytest.mark.parametrize("seed", range(3))
def test_random_pairs_at_large_coordinates_match_shapely(seed):
    rng = np.random.default_rng(100 + seed)
    a = random_boxes(rng, 30, offset=(100.0, -80.0, 3.0))
    b = random_boxes(rng, 30, offset=(100.0, -80.0, 3.0))
    np.testing.assert_allclose(bev_iou_matrix(a, b), ref.bev_iou_matrix(a, b), rtol=0, atol=1e-6)
    np.testing.assert_allclose(iou3d_matrix(a, b), ref.iou3d_matrix(a, b), rtol=0, atol=1e-6)
    # far from the origin the answer is that of the same pairs near it
    shift = np.array([100.0, -80.0, 3.0, 0, 0, 0, 0])
    np.testing.assert_allclose(bev_iou_matrix(a, b), bev_iou_matrix(a - shift, b - shift), rtol=0, atol=1e-9)


@pytest.mark.parametrize("seed", range(3))
def test_thin_and_mixed_scale_pairs_match_shapely(seed):
    rng = np.random.default_rng(200 + seed)
    a = random_boxes(rng, 30, spread=0.5, size=(0.001, 2.0))
    b = random_boxes(rng, 30, spread=0.5, size=(0.001, 2.0))
    a[::3, 3] = 1e-4  # needles
    np.testing.assert_allclose(bev_iou_matrix(a, b), ref.bev_iou_matrix(a, b), rtol=0, atol=1e-6)
    np.testing.assert_allclose(iou3d_matrix(a, b), ref.iou3d_matrix(a, b), rtol=0, atol=1e-6)


def test_axis_aligned_and_shared_edges_match_shapely(rng):
    # snapped centres, sizes and headings: many collinear and shared edges, coincident corners
    n = 40
    a = np.column_stack([rng.integers(-3, 4, (n, 3)) * 0.5, rng.integers(0, 5, (n, 3)) * 0.5,
                         rng.integers(-4, 4, n) * (math.pi / 2)])
    b = np.column_stack([rng.integers(-3, 4, (n, 3)) * 0.5, rng.integers(0, 5, (n, 3)) * 0.5,
                         rng.integers(-4, 4, n) * (math.pi / 2)])
    got = bev_iou_matrix(a, b)
    assert np.isfinite(got).all() and (got >= 0).all() and (got <= 1).all()
    np.testing.assert_allclose(got, ref.bev_iou_matrix(a, b), rtol=0, atol=1e-6)
    np.testing.assert_allclose(iou3d_matrix(a, b), ref.iou3d_matrix(a, b), rtol=0, atol=1e-6)


@pytest.mark.parametrize("noise", [1e-15, 1e-12, 1e-9])
def test_nearly_coincident_boxes_match_shapely(noise):
    # copies nudged by rounding-sized amounts: edges almost collinear, corners almost shared
    rng = np.random.default_rng(int(-math.log10(noise)))
    a = random_boxes(rng, 40, size=(0.1, 2.0))
    b = a + rng.normal(0, noise, a.shape) * np.array([1, 1, 1, 1, 1, 1, 1])
    # the same footprints described differently: a quarter turn with dx, dy swapped, half turns
    b[1::4, 6] += math.pi / 2
    b[1::4, 3:5] = b[1::4, 4:2:-1]
    b[2::4, 6] -= math.pi
    b[3::4, 6] += 2 * math.pi
    got = bev_iou_matrix(a, b)
    assert np.isfinite(got).all() and (got >= 0).all() and (got <= 1).all()
    np.testing.assert_allclose(got, ref.bev_iou_matrix(a, b), rtol=0, atol=1e-6)
    np.testing.assert_allclose(np.diag(got), 1.0, rtol=0, atol=1e-6)


def test_float32_input_is_the_float64_of_its_values(rng):
    a = random_boxes(rng, 20).astype(np.float32)
    b = random_boxes(rng, 25).astype(np.float32)
    got = bev_iou_matrix(a, b)
    assert got.dtype == np.float64 and got.shape == (20, 25)
    np.testing.assert_array_equal(got, bev_iou_matrix(a.astype(np.float64), b.astype(np.float64)))
    np.testing.assert_allclose(iou3d_matrix(a, b), ref.iou3d_matrix(a, b), rtol=0, atol=1e-6)


# --- fixed cases with hand values --------------------------------------------------------


def test_identical_boxes_give_one():
    for b in (box(), box(1.3, -2.1, 0.4, 2.2, 0.7, 1.9, 0.83), box(100.0, 50.0, 1.0, 0.3, 4.0, 2.0, -2.9)):
        assert abs(bev_iou(b, b) - 1.0) <= 1e-9
        assert abs(iou3d(b, b) - 1.0) <= 1e-9
        assert bev_iou(b, b) <= 1.0
    # (z + dz/2) - (z - dz/2) rounds past dz here; the IoU must not pass 1
    b = box(0.0, 0.0, 0.9999999999999999, 1.0, 1.0, 0.5, 0.0)
    assert 1.0 - 1e-9 <= iou3d(b, b) <= 1.0


@pytest.mark.parametrize("turn", [math.pi, -math.pi, 2 * math.pi, 3 * math.pi])
def test_heading_offset_of_pi_is_the_same_box(turn):
    a = box(0.5, 0.2, 0.1, 2.0, 0.8, 1.0, 0.4)
    b = a.copy()
    b[0, 6] += turn
    assert abs(bev_iou(a, b) - 1.0) <= 1e-9
    assert abs(iou3d(a, b) - 1.0) <= 1e-9


def test_nested_boxes():
    big = box(dx=2.0, dy=2.0, dz=2.0)
    small = box(0.2, -0.2, 0.1, 1.0, 1.0, 1.0, 0.7)  # turned: reaches 0.2 + (cos + sin) / 2 = 0.905 < 1
    assert bev_iou(big, small) == pytest.approx(1.0 / 4.0, abs=1e-12)
    assert iou3d(big, small) == pytest.approx(1.0 / 8.0, abs=1e-12)
    assert bev_intersection_matrix(big, small)[0, 0] == pytest.approx(1.0, abs=1e-12)


def test_touching_at_an_edge_is_zero():
    a = box(dx=2.0, dy=2.0)
    for b in (box(2.0, 0.0, dx=2.0, dy=2.0), box(0.0, -2.0, dx=2.0, dy=2.0), box(1.5, 0.3, dx=1.0, dy=0.5)):
        got = bev_iou(a, b)
        assert 0.0 <= got <= 1e-12
        assert 0.0 <= iou3d(a, b) <= 1e-12
    # both turned by the same angle, B moved by exactly A's length along A's own x axis
    th = 0.37
    a = box(1.0, 2.0, 0.0, 2.0, 1.0, 1.0, th)
    b = box(1.0 + 2.0 * math.cos(th), 2.0 + 2.0 * math.sin(th), 0.0, 2.0, 1.0, 1.0, th)
    assert 0.0 <= bev_iou(a, b) <= 1e-12


def test_touching_at_a_corner_is_zero():
    a = box(dx=2.0, dy=2.0)
    assert bev_iou(a, box(2.0, 2.0, dx=2.0, dy=2.0)) == 0.0
    # a diamond whose tip touches A's corner
    tip = box(1.0 + math.sqrt(0.5), 1.0 + math.sqrt(0.5), dx=1.0, dy=1.0, heading=math.pi / 4)
    assert 0.0 <= bev_iou(a, tip) <= 1e-12


def test_far_apart_is_zero():
    assert bev_iou(box(), box(10.0, -5.0)) == 0.0
    assert iou3d(box(), box(10.0, -5.0)) == 0.0
    # overlapping from above but stacked: BEV overlaps, 3D does not
    assert bev_iou(box(), box(z=3.0)) == pytest.approx(1.0, abs=1e-12)
    assert iou3d(box(), box(z=3.0)) == 0.0


def test_turned_ninety_degrees():
    a = box(dx=4.0, dy=2.0)
    b = box(dx=4.0, dy=2.0, heading=math.pi / 2)  # a cross: 2 x 2 in common
    assert bev_iou(a, b) == pytest.approx(4.0 / 12.0, abs=1e-12)
    # a square against itself turned 45 degrees: a regular octagon of inradius 1
    sq = box(dx=2.0, dy=2.0)
    octagon = 8.0 * (math.sqrt(2.0) - 1.0)
    got = bev_intersection_matrix(sq, box(dx=2.0, dy=2.0, heading=math.pi / 4))[0, 0]
    assert got == pytest.approx(octagon, abs=1e-12)


def test_vertical_overlap_is_rule_four():
    a = box(dx=2.0, dy=1.0, dz=2.0)
    b = box(0.0, 0.0, 1.0, dx=2.0, dy=1.0, dz=2.0)  # half the height in common
    assert bev_iou(a, b) == pytest.approx(1.0, abs=1e-12)
    assert iou3d(a, b) == pytest.approx(1.0 / 3.0, abs=1e-12)  # 2 / (4 + 4 - 2)
    c = box(1.0, 0.0, 1.0, dx=2.0, dy=1.0, dz=2.0)  # and half the footprint
    assert iou3d(a, c) == pytest.approx(1.0 / 7.0, abs=1e-12)  # 1 / (4 + 4 - 1)


def test_zero_size_boxes_give_zero_not_nan():
    a = box(dx=2.0, dy=2.0)
    for z in (box(dx=0.0), box(dy=0.0), box(dx=0.0, dy=0.0, dz=0.0), box(dz=0.0)):
        for got in (bev_iou_matrix(a, z), bev_iou_matrix(z, a), iou3d_matrix(a, z), iou3d_matrix(z, a)):
            assert np.isfinite(got).all() and (got >= 0).all()
    assert bev_iou(a, box(dx=0.0)) == 0.0
    assert iou3d(a, box(dz=0.0)) == 0.0
    point = box(dx=0.0, dy=0.0, dz=0.0)
    assert bev_iou(point, point) == 0.0  # zero union
    assert iou3d(point, point) == 0.0
    flat = box(dz=0.0)
    assert bev_iou(flat, flat) == pytest.approx(1.0, abs=1e-12)
    assert iou3d(flat, flat) == 0.0


def test_very_thin_boxes():
    t = 1e-3
    a = box(dx=2.0, dy=t)
    assert bev_iou(a, box(dx=2.0, dy=t, heading=math.pi / 2)) == pytest.approx(t * t / (4 * t - t * t), rel=1e-9)
    assert bev_iou(a, box(0.0, t / 2, dx=2.0, dy=t)) == pytest.approx(1.0 / 3.0, rel=1e-9)
    assert abs(bev_iou(a, a) - 1.0) <= 1e-9


def test_iou_is_symmetric(rng):
    a, b = random_boxes(rng, 30), random_boxes(rng, 30)
    np.testing.assert_allclose(bev_iou_matrix(a, b), bev_iou_matrix(b, a).T, rtol=0, atol=1e-12)
    np.testing.assert_allclose(iou3d_matrix(a, b), iou3d_matrix(b, a).T, rtol=0, atol=1e-12)


def test_bev_corners_are_box_corners_bottom_face_counter_clockwise(rng):
    b = random_boxes(rng, 50)
    corners = bev_corners(b)
    assert corners.shape == (50, 4, 2) and corners.dtype == np.float64
    np.testing.assert_allclose(corners, box_corners(b)[:, :4, :2], rtol=0, atol=1e-12)
    x, y = corners[..., 0], corners[..., 1]
    twice_area = (x * np.roll(y, -1, axis=1) - np.roll(x, -1, axis=1) * y).sum(axis=1)
    np.testing.assert_allclose(twice_area / 2, b[:, 3] * b[:, 4], rtol=1e-12)  # > 0: counter-clockwise
    np.testing.assert_array_equal(bev_corners(box(1.0, 2.0, dx=4.0, dy=2.0))[0],
                                  [[3.0, 3.0], [-1.0, 3.0], [-1.0, 1.0], [3.0, 1.0]])


# --- properties --------------------------------------------------------------------------

finite = dict(allow_nan=False, allow_infinity=False)
# sizes 0 or from 1 mm: a subnormal size has a half that rounds to 0
size = st.one_of(st.just(0.0), st.floats(1e-3, 3, **finite))
# positions without subnormals: GEOS (the reference) raises a TopologyException on two zero-area
# boxes 2e-313 m apart, a case of its overlay, not of this project's geometry
place = dict(finite, allow_subnormal=False)
box_strategy = st.tuples(
    st.floats(-3, 3, **place), st.floats(-3, 3, **place), st.floats(-1, 1, **place),
    size, size, size, st.floats(-4, 4, **place),
)


@settings(max_examples=200, deadline=None)
@given(box_strategy, box_strategy)
# a box inside another, same centre and heading, long edges shared: IoU 0.375 (GEOS's floating
# overlay once gave this pair no area; tests/reference/iou.py)
@example((1.4375, 0.0, 0.0, 0.99999, 0.3125, 0.0, 3.569965560200899),
         (1.4375, 0.0, 0.0, 0.375, 0.3125, 0.0, 3.569965560200899))
def test_property_matches_shapely_and_is_bounded(pa, pb):
    a, b = np.array([pa]), np.array([pb])
    got = bev_iou_matrix(a, b)[0, 0]
    assert 0.0 <= got <= 1.0
    assert got == pytest.approx(ref.bev_iou_matrix(a, b)[0, 0], abs=1e-6)
    got3 = iou3d_matrix(a, b)[0, 0]
    assert 0.0 <= got3 <= 1.0
    assert got3 == pytest.approx(ref.iou3d_matrix(a, b)[0, 0], abs=1e-6)


@settings(max_examples=200, deadline=None)
@given(box_strategy, box_strategy, st.floats(-math.pi, math.pi, **finite),
       st.floats(-50, 50, **finite), st.floats(-50, 50, **finite))
def test_property_invariant_under_a_common_rigid_motion(pa, pb, phi, tx, ty):
    a, b = np.array([pa]), np.array([pb])

    def moved(x):
        c, s = math.cos(phi), math.sin(phi)
        out = x.copy()
        out[:, 0] = c * x[:, 0] - s * x[:, 1] + tx
        out[:, 1] = s * x[:, 0] + c * x[:, 1] + ty
        out[:, 6] = x[:, 6] + phi
        return out

    assert bev_iou_matrix(moved(a), moved(b))[0, 0] == pytest.approx(bev_iou_matrix(a, b)[0, 0], abs=1e-9)
    # with the same vertical extent, 3D IoU is BEV IoU
    b_level = b.copy()
    b_level[:, 2], b_level[:, 5] = a[:, 2], a[:, 5]
    if a[0, 5] > 0:
        assert iou3d_matrix(a, b_level)[0, 0] == pytest.approx(bev_iou_matrix(a, b_level)[0, 0], abs=1e-12)


# --- input checks and shapes -------------------------------------------------------------


def test_empty_inputs_give_empty_matrices(rng):
    b = random_boxes(rng, 3)
    empty = np.zeros((0, 7))
    for f in (bev_iou_matrix, iou3d_matrix, bev_intersection_matrix):
        assert f(empty, b).shape == (0, 3) and f(empty, b).dtype == np.float64
        assert f(b, empty).shape == (3, 0)
        assert f(empty, empty).shape == (0, 0)
    assert bev_corners(empty).shape == (0, 4, 2)


@pytest.mark.parametrize("bad, words", [
    (np.zeros((3, 6)), "shape (N, 7)"),
    (np.zeros(7), "shape (N, 7)"),
    (np.zeros((2, 7), dtype=np.int32), "float32 or float64"),
    ([[0, 0, 0, 1, 1, 1, 0]], "numpy array"),
    (np.array([[0, 0, 0, 1, 1, 1, 0], [0, 0, np.nan, 1, 1, 1, 0]]), "row 1 is not finite"),
    (np.array([[0, 0, 0, 1, -1, 1, 0.0]]), "row 0 has a negative size"),
])
def test_bad_boxes_are_refused_with_a_clear_message(bad, words):
    good = box()
    with pytest.raises(AgoppError, match="boxes a") as e:
        bev_iou_matrix(bad, good)
    assert words in str(e.value)
    with pytest.raises(AgoppError, match="boxes b"):
        iou3d_matrix(good, bad)


# --- points in boxes ---------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(5))
def test_points_in_boxes_count_matches_geometry_mask(seed):
    rng = np.random.default_rng(seed)
    boxes = random_boxes(rng, 25, spread=2.0, size=(0.1, 2.0))
    points = np.column_stack([rng.uniform(-3, 3, (20000, 3)), rng.uniform(0, 1, 20000)]).astype(np.float32)
    got = points_in_boxes_count(points, boxes)
    assert got.dtype == np.int64 and got.shape == (25,)
    np.testing.assert_array_equal(got, points_in_boxes_mask(points, boxes).sum(1))
    assert got.sum() > 0
    np.testing.assert_array_equal(points_in_boxes_count(points, boxes.astype(np.float32)),
                                  points_in_boxes_mask(points, boxes.astype(np.float32)).sum(1))


def test_points_on_faces_count_and_just_outside_do_not(rng):
    boxes = np.array([[1.0, -0.5, 0.25, 2.0, 1.0, 0.5, 0.0], [0.0, 0.0, 1.0, 1.0, 3.0, 2.0, 0.61]])
    corners = box_corners(boxes)
    # every corner, every face centre and points 1 mm outside each face, per box
    pts = []
    for b, c in zip(boxes, corners):
        pts.extend(c)
        centre = b[:3]
        for k in range(8):
            pts.append(centre + 1.001 * (c[k] - centre))  # just outside the corner
            pts.append(0.5 * (c[k] + c[(k + 1) % 8]))  # midway between two corners of one face
    pts = np.array(pts, dtype=np.float32)
    got = points_in_boxes_count(pts, boxes)
    np.testing.assert_array_equal(got, points_in_boxes_mask(pts, boxes).sum(1))
    assert got[0] >= 8  # the axis-aligned box's 8 corners are exact in float32 and lie on its faces
    # float64 points exactly on the faces of the axis-aligned box
    b = boxes[0]
    on = np.array([[b[0] + b[3] / 2, b[1], b[2]], [b[0], b[1] - b[4] / 2, b[2]], [b[0], b[1], b[2] + b[5] / 2],
                   [b[0] + b[3] / 2 + 1e-3, b[1], b[2]]])
    assert points_in_boxes_count(on, boxes[:1])[0] == 3


def test_points_in_boxes_count_edges_and_checks():
    boxes = box(dx=2.0, dy=2.0, dz=2.0)
    assert points_in_boxes_count(np.zeros((0, 4), dtype=np.float32), boxes).tolist() == [0]
    assert points_in_boxes_count(np.zeros((5, 3), dtype=np.float32), np.zeros((0, 7))).shape == (0,)
    assert points_in_boxes_count(np.zeros((5, 3), dtype=np.float32), boxes).tolist() == [5]
    with pytest.raises(AgoppError, match="points must have shape"):
        points_in_boxes_count(np.zeros((5, 2), dtype=np.float32), boxes)
    with pytest.raises(AgoppError, match="points must be a float32 or float64"):
        points_in_boxes_count(np.zeros((5, 3), dtype=np.int16), boxes)
    with pytest.raises(AgoppError, match="boxes must have shape"):
        points_in_boxes_count(np.zeros((5, 3), dtype=np.float32), np.zeros((1, 5)))
