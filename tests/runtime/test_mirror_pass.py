"""The mirror pass: the cloud mirrored, its boxes mirrored back (checked corner by corner), both
passes joined, and each kept box's score as the mean of the passes' best, against a plain shapely
twin and hand cases."""

import math

import numpy as np
import pytest

from agopp.runtime.arrays import Candidates
from agopp.runtime.errors import AgoppError
from agopp.runtime.geometry.frames import box_corners
from agopp.runtime.post.mirror_pass import (fused_boxes_and_mean_pass_scores, join_passes, mean_pass_scores, mirror_points_y,
                                       unmirror_boxes)
from agopp.runtime.post.nms import rotated_nms
from reference import box_fusion as ref_fusion
from reference import iou as ref_iou


def candidates(boxes, scores, labels):
    boxes = np.asarray(boxes, np.float32).reshape(-1, 7)
    return Candidates(boxes, np.asarray(scores, np.float32), np.asarray(labels, np.int32),
                      np.arange(len(boxes), dtype=np.int64))


def test_mirror_points_negates_y_only_into_the_buffer():
    rng = np.random.default_rng(0)
    points = rng.normal(size=(50, 4)).astype(np.float32)
    before = points.copy()
    out = np.full((80, 4), np.nan, np.float32)
    m = mirror_points_y(points, out)
    assert m.shape == (50, 4) and np.shares_memory(m, out)
    np.testing.assert_array_equal(m[:, 1], -before[:, 1])
    np.testing.assert_array_equal(m[:, [0, 2, 3]], before[:, [0, 2, 3]])
    np.testing.assert_array_equal(points, before)  # the first pass's points are untouched
    assert np.isnan(out[50:]).all()
    with pytest.raises(AgoppError, match="cannot hold"):
        mirror_points_y(points, np.empty((49, 4), np.float32))
    with pytest.raises(AgoppError, match="cannot hold"):
        mirror_points_y(points, np.empty((60, 3), np.float32))


@pytest.mark.parametrize("seed", range(3))
def test_unmirrored_box_is_the_mirror_image_of_the_box(seed):
    """A box found in the mirrored cloud covers the mirror image of the real object: its corners,
    mirrored, are the real box's corners (as a set: mirroring reverses their order)."""
    rng = np.random.default_rng(seed)
    found = np.column_stack([rng.uniform(0, 6, 20), rng.uniform(-4, 4, 20), rng.uniform(-0.3, 1, 20),
                             rng.uniform(0.2, 2, (20, 3)), rng.uniform(-math.pi, math.pi, 20)]).astype(np.float32)
    found[0, 6] = -math.pi  # mirrored to +pi, which wraps back to -pi
    real = unmirror_boxes(found.copy())
    assert (real[:, 6] >= -math.pi).all() and (real[:, 6] < math.pi).all()
    np.testing.assert_array_equal(real[:, [0, 2, 3, 4, 5]], found[:, [0, 2, 3, 4, 5]])
    for f, r in zip(found, real):
        mirrored_corners = box_corners(f[None].astype(np.float64))[0] * np.array([1.0, -1.0, 1.0])
        got = box_corners(r[None].astype(np.float64))[0]
        key = lambda c: np.round(c, 4).tolist()  # noqa: E731
        np.testing.assert_allclose(sorted(key(c) for c in got), sorted(key(c) for c in mirrored_corners), atol=2e-4)


def test_join_passes_puts_the_first_pass_first_and_mirrors_the_second_back():
    first = candidates([[1, 0.5, 0, 1, 1, 1, 0.3]], [0.8], [1])
    mirrored = candidates([[2, 0.7, 0, 1, 1, 1, 0.4], [3, -1, 0, 1, 1, 1, -0.2]], [0.8, 0.6], [0, 1])
    boxes, scores, labels, passes = join_passes(first, mirrored)
    np.testing.assert_allclose(boxes, [[1, 0.5, 0, 1, 1, 1, 0.3], [2, -0.7, 0, 1, 1, 1, -0.4], [3, 1, 0, 1, 1, 1, 0.2]],
                               atol=1e-6)
    np.testing.assert_array_equal(scores, np.float32([0.8, 0.8, 0.6]))
    np.testing.assert_array_equal(labels, [1, 0, 1])
    np.testing.assert_array_equal(passes, [0, 1, 1])
    np.testing.assert_array_equal(mirrored.boxes[0], np.float32([2, 0.7, 0, 1, 1, 1, 0.4]))  # not changed in place
    # equal scores: NMS keeps the first pass's box
    same = candidates([[1, 0.5, 0, 1, 1, 1, 0.3]], [0.8], [1])
    b, s, lab, _ = join_passes(same, candidates([[1, -0.5, 0, 1, 1, 1, -0.3]], [0.8], [1]))
    np.testing.assert_array_equal(rotated_nms(b, s, lab, 0.2, 10, 10), [0])


def test_mean_pass_scores_by_hand():
    box = [2.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0]
    near = [2.05, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0]  # BEV IoU 0.905
    far = [2.6, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0]  # BEV IoU 0.25
    boxes = np.array([box, near, near, far, near, [5, 3, 0, 1, 1, 1, 0]], np.float32)
    scores = np.array([0.8, 0.6, 0.5, 0.9, 0.7, 0.3], np.float32)
    labels = np.array([0, 0, 0, 0, 1, 0], np.int32)
    passes = np.array([0, 1, 1, 1, 1, 1])
    got = mean_pass_scores(boxes, scores, labels, passes, np.array([0, 4, 5]), 0.5)
    # box 0: its own 0.8 and the mirrored pass's best overlapping box of its class, 0.6 (not the
    # 0.9 of a loose overlap, nor the 0.7 of another class); box 4: found by the mirrored pass
    # only; box 5: alone, and of the mirrored pass
    np.testing.assert_allclose(got, [0.7, 0.35, 0.15], rtol=1e-6)
    assert got.dtype == np.float32
    assert mean_pass_scores(boxes, scores, labels, passes, np.zeros(0, np.int64), 0.5).shape == (0,)


def reference_mean_pass_scores(boxes, scores, labels, passes, keep, iou_threshold, n_passes=2):
    iou = ref_iou.bev_iou_matrix(boxes, boxes)
    out = []
    for k in keep:
        best = [0.0] * n_passes
        for j in range(len(boxes)):
            if labels[j] == labels[k] and (j == k or iou[k, j] > iou_threshold):
                best[passes[j]] = max(best[passes[j]], float(scores[j]))
        out.append(sum(best) / n_passes)
    return np.array(out)


def joined_clusters(rng, n_objects, max_members, quarter_turn_share=None):
    """Two passes' candidates around n_objects boxes (1..max_members each, pass drawn at random),
    NMS's keep over them -> boxes, scores, labels, pass_index, keep. With quarter_turn_share, that
    share of the members is the same box a quarter turn on, sides swapped."""
    rows, labels = [], []
    for _ in range(n_objects):
        centre = np.array([rng.uniform(0, 6), rng.uniform(-4, 4), 0.0, *rng.uniform(0.3, 1.5, 3),
                           rng.uniform(-math.pi, math.pi)])
        label = int(rng.integers(0, 2))
        for _ in range(int(rng.integers(1, max_members + 1))):
            b = centre + rng.normal(0, [0.1, 0.1, 0.05, 0.1, 0.1, 0.05, 0.2])
            if quarter_turn_share is not None and rng.random() < quarter_turn_share:
                b[6] += math.pi / 2
                b[3], b[4] = b[4], b[3]
            rows.append(b)
            labels.append(label)
    boxes = np.array(rows, np.float32)
    boxes[:, 6] = (boxes[:, 6] + math.pi) % (2 * math.pi) - math.pi
    boxes[:, 3:6] = np.abs(boxes[:, 3:6])
    scores = rng.uniform(0.1, 1.0, len(boxes)).astype(np.float32)
    labels = np.array(labels, np.int32)
    passes = rng.integers(0, 2, len(boxes))
    return boxes, scores, labels, passes, rotated_nms(boxes, scores, labels, 0.2, 100, 100)


@pytest.mark.parametrize("seed", range(4))
def test_mean_pass_scores_match_the_reference(seed):
    boxes, scores, labels, passes, keep = joined_clusters(np.random.default_rng(seed), 8, 5)
    want = reference_mean_pass_scores(boxes.astype(np.float64), scores, labels, passes, keep, 0.5)
    np.testing.assert_allclose(mean_pass_scores(boxes, scores, labels, passes, keep, 0.5), want, rtol=1e-6)


@pytest.mark.parametrize("seed", range(4))
def test_one_loop_fusion_and_pass_scores_match_the_references(seed):
    """The mirror pass's post-NMS step computes each cluster once for both results: the fused boxes
    must be the reference fusion's and the scores the reference mean-pass scores, at every threshold."""
    boxes, scores, labels, passes, keep = joined_clusters(np.random.default_rng(100 + seed), 10, 6,
                                                          quarter_turn_share=0.3)
    for threshold in (0.0, 0.3, 0.5, 0.8):
        fused, mean, agreement = fused_boxes_and_mean_pass_scores(boxes, scores, labels, passes, keep, threshold)
        assert fused.dtype == mean.dtype == agreement.dtype == np.float32 and fused.shape == (len(keep), 7)
        np.testing.assert_allclose(fused, np.array(ref_fusion.fuse_suppressed(boxes, scores, labels, keep, threshold)),
                                   atol=2e-5)
        np.testing.assert_allclose(mean, reference_mean_pass_scores(boxes.astype(np.float64), scores, labels, passes,
                                                                    keep, threshold), rtol=1e-6)
        np.testing.assert_allclose(agreement, ref_fusion.agreement(boxes, scores, labels, keep, threshold,
                                                                   fused.astype(np.float64)), atol=1e-5)
    with pytest.raises(AgoppError, match="not a finite score >= 0"):
        fused_boxes_and_mean_pass_scores(boxes, -scores, labels, passes, keep, 0.5)
    empty = fused_boxes_and_mean_pass_scores(boxes, scores, labels, passes, np.zeros(0, np.int64), 0.5)
    assert empty[0].shape == (0, 7) and empty[1].shape == empty[2].shape == (0,)


def test_mean_pass_scores_refuses_bad_input():
    boxes = np.zeros((2, 7), np.float32)
    boxes[:, 3:6] = 1
    scores, labels = np.float32([0.5, 0.4]), np.int32([0, 0])
    with pytest.raises(AgoppError, match="pass_index must be an integer array of shape"):
        mean_pass_scores(boxes, scores, labels, np.zeros(3, np.int64), np.zeros(1, np.int64), 0.5)
    with pytest.raises(AgoppError, match=r"pass_index must lie in \[0, 2\)"):
        mean_pass_scores(boxes, scores, labels, np.array([0, 2]), np.zeros(1, np.int64), 0.5)
    with pytest.raises(AgoppError, match="keep indexes 2..2, outside the 2 candidates"):
        mean_pass_scores(boxes, scores, labels, np.array([0, 1]), np.array([2]), 0.5)
    with pytest.raises(AgoppError, match="scores must be a float array"):
        mean_pass_scores(boxes, scores[:1], labels, np.array([0, 1]), np.array([0]), 0.5)
