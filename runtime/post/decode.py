"""Head maps -> candidates: the top-K anchors above the score threshold, decoded into boxes (numba).
What follows (NMS, box fusion, pothole heights) is runtime/post/postprocess.py.

For every anchor of every feature-map cell (channel order in runtime/geometry/anchors.py) the class
is the arg-max of its C logits (ties: the lower class) and the score that logit's sigmoid.
Anchors scoring strictly above the threshold are ranked by score, ties by the lower flat
anchor index n = (iy * fx + ix) * A + a, and the first K = max_candidates are decoded:
residuals -> box with anchors.decode_boxes' formulas, the heading kept modulo pi and its
half-turn taken from the arg-max direction bin (ties: bin 0), wrapped to [-pi, pi)
(anchors.heading_from_bin: OpenPCDet's dir_offset pi/4, dir_limit_offset 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from ..arrays import Candidates, HeadMaps
from ..geometry.anchors import BOX_CODE_SIZE, DIR_OFFSET_RAD, N_DIR_BINS


@dataclass(frozen=True)
class DecodeBuffers:
    """decode()'s scratch and output arrays for one anchor grid, allocated once (the Detector
    keeps one): per anchor the candidate index, label and score; per candidate the outputs."""

    cand_index: np.ndarray  # (N,) int64
    cand_label: np.ndarray  # (N,) int32
    cand_score: np.ndarray  # (N,) float64
    boxes: np.ndarray  # (K, 7) float32
    scores: np.ndarray  # (K,) float32
    labels: np.ndarray  # (K,) int32
    anchor_index: np.ndarray  # (K,) int64

    @classmethod
    def allocate(cls, n_anchors: int, max_candidates: int) -> "DecodeBuffers":
        k = min(int(max_candidates), int(n_anchors))
        return cls(np.empty(n_anchors, np.int64), np.empty(n_anchors, np.int32), np.empty(n_anchors, np.float64),
                   np.empty((k, 7), np.float32), np.empty(k, np.float32), np.empty(k, np.int32),
                   np.empty(k, np.int64))


def logit_below(score_threshold: float) -> float:
    """A logit under which an anchor's score is certainly not above score_threshold: its logit less
    a margin far beyond float64 rounding, so decode skips the sigmoid of the anchors below it and
    still computes the exact score, as before, for every anchor near or above the threshold."""
    if not score_threshold > 0.0:
        return -math.inf
    if score_threshold >= 1.0:
        return math.inf  # a sigmoid is never above 1
    logit = math.log(score_threshold / (1.0 - score_threshold))
    return logit - 1e-6 * max(1.0, abs(logit))


@njit(cache=True)
def _decode_kernel(cls, box, dirs, anchors, n_classes, score_threshold, logit_cut, max_candidates, dir_offset,
                   cand_index, cand_label, cand_score, out_boxes, out_scores, out_labels, out_index):
    fy, fx, A, _ = anchors.shape
    # 1. Best class and its score per anchor; keep those above the threshold. Most anchors' best
    #    logit is far below it: they skip the exp (logit_below), which was most of this loop's time.
    n = 0
    for iy in range(fy):
        for ix in range(fx):
            for a in range(A):
                best_c = 0
                best = cls[0, a * n_classes, iy, ix]
                for c in range(1, n_classes):
                    v = cls[0, a * n_classes + c, iy, ix]
                    if v > best:
                        best = v
                        best_c = c
                if best < logit_cut:
                    continue
                score = 1.0 / (1.0 + math.exp(-np.float64(best)))
                if score > score_threshold:
                    cand_index[n] = (iy * fx + ix) * A + a
                    cand_label[n] = best_c
                    cand_score[n] = score
                    n += 1
    # 2. Rank by score, ties by index (a stable sort of indices already in increasing order).
    order = np.argsort(-cand_score[:n], kind="mergesort")
    k_out = min(n, max_candidates)
    # 3. Decode the first K.
    for k in range(k_out):
        j = order[k]
        flat = cand_index[j]
        a = flat % A
        cell = flat // A
        iy = cell // fx
        ix = cell % fx
        xa = np.float64(anchors[iy, ix, a, 0])
        ya = np.float64(anchors[iy, ix, a, 1])
        za = np.float64(anchors[iy, ix, a, 2])
        wa = np.float64(anchors[iy, ix, a, 3])
        la = np.float64(anchors[iy, ix, a, 4])
        ha = np.float64(anchors[iy, ix, a, 5])
        ta = np.float64(anchors[iy, ix, a, 6])
        diag = math.sqrt(wa * wa + la * la)
        r0 = a * 7
        out_boxes[k, 0] = box[0, r0 + 0, iy, ix] * diag + xa
        out_boxes[k, 1] = box[0, r0 + 1, iy, ix] * diag + ya
        out_boxes[k, 2] = box[0, r0 + 2, iy, ix] * ha + za
        out_boxes[k, 3] = math.exp(np.float64(box[0, r0 + 3, iy, ix])) * wa
        out_boxes[k, 4] = math.exp(np.float64(box[0, r0 + 4, iy, ix])) * la
        out_boxes[k, 5] = math.exp(np.float64(box[0, r0 + 5, iy, ix])) * ha
        heading = np.float64(box[0, r0 + 6, iy, ix]) + ta
        best_bin = 0
        best = dirs[0, a * 2, iy, ix]
        for b in range(1, 2):
            if dirs[0, a * 2 + b, iy, ix] > best:
                best = dirs[0, a * 2 + b, iy, ix]
                best_bin = b
        rot = heading - dir_offset
        rot = rot - math.floor(rot / math.pi) * math.pi
        heading = rot + dir_offset + math.pi * best_bin
        heading = heading + math.pi
        heading = heading - math.floor(heading / (2 * math.pi)) * 2 * math.pi - math.pi
        out_boxes[k, 6] = heading
        out_scores[k] = cand_score[j]
        out_labels[k] = cand_label[j]
        out_index[k] = flat
    return k_out


def _check_map(name: str, arr, want: tuple[int, ...]) -> np.ndarray:
    if not isinstance(arr, np.ndarray) or arr.dtype != np.float32 or arr.shape != want:
        raise ValueError(f"head map {name} must be {want} float32, got "
                         f"{getattr(arr, 'dtype', type(arr).__name__)} {getattr(arr, 'shape', '')}")
    return np.ascontiguousarray(arr)


def decode(head_maps: HeadMaps, anchors: np.ndarray, n_classes: int, score_threshold: float,
           max_candidates: int, buffers: DecodeBuffers | None = None) -> Candidates:
    """One frame's HeadMaps (numpy float32, batch 1) + anchors (fy, fx, A, 7) float32 -> Candidates.
    n_classes is C, len(ModelConfig.classes); the cls map must have A*C channels. With
    `buffers` (DecodeBuffers.allocate for these anchors and max_candidates) nothing is
    allocated and the Candidates are views into them, valid until the next call."""
    if anchors.dtype != np.float32 or anchors.ndim != 4 or anchors.shape[3] != BOX_CODE_SIZE:
        raise ValueError(f"anchors must be (fy, fx, A, 7) float32, got {anchors.dtype} {anchors.shape}")
    fy, fx, A, _ = anchors.shape
    cls = _check_map("cls", head_maps.cls, (1, A * n_classes, fy, fx))
    box = _check_map("box", head_maps.box, (1, A * BOX_CODE_SIZE, fy, fx))
    dirs = _check_map("dir", head_maps.dir, (1, A * N_DIR_BINS, fy, fx))
    n_anchors = fy * fx * A
    k_max = min(int(max_candidates), n_anchors)
    b = buffers if buffers is not None else DecodeBuffers.allocate(n_anchors, k_max)
    if len(b.cand_index) != n_anchors or len(b.scores) != k_max:
        raise ValueError(f"decode buffers are for {len(b.cand_index)} anchors and {len(b.scores)} candidates, "
                         f"this call has {n_anchors} and {k_max}")
    k = _decode_kernel(cls, box, dirs, np.ascontiguousarray(anchors), int(n_classes), float(score_threshold),
                       logit_below(float(score_threshold)), k_max,
                       DIR_OFFSET_RAD, b.cand_index, b.cand_label, b.cand_score, b.boxes, b.scores, b.labels,
                       b.anchor_index)
    return Candidates(b.boxes[:k], b.scores[:k], b.labels[:k], b.anchor_index[:k])
