"""The one post-processing chain, after decode: both passes joined, per-class rotated NMS, box fusion
(and the passes' mean scores), Pothole heights measured in the cloud. The Detector and the trainer's
prediction (trainer/eval/predict.py) both call `postprocess`, so a checkpoint is scored exactly as
the vehicle post-processes it.

    candidates (first pass) [+ mirrored pass's]  -> join_passes (mirror_pass.py)
        -> rotated_nms (nms.py)                   timed as "nms"
        -> kept_boxes_and_scores                  timed as "box_fusion"; with box fusion each score
                                                  is scaled by its cluster's agreement (box_fusion.py)
        -> pothole_heights_from_points            timed as "pothole_heights"
        -> gate_potholes (pothole_gate.py)        timed as "pothole_heights" too: the cloud's
                                                  measurement of the hole; drops Pothole boxes
                                                  with no depression under them
        -> Detections

Every switch comes from one PostprocessConfig: post.mirror_pass is whether the caller made a
mirrored pass, post.box_fusion, post.pothole_heights_from_points, and the thresholds.
"""

from __future__ import annotations

from contextlib import nullcontext

import numpy as np

from ..arrays import Candidates, Detections, HeadMaps
from ..config import PostprocessConfig
from ..errors import AgoppError
from ..timing import StageTimer
from .box_fusion import fused_boxes_and_agreement
from .decode import decode
from .mirror_pass import fused_boxes_and_mean_pass_scores, join_passes, mean_pass_scores
from .nms import rotated_nms
from .pothole_gate import DEPRESSION_PERCENTILE, RING_R, gate_potholes
from .pothole_heights import pothole_heights_from_points


def kept_boxes_and_scores(boxes: np.ndarray, scores: np.ndarray, labels: np.ndarray, pass_index: np.ndarray | None,
                          keep: np.ndarray, fusion_iou: float, fuse: bool,
                          agreement_exponent: float) -> tuple[np.ndarray, np.ndarray]:
    """What follows NMS: the kept boxes (fused with the candidates they suppressed when `fuse`) and
    their scores (the mean of the passes' best when two passes were joined, pass_index not None;
    NMS's otherwise), each times its cluster's agreement ** agreement_exponent when `fuse` (0: as
    they are)."""
    if not fuse:
        kept_scores = scores[keep] if pass_index is None else \
            mean_pass_scores(boxes, scores, labels, pass_index, keep, fusion_iou)
        return boxes[keep], kept_scores
    if pass_index is not None:
        kept, kept_scores, agreement = fused_boxes_and_mean_pass_scores(boxes, scores, labels, pass_index, keep,
                                                                        fusion_iou)
    else:
        kept, agreement = fused_boxes_and_agreement(boxes, scores, labels, keep, fusion_iou)
        kept_scores = scores[keep]
    if agreement_exponent > 0.0:
        kept_scores = (kept_scores * agreement ** np.float32(agreement_exponent)).astype(np.float32)
    return kept, kept_scores


def postprocess(first: Candidates, mirrored: Candidates | None, post: PostprocessConfig,
                points: np.ndarray | None, pothole_label: int, timer: StageTimer | None = None,
                around: np.ndarray | None = None) -> Detections:
    """One frame's candidates -> Detections, best score first (frame_id and stage_ms left to the caller).

    first: decode()'s candidates; mirrored: the mirrored pass's (None: one pass, or a mirrored cloud
    with no pillars). points (N, >= 3) vehicle frame: the cloud Pothole heights are measured in
    (needed when post.pothole_heights_from_points). pothole_label: its class index (-1: none).
    timer: stages timed under "nms", "box_fusion", "pothole_heights"; around: the heights' and the
    depression gate's scratch (pothole_heights.allocate_around_buffers(>= N)).
    """
    t = timer if timer is not None else (lambda stage: nullcontext())
    if mirrored is None:
        boxes, scores, labels, pass_index = first.boxes, first.scores, first.labels, None
    else:
        boxes, scores, labels, pass_index = join_passes(first, mirrored)
    with t("nms"):
        keep = rotated_nms(boxes, scores, labels, post.nms_iou, len(boxes), post.max_detections)
    with t("box_fusion"):
        kept, kept_scores = kept_boxes_and_scores(boxes, scores, labels, pass_index, keep, post.box_fusion_iou,
                                                  post.box_fusion, post.fusion_agreement_exponent)
    # keep is an index array, so these are copies out of the decode buffers
    kept_labels = labels[keep]
    with t("pothole_heights"):
        if post.pothole_heights_from_points:
            if points is None:
                raise AgoppError("post.pothole_heights_from_points needs the frame's points")
            kept, _ = pothole_heights_from_points(kept, kept_labels, points, pothole_label, post.pothole_rim_ring,
                                                  post.pothole_rim_percentile, around)
        is_pothole = kept_labels == pothole_label
        if post.pothole_min_depression_m > 0.0 and is_pothole.any():
            if points is None:
                raise AgoppError("post.pothole_min_depression_m needs the frame's points")
            gate = gate_potholes(points, kept, is_pothole, RING_R, DEPRESSION_PERCENTILE,
                                 post.pothole_min_depression_m, post.pothole_depression_noise_factor, around)
            kept, kept_scores, kept_labels = kept[gate.is_kept], kept_scores[gate.is_kept], kept_labels[gate.is_kept]
    # NMS's order is the candidates' scores; the passes' mean and the agreement change the scores
    order = np.argsort(-kept_scores, kind="stable")
    return Detections(np.ascontiguousarray(kept[order], np.float32), kept_labels[order], kept_scores[order])


def detections_from_head_maps(head_maps: HeadMaps, anchors: np.ndarray, post: PostprocessConfig,
                              mirrored: HeadMaps | None = None, points: np.ndarray | None = None,
                              pothole_label: int = -1, frame_id: str | None = None) -> Detections:
    """decode() of one frame's head maps (and the mirrored cloud's, when given) then `postprocess`:
    the trainer's path, which holds head maps rather than the Detector's buffers. The class count is
    the cls map's channels over the anchors per cell."""
    n_classes = head_maps.cls.shape[1] // anchors.shape[2]
    first = decode(head_maps, anchors, n_classes, post.score_threshold, post.max_candidates)
    second = decode(mirrored, anchors, n_classes, post.score_threshold, post.max_candidates) \
        if mirrored is not None else None
    det = postprocess(first, second, post, points, pothole_label)
    return Detections(det.boxes, det.labels, det.scores, frame_id)
