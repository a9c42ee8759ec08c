"""Exact rotated box geometry in the vehicle frame (numba): BEV corners, rotated BEV
intersection by convex polygon clipping, BEV and 3D IoU as DATASET.md scores them, and
points-in-box counts for the scorer's "fewer than 5 points" rule.

Boxes are (N, 7) (x, y, z, dx, dy, dz, heading) in the vehicle frame: z at the box centre,
heading about +z, counter-clockwise seen from above (as `geometry.box_corners`).

    BEV IoU = area(A ∩ B) / (area A + area B - area(A ∩ B))
    3D IoU  = area(A ∩ B) * vertical overlap / (vol A + vol B - that)

A zero union gives 0. Everything is float64 inside. `pairwise_setup`, `is_apart`, `pair_iou` and
`corner_offsets` (with SIGN_X, SIGN_Y) are the njit building blocks the NMS, box-fusion and
mirror-pass kernels compile in.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..errors import AgoppError

# A convex quadrilateral clipped by 4 half-planes has at most 8 vertices. Rounding near a
# degenerate case can make the signs alternate along the polygon; even then a clip of n
# vertices gives at most n + n/2 (4 -> 6 -> 9 -> 13 -> 19), so 32 cannot overflow.
_MAX_POLY = 32

# Corner signs in geometry.box_corners' order: counter-clockwise from (+dx/2, +dy/2).
SIGN_X = np.array([0.5, -0.5, -0.5, 0.5])
SIGN_Y = np.array([0.5, 0.5, -0.5, -0.5])


def check_boxes(boxes: np.ndarray, name: str = "boxes") -> np.ndarray:
    """Check (N, 7) float32/float64 finite boxes with sizes >= 0; return a C-contiguous float64 copy."""
    if not isinstance(boxes, np.ndarray):
        raise AgoppError(f"{name} must be a numpy array of shape (N, 7), got {type(boxes).__name__}")
    if boxes.dtype not in (np.float32, np.float64):
        raise AgoppError(f"{name} must be float32 or float64, got {boxes.dtype}")
    if boxes.ndim != 2 or boxes.shape[1] != 7:
        raise AgoppError(f"{name} must have shape (N, 7) as (x, y, z, dx, dy, dz, heading), got {boxes.shape}")
    out = np.ascontiguousarray(boxes, dtype=np.float64)
    bad = ~np.isfinite(out).all(axis=1)
    if bad.any():
        raise AgoppError(f"{name} row {int(np.argmax(bad))} is not finite: {out[np.argmax(bad)].tolist()}")
    neg = (out[:, 3:6] < 0).any(axis=1)
    if neg.any():
        raise AgoppError(f"{name} row {int(np.argmax(neg))} has a negative size (dx, dy, dz) = "
                         f"{out[np.argmax(neg), 3:6].tolist()}")
    return out


@njit(cache=True)
def corner_offsets(boxes, sign_x, sign_y, out):
    """(N, 7) float64 boxes -> out (N, 4, 2): BEV corners relative to the box centre.

    Kept relative so that pairs are clipped in a frame centred near them: at x ~ 100 m the
    absolute coordinates would cost digits in every cross product.
    """
    for i in range(boxes.shape[0]):
        c = math.cos(boxes[i, 6])
        s = math.sin(boxes[i, 6])
        for k in range(4):
            lx = boxes[i, 3] * sign_x[k]
            ly = boxes[i, 4] * sign_y[k]
            out[i, k, 0] = c * lx - s * ly
            out[i, k, 1] = s * lx + c * ly


@njit(cache=True)
def _half_diagonals_kernel(boxes, out):
    """(N, 7) -> out (N,): the BEV circumradius of each box."""
    for i in range(boxes.shape[0]):
        out[i] = 0.5 * math.sqrt(boxes[i, 3] * boxes[i, 3] + boxes[i, 4] * boxes[i, 4])


@njit(cache=True)
def pairwise_setup(boxes, sign_x, sign_y):
    """What a kernel comparing boxes among themselves needs for `is_apart` and `pair_iou`:
    (corner offsets (N, 4, 2), circumradii (N,), two clipping buffers)."""
    off = np.empty((boxes.shape[0], 4, 2))
    corner_offsets(boxes, sign_x, sign_y, off)
    radius = np.empty(boxes.shape[0])
    _half_diagonals_kernel(boxes, radius)
    return off, radius, np.empty((_MAX_POLY, 2)), np.empty((_MAX_POLY, 2))


@njit(cache=True)
def is_apart(a, i, radius_a, b, j, radius_b):
    """True when the circumcircles of a[i] and b[j] do not overlap: no need to clip. Callers
    test it before the clipping call, which costs far more in argument passing than this."""
    tx = b[j, 0] - a[i, 0]
    ty = b[j, 1] - a[i, 1]
    reach = radius_a[i] + radius_b[j]
    return tx * tx + ty * ty > reach * reach


@njit(cache=True)
def _bev_intersection(a, i, off_a, b, j, off_b, buf_in, buf_out):
    """Area of the BEV intersection of two boxes, float64 >= 0.

    Box a[i] against box b[j]: a, b (N, 7) float64; off_a, off_b (N, 4, 2) their corner
    offsets from `corner_offsets`; buf_in, buf_out: (_MAX_POLY, 2) float64 scratch.
    Rows go by index rather than as views, which would cost more than the clipping.
    Sutherland-Hodgman clips A, in a frame at A's centre, by the left half-plane of each
    edge of B (counter-clockwise, so the inside), then the shoelace formula gives the area.
    """
    area_a = a[i, 3] * a[i, 4]
    area_b = b[j, 3] * b[j, 4]
    # A zero-size rectangle has zero-length edges that clip nothing: answer it here.
    if area_a <= 0.0 or area_b <= 0.0:
        return 0.0
    tx = b[j, 0] - a[i, 0]
    ty = b[j, 1] - a[i, 1]
    n = 4
    for k in range(4):
        buf_in[k, 0] = off_a[i, k, 0]
        buf_in[k, 1] = off_a[i, k, 1]
    src = buf_in
    dst = buf_out
    for e in range(4):
        ex0 = off_b[j, e, 0] + tx
        ey0 = off_b[j, e, 1] + ty
        ex = off_b[j, (e + 1) % 4, 0] + tx - ex0
        ey = off_b[j, (e + 1) % 4, 1] + ty - ey0
        m = 0
        for k in range(n):
            sx = src[k, 0]
            sy = src[k, 1]
            qx = src[(k + 1) % n, 0]
            qy = src[(k + 1) % n, 1]
            # cross >= 0: on or left of the edge, inside a counter-clockwise polygon
            cs = ex * (sy - ey0) - ey * (sx - ex0)
            cq = ex * (qy - ey0) - ey * (qx - ex0)
            s_in = cs >= 0.0
            if s_in:
                dst[m, 0] = sx
                dst[m, 1] = sy
                m += 1
            if s_in != (cq >= 0.0):
                # the signs differ, so cs - cq is not 0 and t lies in [0, 1]
                t = cs / (cs - cq)
                dst[m, 0] = sx + t * (qx - sx)
                dst[m, 1] = sy + t * (qy - sy)
                m += 1
        n = m
        if n < 3:
            return 0.0
        src, dst = dst, src
    twice = 0.0
    for k in range(n):
        k1 = (k + 1) % n
        twice += src[k, 0] * src[k1, 1] - src[k1, 0] * src[k, 1]
    area = 0.5 * twice
    if area < 0.0:
        return 0.0
    return min(area, area_a, area_b)


@njit(cache=True)
def _vertical_overlap(a, i, b, j):
    top = min(a[i, 2] + 0.5 * a[i, 5], b[j, 2] + 0.5 * b[j, 5])
    bottom = max(a[i, 2] - 0.5 * a[i, 5], b[j, 2] - 0.5 * b[j, 5])
    # (z + dz/2) - (z - dz/2) can round past dz, and an IoU past 1
    return max(0.0, min(top - bottom, a[i, 5], b[j, 5]))


@njit(cache=True)
def pair_iou(a, i, off_a, b, j, off_b, is_3d, buf_in, buf_out):
    """BEV IoU (is_3d False) or 3D IoU of one pair, float64 in [0, 1]; arguments as
    `_bev_intersection`. A zero union gives 0."""
    inter = _bev_intersection(a, i, off_a, b, j, off_b, buf_in, buf_out)
    if is_3d:
        inter = inter * _vertical_overlap(a, i, b, j)
        union = a[i, 3] * a[i, 4] * a[i, 5] + b[j, 3] * b[j, 4] * b[j, 5] - inter
    else:
        union = a[i, 3] * a[i, 4] + b[j, 3] * b[j, 4] - inter
    if union <= 0.0:
        return 0.0
    return min(1.0, inter / union)


@njit(cache=True)
def _iou_matrix_kernel(a, b, sign_x, sign_y, mode, out):
    """a (N, 7), b (M, 7) float64 -> out (N, M) float64. mode 0: BEV intersection area,
    1: BEV IoU, 2: 3D IoU."""
    off_a = np.empty((a.shape[0], 4, 2))
    off_b = np.empty((b.shape[0], 4, 2))
    corner_offsets(a, sign_x, sign_y, off_a)
    corner_offsets(b, sign_x, sign_y, off_b)
    radius_a = np.empty(a.shape[0])
    radius_b = np.empty(b.shape[0])
    _half_diagonals_kernel(a, radius_a)
    _half_diagonals_kernel(b, radius_b)
    buf_in = np.empty((_MAX_POLY, 2))
    buf_out = np.empty((_MAX_POLY, 2))
    for i in range(a.shape[0]):
        for j in range(b.shape[0]):
            if is_apart(a, i, radius_a, b, j, radius_b):
                out[i, j] = 0.0
            elif mode == 0:
                out[i, j] = _bev_intersection(a, i, off_a, b, j, off_b, buf_in, buf_out)
            else:
                out[i, j] = pair_iou(a, i, off_a, b, j, off_b, mode == 2, buf_in, buf_out)


def bev_corners(boxes: np.ndarray) -> np.ndarray:
    """(N, 7) vehicle boxes -> (N, 4, 2) float64 BEV corners (x, y), counter-clockwise seen
    from above from (+dx/2, +dy/2): the bottom face of `geometry.box_corners`."""
    b = check_boxes(boxes)
    off = np.empty((len(b), 4, 2))
    corner_offsets(b, SIGN_X, SIGN_Y, off)
    return off + b[:, None, 0:2]


def _matrix(a: np.ndarray, b: np.ndarray, mode: int) -> np.ndarray:
    a64 = check_boxes(a, "boxes a")
    b64 = check_boxes(b, "boxes b")
    out = np.zeros((len(a64), len(b64)), dtype=np.float64)
    if out.size:
        _iou_matrix_kernel(a64, b64, SIGN_X, SIGN_Y, mode, out)
    return out


def bev_intersection_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, 7), (M, 7) boxes -> (N, M) float64 exact rotated BEV intersection areas, m²."""
    return _matrix(a, b, 0)


def bev_iou_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, 7), (M, 7) boxes -> (N, M) float64 BEV IoU: rotated intersection / union area."""
    return _matrix(a, b, 1)


def iou3d_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, 7), (M, 7) boxes -> (N, M) float64 3D IoU: rotated BEV intersection x vertical
    overlap / union volume (DATASET.md, "How predictions are scored", rule 4)."""
    return _matrix(a, b, 2)


@njit(cache=True)
def _points_in_boxes_count_kernel(points, boxes, cos_h, sin_h, eps, out):
    # The same float64 operations in the same order as geometry.points_in_boxes_mask, so
    # the counts agree exactly, points on a face included.
    for i in range(boxes.shape[0]):
        x = boxes[i, 0]
        y = boxes[i, 1]
        z = boxes[i, 2]
        half_x = boxes[i, 3] / 2 + eps
        half_y = boxes[i, 4] / 2 + eps
        half_z = boxes[i, 5] / 2 + eps
        c = cos_h[i]
        s = sin_h[i]
        n = 0
        for k in range(points.shape[0]):
            rx = np.float64(points[k, 0]) - x
            ry = np.float64(points[k, 1]) - y
            lz = np.float64(points[k, 2]) - z
            lx = c * rx + s * ry
            ly = -s * rx + c * ry
            if abs(lx) <= half_x and abs(ly) <= half_y and abs(lz) <= half_z:
                n += 1
        out[i] = n


def points_in_boxes_count(points: np.ndarray, boxes: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    """(N, >=3) float32/float64 points (x, y, z, ...) and (M, 7) boxes, both in the vehicle
    frame -> (M,) int64: points inside each box or on a face (within eps metres).

    Equal to `geometry.points_in_boxes_mask(points, boxes, eps).sum(1)`, without the (M, N) mask.
    """
    if not isinstance(points, np.ndarray) or points.dtype not in (np.float32, np.float64):
        raise AgoppError(f"points must be a float32 or float64 numpy array, got "
                         f"{getattr(points, 'dtype', type(points).__name__)}")
    if points.ndim != 2 or points.shape[1] < 3:
        raise AgoppError(f"points must have shape (N, >=3) as (x, y, z, ...), got {points.shape}")
    b = check_boxes(boxes)
    if not math.isfinite(eps) or eps < 0:
        raise AgoppError(f"eps must be a finite number >= 0, got {eps}")
    out = np.zeros(len(b), dtype=np.int64)
    if len(b) and len(points):
        # math.cos, as geometry does per box: numpy's vectorised cos may differ in the last bit.
        cos_h = np.array([math.cos(t) for t in b[:, 6]])
        sin_h = np.array([math.sin(t) for t in b[:, 6]])
        _points_in_boxes_count_kernel(np.ascontiguousarray(points[:, :3]), b, cos_h, sin_h, float(eps), out)
    return out
