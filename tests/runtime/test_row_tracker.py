"""RowTracker: a vehicle driving through hand-built straight rows, with the ego motion given
and estimated from the trees; the truth in each frame comes from the vehicle's world pose."""

import math

import numpy as np
import pytest

from agopp.runtime.errors import AgoppError
from agopp.runtime.vehicle.row_tracker import EgoMotion, RowTracker, estimate_ego_motion, merge_landmarks
from agopp.runtime.vehicle.rows import fit_rows

# World: rows along the world x axis at y = +1.6 and -1.6 (centre line y = 0), a tree every 2 m.
WORLD_TREES = np.array([(x, y) for y in (1.6, -1.6) for x in np.arange(-10.0, 60.0, 2.0)])
STEP = EgoMotion(0.3, 0.02, math.radians(0.6))


def drive(n_frames, start=(0.0, 0.25, math.radians(-4.0)), step=STEP):
    """World poses (x, y, yaw) of the vehicle, each frame moved by step in its own frame."""
    x, y, yaw = start
    poses = [(x, y, yaw)]
    for _ in range(n_frames - 1):
        c, s = math.cos(yaw), math.sin(yaw)
        x, y, yaw = x + c * step.dx_m - s * step.dy_m, y + s * step.dx_m + c * step.dy_m, yaw + step.dyaw_rad
        poses.append((x, y, yaw))
    return poses


def seen_trees(pose, fov_deg=45.0, x_range=(0.5, 6.4)):
    """The world trees in the vehicle frame at pose that the camera sees."""
    x, y, yaw = pose
    c, s = math.cos(yaw), math.sin(yaw)
    q = WORLD_TREES - np.array([x, y])
    local = np.stack([c * q[:, 0] + s * q[:, 1], -s * q[:, 0] + c * q[:, 1]], axis=1)
    ok = (local[:, 0] > x_range[0]) & (local[:, 0] < x_range[1])
    ok &= np.abs(np.degrees(np.arctan2(local[:, 1], local[:, 0]))) < fov_deg
    return local[ok]


def truth(pose):
    """heading: the rows (world +x) seen from the vehicle; offset: + when left of y = 0."""
    return -pose[2], pose[1], 3.2


def test_ego_motion_by_hand():
    # One metre forward and a quarter turn left: a tree 2 m ahead is now 1 m to the right.
    m = EgoMotion(1.0, 0.0, math.pi / 2)
    np.testing.assert_allclose(m.to_current(np.array([[2.0, 0.0]])), [[0.0, -1.0]], atol=1e-12)
    # Half a metre to the left: a tree at y = +1.5 is now at +1.0.
    np.testing.assert_allclose(EgoMotion(0.0, 0.5, 0.0).to_current(np.array([[3.0, 1.5]])), [[3.0, 1.0]])


def test_point_map_round_trip(rng):
    for _ in range(5):
        m = EgoMotion(*rng.uniform(-1, 1, 2), rng.uniform(-0.5, 0.5))
        pts = rng.uniform(-5, 5, (6, 2))
        moved = m.to_current(pts)
        c, s = math.cos(-m.dyaw_rad), math.sin(-m.dyaw_rad)
        rot = np.array([[c, -s], [s, c]])
        back = EgoMotion.from_point_map(rot, moved[0] - rot @ pts[0])
        assert (back.dx_m, back.dy_m, back.dyaw_rad) == pytest.approx((m.dx_m, m.dy_m, m.dyaw_rad), abs=1e-12)


def test_estimate_ego_motion_recovers_a_known_motion():
    poses = drive(2)
    prev, cur = seen_trees(poses[0]), seen_trees(poses[1])
    est = estimate_ego_motion(prev, cur)
    motion = est.motion
    assert est.n_matched >= 4 and est.rms_m < 1e-9
    assert (motion.dx_m, motion.dy_m, motion.dyaw_rad) == pytest.approx((STEP.dx_m, STEP.dy_m, STEP.dyaw_rad),
                                                                        abs=1e-9)
    # Nothing to match: the prediction comes back.
    est = estimate_ego_motion(prev, np.zeros((0, 2)), STEP)
    assert est.n_matched == 0 and est.motion == STEP


def test_merge_landmarks_means_nearby_points():
    pts = np.array([[1.0, 1.0], [1.2, 1.0], [3.0, 0.0], [1.1, 1.3], [3.0, 0.3]])
    merged = merge_landmarks(pts, 0.4)
    np.testing.assert_allclose(merged, [[(1.0 + 1.2 + 1.1) / 3, (1.0 + 1.0 + 1.3) / 3], [3.0, 0.15]])


@pytest.mark.parametrize("is_motion_given", [True, False])
def test_one_visible_tree_still_gets_rows(is_motion_given):
    poses = drive(8)
    tracker = RowTracker(n_frames=5)
    for k, pose in enumerate(poses):
        trees = seen_trees(pose)
        if k == len(poses) - 1:
            trees = trees[:1]  # the last frame sees one tree: alone it is no row
            assert len(trees) == 1
        fit = tracker.update(trees, STEP if is_motion_given and k else None)
        assert fit is not None
        heading, offset, spacing = truth(pose)
        assert fit.heading_rad == pytest.approx(heading, abs=1e-6)
        assert fit.offset_m == pytest.approx(offset, abs=1e-6)
        assert fit.spacing_m == pytest.approx(spacing, abs=1e-6)
    if not is_motion_given:
        m = tracker.last_motion
        assert (m.dx_m, m.dy_m, m.dyaw_rad) == pytest.approx((STEP.dx_m, STEP.dy_m, STEP.dyaw_rad), abs=1e-9)
        assert tracker.n_matched == 1


def heading_errors_deg(mode, n_seeds=10, n_frames=20):
    """|heading error| over noisy drives (4 cm on each tree, a fifth of the trees missed)."""
    errors = []
    for seed in range(n_seeds):
        rng = np.random.default_rng(seed)
        tracker = RowTracker(n_frames=5)
        for k, pose in enumerate(drive(n_frames)):
            trees = seen_trees(pose)
            trees = (trees + rng.normal(0.0, 0.04, trees.shape))[rng.random(len(trees)) > 0.2]
            if mode == "single":
                fit = fit_rows(trees)
            else:
                fit = tracker.update(trees, STEP if mode == "known" and k else None)
            if fit is not None:
                errors.append(abs(math.degrees(fit.heading_rad - truth(pose)[0])))
    return np.array(errors)


def test_noisy_trees_the_tracker_beats_single_frames():
    single, known, estimated = (heading_errors_deg(m) for m in ("single", "known", "estimated"))
    # Measured: single frames 0.65 / 2.07 degrees median / p95 (15 of the 200 frames without
    # rows), known motion 0.28 / 0.81, estimated 0.52 / 1.64.
    assert len(known) == len(estimated) == 200 > len(single)
    assert np.median(known) < 0.4 and np.percentile(known, 95) < 1.2
    assert np.median(estimated) < 0.7 and np.percentile(estimated, 95) < 2.2
    assert np.percentile(estimated, 95) < np.percentile(single, 95)


def test_history_ages_out():
    poses = drive(3)
    tracker = RowTracker(n_frames=3)
    assert tracker.update(seen_trees(poses[0])) is not None
    assert tracker.update(np.zeros((0, 2)), STEP) is not None  # carried by the frame before
    assert tracker.update(np.zeros((0, 2)), STEP) is not None
    assert tracker.update(np.zeros((0, 2)), STEP) is None  # the trees' frame has left the window
    tracker.reset()
    assert tracker.update(seen_trees(poses[1])[:1]) is None


def test_rows_from_history_say_their_age_and_fade():
    """Trees, then frames without one (an all-zero depth frame): the same rows carried on, marked
    age 1, 2, ... and their confidence scaled by 1 - age/n_frames, until none is left."""
    poses = drive(2)
    tracker = RowTracker(n_frames=4)
    first = tracker.update(seen_trees(poses[0]))
    fresh = tracker.update(seen_trees(poses[1]), STEP)
    assert first.age_frames == 0 and fresh.age_frames == 0 and fresh.to_json()["age_frames"] == 0
    # standing still since: the landmarks, and so the fit, stay those of the fresh frame
    stale = [tracker.update(np.zeros((0, 2)), EgoMotion(0.0, 0.0, 0.0)) for _ in range(3)]
    assert [f.age_frames for f in stale] == [1, 2, 3]
    for age, f in zip((1, 2, 3), stale):
        assert f.confidence == pytest.approx(fresh.confidence * (1 - age / 4), rel=1e-12)
        assert (f.heading_rad, f.offset_m, f.spacing_m) == pytest.approx(
            (fresh.heading_rad, fresh.offset_m, fresh.spacing_m), abs=1e-12)
        assert f.to_json()["age_frames"] == age
    assert tracker.update(np.zeros((0, 2)), EgoMotion(0.0, 0.0, 0.0)) is None
    assert len(tracker.landmarks_xy) == 0
    # one tree seen again: fresh (age 0) with the history before it
    again = tracker.update(seen_trees(poses[1])[:1], EgoMotion(0.0, 0.0, 0.0))
    assert again is None  # one tree and no history left: no rows


def test_independent_scenes_are_not_merged():
    from test_rows import straight_rows

    tracker = RowTracker()
    first, _ = straight_rows(6.0, 0.3, 3.4)
    second, _ = straight_rows(-4.0, -0.2, 3.9, s=np.arange(1.2, 6.4, 1.5))
    tracker.update(first)
    # No ego motion: the best rigid motion leaves the 4 matched trees 0.31 m apart (rms), so the
    # frames do not follow on. (A heuristic: rows repeat, and two scenes can match well.)
    fit = tracker.update(second)
    assert tracker.n_jumps == 1
    assert (fit.heading_deg, fit.offset_m, fit.spacing_m) == pytest.approx((-4.0, -0.2, 3.9), abs=1e-6)


def test_one_row_uses_the_last_spacing():
    tracker = RowTracker(n_frames=1)
    xs = np.arange(1.0, 6.0, 1.0)
    both = np.concatenate([np.column_stack([xs, np.full_like(xs, 1.4)]),
                           np.column_stack([xs, np.full_like(xs, -1.8)])])
    assert tracker.update(both).spacing_m == pytest.approx(3.2)
    fit = tracker.update(both[:5])  # only the left row now
    assert fit.spacing_m == pytest.approx(3.2)
    assert fit.offset_m == pytest.approx(0.2)  # centre line at y = 1.4 - 1.6 = -0.2


def test_bad_arguments_are_refused():
    with pytest.raises(AgoppError, match="n_frames"):
        RowTracker(n_frames=0)
    with pytest.raises(AgoppError, match="tree_xy"):
        RowTracker().update(np.zeros((3, 1)))
