"""A second pass of the network over the left-right mirror of the cloud, joined to the first (numba).

The orchard is the same scene mirrored (training flips y with probability 1/2), but the network is
not exactly mirror-symmetric: its two answers for one object differ by the regression noise of
two views. Run on the cloud with y -> -y, its candidates mirrored back (y -> -y, heading ->
-heading) join the first pass's before NMS, so box fusion averages both views' boxes, and each
kept box's score becomes the mean over the two passes of the best score that pass gave the
object: an object only one pass finds keeps half its score, one both find keeps about its own.

On a grid symmetric in y the mirrored cloud's pillars are the first pass's (cells iy -> ny - 1 - iy,
the y features negated), so the detector reuses them and the numba PFN gives both passes' vectors
in one loop (runtime/pipeline/pillar_net.py); the second pass then costs a scatter, the backbone, a decode
and twice the candidates in NMS and fusion (docs/results.md, "Speed"). Elsewhere the mirrored cloud
(`mirror_points_y`) is pillarized and run through the PFN again. It runs when `post.mirror_pass`
(on in the shipped model) or `--mirror-pass` asks for it; `--no-mirror-pass` gives one pass.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..arrays import Candidates
from ..errors import AgoppError
from ..geometry.frames import wrap_angle
from ..geometry.iou import SIGN_X, SIGN_Y, pairwise_setup
from .box_fusion import add_member, agreement_with_fused, check_clusters, check_fusion_weights, is_member, write_fused
from .nms import check_candidates

N_PASSES = 2


def mirror_points_y(points: np.ndarray, out: np.ndarray) -> np.ndarray:
    """(N, F) points -> out[:N], the same points with y negated (out: (>= N, F) float32 buffer)."""
    n = len(points)
    if out.shape[0] < n or out.shape[1:] != points.shape[1:]:
        raise AgoppError(f"mirror buffer {out.shape} cannot hold points {points.shape}")
    m = out[:n]
    m[:] = points
    m[:, 1] *= -1.0
    return m


def unmirror_boxes(boxes: np.ndarray) -> np.ndarray:
    """Boxes found in the mirrored cloud -> the same boxes in the real one, in place: y -> -y and
    heading -> -heading, wrapped to [-pi, pi) as decode gives them."""
    boxes[:, 1] = -boxes[:, 1]
    boxes[:, 6] = wrap_angle(-boxes[:, 6].astype(np.float64))
    return boxes


def join_passes(first: Candidates, mirrored: Candidates) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The first pass's candidates, then the mirrored pass's mirrored back -> (boxes (K, 7) float32,
    scores (K,), labels (K,), pass_index (K,) int64: 0 first, 1 mirrored). On equal scores NMS keeps
    the lower index, so the first pass's box."""
    back = unmirror_boxes(np.array(mirrored.boxes, np.float32, copy=True))
    boxes = np.concatenate([np.asarray(first.boxes, np.float32), back])
    scores = np.concatenate([first.scores, mirrored.scores])
    labels = np.concatenate([first.labels, mirrored.labels])
    pass_index = np.concatenate([np.zeros(len(first.boxes), np.int64), np.ones(len(back), np.int64)])
    return boxes, scores, labels, pass_index


@njit(cache=True)
def _fuse_and_mean_pass_scores_kernel(boxes, scores, labels, pass_index, keep, iou_threshold, n_passes, sign_x,
                                      sign_y, out_boxes, out_scores, out_agreement):
    """For each kept box: the fused box (box_fusion's sums), the mean over the passes of the best
    member score, and the members' agreement with the fused box, from one loop over its cluster."""
    off, radius, buf_in, buf_out = pairwise_setup(boxes, sign_x, sign_y)
    best = np.empty(n_passes)
    acc = np.empty(7)
    members = np.empty(boxes.shape[0], np.int64)
    fused_off = np.empty((1, 4, 2))
    for r in range(keep.shape[0]):
        k = keep[r]
        best[:] = 0.0
        acc[:] = 0.0
        w_sum = 0.0
        n_members = 0
        for j in range(boxes.shape[0]):
            if not is_member(boxes, labels, k, j, iou_threshold, off, radius, buf_in, buf_out):
                continue
            w_sum += add_member(acc, boxes, j, scores[j], boxes[k, 6])
            members[n_members] = j
            n_members += 1
            p = pass_index[j]
            if scores[j] > best[p]:
                best[p] = scores[j]
        write_fused(acc, w_sum, boxes, k, out_boxes, r)
        out_scores[r] = best.sum() / n_passes
        out_agreement[r] = agreement_with_fused(out_boxes, r, boxes, scores, members, n_members, off, sign_x,
                                                sign_y, fused_off, buf_in, buf_out)


def _checked_passes(boxes, scores, labels, pass_index, keep, iou_threshold, n_passes):
    b = check_candidates(boxes, scores, labels)
    passes = np.asarray(pass_index)
    if passes.shape != (len(b),) or passes.dtype.kind not in "iu":
        raise AgoppError(f"pass_index must be an integer array of shape ({len(b)},), got {passes.dtype} {passes.shape}")
    if len(passes) and (passes.min() < 0 or passes.max() >= n_passes):
        raise AgoppError(f"pass_index must lie in [0, {n_passes}), got {passes.min()}..{passes.max()}")
    check_clusters(keep, len(b), iou_threshold)
    return b, passes.astype(np.int64)


def mean_pass_scores(boxes: np.ndarray, scores: np.ndarray, labels: np.ndarray, pass_index: np.ndarray,
                     keep: np.ndarray, iou_threshold: float, n_passes: int = N_PASSES) -> np.ndarray:
    """For each kept box k: the mean over the passes of the best score among the candidates of k's
    class whose BEV IoU with k is strictly above iou_threshold (k included), 0 for a pass with none.
    boxes (K, 7), scores (K,), labels (K,), pass_index (K,) in [0, n_passes), keep (D,) -> (D,) float32."""
    b, passes = _checked_passes(boxes, scores, labels, pass_index, keep, iou_threshold, n_passes)
    out_scores = np.empty(len(keep), np.float64)
    # the one cluster loop; the fused boxes and agreement it also writes are not wanted here
    _fuse_and_mean_pass_scores_kernel(b, scores.astype(np.float64), labels.astype(np.int64), passes,
                                      keep.astype(np.int64), float(iou_threshold), int(n_passes), SIGN_X, SIGN_Y,
                                      np.empty((len(keep), 7)), out_scores, np.empty(len(keep)))
    return out_scores.astype(np.float32)


def fused_boxes_and_mean_pass_scores(boxes: np.ndarray, scores: np.ndarray, labels: np.ndarray,
                                     pass_index: np.ndarray, keep: np.ndarray, iou_threshold: float,
                                     n_passes: int = N_PASSES) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(box_fusion.fused_boxes_and_agreement(...), mean_pass_scores(...)) of the same arguments, from
    one loop over the kept boxes' clusters: both take the same members, so their IoUs are computed
    once. -> ((D, 7) float32 fused boxes, (D,) float32 scores, (D,) float32 agreement)."""
    b, passes = _checked_passes(boxes, scores, labels, pass_index, keep, iou_threshold, n_passes)
    check_fusion_weights(scores)
    out_boxes = np.empty((len(keep), 7))
    out_scores = np.empty(len(keep), np.float64)
    out_agreement = np.empty(len(keep), np.float64)
    if len(keep):
        _fuse_and_mean_pass_scores_kernel(b, scores.astype(np.float64), labels.astype(np.int64), passes,
                                          keep.astype(np.int64), float(iou_threshold), int(n_passes), SIGN_X,
                                          SIGN_Y, out_boxes, out_scores, out_agreement)
    return out_boxes.astype(np.float32), out_scores.astype(np.float32), out_agreement.astype(np.float32)
