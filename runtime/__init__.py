"""agopp's vehicle runtime: depth frames in, pothole and tree boxes out, on a CPU, without torch.

    from agopp.runtime import Detector, DepthFrame, Detections, ModelConfig

The rooms below, each importing only from the ones under it:

    geometry/   frames of reference (Mount, Intrinsics, vehicle/rect/optical), rotated IoU, anchors
    formats/    KITTI files (calib, labels, velodyne, depth PNG, intrinsics.json), atomic writes
    pipeline/   back-projection, pillars, the PFN, the onnxruntime sessions, the Detector
    post/       decode, NMS, box fusion, the mirror pass, Pothole heights: one postprocess chain
    vehicle/    tree rows and their tracking, the pothole report, drawing them
    sources/    replays, bags, cameras, ROS 2, the mount (file or estimated); from_args.py: a run's
                source and its frames, --loop, --max-frames, --mount auto
    sinks/      JSONL, KITTI, overlay, record, Rerun, ROS 2, Foxglove: one write(frame, detections,
                context); run_sinks.py: a run's, opened and closed together
    ros2/       ROS 2 messages and DDS, without ROS installed (ros2_options.py: their options)
    dataset/    agopp-dataset: backproject, check, SUSTech conversion, merge
    stop_signals.py  SIGINT/SIGTERM/SIGHUP end a run between two frames, outputs whole
    console.py  what every agopp-* command shows on stderr: --version, --quiet, progress, notices
    cli.py      agopp-run
"""

from .arrays import DepthFrame, Detections
from .config import ModelConfig
from .pipeline.detector import Detector

__all__ = ["Detector", "DepthFrame", "Detections", "ModelConfig"]
