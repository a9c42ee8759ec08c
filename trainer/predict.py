"""The PyTorch model over a dataset split -> prediction frames for the scorer.

The head maps go through the runtime's own decode, rotated NMS and box fusion (runtime.decode.postprocess;
with the mirror pass, the mirrored frames' maps too),
so a checkpoint is scored exactly as the vehicle would post-process it, except the score
threshold: AP needs the low-score tail of the precision-recall curve, so scoring keeps
candidates above EVAL_SCORE_THRESHOLD (OpenPCDet's SCORE_THRESH for evaluation) instead of
the deployment threshold in ModelConfig.post. Pothole heights are then measured in each frame's
cloud (runtime.pothole_heights) where the config asks for it, as the runtime Detector does.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader

from agopp.runtime.anchors import anchor_grid
from agopp.runtime.arrays import HeadMaps
from agopp.runtime.config import ModelConfig
from agopp.runtime.decode import postprocess
from agopp.runtime.errors import AgoppError
from agopp.runtime.pothole_heights import pothole_heights_from_points, pothole_label

from .checkpoint import read_model_checkpoint
from .data import FrameDataset, collate
from .evaluate import EvalResult, FrameBoxes, load_gt_frame, score_frames
from .model import AgoPointPillars

EVAL_SCORE_THRESHOLD = 0.1


def load_model(checkpoint: str | Path, device: str = "cpu") -> tuple[AgoPointPillars, ModelConfig]:
    """RUN/model.pth or RUN/best.pth -> (model in eval mode on device, its config).
    Loaded with weights_only=True; the weights must fit the stored config exactly."""
    path = Path(checkpoint)
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise AgoppError(f"device {device}: no CUDA device is available to torch")
    ckpt, cfg = read_model_checkpoint(path)
    model = AgoPointPillars(cfg)
    try:
        model.load_state_dict(ckpt["model"], strict=True)
    except RuntimeError as e:
        raise AgoppError(f"{path}: weights do not fit its config: {str(e).splitlines()[0][:300]}") from None
    return model.to(device).eval(), cfg


@torch.no_grad()
def predict_dataset(model: AgoPointPillars, cfg: ModelConfig, dataset: FrameDataset, *, device: str = "cpu",
                    batch_size: int = 4, score_threshold: float = EVAL_SCORE_THRESHOLD, workers: int = 0,
                    progress: bool = True, pothole_heights: bool | None = None,
                    box_fusion: bool | None = None, mirror_pass: bool | None = None) -> list[FrameBoxes]:
    """Every frame of `dataset` (in order) -> FrameBoxes predictions, vehicle frame.
    pothole_heights: None as the config's post.pothole_heights_from_points; False keeps the network's.
    box_fusion: None as the config's post.box_fusion; False keeps the boxes NMS kept.
    mirror_pass: None as the config's post.mirror_pass; True also runs the model on each frame
    mirrored left-right and joins both passes before NMS (runtime.mirror_pass)."""
    from tqdm import tqdm

    was_training = model.training
    model.eval()
    anchors = anchor_grid(cfg)
    post = dataclasses.replace(cfg.post, score_threshold=score_threshold)
    loader = DataLoader(dataset, batch_size=batch_size, shuffle=False, num_workers=workers, collate_fn=collate)
    mirror = post.mirror_pass if mirror_pass is None else mirror_pass
    # the same frames mirrored, batch for batch (None: no mirror pass)
    mirrored_loader = DataLoader(dataset.mirrored(), batch_size=batch_size, shuffle=False, num_workers=workers,
                                 collate_fn=collate) if mirror else None
    pothole = pothole_label(cfg.classes)
    measure_heights = post.pothole_heights_from_points if pothole_heights is None else pothole_heights
    frames: list[FrameBoxes] = []
    try:
        batches = zip(loader, mirrored_loader) if mirrored_loader is not None else ((b, None) for b in loader)
        for batch, mirrored in tqdm(batches, total=len(loader), desc="predicting", unit="batch",
                                    disable=not progress, file=sys.stderr):
            maps = _head_maps(model, batch, device)
            maps_m = _head_maps(model, mirrored, device) if mirrored is not None else None
            for b, frame_id in enumerate(batch.frame_ids):
                det = postprocess(maps[b], anchors, post, frame_id, box_fusion,
                                  mirrored=maps_m[b] if maps_m is not None else None)
                boxes = det.boxes
                if measure_heights and len(boxes):
                    # the frame as the runtime sees it: not augmented, cropped to the grid
                    f = dataset.frame(len(frames))
                    assert f.frame_id == frame_id, (f.frame_id, frame_id)
                    boxes, _ = pothole_heights_from_points(boxes, det.labels, f.points, pothole,
                                                           post.pothole_rim_ring, post.pothole_rim_percentile)
                frames.append(FrameBoxes.from_detections(frame_id, boxes, det.labels, det.scores, cfg.classes))
    finally:
        model.train(was_training)
    return frames


def _head_maps(model: AgoPointPillars, batch, device: str) -> list[HeadMaps]:
    """The model over a batch -> one HeadMaps (numpy, batch axis 1) per frame."""
    maps = model(batch.to(device))
    cls, box, dirs = (m.float().cpu().numpy() for m in (maps.cls, maps.box, maps.dir))
    return [HeadMaps(np.ascontiguousarray(cls[b:b + 1]), np.ascontiguousarray(box[b:b + 1]),
                     np.ascontiguousarray(dirs[b:b + 1])) for b in range(len(batch.frame_ids))]


def predict_split(checkpoint: str | Path, root: str | Path, split: str, *, device: str = "cpu",
                  score_threshold: float = EVAL_SCORE_THRESHOLD, batch_size: int = 4,
                  progress: bool = True, pothole_heights: bool | None = None,
                  box_fusion: bool | None = None, mirror_pass: bool | None = None) -> list[FrameBoxes]:
    """A checkpoint over ImageSets/<split>.txt of root -> prediction frames in the split's order."""
    model, cfg = load_model(checkpoint, device)
    dataset = FrameDataset(root, split, cfg)
    return predict_dataset(model, cfg, dataset, device=device, batch_size=batch_size,
                           score_threshold=score_threshold, progress=progress, pothole_heights=pothole_heights,
                           box_fusion=box_fusion, mirror_pass=mirror_pass)


def load_gt_frames(root: str | Path, frame_ids: list[str], progress: bool = True) -> list[FrameBoxes]:
    from tqdm import tqdm

    return [load_gt_frame(root, fid)[0]
            for fid in tqdm(frame_ids, desc="loading ground truth", unit="frame", disable=not progress, file=sys.stderr)]


def evaluate_checkpoint(checkpoint: str | Path, root: str | Path, split: str, *, device: str = "cpu",
                        progress: bool = True, pothole_heights: bool | None = None,
                        box_fusion: bool | None = None, mirror_pass: bool | None = None) -> EvalResult:
    """agopp-eval --model: predict the split with the PyTorch model, then score it."""
    preds = predict_split(checkpoint, root, split, device=device, progress=progress,
                          pothole_heights=pothole_heights, box_fusion=box_fusion, mirror_pass=mirror_pass)
    gts = load_gt_frames(root, [p.frame_id for p in preds], progress)
    return score_frames(gts, preds)
