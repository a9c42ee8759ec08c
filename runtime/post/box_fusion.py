"""Each box NMS kept, replaced by the score-weighted mean of the candidates it suppressed (numba).

NMS keeps the best-scored candidate of a cluster and throws the others away, though each is
an independent regression of the same object from another anchor or cell. Their mean is a
better box than any one of them (weighted box fusion, Solovyev et al. 2021); what it changes in
mAP, set by set, is in docs/results.md, not here.

For a kept box k, the members are the candidates of its class whose BEV IoU with k is
strictly above `iou_threshold`, k itself included. Weighted by score, the fused box is

    x, y, z, dx, dy, dz = the mean of the members' (after the swap below)
    heading             = heading_k + the mean of (heading_j - heading_k) folded to a half turn

A box is the same under a half turn, so the members' headings are folded to within a half
turn of k's, which keeps the direction classifier's choice. A member a quarter turn or more
off, after that fold, is the same box with dx and dy swapped: it is swapped and folded again,
so that it is averaged into the right side lengths. The label is k's.

How well the members agree says how well the box is placed: a cluster of candidates that all lie
on one another is a well-measured object, one whose members spread is a loose one. The agreement
of a kept box is the score-weighted mean 3D IoU of its members with the fused box (1 for a box with
no member but itself); `postprocess` multiplies the score by it to the power
`post.fusion_agreement_exponent`, so that among boxes of equal confidence the tight ones rank first,
which is what AP at IoU 0.5 counts. It reorders boxes and does not remove any.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..errors import AgoppError
from ..geometry.iou import SIGN_X, SIGN_Y, corner_offsets, is_apart, pair_iou, pairwise_setup
from .nms import check_candidates


@njit(cache=True)
def _fold(d, period):
    """d folded into [-period/2, period/2)."""
    return (d + period / 2) % period - period / 2


@njit(cache=True)
def is_member(boxes, labels, k, j, iou_threshold, off, radius, buf_in, buf_out):
    """Candidate j is a member of kept box k's cluster: k itself, or of k's class with BEV IoU
    strictly above iou_threshold (off, radius, buffers from pairwise_setup)."""
    if labels[j] != labels[k]:
        return False
    if j == k:
        return True
    if is_apart(boxes, k, radius, boxes, j, radius):
        return False
    return pair_iou(boxes, k, off, boxes, j, off, False, buf_in, buf_out) > iou_threshold


@njit(cache=True)
def add_member(acc, boxes, j, w, ref):
    """Add candidate j, weight w, to a kept box's running sums acc (7,), its heading taken relative
    to the kept box's, ref; returns w."""
    d = _fold(boxes[j, 6] - ref, math.pi)
    sx, sy = boxes[j, 3], boxes[j, 4]
    if abs(d) >= math.pi / 4:
        sx, sy = sy, sx
        d = _fold(d + math.pi / 2, math.pi)  # now within an eighth of a turn
    acc[0] += w * boxes[j, 0]
    acc[1] += w * boxes[j, 1]
    acc[2] += w * boxes[j, 2]
    acc[3] += w * sx
    acc[4] += w * sy
    acc[5] += w * boxes[j, 5]
    acc[6] += w * d
    return w


@njit(cache=True)
def write_fused(acc, w_sum, boxes, k, out, r):
    """out[r] = the fused box from the sums, or kept box k itself when every member scored 0."""
    if w_sum > 0.0:
        for c in range(6):
            out[r, c] = acc[c] / w_sum
        out[r, 6] = _fold(boxes[k, 6] + acc[6] / w_sum, 2 * math.pi)
    else:  # nothing to weigh, the kept box stands
        for c in range(7):
            out[r, c] = boxes[k, c]


@njit(cache=True)
def agreement_with_fused(fused, r, boxes, scores, members, n_members, off, sign_x, sign_y, fused_off, buf_in,
                         buf_out):
    """The score-weighted mean 3D IoU of candidates members[:n_members] (corner offsets `off`) with
    the fused box fused[r]; 1 when their scores sum to 0. fused_off: (1, 4, 2) scratch."""
    one = fused[r:r + 1]
    corner_offsets(one, sign_x, sign_y, fused_off)
    num = 0.0
    den = 0.0
    for m in range(n_members):
        j = members[m]
        num += scores[j] * pair_iou(one, 0, fused_off, boxes, j, off, True, buf_in, buf_out)
        den += scores[j]
    return num / den if den > 0.0 else 1.0


@njit(cache=True)
def _fuse_kernel(boxes, scores, labels, keep, iou_threshold, sign_x, sign_y, out, out_agreement):
    """boxes (K, 7) float64, scores (K,) float64, labels (K,) int64, keep (D,) int64 ->
    out (D, 7) float64, the fused box of each kept one, and out_agreement (D,) its agreement."""
    off, radius, buf_in, buf_out = pairwise_setup(boxes, sign_x, sign_y)
    acc = np.empty(7)
    members = np.empty(boxes.shape[0], np.int64)
    fused_off = np.empty((1, 4, 2))
    for r in range(keep.shape[0]):
        k = keep[r]
        acc[:] = 0.0
        w_sum = 0.0
        n_members = 0
        for j in range(boxes.shape[0]):
            if is_member(boxes, labels, k, j, iou_threshold, off, radius, buf_in, buf_out):
                w_sum += add_member(acc, boxes, j, scores[j], boxes[k, 6])
                members[n_members] = j
                n_members += 1
        write_fused(acc, w_sum, boxes, k, out, r)
        out_agreement[r] = agreement_with_fused(out, r, boxes, scores, members, n_members, off, sign_x, sign_y,
                                                fused_off, buf_in, buf_out)


def check_clusters(keep: np.ndarray, n_candidates: int, iou_threshold: float) -> None:
    """Check what defines the kept boxes' clusters (box fusion's and the mirror pass's scores): keep a
    1-D integer index array into the candidates, iou_threshold a number in [0, 1)."""
    if not isinstance(keep, np.ndarray) or keep.ndim != 1 or keep.dtype.kind not in "iu":
        raise AgoppError(f"keep must be a 1-D integer index array, got "
                         f"{getattr(keep, 'dtype', type(keep).__name__)} {getattr(keep, 'shape', '')}")
    if len(keep) and (keep.min() < 0 or keep.max() >= n_candidates):
        raise AgoppError(f"keep indexes {int(keep.min())}..{int(keep.max())}, outside the {n_candidates} candidates")
    if isinstance(iou_threshold, bool) or not isinstance(iou_threshold, (int, float, np.floating)) \
            or not 0.0 <= iou_threshold < 1.0:
        raise AgoppError(f"iou_threshold must be a number in [0, 1), got {iou_threshold!r}")


def check_fusion_weights(scores: np.ndarray) -> None:
    """Box fusion weighs each member by its score, so no score may be negative."""
    if (scores < 0).any():
        raise AgoppError(f"scores row {int(np.argmax(scores < 0))} is not a finite score >= 0")


def fused_boxes_and_agreement(boxes: np.ndarray, scores: np.ndarray, labels: np.ndarray, keep: np.ndarray,
                              iou_threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """The kept boxes, each fused with the candidates of its class over `iou_threshold` BEV IoU,
    and each one's agreement (the module's docstring).

    boxes (K, 7), scores (K,) >= 0, labels (K,) int: the candidates NMS saw; keep (D,) int:
    NMS's indices into them. Returns ((D, 7) float32 boxes, (D,) float32 agreement in [0, 1]), in
    keep's order. Labels are the kept boxes' (cand.labels[keep]).
    """
    b = check_candidates(boxes, scores, labels)
    check_fusion_weights(scores)
    check_clusters(keep, len(b), iou_threshold)
    out = np.empty((len(keep), 7))
    agreement = np.empty(len(keep))
    if len(keep):
        _fuse_kernel(b, scores.astype(np.float64), labels.astype(np.int64), keep.astype(np.int64),
                     float(iou_threshold), SIGN_X, SIGN_Y, out, agreement)
    return out.astype(np.float32), agreement.astype(np.float32)


def fuse_suppressed(boxes: np.ndarray, scores: np.ndarray, labels: np.ndarray, keep: np.ndarray,
                    iou_threshold: float) -> np.ndarray:
    """The fused boxes of `fused_boxes_and_agreement` alone: (D, 7) float32."""
    return fused_boxes_and_agreement(boxes, scores, labels, keep, iou_threshold)[0]
