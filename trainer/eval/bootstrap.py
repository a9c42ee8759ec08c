"""How much of a mAP is the draw of frames: a bootstrap over a split's frames (numpy, no torch).

A split's mAP is one sample of frames. Drawing the frames again with replacement, as many as
the split has, and scoring each draw exactly as `evaluate.score_frames` does, gives the spread a
figure would have on another split of the same kind; its percentile interval says whether two
figures, or a figure and a target, can be told apart on this many frames (Efron's percentile
bootstrap, frames as the unit because a frame's boxes are not independent of each other).

The IoU matrices are computed once per frame and class (the split's own figure is the draw of
every frame once, which is score_frames' mAP); a draw only re-pools them, so N draws
cost N times KITTI's matching, not N times the IoUs. `bootstrap_map_difference` draws the same
frames for two sets of predictions of one split (paired), so the interval of their difference
leaves out what the frames share, which two separate intervals would count twice.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from agopp.runtime.config import CLASS_NAMES
from agopp.runtime.errors import AgoppError

from .score import IOU_FUNCTIONS, METRICS, FrameBoxes, check_frame_pairs, class_ap_r40, class_frames, iou_matrix_or_empty


@dataclass(frozen=True)
class BootstrapInterval:
    """The headline mAP (3D AP@0.5 averaged over the classes) of the split as scored, and its
    percentile interval over `resamples` draws of the frames."""

    mAP: float
    low: float
    high: float
    level: float
    resamples: int
    seed: int
    samples: np.ndarray  # (resamples,) the draws' mAPs

    def to_json_dict(self) -> dict:
        return {"mAP": round(self.mAP, 2), "low": round(self.low, 2), "high": round(self.high, 2),
                "level": self.level, "resamples": self.resamples, "seed": self.seed, "unit": "frame"}

    def format_line(self) -> str:
        return (f"mAP {self.mAP:.2f}: {100 * self.level:g} % interval over frames {self.low:.2f} to {self.high:.2f} "
                f"({self.resamples} draws of the frames with replacement, seed {self.seed})")


@dataclass(frozen=True)
class BootstrapDifference:
    """mAP(a) - mAP(b) on the split as scored, and its percentile interval over draws of the frames,
    the same draws for both."""

    difference: float
    low: float
    high: float
    level: float
    resamples: int
    seed: int
    share_above_zero: float  # of the draws whose difference is > 0

    def to_json_dict(self) -> dict:
        return {"difference": round(self.difference, 2), "low": round(self.low, 2), "high": round(self.high, 2),
                "share_above_zero": round(self.share_above_zero, 3), "level": self.level,
                "resamples": self.resamples, "seed": self.seed, "unit": "frame"}

    def format_line(self) -> str:
        return (f"mAP difference {self.difference:+.2f}: {100 * self.level:g} % interval over frames "
                f"{self.low:+.2f} to {self.high:+.2f}, above 0 in {100 * self.share_above_zero:.0f} % of "
                f"{self.resamples} paired draws (seed {self.seed})")


def per_frame_headline(gt_frames: Sequence[FrameBoxes], pred_frames: Sequence[FrameBoxes], name: str):
    """For one class, per frame: (IoU matrix of the headline metric, detection scores, GT ignored)."""
    fn = IOU_FUNCTIONS[METRICS[0][1]]
    gt_boxes, gt_ignored, det_boxes, det_scores = class_frames(gt_frames, pred_frames, name)
    return [(iou_matrix_or_empty(fn, g, d), sc, ig) for g, ig, d, sc in zip(gt_boxes, gt_ignored, det_boxes, det_scores)]


def resampled_map(per_class: dict, indices: np.ndarray) -> float:
    """The headline mAP of the frames at `indices` (repeats allowed), from per-frame matrices."""
    _, _, threshold = METRICS[0]
    aps = []
    for frames in per_class.values():
        chosen = [frames[i] for i in indices]
        aps.append(class_ap_r40([c[0] for c in chosen], [c[1] for c in chosen], [c[2] for c in chosen], threshold))
    return float(np.mean(aps))


def _check_draws(resamples, level, gt_frames, *pred_sets):
    for preds in pred_sets:
        check_frame_pairs(gt_frames, preds)
    if isinstance(resamples, bool) or not isinstance(resamples, (int, np.integer)) or resamples < 2:
        raise AgoppError(f"the bootstrap needs at least 2 draws, got {resamples!r}")
    if not 0.0 < level < 1.0:
        raise AgoppError(f"the interval's level must lie in (0, 1), got {level!r}")
    if len(gt_frames) == 0:
        raise AgoppError("no frames to draw from")


def _draws(rng, n_frames: int, resamples: int, progress: bool):
    draws = range(int(resamples))
    if progress:
        from agopp.runtime.console import progress as progress_bar

        draws = progress_bar(draws, desc="bootstrap", unit="draw")
    for _ in draws:
        yield rng.integers(0, n_frames, n_frames)


def _percentile_interval(samples: np.ndarray, level: float) -> tuple[float, float]:
    tail = 100 * (1 - level) / 2
    low, high = np.percentile(samples, [tail, 100 - tail])
    return float(low), float(high)


def bootstrap_map(gt_frames: Sequence[FrameBoxes], pred_frames: Sequence[FrameBoxes], resamples: int = 200,
                  seed: int = 0, level: float = 0.95, class_names: Sequence[str] = CLASS_NAMES,
                  progress: bool = False) -> BootstrapInterval:
    """The split's headline mAP and its `level` percentile interval over `resamples` draws of the
    frames with replacement (numpy's default_rng(seed): the same seed, the same draws)."""
    _check_draws(resamples, level, gt_frames, pred_frames)
    per_class = {name: per_frame_headline(gt_frames, pred_frames, name) for name in class_names}
    point = resampled_map(per_class, np.arange(len(gt_frames)))  # every frame once: score_frames' mAP
    rng = np.random.default_rng(seed)
    samples = np.array([resampled_map(per_class, idx) for idx in _draws(rng, len(gt_frames), resamples, progress)])
    low, high = _percentile_interval(samples, level)
    return BootstrapInterval(point, low, high, float(level), int(resamples), int(seed), samples)


def bootstrap_map_difference(gt_frames: Sequence[FrameBoxes], pred_a: Sequence[FrameBoxes],
                             pred_b: Sequence[FrameBoxes], resamples: int = 200, seed: int = 0, level: float = 0.95,
                             class_names: Sequence[str] = CLASS_NAMES, progress: bool = False) -> BootstrapDifference:
    """mAP(pred_a) - mAP(pred_b) on the same ground truth, and its `level` percentile interval over
    `resamples` draws of the frames, each draw scoring both on the same frames."""
    _check_draws(resamples, level, gt_frames, pred_a, pred_b)
    per_a = {name: per_frame_headline(gt_frames, pred_a, name) for name in class_names}
    per_b = {name: per_frame_headline(gt_frames, pred_b, name) for name in class_names}
    every = np.arange(len(gt_frames))
    point = resampled_map(per_a, every) - resampled_map(per_b, every)
    rng = np.random.default_rng(seed)
    diffs = np.array([resampled_map(per_a, idx) - resampled_map(per_b, idx)
                      for idx in _draws(rng, len(gt_frames), resamples, progress)])
    low, high = _percentile_interval(diffs, level)
    return BootstrapDifference(float(point), low, high, float(level), int(resamples), int(seed),
                               float(np.mean(diffs > 0)))
