"""Tree rows from tree detections: the vehicle's heading error and lateral offset in its row.

Everything is in the vehicle frame's ground plane (x forward, y left, metres); z never enters.

The model: the two rows beside the vehicle are parallel curves. They are fitted in a *row frame*,
the vehicle frame turned by `frame_angle_rad` about z (u along the rows, v across them, to the
left): v = a_left + b*u + c*u**2 and v = a_right + b*u + c*u**2, one shared b and c (orchard rows
are parallel). Straight rows have b = c = 0 in their own row frame. Outliers (a pole taken for a
tree, a stray detection) are set aside by RANSAC over pairs of trees, then the inliers are
refitted by least squares: a shared-direction total least squares for straight rows, and a
quadratic (c != 0) only where an F test says it explains the trees significantly better. The
next rows out (side +-2) count for the direction and the curve, not for offset or spacing.

What a fit reports, at the *foot point* F, the point of the centre curve nearest the vehicle's
origin (for straight rows: the origin's perpendicular projection on the centre line):

- heading: the rows' direction at F, atan2(dy, dx) of the centre curve's tangent (pointing
  forward), positive when the rows turn to the left of the vehicle's x axis;
- offset_m: the vehicle's signed perpendicular distance from the centre curve, positive when the
  vehicle is LEFT of it (the centre line then passes to the vehicle's right);
- spacing_m: the perpendicular distance between the left and the right row at F.

Worked example: trees at y = +2.0 (left row) and y = -1.0 (right row) along x. The centre line is
y = +0.5, so the vehicle stands 0.5 m to its right: heading 0, offset -0.5 m, spacing 3.0 m.
Turn that scene by +10 degrees about the origin: heading +10 degrees, offset still -0.5 m (the
offset is perpendicular, so it does not grow with the heading; the centre line crosses x = 0 at
y = 0.5 / cos 10 deg = 0.5077 m, see `centre_y_at_x0_m`).

This is the convention of the simulator's RowFrame (trainer/synth/rows.py): heading at the
vehicle's foot point on the track centre, offset positive for a vehicle left of the centre.

`RowTracker` keeps the last few frames' trees, carried into the current frame by the ego motion
(given, or estimated by matching the trees of consecutive frames), so a frame that sees one
tree still gets rows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import AgoppError
from .row_search import find_rows, refine_rows, row_frame

_SUPPORT_TREES = 8  # inliers at which the support part of the confidence saturates
_ONE_SIDED_FACTOR = 0.5  # confidence factor when only one row is seen


@dataclass(frozen=True, eq=False)
class RowFit:
    """The rows of one frame; see the module docstring for the frames and the sign conventions.

    heading_rad     rows' direction at the foot point, radians (heading_deg in degrees)
    offset_m        vehicle's perpendicular distance from the centre curve, + when left of it;
                    None when one row was seen and no expected spacing was given
    spacing_m       distance between the two rows; None like offset_m
    confidence      in [0, 1]: support (inliers, saturating at 8) x fit (rms against the inlier
                    tolerance) x agreement (parallelism of the two rows fitted separately, and of
                    the spacing with the expected one when given; 0.5 for one row, or for a
                    second row of a single tree)
    frame_angle_rad the row frame's angle: u = cos*x + sin*y, v = -sin*x + cos*y
    a_left_m, a_right_m, b, c_per_m   the rows v = a + b*u + c*u**2 in the row frame (a_* None
                    for a row not seen); a_centre_m the centre curve's a (None without a spacing)
    u_range_m       (min, max) u of the inliers: where the fit has evidence
    side            (N,) int8 per input tree: +1 left row, -1 right row, +2 / -2 a row beyond
                    them (used for the direction and the curve only), 0 outlier or out of range
    rms_m           rms of the inliers' v residuals
    age_frames      frames since the newest frame whose trees are in the fit: 0 when this frame saw
                    a tree; a RowTracker's fit from history alone has age >= 1 and its confidence
                    scaled by (1 - age_frames / n_frames) (row_tracker.py)
    """

    heading_rad: float
    offset_m: float | None
    spacing_m: float | None
    confidence: float
    frame_angle_rad: float
    a_left_m: float | None
    a_right_m: float | None
    a_centre_m: float | None
    b: float
    c_per_m: float
    u_range_m: tuple[float, float]
    side: np.ndarray
    rms_m: float
    age_frames: int = 0

    @property
    def heading_deg(self) -> float:
        return math.degrees(self.heading_rad)

    @property
    def n_left(self) -> int:
        return int(np.count_nonzero(self.side == 1))

    @property
    def n_right(self) -> int:
        return int(np.count_nonzero(self.side == -1))

    @property
    def is_curved(self) -> bool:
        return self.c_per_m != 0.0

    @property
    def centre_y_at_x0_m(self) -> float | None:
        """y where the centre curve crosses the vehicle's y axis (x = 0); None without a centre."""
        a = self.a_centre_m
        if a is None:
            return None
        s, c = math.sin(self.frame_angle_rad), math.cos(self.frame_angle_rad)
        # x(u) = c*u - s*v(u) = 0 with v = a + b u + k u^2: the root nearest u = 0.
        qa, qb, qc = -s * self.c_per_m, c - s * self.b, -s * a
        disc = qb * qb - 4 * qa * qc
        if disc < 0:
            return None
        u = -2 * qc / (qb + math.copysign(math.sqrt(disc), qb))
        return s * u + c * (a + self.b * u + self.c_per_m * u * u)

    def row_points(self, which: str, n: int = 24) -> np.ndarray | None:
        """(n, 2) vehicle-frame points along 'left', 'right' or 'centre' over u_range_m; None
        for a row that was not seen (or a centre without a spacing)."""
        a = {"left": self.a_left_m, "right": self.a_right_m, "centre": self.a_centre_m}[which]
        if a is None:
            return None
        u = np.linspace(self.u_range_m[0], self.u_range_m[1], n)
        v = a + self.b * u + self.c_per_m * u * u
        s, c = math.sin(self.frame_angle_rad), math.cos(self.frame_angle_rad)
        return np.stack([c * u - s * v, s * u + c * v], axis=1)

    def to_json(self) -> dict:
        """The `"rows"` object of an agopp-run JSON line (rounded)."""
        return {"heading_deg": round(self.heading_deg, 3),
                "offset_m": None if self.offset_m is None else round(self.offset_m, 4),
                "spacing_m": None if self.spacing_m is None else round(self.spacing_m, 4),
                "confidence": round(self.confidence, 3), "age_frames": self.age_frames}


def check_xy(tree_xy, what: str = "tree_xy") -> np.ndarray:
    """(N, >=2) array-like of finite numbers -> (N, 2) float64 x, y."""
    xy = np.asarray(tree_xy, dtype=np.float64)
    if xy.size == 0:
        return np.zeros((0, 2))
    if xy.ndim != 2 or xy.shape[1] < 2:
        raise AgoppError(f"{what}: expected an (N, 2) array of x, y in metres, got shape {xy.shape}")
    xy = np.ascontiguousarray(xy[:, :2])
    if not np.isfinite(xy).all():
        raise AgoppError(f"{what}: row {int(np.flatnonzero(~np.isfinite(xy).all(axis=1))[0])} is not finite")
    return xy


def fit_rows(tree_xy, *, inlier_tol_m: float = 0.4, spacing_range_m: tuple[float, float] = (2.0, 8.0),
             x_range_m: tuple[float, float] = (-4.0, 8.0), max_heading_deg: float = 60.0,
             heading_prior_deg: float = 20.0, max_report_heading_deg: float = 35.0, min_ahead_m: float = 1.0,
             max_row_distance_m: float = 4.5,
             expected_spacing_m: float | None = None, max_hypotheses: int = 400, seed: int = 0) -> RowFit | None:
    """Fit the left and right tree rows to tree positions; None ("no row") without the evidence.

    tree_xy          (N, 2) float vehicle-frame x, y of tree detections (box centres), metres
    inlier_tol_m     a tree farther than this (across the rows) from its row is an outlier
    spacing_range_m  the two rows' spacing must lie in this range (2 m: a vehicle's track and
                     wheels must fit between them)
    x_range_m        only trees with x in this range are used (near range; the rest get side 0)
    max_heading_deg  direction hypotheses beyond this from the vehicle's x axis are not tried
    heading_prior_deg  a direction theta off the vehicle's axis pays (theta / this)^2 inliers: a
                     vehicle in a row heads along it (the diagonals of a row lattice lose)
    max_report_heading_deg, min_ahead_m, max_row_distance_m  what makes the fit rows *the vehicle is in*
                     (else None): rows within this of the vehicle's heading (a vehicle in a row does not
                     drive across it; a camera looking across the rows sees rows at 60-90 degrees), whose
                     inlier trees reach at least min_ahead_m ahead of the vehicle along the rows, and, for
                     one row, at most max_row_distance_m beside it (half the widest row spacing); and
                     trees closer along a row than the rows are apart (the median gap between a row's
                     neighbouring inliers under the spacing: trees planted on a grid also line up
                     across the rows, and seen across an orchard those lines fit as rows whose trees
                     stand a row spacing apart)
    expected_spacing_m  lets a one-row fit report offset and spacing (the tracker passes its last)
    max_hypotheses, seed  RANSAC: at most this many tree pairs, drawn by a seeded generator

    Evidence, in this order of preference: two rows either side of the vehicle, 3 inlier trees
    or more, 2 or more of them in one row (the best by MSAC, and the pair nearest the vehicle
    unless a farther row has clearly more trees; a row of one tree halves the confidence); two
    rows of 2 or more trees on one side of the vehicle; one row of 3 or more trees.
    """
    xy = check_xy(tree_xy)
    side = np.zeros(len(xy), np.int8)
    used = np.flatnonzero((xy[:, 0] >= x_range_m[0]) & (xy[:, 0] <= x_range_m[1]))
    pts = xy[used]
    if len(pts) < 3:
        return None
    best = find_rows(pts, inlier_tol_m, spacing_range_m, math.radians(max_heading_deg),
                     math.radians(heading_prior_deg), max_hypotheses, seed)
    if best is None:
        return None
    theta, offsets, need = best
    theta, a, b, c, labels = refine_rows(pts, theta, offsets, need, inlier_tol_m, spacing_range_m[0])
    if labels is None:
        return None
    side[used] = labels
    inl = np.abs(labels) == 1
    u, v = row_frame(pts, theta)
    resid = v - _model(u, labels, a, b, c)
    rms = float(np.sqrt(np.mean(resid[inl] ** 2)))
    a_left, a_right = a.get(1), a.get(-1)
    u_range = (float(u[inl].min()), float(u[inl].max()))
    n_left, n_right = int(np.count_nonzero(labels == 1)), int(np.count_nonzero(labels == -1))
    if n_left and n_right:
        a_centre = 0.5 * (a_left + a_right)
    elif expected_spacing_m is not None:
        # The centre curve lies half a spacing (perpendicular) inside the row that was seen.
        a_seen = a_left if n_left else a_right
        half = 0.5 * expected_spacing_m / math.cos(math.atan(b + 2 * c * _foot_u(a_seen, b, c)))
        a_centre = a_seen - half if n_left else a_seen + half
    else:
        a_centre = None
    # Heading and spacing at the foot point on the centre curve (on the seen row without one).
    slope = b + 2 * c * _foot_u(a_centre if a_centre is not None else (a_left if n_left else a_right), b, c)
    heading = theta + math.atan(slope)
    if n_left and n_right:
        spacing = (a_left - a_right) * math.cos(math.atan(slope))
        is_weak = min(n_left, n_right) < 2
        agreement = _ONE_SIDED_FACTOR if is_weak else _parallelism(pts[labels == 1], pts[labels == -1])
        if expected_spacing_m is not None:
            agreement *= 1.0 / (1.0 + ((spacing - expected_spacing_m) / (2 * inlier_tol_m)) ** 2)
    else:
        spacing = expected_spacing_m
        agreement = _ONE_SIDED_FACTOR
    offset = None if a_centre is None else _signed_distance_to_curve(theta, a_centre, b, c)
    heading = math.atan2(math.sin(heading), math.cos(heading))
    if abs(heading) > math.radians(max_report_heading_deg) or u_range[1] < min_ahead_m:
        return None
    if not (n_left and n_right):
        a_seen = a_left if n_left else a_right
        if abs(_signed_distance_to_curve(theta, a_seen, b, c)) > max_row_distance_m:
            return None
    gap = median_in_row_gap_m(u, labels)
    if spacing is not None and gap is not None and gap > spacing:
        return None
    support = min(1.0, int(inl.sum()) / _SUPPORT_TREES)
    fit_quality = 1.0 / (1.0 + (rms / (0.5 * inlier_tol_m)) ** 2)
    confidence = float(np.clip(support * fit_quality * agreement, 0.0, 1.0))
    return RowFit(float(heading), offset,
                  None if spacing is None else float(spacing), confidence, float(theta), a_left, a_right,
                  None if a_centre is None else float(a_centre), float(b), float(c), u_range, side, rms)


def median_in_row_gap_m(u: np.ndarray, labels: np.ndarray) -> float | None:
    """The median distance along the rows between neighbouring inlier trees of the left (+1) and
    right (-1) rows; None when neither row has two trees."""
    gaps = [np.diff(np.sort(u[labels == side])) for side in (1, -1)]
    gaps = np.concatenate(gaps)
    return float(np.median(gaps)) if len(gaps) else None


def _model(u: np.ndarray, labels: np.ndarray, a: dict, b: float, c: float) -> np.ndarray:
    base = np.array([a.get(int(l), 0.0) for l in labels])
    return base + b * u + c * u * u


def _foot_u(a: float, b: float, c: float) -> float:
    """u of the point of v = a + b u + c u^2 nearest the origin (Newton from the straight-line foot)."""
    u = -a * b / (1.0 + b * b)
    for _ in range(8):
        v, dv = a + b * u + c * u * u, b + 2 * c * u
        g = u + v * dv  # half the derivative of u^2 + v^2
        dg = 1 + dv * dv + v * 2 * c
        if dg <= 0:  # only for curves far tighter than any row: keep the last step
            break
        u -= g / dg
    return u


def _signed_distance_to_curve(theta: float, a: float, b: float, c: float) -> float:
    """The origin's distance from v = a + b u + c u^2, positive when it lies to the curve's left."""
    u = _foot_u(a, b, c)
    v, dv = a + b * u + c * u * u, b + 2 * c * u
    # Left normal of the tangent (1, dv) in the row frame is (-dv, 1)/norm; origin minus foot point.
    return float((-u * -dv + -v * 1.0) / math.hypot(1.0, dv))


def _parallelism(left: np.ndarray, right: np.ndarray) -> float:
    """1 when the two rows, each fitted alone, are parallel; falls to 0.5 at 5 degrees apart."""
    angles = []
    for p in (left, right):
        q = p - p.mean(axis=0)
        w, vec = np.linalg.eigh(q.T @ q)
        if w[1] <= 0:
            return 1.0
        angles.append(math.atan2(vec[1, 1], vec[0, 1]))
    diff = (angles[0] - angles[1] + math.pi / 2) % math.pi - math.pi / 2
    return 1.0 / (1.0 + (diff / math.radians(5.0)) ** 2)
