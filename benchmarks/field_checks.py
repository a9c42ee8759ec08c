"""What the vehicle would see on a real orchard, measured on simulated frames with their truth: the
figures issue 21 scores real recordings by, beside the dataset's mAP.

    python -m benchmarks.field_checks --data ROOT [--split test] --pred DIR [--jsonl RUN.jsonl]
                                      [--min-score 0.3] [--json OUT]
    python -m benchmarks.field_checks --data ROOT --split train --write-near-trunk-split NAME

--pred holds the KITTI prediction files of `agopp-run --kitti-out` (scored at --min-score, the
deployment threshold); --jsonl the same run's JSON lines, for the rows. Per split:

- near trunk boxed: of the frames with a ground-truth Tree whose centre is within NEAR_TREE_M of the
  camera (in the ground plane), the share where a predicted Tree's centre lies within
  FOUND_WITHIN_M of that nearest tree's centre (the recording's caliper-measured trunk);
- tree centres found: the share of all scored ground-truth Trees (rule 2's point count, the 6 m
  cut) with a predicted Tree centre within FOUND_WITHIN_M;
- false Pothole boxes per frame: predicted Potholes whose centre is farther than FALSE_POTHOLE_M from
  every ground-truth Pothole's centre (a real recording has no labels: on flat ground every Pothole
  box is false), and the share of frames with at least one;
- rows across: of the frames whose simulated rows run more than ACROSS_DEG off the vehicle's axis
  (scene/ID.json), the share where the JSON line still reports rows.

--write-near-trunk-split writes the split's frames that the near-trunk check counts as a new
ImageSets file instead, to train on more of them (docs/generalization.md).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from agopp.runtime.errors import AgoppError
from agopp.runtime.formats.kitti import read_imageset, write_imageset
from agopp.trainer.eval.score import MAX_X_M, load_gt_frames, load_split

from .report import emit_json

NEAR_TREE_M = 1.5
FOUND_WITHIN_M = 0.5
FALSE_POTHOLE_M = 0.7
ACROSS_DEG = 45.0


def nearest_distances(a_xy: np.ndarray, b_xy: np.ndarray) -> np.ndarray:
    """(A,) distance from each point of a to its nearest of b (inf when b is empty)."""
    if len(b_xy) == 0:
        return np.full(len(a_xy), np.inf)
    d = np.linalg.norm(a_xy[:, None, :2] - b_xy[None, :, :2], axis=2)
    return d.min(axis=1)


def scored_trees(gt) -> np.ndarray:
    """(T, 7) the frame's ground-truth Trees that are scored: rule 2's point count, the 6 m cut."""
    gt_types = np.array(gt.types, dtype=object)
    if not len(gt_types):
        return np.zeros((0, 7))
    valid = np.ones(len(gt_types), bool) if gt.ignored is None else ~gt.ignored
    return gt.boxes[(gt_types == "Tree") & valid & (gt.boxes[:, 0] <= MAX_X_M)]


def near_trunk_index(trees: np.ndarray) -> int | None:
    """Index of the scored Tree nearest the camera when its centre is within NEAR_TREE_M (ground plane)."""
    if not len(trees):
        return None
    ranges = np.linalg.norm(trees[:, :2], axis=1)
    nearest = int(np.argmin(ranges))
    return nearest if ranges[nearest] <= NEAR_TREE_M else None


def near_trunk_frames(root: str | Path, frame_ids: list[str], progress: bool = True) -> list[str]:
    """Those of frame_ids that the near-trunk check counts, in their order (e.g. to train on them)."""
    gts = load_gt_frames(root, frame_ids, progress)
    return [gt.frame_id for gt in gts if near_trunk_index(scored_trees(gt)) is not None]


def field_checks(root: str | Path, split: str, pred_dir: str | Path, min_score: float = 0.3,
                 jsonl: str | Path | None = None) -> dict:
    gts, preds = load_split(root, split, pred_dir, progress=False)
    n_near = n_near_found = n_trees = n_trees_found = n_false = n_frames_false = 0
    for gt, pred in zip(gts, preds):
        keep = pred.scores >= min_score
        types = np.array(pred.types, dtype=object)
        pred_trees = pred.boxes[keep & (types == "Tree")]
        pred_potholes = pred.boxes[keep & (types == "Pothole")]
        gt_types = np.array(gt.types, dtype=object)
        trees = scored_trees(gt)
        potholes = gt.boxes[gt_types == "Pothole"] if len(gt_types) else np.zeros((0, 7))
        found = nearest_distances(trees, pred_trees) <= FOUND_WITHIN_M
        n_trees += len(trees)
        n_trees_found += int(found.sum())
        nearest = near_trunk_index(trees)
        if nearest is not None:
            n_near += 1
            n_near_found += int(found[nearest])
        false = nearest_distances(pred_potholes, potholes) > FALSE_POTHOLE_M
        n_false += int(false.sum())
        n_frames_false += int(false.any())
    n = len(gts)
    out = {"frames": n, "min_score": min_score,
           "near_trunk_frames": n_near,
           "near_trunk_boxed": None if n_near == 0 else round(n_near_found / n_near, 4),
           "trees": n_trees, "tree_centres_found": None if n_trees == 0 else round(n_trees_found / n_trees, 4),
           "false_potholes_per_frame": round(n_false / max(n, 1), 4),
           "frames_with_false_pothole": round(n_frames_false / max(n, 1), 4)}
    if jsonl is not None:
        out.update(rows_across(root, split, jsonl))
    return out


def rows_across(root: str | Path, split: str, jsonl: str | Path) -> dict:
    """Share of the frames whose rows run more than ACROSS_DEG off the vehicle's axis where rows
    were reported anyway, and of the others where they were reported."""
    reported = {}
    try:
        for line in Path(jsonl).read_text().splitlines():
            if line.strip():
                record = json.loads(line)
                reported[record["frame"]] = record.get("rows") is not None
    except (OSError, json.JSONDecodeError, KeyError) as e:
        raise AgoppError(f"{jsonl}: not agopp-run JSON lines ({e})") from None
    n_across = n_across_reported = n_along = n_along_reported = 0
    for frame_id in read_imageset(root, split):
        scene_path = Path(root) / "training" / "scene" / f"{frame_id}.json"
        if not scene_path.is_file() or frame_id not in reported:
            continue
        heading = abs(float(json.loads(scene_path.read_text())["rows"]["heading_deg"]))
        heading = min(heading, 180.0 - heading)
        if heading > ACROSS_DEG:
            n_across += 1
            n_across_reported += reported[frame_id]
        else:
            n_along += 1
            n_along_reported += reported[frame_id]
    return {"rows_across_frames": n_across,
            "rows_reported_across": None if n_across == 0 else round(n_across_reported / n_across, 4),
            "rows_along_frames": n_along,
            "rows_reported_along": None if n_along == 0 else round(n_along_reported / n_along, 4)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.field_checks", description=__doc__.split("\n\n")[0])
    p.add_argument("--data", required=True, type=Path)
    p.add_argument("--split", default="test")
    p.add_argument("--pred", type=Path, help="agopp-run --kitti-out folder (required unless --write-near-trunk-split)")
    p.add_argument("--jsonl", type=Path, help="the same run's --jsonl file (rows)")
    p.add_argument("--min-score", type=float, default=0.3, help="boxes below this are not counted (default 0.3)")
    p.add_argument("--json", help="also write the figures here")
    p.add_argument("--write-near-trunk-split", metavar="NAME",
                   help="instead: write the split's near-trunk frames (those the check counts) as ImageSets/NAME.txt")
    args = p.parse_args(argv)
    try:
        if args.write_near_trunk_split is not None:
            name = args.write_near_trunk_split
            if not name or "/" in name or name == args.split:
                raise AgoppError(f"--write-near-trunk-split needs a new split name, got {name!r}")
            split_ids = read_imageset(args.data, args.split)
            ids = near_trunk_frames(args.data, split_ids)
            write_imageset(args.data, name, ids)
            print(f"wrote {Path(args.data) / 'ImageSets' / (name + '.txt')}: {len(ids)} of the "
                  f"{len(split_ids)} frames of {args.split!r}")
            return 0
        if args.pred is None:
            raise AgoppError("--pred is required (or --write-near-trunk-split)")
        if not (math.isfinite(args.min_score) and 0.0 <= args.min_score <= 1.0):
            raise AgoppError(f"--min-score must be in [0, 1], got {args.min_score}")
        out = field_checks(args.data, args.split, args.pred, args.min_score, args.jsonl)
    except AgoppError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    emit_json(out, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
