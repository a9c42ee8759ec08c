"""What the Pothole depression gate costs and saves, setting by setting, on one set of predictions.

    python -m benchmarks.pothole_gate --data ROOT [--split val] --pred DIR [--json OUT]

--pred holds `agopp-run --no-pothole-gate --score-threshold 0.1 --kitti-out DIR` files (the gate
off, the low threshold agopp-eval scores at). Each predicted Pothole box's depression and ring rms
are measured once in the runtime's own cloud of its frame (runtime/post/pothole_gate.py, at
the frame's pixel stride); then, for every (min depression, noise factor) pair, the boxes the gate
would drop are dropped and the split is scored (mAP, Pothole 3D and BEV AP@0.5), beside the number
of Pothole boxes left and the false Pothole boxes per frame at the deployment threshold --min-score
(as benchmarks/field_checks.py counts them: farther than FALSE_POTHOLE_M from every true one). The shipped setting was chosen on the val split this way
(docs/generalization.md).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from agopp.runtime.errors import AgoppError
from agopp.runtime.model_files import DEFAULT_MODEL_DIR
from agopp.runtime.pipeline.detector import Detector
from agopp.runtime.post.pothole_gate import DEPRESSION_PERCENTILE, RING_R, gate_potholes, is_kept_by_depression
from agopp.runtime.sources.replay import open_replay
from agopp.trainer.eval.score import FrameBoxes, load_split, score_frames

from .field_checks import FALSE_POTHOLE_M, nearest_distances
from .report import emit_json

MIN_DEPRESSIONS_M = (0.0, 0.01, 0.02, 0.03, 0.04, 0.05)
NOISE_FACTORS = (0.0, 1.0, 1.5, 2.5)


def measured_depressions(root, split, preds, model_dir) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """frame id -> (depression_m, ring_rms_m) per predicted box (NaN: not a Pothole, or unmeasured)."""
    detector = Detector(model_dir, precision="fp32")
    by_id = {p.frame_id: p for p in preds}
    out = {}
    for frame in open_replay(root, split):
        pred = by_id[frame.frame_id]
        is_pothole = np.array([t == "Pothole" for t in pred.types], bool)
        gate = gate_potholes(detector.points_of(frame), pred.boxes.astype(np.float32), is_pothole, RING_R,
                             DEPRESSION_PERCENTILE, 0.0, 0.0)
        out[frame.frame_id] = (gate.depression_m, gate.ring_rms_m)
    return out


def gated(preds, measured, min_depression_m: float, noise_factor: float) -> list[FrameBoxes]:
    frames = []
    for p in preds:
        keep = is_kept_by_depression(*measured[p.frame_id], min_depression_m, noise_factor)
        frames.append(FrameBoxes(p.frame_id, p.boxes[keep], tuple(t for t, k in zip(p.types, keep) if k),
                                 scores=p.scores[keep]))
    return frames


def false_potholes_per_frame(gts, frames, min_score: float) -> float:
    """Predicted Potholes scoring at least min_score farther than FALSE_POTHOLE_M from every true
    Pothole, per frame."""
    n_false = 0
    for gt, pred in zip(gts, frames):
        is_box = (np.array(pred.types, dtype=object) == "Pothole") & (pred.scores >= min_score)
        gt_types = np.array(gt.types, dtype=object)
        true = gt.boxes[gt_types == "Pothole"] if len(gt_types) else np.zeros((0, 7))
        n_false += int((nearest_distances(pred.boxes[is_box], true) > FALSE_POTHOLE_M).sum())
    return n_false / max(len(frames), 1)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.pothole_gate", description=__doc__.split("\n\n")[0])
    p.add_argument("--data", required=True, type=Path)
    p.add_argument("--split", default="val")
    p.add_argument("--pred", required=True, type=Path, help="agopp-run --no-pothole-gate --kitti-out folder")
    p.add_argument("--model", type=Path, default=DEFAULT_MODEL_DIR, help="model whose grid back-projects the cloud")
    p.add_argument("--min-score", type=float, default=0.3,
                   help="deployment threshold at which false Potholes are counted (default 0.3)")
    p.add_argument("--json", help="also write the figures here")
    args = p.parse_args(argv)
    try:
        if not (math.isfinite(args.min_score) and 0.0 <= args.min_score <= 1.0):
            raise AgoppError(f"--min-score must be in [0, 1], got {args.min_score}")
        gts, preds = load_split(args.data, args.split, args.pred, progress=False)
        measured = measured_depressions(args.data, args.split, preds, args.model)
        rows = []
        for min_d in MIN_DEPRESSIONS_M:
            for k in NOISE_FACTORS:
                frames = gated(preds, measured, min_d, k)
                r = score_frames(gts, frames)
                pot = r.classes["Pothole"].ap
                rows.append({"min_depression_m": min_d, "noise_factor": k, "mAP": round(r.mAP, 2),
                             "pothole_3d@0.5": round(pot["3d@0.5"], 2), "pothole_bev@0.5": round(pot["bev@0.5"], 2),
                             "n_pothole_boxes": sum(t == "Pothole" for f in frames for t in f.types),
                             "false_potholes_per_frame": round(false_potholes_per_frame(gts, frames, args.min_score), 4)})
    except AgoppError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    emit_json({"data": str(args.data), "split": args.split, "pred": str(args.pred), "rows": rows}, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
