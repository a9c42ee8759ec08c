"""Prediction frames -> KITTI prediction files, as `agopp-run --kitti-out` writes them: one label file
per frame (16 fields, the score last), in the camera frame of the frame's own calib, the 2D box
from the projection clipped to its depth image; an empty file for a frame without boxes. What
`agopp-eval --model CKPT --save-pred DIR` writes, so that a PyTorch-only model's predictions can be
scored again, compared (`--compare-pred`) and looked at like the runtime's."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

from agopp.runtime.console import progress as progress_lines
from agopp.runtime.errors import AgoppError
from agopp.runtime.formats.kitti import read_calib, read_depth_png, write_labels
from agopp.runtime.formats.kitti_labels import prediction_labels

from .score import FrameBoxes


def write_pred_files(root: str | Path, preds: Sequence[FrameBoxes], out_dir: str | Path,
                     progress: bool = True) -> None:
    """Each of `preds` (vehicle frame, with scores) as out_dir/ID.txt, each file written whole."""
    training = Path(root) / "training"
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise AgoppError(f"--save-pred {out}: cannot make the folder: {e.strerror or e}") from None
    for frame in progress_lines(preds, desc="writing predictions", unit="frame", disable=not progress):
        if frame.scores is None:
            raise AgoppError(f"frame {frame.frame_id}: predictions need scores")
        calib = read_calib(training / "calib" / f"{frame.frame_id}.txt")
        height, width = read_depth_png(training / "depth" / f"{frame.frame_id}.png").shape[:2]
        write_labels(out / f"{frame.frame_id}.txt",
                     prediction_labels(frame.boxes, frame.types, frame.scores, calib, (width, height)))
