"""The one sink interface: every output of a run is written the same way, once per frame.

    sink.write(frame, detections, context)    # DepthFrame, Detections, SinkContext
    sink.close()                              # in a `finally`: each output is left whole

What a sink needs beyond the frame and its boxes travels in one SinkContext, so the run loop
(runtime/cli.py) knows nothing of what any sink makes of it: the JSONL sink builds its record,
the overlay sink renders its image, and so on.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ..arrays import DepthFrame, Detections
from ..config import GridConfig
from ..vehicle.outputs import VehicleFrameOutputs


@dataclass(frozen=True)
class SinkContext:
    """index: the frame's index in the run, from 0; t_s: seconds since the run started;
    points: (N, 4) float32 vehicle-frame points the detector saw (a view, valid until the next frame);
    class_names: the model's classes; grid: its grid (the bird's-eye ranges);
    vehicle: the frame's rows and potholes (VehicleOutputs.last);
    pass_index: the pass over the source under --loop, from 0;
    has_stamp: whether frame.stamp_s is the sensor's stamp (a bag, a camera) rather than the
    0 of a source without stamps (a dataset root, a depth folder)."""

    index: int
    t_s: float
    points: np.ndarray
    class_names: tuple[str, ...]
    grid: GridConfig
    vehicle: VehicleFrameOutputs
    pass_index: int = 0
    has_stamp: bool = False


class Sink(Protocol):
    def write(self, frame: DepthFrame, detections: Detections, context: SinkContext) -> None: ...

    def close(self) -> None: ...
