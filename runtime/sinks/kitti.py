"""KITTI prediction files: one label file per frame (16 fields, with the score), empty for
no detections, each written atomically."""

from __future__ import annotations

from pathlib import Path

from ..arrays import DepthFrame, Detections
from ..formats.kitti import Calib, write_labels
from ..formats.kitti_labels import prediction_labels
from .context import SinkContext


class KittiSink:
    def __init__(self, out_dir: str | Path):
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)

    def write(self, frame: DepthFrame, detections: Detections, context: SinkContext) -> Path:
        calib = Calib(frame.intrinsics, frame.mount, frame.depth_scale)
        d, names = detections, context.class_names
        lines = prediction_labels(d.boxes, [names[int(l)] for l in d.labels], d.scores, calib, frame.image_size)
        path = self.out_dir / f"{frame.frame_id}.txt"
        write_labels(path, lines)
        return path

    def close(self) -> None:
        pass
