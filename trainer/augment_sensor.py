"""Augmentation for what a real fleet does to the cloud: the sensor, its mount, the objects' sizes.

Applied in the vehicle frame of the frame's own calibrated mount (C = (0, 0, h) the optical
centre, A the axis renaming and R_tilt as in DATASET.md), in this order, each with its own
probability (SensorAugmentConfig):

    object scaling   each GT box with its points scaled in the box's own axes, (dx, dy) by s_xy
                     and dz by s_z, about the centre of its face at the ground: the bottom of a
                     tree, the top (the rim) of a pothole, whichever face is nearer z = 0, so
                     that the object stays on the ground it stood on (classes have their own
                     ranges; trees widest, to teach size regression far from the anchor). The points
                     inside the box move with it, so they stay inside the scaled box. A box
                     whose scaled footprint would overlap another box is left as it is; a box
                     at the Tree cap height (TREE_BOX_CAP_M, DATASET.md) keeps its height,
                     and no box grows past it.
    depth noise      each point moved along its ray from the optical centre, its optical depth z
                     by n ~ N(0, (k z^2)^2), k ~ U(0, depth_noise_max_per_m): stereo's error
                     sigma_z = z^2 sigma_d / (f B) grows with z squared.
    dropout          floor(f N) points removed, f ~ U(0, dropout_max_fraction).
    holes            1..max_holes patches with no depth: a disc of radius r (in the normalised
                     image plane x/z, y/z, about radians) around a random point's ray, every
                     point whose ray falls inside it removed (a hole in the depth image).
    mount error      the cloud the runtime computes when told a wrong mount: a height off by dh
                     and a level frame turned by (dpitch, droll) from the true one. The depth
                     image is what it is; only its back-projection changes, so every ray turns
                     about the optical centre and the cloud shifts by dh:

                         X' = A^-1 Q A (X - C) + C + (0, 0, dh),   Q = (Rz(droll) Rx(dpitch))^T

                     i.e. the runtime's tilt is R_tilt' = R_tilt Rz(droll) Rx(dpitch) (for a
                     camera without roll and yaw exactly the mount (h + dh, pitch + dpitch)).
                     The boxes are the truth and do not move: the network learns to report
                     where the objects are, not where a wrong mount puts them. A vehicle
                     pitched or rolled on uneven ground is, for the camera, the same error: its
                     turn about the axle instead of the optical centre differs by a small
                     translation that dh covers to first order.

Points (N, 4) float32 (x, y, z, r), boxes (G, 7) float32 (z at the centre), labels (G,) class
indices. Nothing is drawn for a step whose probability is 0, so a config with every step off
leaves the rng stream as it was.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agopp.runtime.geometry.frames import A_RECT_FROM_VEHICLE, R_tilt, Mount, points_in_boxes_mask
from agopp.runtime.geometry.iou import bev_iou_matrix

TREE_BOX_CAP_M = 3.0  # DATASET.md: a Tree box reaches at most 3.0 m above the ground
# A box this close to the cap is taken as capped: its tree continues above it.
CAP_TOLERANCE_M = 1e-3


@dataclass(frozen=True)
class SensorAugmentConfig:
    """Probabilities (per frame; per object for object scaling) and magnitudes."""

    object_scale_probability: float = 0.5
    # (lo, hi) per class, in the model's class order (Pothole, Tree), uniform
    object_scale_xy: tuple[tuple[float, float], ...] = ((0.8, 1.25), (0.6, 1.6))
    object_scale_z: tuple[tuple[float, float], ...] = ((0.8, 1.25), (0.7, 1.3))
    depth_noise_probability: float = 0.5
    depth_noise_max_per_m: float = 0.004  # k of sigma_z = k z^2: 1.6 cm at 2 m, 10 cm at 5 m at most
    dropout_probability: float = 0.5
    dropout_max_fraction: float = 0.3
    hole_probability: float = 0.3
    max_holes: int = 4
    hole_radius_range: tuple[float, float] = (0.02, 0.08)  # normalised image plane; 0.08 is 34 px at fx 424
    mount_probability: float = 0.5
    mount_pitch_max_deg: float = 2.0  # uniform in [-max, max]
    mount_roll_max_deg: float = 2.0
    mount_height_max_m: float = 0.05


def transform_rows(xyz: np.ndarray, M: np.ndarray, origin: np.ndarray | None = None) -> np.ndarray:
    """(xyz - origin) @ M.T for (N, >=3) points and a (3, 3) M, as multiply-adds per column,
    in float64 (N, 3).

    Not numpy's matmul: that calls OpenBLAS, whose thread pool, in a data-loading process on
    a 2-core machine where the training process holds both cores, made a 65k x 3 product
    take 5 to 40 ms instead of about 1."""
    o = np.zeros(3) if origin is None else np.asarray(origin, np.float64)
    x, y, z = (np.asarray(xyz[:, k], np.float64) - o[k] for k in range(3))
    out = np.empty((len(x), 3))
    for k in range(3):
        out[:, k] = x * M[k, 0] + y * M[k, 1] + z * M[k, 2]
    return out


def optical_depth(points_vehicle: np.ndarray, mount: Mount) -> np.ndarray:
    """(N,) float64 optical z of vehicle-frame points under the mount."""
    row = (R_tilt(mount) @ A_RECT_FROM_VEHICLE)[2]
    p = points_vehicle
    # (X - C) . row with C = (0, 0, h), element-wise (transform_rows says why)
    return (p[:, 0] * row[0] + p[:, 1] * row[1]) + (p[:, 2].astype(np.float64) - mount.height_m) * row[2]


def mount_error_matrix(pitch_rad: float, roll_rad: float) -> np.ndarray:
    """Q = (Rz(roll) Rx(pitch))^T, (3, 3): rect points of the true level frame -> the wrong one."""
    c, s = math.cos(pitch_rad), math.sin(pitch_rad)
    rx = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    c, s = math.cos(roll_rad), math.sin(roll_rad)
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return (rz @ rx).T


def apply_mount_error(points: np.ndarray, mount: Mount, pitch_rad: float, roll_rad: float,
                      height_m: float) -> np.ndarray:
    """The cloud as back-projected with the mount wrong by (height_m, pitch_rad, roll_rad) (module docstring)."""
    A = A_RECT_FROM_VEHICLE
    C = np.array([0.0, 0.0, mount.height_m])
    M = A.T @ mount_error_matrix(pitch_rad, roll_rad) @ A  # A^-1 = A^T
    out = points.copy()
    xyz = transform_rows(points, M, C) + C
    xyz[:, 2] += height_m
    out[:, :3] = xyz.astype(np.float32)
    return out


def add_depth_noise(points: np.ndarray, mount: Mount, noise_m: np.ndarray, z: np.ndarray | None = None) -> np.ndarray:
    """Each point moved along its ray so that its optical depth z changes by noise_m (N,);
    z: the points' optical_depth when the caller has it."""
    z = optical_depth(points, mount) if z is None else z
    factor = 1.0 + np.divide(noise_m, z, out=np.zeros_like(z), where=z > 0)
    out = points.copy()
    # C + (X - C) * factor with C = (0, 0, h): x and y have no C to subtract
    out[:, 0] = points[:, 0] * factor
    out[:, 1] = points[:, 1] * factor
    out[:, 2] = mount.height_m + (points[:, 2].astype(np.float64) - mount.height_m) * factor
    return out


def image_plane(points: np.ndarray, mount: Mount) -> np.ndarray:
    """(N, 2) float64 normalised image coordinates (x/z, y/z) of the points' rays (z <= 0: inf)."""
    C = np.array([0.0, 0.0, mount.height_m])
    opt = transform_rows(points, R_tilt(mount) @ A_RECT_FROM_VEHICLE, C)
    z = opt[:, 2]
    ahead = z > 0
    uv = np.full((len(z), 2), np.inf)
    uv[ahead] = opt[ahead, :2] / z[ahead, None]
    return uv


def hole_mask(points: np.ndarray, mount: Mount, centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """(N,) bool: the point's ray lies within radius of a hole centre (H, 2), normalised image plane."""
    uv = image_plane(points, mount)
    u, v = uv[:, 0], uv[:, 1]
    inside = np.zeros(len(points), bool)
    # a centre drawn from a point behind the camera is at inf: inf - inf is nan, which compares
    # False, so that hole removes nothing, as it should; only numpy's warning is silenced
    with np.errstate(invalid="ignore"):
        for c, r in zip(np.asarray(centres, np.float64).reshape(-1, 2), np.asarray(radii, np.float64).reshape(-1)):
            inside |= (u - c[0]) ** 2 + (v - c[1]) ** 2 <= r * r
    return inside


def points_in_boxes_near(points: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """points_in_boxes_mask(points, boxes), (M, N) bool, the same values, with the exact test
    run only on the points inside each box's circumscribed square in (x, y): a box holds a
    few hundred of a frame's 65k points, and the full test over all of them per box was most
    of the object scaling's and the pasting's time."""
    boxes = np.asarray(boxes, np.float64).reshape(-1, 7)
    out = np.zeros((len(boxes), len(points)), bool)
    if not len(points):
        return out
    x, y = points[:, 0], points[:, 1]
    for i, b in enumerate(boxes):
        # the half diagonal, grown past float32 rounding and points_in_boxes_mask's eps
        r = 0.5 * math.hypot(b[3], b[4]) + 1e-3
        near = np.flatnonzero((np.abs(x - b[0]) <= r) & (np.abs(y - b[1]) <= r))
        if len(near):
            out[i, near] = points_in_boxes_mask(points[near], b[None])[0]
    return out


def scale_objects(points: np.ndarray, boxes: np.ndarray, which: np.ndarray, scale_xy: np.ndarray,
                  scale_z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Boxes `which` (G,) bool scaled by scale_xy, scale_z (G,) about the centre of their face
    nearer the ground (z = 0), with the points inside them (a point in two chosen boxes moves
    with the first)."""
    p = points.copy()
    b = np.asarray(boxes, np.float32).copy()
    if not which.any():
        return p, b
    chosen = np.flatnonzero(which)
    inside = points_in_boxes_near(points, boxes[chosen])  # (n chosen, N)
    moved = np.zeros(len(points), bool)
    for k, g in enumerate(chosen):
        sel = inside[k] & ~moved
        moved |= sel
        x, y, z, dx, dy, dz, t = (float(v) for v in boxes[g])
        bottom, top = z - dz / 2, z + dz / 2
        pivot_z = bottom if abs(bottom) <= abs(top) else top
        pivot = np.array([x, y, pivot_z])
        c, s = math.cos(t), math.sin(t)
        R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])  # box axes -> vehicle
        S = np.diag([scale_xy[g], scale_xy[g], scale_z[g]])
        M = R @ S @ R.T
        p[sel, :3] = (transform_rows(points[sel], M, pivot) + pivot).astype(np.float32)
        b[g, 3:5] = (dx * scale_xy[g], dy * scale_xy[g])
        b[g, 5] = dz * scale_z[g]
        b[g, 2] = pivot_z + (z - pivot_z) * scale_z[g]
    return p, b


def _draw_object_scales(boxes, labels, blocking_boxes, cfg: SensorAugmentConfig, rng: np.random.Generator):
    G = len(boxes)
    which = rng.random(G) < cfg.object_scale_probability
    sxy, sz = np.ones(G), np.ones(G)
    for g in range(G):
        c = int(labels[g])
        if c < len(cfg.object_scale_xy):
            sxy[g] = rng.uniform(*cfg.object_scale_xy[c])
        if c < len(cfg.object_scale_z):
            sz[g] = rng.uniform(*cfg.object_scale_z[c])
    dz = np.asarray(boxes, np.float64)[:, 5]
    is_capped = dz >= TREE_BOX_CAP_M - CAP_TOLERANCE_M
    sz = np.where(is_capped, 1.0, np.minimum(sz, TREE_BOX_CAP_M / np.maximum(dz, 1e-9)))
    # a scaled box must not reach into another box (of this frame, scaled or not, or blocking)
    scaled = np.asarray(boxes, np.float64).copy()
    scaled[:, 3:5] *= sxy[:, None]
    others = np.concatenate([np.asarray(boxes, np.float64).reshape(-1, 7),
                             np.asarray(blocking_boxes, np.float64).reshape(-1, 7)])
    for g in np.flatnonzero(which):
        test = np.concatenate([others[:g], others[g + 1:], scaled[which][np.flatnonzero(which) != g]])
        if len(test) and bev_iou_matrix(scaled[g:g + 1], np.ascontiguousarray(test)).max() > 0:
            which[g] = False
    return which, sxy, sz


def augment_sensor(points: np.ndarray, boxes: np.ndarray, labels: np.ndarray, blocking_boxes: np.ndarray,
                   mount: Mount, cfg: SensorAugmentConfig, rng: np.random.Generator
                   ) -> tuple[np.ndarray, np.ndarray]:
    """The steps of the module docstring, drawn from rng -> (points, boxes); labels do not change."""
    points = np.asarray(points, np.float32)
    boxes = np.asarray(boxes, np.float32).reshape(-1, 7)
    if cfg.object_scale_probability > 0 and len(boxes):
        which, sxy, sz = _draw_object_scales(boxes, labels, blocking_boxes, cfg, rng)
        points, boxes = scale_objects(points, boxes, which, sxy, sz)
    if cfg.depth_noise_probability > 0 and rng.random() < cfg.depth_noise_probability and len(points):
        k = rng.uniform(0.0, cfg.depth_noise_max_per_m)
        z = optical_depth(points, mount)
        points = add_depth_noise(points, mount, rng.standard_normal(len(points)) * k * z * z, z)
    if cfg.dropout_probability > 0 and rng.random() < cfg.dropout_probability and len(points):
        n_drop = int(math.floor(rng.uniform(0.0, cfg.dropout_max_fraction) * len(points)))
        keep = np.ones(len(points), bool)
        keep[rng.choice(len(points), size=n_drop, replace=False)] = False
        points = points[keep]
    if cfg.hole_probability > 0 and rng.random() < cfg.hole_probability and len(points):
        n = int(rng.integers(1, cfg.max_holes + 1))
        centres = image_plane(points[rng.integers(0, len(points), size=n)], mount)
        radii = rng.uniform(*cfg.hole_radius_range, size=n)
        points = points[~hole_mask(points, mount, centres, radii)]
    if cfg.mount_probability > 0 and rng.random() < cfg.mount_probability:
        dp = math.radians(rng.uniform(-cfg.mount_pitch_max_deg, cfg.mount_pitch_max_deg))
        dr = math.radians(rng.uniform(-cfg.mount_roll_max_deg, cfg.mount_roll_max_deg))
        dh = rng.uniform(-cfg.mount_height_max_m, cfg.mount_height_max_m)
        points = apply_mount_error(points, mount, dp, dr, dh)
    return np.ascontiguousarray(points, np.float32), boxes
