"""A vehicle-frame box -> its KITTI label line: 2D box, truncation and alpha from the calib.

The simulator and the SUSTechPOINTS conversion both write labels through `label_from_box`,
so every label of the project gets its image-side fields the same way.

- 2D box (left, top, right, bottom), depth-image pixels: the box's 8 corners, clipped against
  a near plane in front of the camera (a box partly behind the camera still gets a finite
  projection), projected with P2 = K . [R_tilt | 0], their bounding rectangle clipped to the
  image [0, W-1] x [0, H-1] as KITTI's labels are.
- truncated: the fraction of the unclipped projected rectangle's area outside the image
  (1.0 when nothing of the box is in front of the camera or it projects outside the image).
- alpha: KITTI's observation angle, rotation_y - atan2(x, z) of the box's rect-frame
  location, wrapped to [-pi, pi).
"""

from __future__ import annotations

import math

import numpy as np

from ..geometry.frames import box_corners, label_from_vehicle_box, optical_from_vehicle, wrap_angle
from .kitti import Calib, Label

# Corners closer than this along the optical axis are cut off: their projection runs off to infinity.
NEAR_PLANE_M = 0.05

# The 12 edges of box_corners' ordering: bottom ring, top ring, verticals.
_BOX_EDGES = [(0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4), (0, 4), (1, 5), (2, 6), (3, 7)]


def visible_corners_optical(box_vehicle: np.ndarray, calib: Calib) -> np.ndarray:
    """(7,) vehicle box -> (K, 3) optical-frame points whose projection spans the box's image:
    the corners in front of the near plane plus the edges' crossings of that plane (K may be 0)."""
    corners = optical_from_vehicle(box_corners(box_vehicle)[0], calib.mount)  # (8, 3)
    z = corners[:, 2]
    kept = [corners[i] for i in range(8) if z[i] >= NEAR_PLANE_M]
    for i, j in _BOX_EDGES:
        if (z[i] < NEAR_PLANE_M) != (z[j] < NEAR_PLANE_M):
            t = (NEAR_PLANE_M - z[i]) / (z[j] - z[i])
            kept.append(corners[i] + t * (corners[j] - corners[i]))
    return np.array(kept, dtype=np.float64).reshape(-1, 3)


def projected_rect(box_vehicle: np.ndarray, calib: Calib) -> tuple[float, float, float, float] | None:
    """The unclipped bounding rectangle (u_min, v_min, u_max, v_max) of the box's projection,
    or None when no part of the box lies in front of the camera."""
    pts = visible_corners_optical(box_vehicle, calib)
    if len(pts) == 0:
        return None
    i = calib.intrinsics
    u = i.fx * pts[:, 0] / pts[:, 2] + i.cx
    v = i.fy * pts[:, 1] / pts[:, 2] + i.cy
    return float(u.min()), float(v.min()), float(u.max()), float(v.max())


def clip_rect(rect: tuple[float, float, float, float], image_size: tuple[int, int]) -> tuple[float, float, float, float]:
    """Clip (left, top, right, bottom) to [0, W-1] x [0, H-1]."""
    W, H = image_size
    l, t, r, b = rect
    return (min(max(l, 0.0), W - 1.0), min(max(t, 0.0), H - 1.0),
            min(max(r, 0.0), W - 1.0), min(max(b, 0.0), H - 1.0))


def truncation(rect: tuple[float, float, float, float] | None, image_size: tuple[int, int]) -> float:
    """Fraction of the rectangle's area outside the image, 0..1 (1 for None or a rectangle wholly outside)."""
    if rect is None:
        return 1.0
    l, t, r, b = rect
    area = (r - l) * (b - t)
    cl, ct, cr, cb = clip_rect(rect, image_size)
    inside = max(cr - cl, 0.0) * max(cb - ct, 0.0)
    if area <= 0.0:
        # A degenerate projection (a box seen exactly edge-on): inside or not.
        return 0.0 if (cl, ct, cr, cb) == (l, t, r, b) else 1.0
    return float(min(max(1.0 - inside / area, 0.0), 1.0))


def observation_angle(rotation_y: float, x_rect: float, z_rect: float) -> float:
    """KITTI alpha = rotation_y - atan2(x, z), wrapped to [-pi, pi)."""
    return float(wrap_angle(rotation_y - math.atan2(x_rect, z_rect)))


def label_from_box(
    box_vehicle: np.ndarray,
    obj_type: str,
    calib: Calib,
    image_size: tuple[int, int],
    occluded: int = 0,
    truncated: float | None = None,
    score: float | None = None,
) -> Label:
    """(7,) vehicle box (x, y, z, dx, dy, dz, heading; z at the centre) -> a KITTI Label.

    image_size is (W, H) of the depth image. `truncated` None: computed from the projection.
    A box with nothing in front of the camera gets the 2D box (0, 0, 0, 0) and truncation 1.
    """
    box = np.asarray(box_vehicle, dtype=np.float64).reshape(7)
    W, H = int(image_size[0]), int(image_size[1])
    if W <= 0 or H <= 0:
        raise ValueError(f"image_size must be (W, H) > 0, got {image_size}")
    h, w, l, x, y, z, ry = label_from_vehicle_box(box, calib.mount)[0]
    rect = projected_rect(box, calib)
    bbox = (0.0, 0.0, 0.0, 0.0) if rect is None else clip_rect(rect, (W, H))
    trunc = truncation(rect, (W, H)) if truncated is None else float(truncated)
    return Label(
        type=obj_type, truncated=trunc, occluded=int(occluded),
        alpha=observation_angle(ry, x, z), bbox=tuple(float(v) for v in bbox),
        h=float(h), w=float(w), l=float(l), x=float(x), y=float(y), z=float(z), rotation_y=float(ry),
        score=None if score is None else float(score),
    )


def prediction_labels(boxes_vehicle: np.ndarray, types, scores, calib: Calib,
                      image_size: tuple[int, int]) -> list[Label]:
    """One frame's predicted boxes (D, 7) vehicle frame, their type names (D,) and scores (D,) -> its
    KITTI prediction labels (16 fields, the score last): what `agopp-run --kitti-out` and
    `agopp-eval --save-pred` write."""
    return [label_from_box(np.asarray(box, dtype=np.float64), str(kind), calib, image_size, score=float(score))
            for box, kind, score in zip(boxes_vehicle, types, scores)]
