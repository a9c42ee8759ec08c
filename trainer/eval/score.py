"""The project's one scorer: KITTI R40 AP exactly as DATASET.md's "How predictions are scored".

Three layers, so that a model's in-memory predictions are scored the same way as files:

1. loading (files -> FrameBoxes): labels, calib, the frame's cloud; rule 2 (a GT box holding
   fewer than 5 cloud points is ignored) is decided here, from the cloud;
2. `score_frames(gt_frames, pred_frames)`: rule 1 (the 6 m cut), per class and metric the
   IoU matrices (runtime.geometry.iou), then matching and AP;
3. matching and AP over IoU matrices (`match_frame`, `kitti_thresholds`, `class_ap_r40`): the
   KITTI devkit's compute_statistics / get_thresholds / eval_class without its difficulty,
   DontCare, minimum-height and neighbouring-class rules.

numpy only (plus the runtime's numba IoU): no torch, so the runtime may score replays too.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
from agopp.runtime.console import progress as progress_lines

from agopp.runtime.config import CLASS_NAMES
from agopp.runtime.errors import AgoppError, DataError
from agopp.runtime.formats.kitti import Calib, parse_label_line, read_calib, read_depth_png, read_imageset, read_labels, read_velodyne
from agopp.runtime.geometry.frames import vehicle_box_from_label
from agopp.runtime.geometry.iou import bev_iou_matrix, iou3d_matrix, points_in_boxes_count
from agopp.runtime.pipeline.backproject import backproject_depth

MAX_X_M = 6.0  # rule 1: boxes centred farther ahead are dropped
MIN_POINTS_IN_GT = 5  # rule 2: fewer points of the cloud in a GT box -> ignored
N_SAMPLE_PTS = 41  # KITTI's recall positions; R40 averages positions 1..40
# (JSON key, IoU kind, IoU threshold); the first is the headline figure and the mAP's.
METRICS = (("3d@0.5", "3d", 0.5), ("bev@0.5", "bev", 0.5), ("3d@0.25", "3d", 0.25))
IOU_FUNCTIONS = {"3d": iou3d_matrix, "bev": bev_iou_matrix}


# ---------------------------------------------------------------- frames


@dataclass(frozen=True)
class FrameBoxes:
    """One frame's boxes of every type, in file order, in the vehicle frame.

    boxes (N, 7) float64 (x, y, z, dx, dy, dz, heading; z at the centre); types (N,) str.
    Predictions carry scores (N,) float64; ground truth carries ignored (N,) bool (rule 2;
    None: none ignored).
    """

    frame_id: str
    boxes: np.ndarray
    types: tuple[str, ...]
    scores: np.ndarray | None = None
    ignored: np.ndarray | None = None

    def __post_init__(self):
        boxes = np.asarray(self.boxes, dtype=np.float64).reshape(-1, 7)
        n = len(boxes)
        if len(self.types) != n:
            raise AgoppError(f"frame {self.frame_id}: {n} boxes but {len(self.types)} types")
        object.__setattr__(self, "boxes", boxes)
        object.__setattr__(self, "types", tuple(str(t) for t in self.types))
        for name, dtype in (("scores", np.float64), ("ignored", bool)):
            v = getattr(self, name)
            if v is None:
                continue
            v = np.asarray(v, dtype=dtype).reshape(-1)
            if len(v) != n:
                raise AgoppError(f"frame {self.frame_id}: {n} boxes but {len(v)} {name}")
            object.__setattr__(self, name, v)
        if self.scores is not None and not np.all(np.isfinite(self.scores)):
            raise AgoppError(f"frame {self.frame_id}: prediction scores must be finite")

    @classmethod
    def from_detections(cls, frame_id: str, boxes: np.ndarray, labels: np.ndarray, scores: np.ndarray,
                        class_names: Sequence[str] = CLASS_NAMES) -> "FrameBoxes":
        """A model's output: boxes (D, 7) vehicle frame, labels (D,) class indices, scores (D,)."""
        types = tuple(class_names[int(k)] for k in np.asarray(labels).reshape(-1))
        return cls(frame_id, boxes, types, scores=scores)


def ignored_by_points(boxes_vehicle: np.ndarray, points_vehicle: np.ndarray) -> np.ndarray:
    """Rule 2: (M, 7) boxes, (N, >=3) cloud points, both vehicle frame -> (M,) bool,
    True where a box holds fewer than MIN_POINTS_IN_GT points (a point on a face counts)."""
    boxes = np.asarray(boxes_vehicle, dtype=np.float64).reshape(-1, 7)
    if len(boxes) == 0:
        return np.zeros(0, dtype=bool)
    return points_in_boxes_count(np.asarray(points_vehicle), boxes) < MIN_POINTS_IN_GT


def gt_frame(frame_id: str, boxes_vehicle: np.ndarray, types: Sequence[str], points_vehicle: np.ndarray) -> FrameBoxes:
    """Ground truth of a frame with rule 2 decided from its whole cloud (N, >=3), vehicle frame.
    Only boxes that can be scored (a scored class, within the 6 m) are counted."""
    boxes = np.asarray(boxes_vehicle, dtype=np.float64).reshape(-1, 7)
    ignored = np.zeros(len(boxes), dtype=bool)
    scored = np.array([t in CLASS_NAMES for t in types], dtype=bool) & (boxes[:, 0] <= MAX_X_M)
    ignored[scored] = ignored_by_points(boxes[scored], points_vehicle)
    return FrameBoxes(frame_id, boxes, tuple(types), ignored=ignored)


def frame_cloud(root: str | Path, frame_id: str, calib: Calib) -> np.ndarray:
    """The frame's cloud (N, 4) float32, vehicle frame: velodyne/ID.bin if present, else the
    whole depth image back-projected (stride 1, no crop)."""
    training = Path(root) / "training"
    velodyne = training / "velodyne" / f"{frame_id}.bin"
    if velodyne.is_file():
        return read_velodyne(velodyne)
    depth = read_depth_png(training / "depth" / f"{frame_id}.png")
    return backproject_depth(depth, calib.intrinsics, calib.depth_scale, calib.mount).points


def _boxes_from_labels(labels, calib: Calib) -> np.ndarray:
    if not labels:
        return np.zeros((0, 7))
    return vehicle_box_from_label(np.stack([l.hwl_xyz_ry for l in labels]), calib.mount)


def load_gt_frame(root: str | Path, frame_id: str) -> tuple[FrameBoxes, Calib]:
    """label_2, calib and cloud of one frame -> (ground truth with rule 2 decided, its calib)."""
    gt, calib, _ = load_gt_frame_and_cloud(root, frame_id)
    return gt, calib


def load_gt_frames(root: str | Path, frame_ids: Sequence[str], progress: bool = True) -> list[FrameBoxes]:
    """load_gt_frame of each frame id, in order (the ground truth alone, rule 2 decided)."""
    return [load_gt_frame(root, fid)[0]
            for fid in progress_lines(frame_ids, desc="loading ground truth", unit="frame", disable=not progress)]


def load_gt_frame_and_cloud(root: str | Path, frame_id: str) -> tuple[FrameBoxes, Calib, np.ndarray]:
    """load_gt_frame and the cloud (N, 4) it decided rule 2 with (empty when no box is of a
    scored class, as then none was read)."""
    training = Path(root) / "training"
    calib = read_calib(training / "calib" / f"{frame_id}.txt")
    labels = read_labels(training / "label_2" / f"{frame_id}.txt", allow_score=False)
    boxes = _boxes_from_labels(labels, calib)
    types = [l.type for l in labels]
    needs_cloud = any(t in CLASS_NAMES for t in types)
    cloud = frame_cloud(root, frame_id, calib) if needs_cloud else np.zeros((0, 4), np.float32)
    return gt_frame(frame_id, boxes, types, cloud), calib, cloud


def load_pred_frame(pred_dir: str | Path, frame_id: str, calib: Calib) -> FrameBoxes:
    """pred_dir/ID.txt (KITTI lines with a 16th field, the score) -> predictions in the
    vehicle frame, through the frame's calib. A missing file is a frame with no predictions."""
    path = Path(pred_dir) / f"{frame_id}.txt"
    try:
        text = path.read_text()
    except FileNotFoundError:
        text = ""
    except (OSError, UnicodeDecodeError) as e:
        raise DataError(path, f"cannot read prediction file: {e}") from None
    labels = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        label = parse_label_line(line, path, lineno)
        if label.score is None:
            raise DataError(path, "a prediction needs a 16th field, its score", lineno)
        labels.append(label)
    return FrameBoxes(frame_id, _boxes_from_labels(labels, calib), tuple(l.type for l in labels),
                      scores=np.array([l.score for l in labels], dtype=np.float64))


# ---------------------------------------------------------------- matching and AP over IoU matrices


@dataclass(frozen=True)
class FrameMatch:
    """Counts of one frame at one score threshold; tp_scores (tp,) the matched detections' scores."""

    tp: int
    fp: int
    fn: int
    tp_scores: np.ndarray


def match_frame(iou: np.ndarray, scores: np.ndarray, gt_ignored: np.ndarray, iou_threshold: float,
                *, score_threshold: float = 0.0, compute_fp: bool = False) -> FrameMatch:
    """KITTI's compute_statistics for one class of one frame.

    iou (G, D) float64 GT x detections, scores (D,), gt_ignored (G,) bool. GTs in order each take,
    of the detections not yet taken with IoU strictly above `iou_threshold`, the one of highest
    score (compute_fp False: collecting thresholds, every detection eligible, fp not counted) or
    of highest IoU (compute_fp True: only detections with score >= score_threshold; ties go to
    the first). A detection taken by an ignored GT counts neither as TP nor FP.
    """
    iou = np.asarray(iou, dtype=np.float64)
    scores = np.asarray(scores, dtype=np.float64)
    n_gt, n_det = iou.shape
    eligible = scores >= score_threshold if compute_fp else np.ones(n_det, dtype=bool)
    taken = np.zeros(n_det, dtype=bool)
    overlapping = iou > iou_threshold
    tp = fn = 0
    tp_scores = []
    for i in range(n_gt):
        candidates = overlapping[i] & eligible & ~taken
        if not candidates.any():
            fn += 0 if gt_ignored[i] else 1
            continue
        key = iou[i] if compute_fp else scores
        j = int(np.argmax(np.where(candidates, key, -np.inf)))  # argmax: first of equals, as KITTI's strict >
        taken[j] = True
        if not gt_ignored[i]:
            tp += 1
            tp_scores.append(scores[j])
    fp = int(np.count_nonzero(eligible & ~taken)) if compute_fp else 0
    return FrameMatch(tp, fp, fn, np.array(tp_scores, dtype=np.float64))


def kitti_thresholds(tp_scores: np.ndarray, n_valid_gt: int) -> np.ndarray:
    """KITTI's get_thresholds: of the TP scores, highest first, the ones closest to each of the
    41 recall positions. -> (T,) float64, T <= 41. The recall sum is accumulated step by step
    exactly as KITTI does, so that ties at a position break the same way."""
    scores = np.sort(np.asarray(tp_scores, dtype=np.float64))[::-1]
    thresholds = []
    current_recall = 0.0
    last = len(scores) - 1
    for i, score in enumerate(scores):
        l_recall = (i + 1) / n_valid_gt
        r_recall = (i + 2) / n_valid_gt if i < last else l_recall
        if i < last and (r_recall - current_recall) < (current_recall - l_recall):
            continue
        thresholds.append(float(score))
        current_recall += 1 / (N_SAMPLE_PTS - 1.0)
    return np.array(thresholds[:N_SAMPLE_PTS], dtype=np.float64)


def frame_counts_at_thresholds(iou: np.ndarray, scores: np.ndarray, gt_ignored: np.ndarray,
                               iou_threshold: float, thresholds: np.ndarray) -> np.ndarray:
    """(T, 2) int64 (tp, fp) of one frame at each score threshold (compute_fp matching)."""
    scores = np.asarray(scores, dtype=np.float64)
    out = np.zeros((len(thresholds), 2), dtype=np.int64)
    n_eligible = (scores[None, :] >= thresholds[:, None]).sum(axis=1)
    # The eligible set only shrinks as the threshold rises: equal counts are the same set.
    by_count: dict[int, tuple[int, int]] = {}
    for t, (thr, n) in enumerate(zip(thresholds, n_eligible)):
        if n not in by_count:
            m = match_frame(iou, scores, gt_ignored, iou_threshold, score_threshold=thr, compute_fp=True)
            by_count[n] = (m.tp, m.fp)
        out[t] = by_count[n]
    return out


def precision_r40(tp_fp: np.ndarray) -> np.ndarray:
    """(T, 2) summed (tp, fp) at the thresholds -> (41,) precision, made monotone (max to the
    right), 0 past the last threshold. 0/0 (only ignored matches above a threshold) counts 0."""
    precision = np.zeros(N_SAMPLE_PTS)
    tp = tp_fp[:, 0].astype(np.float64)
    total = tp + tp_fp[:, 1]
    precision[: len(tp)] = np.divide(tp, total, out=np.zeros_like(tp), where=total > 0)
    return np.maximum.accumulate(precision[::-1])[::-1]


def ap_r40(precision: np.ndarray) -> float:
    """KITTI's get_mAP_R40: mean of precision at positions 1..40, in percent."""
    return float(np.sum(precision[1:N_SAMPLE_PTS]) / 40 * 100)


def class_ap_r40(ious: Sequence[np.ndarray], scores: Sequence[np.ndarray], gt_ignored: Sequence[np.ndarray],
                 iou_threshold: float) -> float:
    """KITTI's eval_class for one class and IoU threshold over all frames: thresholds from the
    TP scores of all frames pooled, tp and fp summed over frames. Per frame: iou (G, D),
    scores (D,), gt_ignored (G,) bool. -> AP R40 in percent."""
    n_valid_gt = int(sum(np.count_nonzero(~np.asarray(g, dtype=bool)) for g in gt_ignored))
    tp_scores = [match_frame(iou, s, g, iou_threshold).tp_scores for iou, s, g in zip(ious, scores, gt_ignored)]
    pooled = np.concatenate(tp_scores) if tp_scores else np.zeros(0)
    thresholds = kitti_thresholds(pooled, n_valid_gt)
    tp_fp = np.zeros((len(thresholds), 2), dtype=np.int64)
    for iou, s, g in zip(ious, scores, gt_ignored):
        if iou.shape[1]:  # a frame without detections adds no tp and no fp
            tp_fp += frame_counts_at_thresholds(iou, s, g, iou_threshold, thresholds)
    return ap_r40(precision_r40(tp_fp))


# ---------------------------------------------------------------- scoring frames


@dataclass(frozen=True)
class ClassScores:
    """AP R40 in percent (unrounded) of one class, and its GT counts after rules 1 and 2."""

    ap: dict[str, float]  # METRICS key -> AP
    n_gt: int
    n_ignored: int


@dataclass(frozen=True)
class EvalResult:
    classes: dict[str, ClassScores]

    @property
    def mAP(self) -> float:
        """Mean over the classes of the headline 3D AP@0.5 (unrounded)."""
        key = METRICS[0][0]
        return float(np.mean([c.ap[key] for c in self.classes.values()]))

    def to_json_dict(self) -> dict:
        """DATASET.md's shape: AP in percent to two decimals."""
        d: dict = {}
        for name, c in self.classes.items():
            d[name] = {key: round(c.ap[key], 2) for key, _, _ in METRICS}
            d[name]["gt"] = c.n_gt
            d[name]["ignored"] = c.n_ignored
        d["mAP"] = round(self.mAP, 2)
        return d

    def format_table(self) -> str:
        keys = [key for key, _, _ in METRICS]
        rows = [f"{'class':<10}" + "".join(f"{k:>9}" for k in keys) + f"{'gt':>8}{'ignored':>9}"]
        for name, c in self.classes.items():
            rows.append(f"{name:<10}" + "".join(f"{c.ap[k]:>9.2f}" for k in keys) + f"{c.n_gt:>8}{c.n_ignored:>9}")
        rows.append(f"{'mAP':<10}{self.mAP:>9.2f}   (mean {keys[0]} over {', '.join(self.classes)})")
        return "\n".join(rows)


def _select(frame: FrameBoxes, class_name: str) -> np.ndarray:
    """Indices (file order) of a class's boxes that survive rule 1 (centre x <= 6 m)."""
    is_class = np.array([t == class_name for t in frame.types], dtype=bool).reshape(-1)
    return np.flatnonzero(is_class & (frame.boxes[:, 0] <= MAX_X_M))


def check_frame_pairs(gt_frames: Sequence[FrameBoxes], pred_frames: Sequence[FrameBoxes]) -> None:
    """Ground truth and predictions must be the same frames in the same order, predictions with scores."""
    if len(gt_frames) != len(pred_frames):
        raise AgoppError(f"{len(gt_frames)} ground-truth frames but {len(pred_frames)} prediction frames")
    for gt, pred in zip(gt_frames, pred_frames):
        if gt.frame_id != pred.frame_id:
            raise AgoppError(f"frame ids differ: ground truth {gt.frame_id!r}, predictions {pred.frame_id!r}")
        if pred.scores is None:
            raise AgoppError(f"frame {pred.frame_id}: predictions need scores")


def class_frames(gt_frames: Sequence[FrameBoxes], pred_frames: Sequence[FrameBoxes], class_name: str):
    """One class's boxes per frame after rule 1 -> four lists, one entry a frame: GT boxes (G, 7),
    GT ignored (G,) bool, detection boxes (D, 7), detection scores (D,)."""
    gt_boxes, gt_ignored, det_boxes, det_scores = [], [], [], []
    for gt, pred in zip(gt_frames, pred_frames):
        gi, di = _select(gt, class_name), _select(pred, class_name)
        gt_boxes.append(gt.boxes[gi])
        gt_ignored.append(np.zeros(len(gi), bool) if gt.ignored is None else gt.ignored[gi])
        det_boxes.append(pred.boxes[di])
        det_scores.append(pred.scores[di])
    return gt_boxes, gt_ignored, det_boxes, det_scores


def score_frames(gt_frames: Sequence[FrameBoxes], pred_frames: Sequence[FrameBoxes],
                 class_names: Sequence[str] = CLASS_NAMES) -> EvalResult:
    """Score predictions against ground truth, frame by frame (same order, same frame ids).

    Rule 1 is applied here to both; rule 2 is the ground truth's `ignored`. Types other than
    `class_names` are ignored entirely.
    """
    check_frame_pairs(gt_frames, pred_frames)
    classes = {}
    for name in class_names:
        gt_boxes, gt_ignored, det_boxes, det_scores = class_frames(gt_frames, pred_frames, name)
        ious = {kind: [iou_matrix_or_empty(fn, g, d) for g, d in zip(gt_boxes, det_boxes)] for kind, fn in IOU_FUNCTIONS.items()}
        ap = {key: class_ap_r40(ious[kind], det_scores, gt_ignored, thr) for key, kind, thr in METRICS}
        n_ignored = int(sum(np.count_nonzero(g) for g in gt_ignored))
        n_gt = int(sum(len(g) for g in gt_ignored)) - n_ignored
        classes[name] = ClassScores(ap, n_gt, n_ignored)
    return EvalResult(classes)


def iou_matrix_or_empty(fn, gt_boxes: np.ndarray, det_boxes: np.ndarray) -> np.ndarray:
    """fn(gt, det) as float64, or an empty (G, D) matrix when either side has no boxes."""
    if len(gt_boxes) == 0 or len(det_boxes) == 0:
        return np.zeros((len(gt_boxes), len(det_boxes)))
    return np.asarray(fn(np.ascontiguousarray(gt_boxes), np.ascontiguousarray(det_boxes)), dtype=np.float64)


def load_split(root: str | Path, split: str, pred_dir: str | Path,
               progress: bool = True) -> tuple[list[FrameBoxes], list[FrameBoxes]]:
    """Ground truth and predictions of every frame of ImageSets/<split>.txt, in its order."""
    ids = read_imageset(root, split)
    if not Path(pred_dir).is_dir():
        raise AgoppError(f"prediction folder {pred_dir} does not exist")
    gts, preds = [], []
    for frame_id in progress_lines(ids, desc=f"loading {split}", unit="frame", disable=not progress):
        gt, calib = load_gt_frame(root, frame_id)
        gts.append(gt)
        preds.append(load_pred_frame(pred_dir, frame_id, calib))
    return gts, preds


def evaluate_dataset(root: str | Path, split: str, pred_dir: str | Path, progress: bool = True) -> EvalResult:
    """Score the prediction files in pred_dir (ID.txt, missing = no predictions) on a split."""
    gts, preds = load_split(root, split, pred_dir, progress)
    return score_frames(gts, preds)
