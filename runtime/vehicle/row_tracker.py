"""Rows over the last few frames: trees carried into the current vehicle frame by the ego motion.

A frame that sees one tree (the others hidden, or missed by the detector) still gets rows from the
trees of the frames before it. The ego motion is given per frame (odometry), or estimated from
the trees themselves: nearest neighbours between consecutive frames' trees, then a 2D rigid fit.
The trees of all kept frames are merged into landmarks (one per physical tree) before the fit,
so a tree seen in five frames counts once.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from ..errors import AgoppError
from .rows import RowFit, check_xy, fit_rows


@dataclass(frozen=True)
class EgoMotion:
    """The vehicle's motion from the previous frame to the current one: its pose now, in the
    previous frame's vehicle frame. dx_m forward, dy_m left, dyaw_rad counter-clockwise seen
    from above (a left turn is positive).

    A fixed point p_prev (previous vehicle frame) is, in the current frame,
    p_now = Rz(-dyaw) (p_prev - (dx, dy)).
    """

    dx_m: float
    dy_m: float
    dyaw_rad: float

    def to_current(self, xy_prev: np.ndarray) -> np.ndarray:
        """(N, 2) points of the previous vehicle frame -> (N, 2) in the current one."""
        c, s = math.cos(self.dyaw_rad), math.sin(self.dyaw_rad)
        q = np.asarray(xy_prev, dtype=np.float64) - np.array([self.dx_m, self.dy_m])
        return np.stack([c * q[:, 0] + s * q[:, 1], -s * q[:, 0] + c * q[:, 1]], axis=1)

    @classmethod
    def from_point_map(cls, rotation: np.ndarray, translation: np.ndarray) -> "EgoMotion":
        """The motion whose to_current is p_now = rotation @ p_prev + translation."""
        dyaw = -math.atan2(rotation[1, 0], rotation[0, 0])
        pos = -rotation.T @ np.asarray(translation, dtype=np.float64)
        return cls(float(pos[0]), float(pos[1]), dyaw)


STILL = EgoMotion(0.0, 0.0, 0.0)
_PRIOR_LEVER_M = 2.0  # the predicted motion's trees count as if this far from their centroid
_JUMP_RMS_FRACTION = 0.5  # matched trees farther apart than this x match radius (rms): not a sequence


def _rigid_fit(src: np.ndarray, dst: np.ndarray, prior: EgoMotion | None,
               prior_trees: float) -> tuple[np.ndarray, np.ndarray]:
    """Rotation and translation with dst ~ R @ src + t from (K, 2) matched points (2D Kabsch),
    pulled toward a predicted motion that counts as prior_trees more matches (at a lever of
    _PRIOR_LEVER_M for the rotation). K >= 2, or K = 1 with a prior."""
    ms, md = src.mean(axis=0), dst.mean(axis=0)
    h = (src - ms).T @ (dst - md)
    moment = float(np.sum((src - ms) ** 2))  # sum of squared levers: the data's weight on the angle
    angle = math.atan2(h[0, 1] - h[1, 0], h[0, 0] + h[1, 1]) if moment > 0 else 0.0
    n, w_t, w_r = len(src), 0.0, 0.0
    if prior is not None:
        w_t, w_r = prior_trees, prior_trees * _PRIOR_LEVER_M ** 2
        predicted = -prior.dyaw_rad
        pull = moment / (moment + w_r) if moment + w_r > 0 else 0.0
        angle = predicted + pull * math.remainder(angle - predicted, 2 * math.pi)
    c, s = math.cos(angle), math.sin(angle)
    rot = np.array([[c, -s], [s, c]])
    t = md - rot @ ms
    if prior is not None:
        t_pred = -rot @ np.array([prior.dx_m, prior.dy_m])
        t = (n * t + w_t * t_pred) / (n + w_t)
    return rot, t


def _mutual_nearest(a: np.ndarray, b: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (i into a, j into b) that are each other's nearest and closer than radius."""
    if len(a) == 0 or len(b) == 0:
        return np.zeros(0, int), np.zeros(0, int)
    d = np.hypot(a[:, None, 0] - b[None, :, 0], a[:, None, 1] - b[None, :, 1])
    j = np.argmin(d, axis=1)
    i = np.arange(len(a))
    ok = (np.argmin(d, axis=0)[j] == i) & (d[i, j] < radius)
    return i[ok], j[ok]


@dataclass(frozen=True)
class MotionEstimate:
    motion: EgoMotion
    n_matched: int  # trees matched between the two frames
    rms_m: float  # rms distance of the matched trees after the motion (nan without a match)


def estimate_ego_motion(prev_xy: np.ndarray, cur_xy: np.ndarray, prediction: EgoMotion | None = None,
                        match_radius_m: float = 0.5, prior_trees: float = 2.0, n_rounds: int = 3) -> MotionEstimate:
    """The motion that carries the previous frame's trees onto the current frame's.

    prev_xy, cur_xy  (N, 2), (M, 2) float tree positions in their own vehicle frames
    prediction       the last frame's motion (constant velocity), or None (then: standing still,
                     and no pull toward it)
    prior_trees      how many matched trees the prediction is worth (its pull on the estimate)
    Mutual nearest neighbours within match_radius_m, a rigid fit pulled toward the prediction,
    re-matched n_rounds times; with no match (or one, and no prediction) the prediction itself.
    """
    start = prediction if prediction is not None else STILL
    motion = start
    for _ in range(n_rounds):
        i, j = _mutual_nearest(motion.to_current(prev_xy), cur_xy, match_radius_m)
        if len(i) == 0 or (len(i) == 1 and prediction is None):
            return MotionEstimate(start, len(i), math.nan)
        rot, trans = _rigid_fit(prev_xy[i], cur_xy[j], prediction, prior_trees)
        motion = EgoMotion.from_point_map(rot, trans)
    rms = float(np.sqrt(np.mean(np.sum((motion.to_current(prev_xy[i]) - cur_xy[j]) ** 2, axis=1))))
    return MotionEstimate(motion, len(i), rms)


def merge_landmarks(xy: np.ndarray, radius_m: float) -> np.ndarray:
    """(N, 2) points, most trusted first -> (L, 2) landmarks: each point joins the first landmark
    whose running mean lies within radius_m, else starts a new one; landmarks are those means."""
    sums: list[np.ndarray] = []
    counts: list[int] = []
    for p in xy:
        if sums:
            centres = np.array(sums) / np.array(counts)[:, None]
            d = np.hypot(centres[:, 0] - p[0], centres[:, 1] - p[1])
            k = int(np.argmin(d))
            if d[k] < radius_m:
                sums[k] = sums[k] + p
                counts[k] += 1
                continue
        sums.append(p.copy())
        counts.append(1)
    if not sums:
        return np.zeros((0, 2))
    return np.array(sums) / np.array(counts)[:, None]


class RowTracker:
    """Rows from the trees of the last n_frames frames, in the current vehicle frame.

    Per frame: update(tree_xy, ego_motion=None) -> RowFit | None. Without an ego_motion the
    motion since the last frame is estimated from the trees (estimate_ego_motion), starting from
    the last frame's motion (constant velocity). The returned fit's `side` refers to
    `self.landmarks_xy`, the merged trees it was fitted to. The spacing of the last two-row fit
    is passed on as the expected spacing, so a frame that sees one row still gets an offset.
    fit_kwargs go to fit_rows (not expected_spacing_m, which the tracker sets).
    With the motion estimated, frames whose trees do not match (see _is_jump) drop the history
    (counted in n_jumps). A frame with no trees gets the rows of the frames before it, marked
    stale: age_frames = frames since the newest frame with a tree, confidence scaled by
    (1 - age_frames / n_frames); once no frame of the window saw a tree, None. Frames that are independent scenes (a simulated split) want
    RowTracker(n_frames=1), or reset() before each.
    """

    def __init__(self, n_frames: int = 5, match_radius_m: float = 0.5, merge_radius_m: float = 0.4,
                 prior_trees: float = 2.0, expected_spacing_m: float | None = None, **fit_kwargs):
        if n_frames < 1:
            raise AgoppError(f"RowTracker: n_frames must be >= 1, got {n_frames}")
        if "expected_spacing_m" in fit_kwargs:
            raise AgoppError("RowTracker: pass expected_spacing_m to the tracker, not in fit_kwargs")
        self.n_frames = n_frames
        self.match_radius_m = match_radius_m
        self.merge_radius_m = merge_radius_m
        self.prior_trees = prior_trees
        self.fit_kwargs = fit_kwargs
        self._expected_spacing_m = expected_spacing_m
        self.spacing_m = expected_spacing_m
        self.n_jumps = 0  # times the frames were found not to follow each other (history dropped)
        self._frames: deque[np.ndarray] = deque(maxlen=n_frames)  # newest last, current frame's coords
        self.last_motion: EgoMotion | None = None
        self.n_matched = 0
        self.landmarks_xy = np.zeros((0, 2))

    def reset(self) -> None:
        self._frames.clear()
        self.last_motion = None
        self.spacing_m = self._expected_spacing_m

    def _is_jump(self, est: MotionEstimate, n_prev: int, n_cur: int) -> bool:
        """Frames that do not follow each other (a new recording, independent scenes), guessed
        from the match (rows repeat, so two scenes can match well: call reset() when the source
        is known to jump; on independent simulated scenes this caught 3 in 4): fewer
        than half of the trees matched where both frames see 4 or more, or matches that stay
        far apart after the motion."""
        if min(n_prev, n_cur) >= 4 and est.n_matched < 0.5 * min(n_prev, n_cur):
            return True
        return est.n_matched >= 2 and est.rms_m > _JUMP_RMS_FRACTION * self.match_radius_m

    def update(self, tree_xy, ego_motion: EgoMotion | None = None) -> RowFit | None:
        """tree_xy (N, 2) this frame's trees (vehicle frame, m); ego_motion since the last frame."""
        cur = check_xy(tree_xy)
        if self._frames and ego_motion is None:
            prev = self._frames[-1]
            est = estimate_ego_motion(prev, cur, self.last_motion, self.match_radius_m, self.prior_trees)
            self.n_matched = est.n_matched
            if self._is_jump(est, len(prev), len(cur)):
                self.n_jumps += 1
                self.reset()
            else:
                ego_motion = est.motion
        elif ego_motion is not None:
            self.n_matched = 0
        if self._frames:
            motion = ego_motion
            for k in range(len(self._frames)):
                self._frames[k] = motion.to_current(self._frames[k])
            self.last_motion = motion
        self._frames.append(cur)
        # frames since the newest one that saw a tree: rows from history alone must say how old
        # their evidence is, and fade; with no tree in the window there are no rows
        age = next((k for k, xy in enumerate(reversed(self._frames)) if len(xy)), None)
        if age is None:
            self.landmarks_xy = np.zeros((0, 2))
            return None
        ordered = np.concatenate([cur, *reversed(list(self._frames)[:-1])]) if len(self._frames) > 1 else cur
        self.landmarks_xy = merge_landmarks(ordered, self.merge_radius_m)
        fit = fit_rows(self.landmarks_xy, expected_spacing_m=self.spacing_m, **self.fit_kwargs)
        if fit is None:
            return None
        if fit.a_left_m is not None and fit.a_right_m is not None:
            self.spacing_m = fit.spacing_m
        if age:
            fit = dataclasses.replace(fit, confidence=fit.confidence * (1.0 - age / self.n_frames), age_frames=age)
        return fit
