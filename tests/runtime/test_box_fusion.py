"""Box fusion against its plain twin (tests/reference/box_fusion.py, shapely IoU) and the
baseline's numpy version, and hand cases: exact weighted means, a member a quarter or a half
turn off, what is never fused, bad input; the clusters' agreement against the twin and by hand."""

import math

import numpy as np
import pytest

from benchmarks.baseline import numpy_fuse_boxes
from agopp.runtime.config import ModelConfig, PostprocessConfig
from agopp.runtime.errors import AgoppError
from agopp.runtime.post.box_fusion import fuse_suppressed, fused_boxes_and_agreement
from agopp.runtime.post.nms import rotated_nms
from reference import box_fusion as ref_fusion


def candidate_clusters(rng, n_objects, per_object):
    """Objects, each regressed several times with small errors, with headings sometimes a
    quarter or a half turn off (sides swapped for a quarter), as anchors of two yaws give."""
    rows, labels = [], []
    for _ in range(n_objects):
        x, y = rng.uniform(-4, 4, 2)
        z, dx, dy, dz = rng.uniform(-0.2, 0.5), *rng.uniform(0.3, 1.5, 3)
        heading = rng.uniform(-math.pi, math.pi)
        label = int(rng.integers(0, 2))
        for _ in range(per_object):
            b = np.array([x, y, z, dx, dy, dz, heading]) + rng.normal(0, [0.05, 0.05, 0.03, 0.05, 0.05, 0.03, 0.1])
            turn = int(rng.integers(0, 4))
            b[6] += turn * math.pi / 2
            if turn % 2:
                b[3], b[4] = b[4], b[3]
            b[6] = (b[6] + math.pi) % (2 * math.pi) - math.pi
            rows.append(b)
            labels.append(label)
    return np.array(rows, np.float32), np.array(labels, np.int32)


@pytest.mark.parametrize("seed", range(5))
def test_matches_the_reference(seed):
    rng = np.random.default_rng(seed)
    boxes, labels = candidate_clusters(rng, 12, 8)
    scores = rng.uniform(0.05, 1.0, len(boxes)).astype(np.float32)
    keep = rotated_nms(boxes, scores, labels, 0.2, 1000, 64)
    n_fused = 0
    for threshold in (0.0, 0.3, 0.5, 0.8):
        got = fuse_suppressed(boxes, scores, labels, keep, threshold)
        want = np.array(ref_fusion.fuse_suppressed(boxes, scores, labels, keep, threshold))
        assert got.shape == (len(keep), 7) and got.dtype == np.float32
        np.testing.assert_allclose(got, want, atol=2e-5, err_msg=f"threshold {threshold}")
        n_fused += int((np.abs(got - boxes[keep]) > 1e-4).any(axis=1).sum())
    assert n_fused > 20, "the scenes must have boxes to fuse"


def scored_scene(seed):
    """candidate_clusters of 10 objects x 6 with random scores, and NMS's keep over them."""
    rng = np.random.default_rng(seed)
    boxes, labels = candidate_clusters(rng, 10, 6)
    scores = rng.uniform(0.05, 1.0, len(boxes)).astype(np.float32)
    return boxes, scores, labels, rotated_nms(boxes, scores, labels, 0.2, 1000, 64)


@pytest.mark.parametrize("seed", range(3))
def test_agreement_matches_the_reference(seed):
    boxes, scores, labels, keep = scored_scene(50 + seed)
    for threshold in (0.0, 0.3, 0.5, 0.8):
        fused, agreement = fused_boxes_and_agreement(boxes, scores, labels, keep, threshold)
        np.testing.assert_array_equal(fused, fuse_suppressed(boxes, scores, labels, keep, threshold))
        want = ref_fusion.agreement(boxes, scores, labels, keep, threshold, fused.astype(np.float64))
        assert agreement.dtype == np.float32 and agreement.shape == (len(keep),)
        np.testing.assert_allclose(agreement, want, atol=1e-5, err_msg=f"threshold {threshold}")
        assert (agreement > 0).all() and (agreement <= 1).all()
    assert (agreement < 0.99).sum() > 3, "the scenes must have clusters that spread"


def test_agreement_by_hand():
    # two 2 m cubes 1 m apart in x, equal scores: BEV IoU 2 / 6 = 1/3, so members above 0.3; the
    # fused cube is half way, and each overlaps it 1.5 x 2 x 2 = 6 of a 16 - 6 union: 0.6
    boxes = np.array([[0.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0], [1.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0]], np.float32)
    scores = np.array([0.5, 0.5], np.float32)
    fused, agreement = fused_boxes_and_agreement(boxes, scores, np.zeros(2, np.int32), np.array([0]), 0.3)
    np.testing.assert_allclose(fused[0], [0.5, 0, 0, 2, 2, 2, 0], atol=1e-6)
    np.testing.assert_allclose(agreement, [0.6], atol=1e-6)
    # the same pair above 0.5: no member but itself, which is its fused box
    _, agreement = fused_boxes_and_agreement(boxes, scores, np.zeros(2, np.int32), np.array([0]), 0.5)
    np.testing.assert_allclose(agreement, [1.0], atol=1e-6)
    # weights 3:1, the fused cube at x 0.25: IoUs 7/9 (x overlap 1.75) and 5/11 (1.25) -> (3*7/9 + 5/11) / 4
    scores = np.array([0.6, 0.2], np.float32)
    _, agreement = fused_boxes_and_agreement(boxes, scores, np.zeros(2, np.int32), np.array([0]), 0.3)
    np.testing.assert_allclose(agreement, [(3 * 7 / 9 + 5 / 11) / 4], atol=1e-6)
    # every member of score 0: nothing to weigh, the kept box stands and agrees with itself
    fused, agreement = fused_boxes_and_agreement(boxes, np.zeros(2, np.float32), np.zeros(2, np.int32),
                                                 np.array([0]), 0.3)
    np.testing.assert_array_equal(fused[0], boxes[0])
    np.testing.assert_allclose(agreement, [1.0])


@pytest.mark.parametrize("seed", range(3))
def test_baseline_numpy_twin_agrees(seed):
    boxes, scores, labels, keep = scored_scene(100 + seed)
    cfg = ModelConfig(post=PostprocessConfig(box_fusion_iou=0.5))
    twin_boxes, twin_agreement = numpy_fuse_boxes(boxes, scores, labels, keep, cfg)
    fused, agreement = fused_boxes_and_agreement(boxes, scores, labels, keep, 0.5)
    np.testing.assert_allclose(twin_boxes, fused, atol=2e-5)
    np.testing.assert_allclose(twin_agreement, agreement, atol=1e-4)


def test_a_lone_box_stands():
    box = np.array([[2.0, 1.0, 0.1, 0.6, 0.4, 0.2, 0.3]], np.float32)
    got = fuse_suppressed(box, np.array([0.7], np.float32), np.zeros(1, np.int32), np.array([0]), 0.5)
    np.testing.assert_array_equal(got, box)


def test_weighted_mean_of_aligned_boxes():
    boxes = np.array([[2.00, 1.00, 0.10, 0.60, 0.40, 0.20, 0.30],
                      [2.04, 0.98, 0.13, 0.66, 0.44, 0.17, 0.20]], np.float32)
    scores = np.array([0.9, 0.3], np.float32)
    got = fuse_suppressed(boxes, scores, np.zeros(2, np.int32), np.array([0]), 0.5)
    b = boxes.astype(np.float64)
    want = (0.9 * b[0] + 0.3 * b[1]) / 1.2
    np.testing.assert_allclose(got[0], want, atol=1e-6)


def test_member_a_quarter_turn_off_is_averaged_with_its_sides_swapped():
    # the same 0.8 x 0.5 box, once described with heading 0.1, once a quarter turn on with sides swapped
    boxes = np.array([[3.0, 0.0, 0.0, 0.8, 0.5, 0.2, 0.0],
                      [3.0, 0.0, 0.0, 0.5, 0.8, 0.2, math.pi / 2 + 0.1]], np.float32)
    scores = np.array([0.6, 0.2], np.float32)
    got = fuse_suppressed(boxes, scores, np.zeros(2, np.int32), np.array([0]), 0.5)
    np.testing.assert_allclose(got[0], [3.0, 0.0, 0.0, 0.8, 0.5, 0.2, 0.2 * 0.1 / 0.8], atol=1e-6)


def test_member_a_half_turn_off_keeps_the_kept_direction_across_pi():
    boxes = np.array([[3.0, 0.0, 0.0, 0.8, 0.5, 0.2, 3.10],
                      [3.0, 0.0, 0.0, 0.8, 0.5, 0.2, -3.05]], np.float32)  # 3.10 + 0.133, wrapped
    scores = np.array([0.5, 0.5], np.float32)
    got = fuse_suppressed(boxes, scores, np.zeros(2, np.int32), np.array([0]), 0.5)
    step = (2 * math.pi - 6.15) / 2
    want = 3.10 + step - 2 * math.pi  # past pi, so wrapped
    assert -math.pi < want < -3.0
    np.testing.assert_allclose(got[0, 6], want, atol=1e-5)
    # the same box pointing the other way is a half turn off and does not flip the kept heading
    boxes[1, 6] = 3.10 - math.pi
    got = fuse_suppressed(boxes, scores, np.zeros(2, np.int32), np.array([0]), 0.5)
    np.testing.assert_allclose(got[0, 6], 3.10, atol=1e-5)


def test_other_classes_and_loose_overlaps_are_not_fused():
    boxes = np.array([[2.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0],
                      [2.0, 0.0, 0.5, 1.0, 1.0, 1.0, 0.0],   # same place, other class
                      [2.5, 0.0, 0.9, 1.0, 1.0, 1.0, 0.0]],  # same class, BEV IoU 1/3
                     np.float32)
    scores = np.array([0.9, 0.9, 0.9], np.float32)
    labels = np.array([0, 1, 0], np.int32)
    got = fuse_suppressed(boxes, scores, labels, np.array([0]), 0.5)
    np.testing.assert_allclose(got[0], boxes[0], atol=1e-7)
    got = fuse_suppressed(boxes, scores, labels, np.array([0]), 0.3)  # 1/3 is above 0.3
    np.testing.assert_allclose(got[0, :3], [2.25, 0.0, 0.45], atol=1e-6)


def test_no_boxes_kept_gives_none():
    boxes = np.zeros((0, 7), np.float32)
    got = fuse_suppressed(boxes, np.zeros(0, np.float32), np.zeros(0, np.int32), np.zeros(0, np.int64), 0.5)
    assert got.shape == (0, 7)


def test_bad_input_is_refused():
    boxes = np.array([[2.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0]], np.float32)
    s, lab = np.array([0.5], np.float32), np.zeros(1, np.int32)
    with pytest.raises(AgoppError, match="keep indexes 0..3, outside the 1 candidates"):
        fuse_suppressed(boxes, s, lab, np.array([0, 3]), 0.5)
    with pytest.raises(AgoppError, match=r"iou_threshold must be a number in \[0, 1\)"):
        fuse_suppressed(boxes, s, lab, np.array([0]), 1.0)
    with pytest.raises(AgoppError, match="scores row 0 is not a finite score >= 0"):
        fuse_suppressed(boxes, np.array([-0.5], np.float32), lab, np.array([0]), 0.5)
    with pytest.raises(AgoppError, match="post.box_fusion_iou must be in"):
        PostprocessConfig(box_fusion_iou=1.5).validate()
