"""The PyTorch model over a dataset split -> prediction frames for the scorer.

The head maps go through the runtime's own decode and its one post-processing chain
(runtime.post.postprocess: rotated NMS, box fusion, with the mirror pass the mirrored frames'
maps too), so a checkpoint is scored exactly as the vehicle would post-process it, except the score
threshold: AP needs the low-score tail of the precision-recall curve, so scoring keeps
candidates above EVAL_SCORE_THRESHOLD (OpenPCDet's SCORE_THRESH for evaluation) instead of
the deployment threshold in ModelConfig.post. Pothole heights are measured in each frame's
cloud (runtime.post.pothole_heights) where the config asks for it, as the runtime Detector does.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader

from agopp.runtime.arrays import HeadMaps
from agopp.runtime.config import ModelConfig, PostprocessConfig
from agopp.runtime.geometry.anchors import anchor_grid
from agopp.runtime.post.postprocess import detections_from_head_maps
from agopp.runtime.post.pothole_heights import pothole_label

from ..checkpoint import load_model
from ..data import FrameDataset, collate
from .score import EvalResult, FrameBoxes, load_gt_frames, score_frames

EVAL_SCORE_THRESHOLD = 0.1


@torch.no_grad()
def predict_dataset(model: torch.nn.Module, cfg: ModelConfig, dataset: FrameDataset, *, device: str = "cpu",
                    batch_size: int = 4, score_threshold: float = EVAL_SCORE_THRESHOLD, workers: int = 0,
                    progress: bool = True) -> list[FrameBoxes]:
    """Every frame of `dataset` (in order) -> FrameBoxes predictions, vehicle frame, post-processed
    as cfg.post says (runtime.post.postprocess) but above score_threshold. With post.mirror_pass the
    model also runs on each frame mirrored left-right, batch for batch, and both passes are joined."""
    from agopp.runtime.console import progress as progress_bar

    was_training = model.training
    model.eval()
    anchors = anchor_grid(cfg)
    post = dataclasses.replace(cfg.post, score_threshold=score_threshold)
    loader = DataLoader(dataset, batch_size=batch_size, shuffle=False, num_workers=workers, collate_fn=collate)
    # the same frames mirrored, batch for batch (None: no mirror pass)
    mirrored_loader = DataLoader(dataset.mirrored(), batch_size=batch_size, shuffle=False, num_workers=workers,
                                 collate_fn=collate) if post.mirror_pass else None
    pothole = pothole_label(cfg.classes)
    frames: list[FrameBoxes] = []
    try:
        batches = zip(loader, mirrored_loader) if mirrored_loader is not None else ((b, None) for b in loader)
        for batch, mirrored in progress_bar(batches, total=len(loader), desc="predicting", unit="batch",
                                            disable=not progress):
            maps = _head_maps(model, batch, device)
            maps_m = _head_maps(model, mirrored, device) if mirrored is not None else None
            for b, frame_id in enumerate(batch.frame_ids):
                points = None
                if post.pothole_heights_from_points:
                    # the frame as the runtime sees it: not augmented, cropped to the grid
                    f = dataset.frame(len(frames))
                    assert f.frame_id == frame_id, (f.frame_id, frame_id)
                    points = f.points
                det = detections_from_head_maps(maps[b], anchors, post, maps_m[b] if maps_m is not None else None,
                                                points, pothole, frame_id)
                frames.append(FrameBoxes.from_detections(frame_id, det.boxes, det.labels, det.scores, cfg.classes))
    finally:
        model.train(was_training)
    return frames


def _head_maps(model: torch.nn.Module, batch, device: str) -> list[HeadMaps]:
    """The model over a batch -> one HeadMaps (numpy, batch axis 1) per frame."""
    maps = model(batch.to(device))
    cls, box, dirs = (m.float().cpu().numpy() for m in (maps.cls, maps.box, maps.dir))
    return [HeadMaps(np.ascontiguousarray(cls[b:b + 1]), np.ascontiguousarray(box[b:b + 1]),
                     np.ascontiguousarray(dirs[b:b + 1])) for b in range(len(batch.frame_ids))]


def predict_split(checkpoint: str | Path, root: str | Path, split: str, *, post: PostprocessConfig | None = None,
                  device: str = "cpu", score_threshold: float = EVAL_SCORE_THRESHOLD, batch_size: int = 4,
                  progress: bool = True) -> list[FrameBoxes]:
    """A checkpoint over ImageSets/<split>.txt of root -> prediction frames in the split's order.
    post: the post-processing to score (None: the checkpoint's own config.post)."""
    model, cfg = load_model(checkpoint, device)
    if post is not None:
        cfg = dataclasses.replace(cfg, post=post)
    dataset = FrameDataset(root, split, cfg)
    return predict_dataset(model, cfg, dataset, device=device, batch_size=batch_size,
                           score_threshold=score_threshold, progress=progress)


def evaluate_checkpoint(checkpoint: str | Path, root: str | Path, split: str, *,
                        post: PostprocessConfig | None = None, device: str = "cpu",
                        progress: bool = True) -> EvalResult:
    """agopp-eval --model: predict the split with the PyTorch model, then score it."""
    preds = predict_split(checkpoint, root, split, post=post, device=device, progress=progress)
    gts = load_gt_frames(root, [p.frame_id for p in preds], progress)
    return score_frames(gts, preds)
