"""decode() against its numpy twin; hand-built maps for the heading, the threshold and NMS."""

import dataclasses
import math

import numpy as np
import pytest

from agopp.runtime.arrays import HeadMaps
from agopp.runtime.geometry.anchors import anchor_grid, encode_boxes
from agopp.runtime.post.decode import DecodeBuffers, decode, logit_below
from agopp.runtime.post.postprocess import detections_from_head_maps
from reference import decode as reference


def random_maps(seed, cfg):
    rng = np.random.default_rng(seed)
    fy, fx = cfg.feature_shape
    A, C = cfg.n_anchors_per_cell, len(cfg.classes)
    cls = rng.normal(-3.0, 2.0, (1, A * C, fy, fx)).astype(np.float32)
    box = rng.normal(0.0, 0.3, (1, A * 7, fy, fx)).astype(np.float32)
    dirs = rng.normal(0.0, 1.0, (1, A * 2, fy, fx)).astype(np.float32)
    cls[0, 5, 3, 4] = cls[0, 6, 7, 8] = 1.25  # an exact tie: the lower anchor index comes first
    return HeadMaps(cls, box, dirs)


def blank_maps(cfg):
    fy, fx = cfg.feature_shape
    A, C = cfg.n_anchors_per_cell, len(cfg.classes)
    return HeadMaps(np.full((1, A * C, fy, fx), -20.0, np.float32), np.zeros((1, A * 7, fy, fx), np.float32),
                    np.zeros((1, A * 2, fy, fx), np.float32))


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("max_candidates", [50, 100000])
def test_decode_matches_reference(seed, max_candidates, tiny_config):
    maps = random_maps(seed, tiny_config)
    anchors = anchor_grid(tiny_config)
    got = decode(maps, anchors, 2, 0.3, max_candidates)
    boxes, scores, labels, index = reference.decode(maps.cls, maps.box, maps.dir, anchors, 0.3, max_candidates)
    assert len(got.scores) == len(scores) == min(max_candidates, len(scores)) and len(scores) >= 50
    np.testing.assert_array_equal(got.anchor_index, index)
    np.testing.assert_array_equal(got.labels, labels)
    np.testing.assert_allclose(got.scores, scores, rtol=1e-6)
    np.testing.assert_allclose(got.boxes, boxes, atol=2e-6)


def test_reused_buffers_give_the_same_candidates_as_fresh_ones(tiny_config):
    anchors = anchor_grid(tiny_config)
    buffers = DecodeBuffers.allocate(int(np.prod(anchors.shape[:3])), 200)
    for seed in (1, 2, 1):  # a second frame overwrites the first's scratch, and the third repeats the first
        maps = random_maps(seed, tiny_config)
        fresh = decode(maps, anchors, 2, 0.3, 200)
        reused = decode(maps, anchors, 2, 0.3, 200, buffers)
        assert reused.boxes.base is buffers.boxes or reused.boxes is buffers.boxes
        for name in ("boxes", "scores", "labels", "anchor_index"):
            np.testing.assert_array_equal(getattr(reused, name), getattr(fresh, name))
    with pytest.raises(ValueError, match="decode buffers are for"):
        decode(random_maps(0, tiny_config), anchors, 2, 0.3, 100, buffers)


def test_decode_recovers_encoded_box_and_heading_from_the_bin(tiny_config):
    cfg = tiny_config
    anchors = anchor_grid(cfg)
    maps = blank_maps(cfg)
    iy, ix, a = 4, 6, 3  # a Tree anchor at yaw pi/2
    truth = np.array([[anchors[iy, ix, a, 0] + 0.05, anchors[iy, ix, a, 1] - 0.03, 1.3, 1.2, 1.7, 2.6, -2.0]], np.float32)
    # the network regresses the heading modulo pi: give it truth + pi and let the bin put it back
    shifted = truth.copy()
    shifted[0, 6] += math.pi
    maps.box[0, a * 7:(a + 1) * 7, iy, ix] = encode_boxes(shifted, anchors[iy, ix, a][None])[0]
    maps.cls[0, a * 2 + 1, iy, ix] = 2.0  # class Tree
    maps.dir[0, a * 2 + 1, iy, ix] = 1.0  # -2.0 rad: ((-2 - pi/4) mod 2 pi) / pi = 1.11 -> bin 1
    got = decode(maps, anchors, 2, 0.5, 10)
    assert len(got.scores) == 1 and got.labels[0] == 1
    assert got.scores[0] == pytest.approx(1 / (1 + math.exp(-2.0)), rel=1e-6)
    np.testing.assert_allclose(got.boxes[0], truth[0], atol=1e-5)
    maps.dir[0, a * 2 + 1, iy, ix] = -1.0  # the other bin: the opposite heading
    flipped = decode(maps, anchors, 2, 0.5, 10).boxes[0, 6]
    assert flipped == pytest.approx(truth[0, 6] + math.pi, abs=1e-5)


def test_threshold_is_strict_and_nothing_above_gives_empty(tiny_config):
    maps = blank_maps(tiny_config)
    anchors = anchor_grid(tiny_config)
    assert len(decode(maps, anchors, 2, 0.3, 100).scores) == 0
    maps.cls[0, 0, 0, 0] = 0.0  # score exactly 0.5
    assert len(decode(maps, anchors, 2, 0.5, 100).scores) == 0
    assert len(decode(maps, anchors, 2, 0.4999, 100).scores) == 1


@pytest.mark.parametrize("threshold", [0.3, 0.5, 0.05, 0.999])
def test_logits_around_the_threshold_match_reference(threshold, tiny_config):
    """decode skips the sigmoid of logits under logit_below(threshold); float32 logits on both sides
    of the threshold's logit, well inside and outside the skip's margin, must still be kept or dropped
    exactly as the reference's scores say."""
    maps = blank_maps(tiny_config)
    logit = math.log(threshold / (1 - threshold))
    span = 2e-5 * max(1.0, abs(logit))  # the skip's margin is 1e-6 of that scale: 20 margins each side
    values = np.unique(np.linspace(logit - span, logit + span, 401).astype(np.float32))
    flat = maps.cls.reshape(-1)
    flat[:len(values)] = values
    anchors = anchor_grid(tiny_config)
    got = decode(maps, anchors, 2, threshold, 100000)
    boxes, scores, labels, index = reference.decode(maps.cls, maps.box, maps.dir, anchors, threshold, 100000)
    assert 0 < len(index) < len(values)
    np.testing.assert_array_equal(got.anchor_index, index)
    np.testing.assert_array_equal(got.scores, scores.astype(np.float32))
    assert logit_below(0.0) == -math.inf and logit_below(1.0) == math.inf and logit_below(0.5) < 0.0


def test_postprocess_suppresses_per_class_only(tiny_config):
    cfg = tiny_config
    anchors = anchor_grid(cfg)
    maps = blank_maps(cfg)
    # Pothole anchors 0 (yaw 0) of two neighbouring cells regress onto nearly the same box;
    # a Tree anchor of the first cell predicts a Tree in the same place.
    box = np.array([[1.0, 0.0, -0.05, 0.6, 0.5, 0.1, 0.0]], np.float32)
    for ix, logit in ((6, 3.0), (7, 2.0)):
        maps.box[0, 0:7, 5, ix] = encode_boxes(box, anchors[5, ix, 0][None])[0]
        maps.cls[0, 0, 5, ix] = logit
    maps.box[0, 14:21, 5, 6] = encode_boxes(box, anchors[5, 6, 2][None])[0]
    maps.cls[0, 2 * 2 + 1, 5, 6] = 1.0
    maps.dir[0, 1::2] = 1.0  # heading 0 is bin 1
    post = dataclasses.replace(cfg.post, pothole_heights_from_points=False)  # the boxes as decoded and fused
    det = detections_from_head_maps(maps, anchors, post, frame_id="000007")
    assert det.frame_id == "000007" and len(det) == 2
    np.testing.assert_array_equal(det.labels, [0, 1])
    np.testing.assert_allclose(det.scores, [1 / (1 + math.exp(-3.0)), 1 / (1 + math.exp(-1.0))], rtol=1e-6)
    np.testing.assert_allclose(det.boxes[0], box[0], atol=1e-5)
    loose = detections_from_head_maps(maps, anchors, dataclasses.replace(post, nms_iou=1.0))  # IoU is never strictly above 1
    assert len(loose) == 3


def test_bad_maps_refused(tiny_config):
    anchors = anchor_grid(tiny_config)
    maps = blank_maps(tiny_config)
    with pytest.raises(ValueError, match="head map box"):
        decode(HeadMaps(maps.cls, maps.box[:, :5], maps.dir), anchors, 2, 0.3, 10)
    with pytest.raises(ValueError, match="head map cls"):
        decode(HeadMaps(maps.cls.astype(np.float64), maps.box, maps.dir), anchors, 2, 0.3, 10)
