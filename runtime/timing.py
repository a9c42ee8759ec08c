"""StageTimer: one timing path, always on; keeps the last N frames, never prints."""

from __future__ import annotations

import time
from collections import deque
from contextlib import contextmanager

import numpy as np

STAGES = ("backproject", "pillarize", "pfn", "scatter", "backbone_head", "decode", "nms", "box_fusion", "pothole_heights")


class StageTimer:
    def __init__(self, stages: tuple[str, ...] = STAGES, keep_frames: int = 1000):
        self.stages = stages
        self._current: dict[str, float] = {}
        self._history: deque[dict[str, float]] = deque(maxlen=keep_frames)

    @contextmanager
    def __call__(self, stage: str):
        if stage not in self.stages:
            raise KeyError(f"unknown stage {stage!r}; stages are {self.stages}")
        t0 = time.perf_counter_ns()
        try:
            yield
        finally:
            self._current[stage] = self._current.get(stage, 0.0) + (time.perf_counter_ns() - t0) / 1e6

    def end_frame(self) -> dict[str, float]:
        """Close the frame: its ms per stage (0 for a stage that did not run) plus `total`."""
        frame = {s: self._current.get(s, 0.0) for s in self.stages}
        frame["total"] = sum(frame.values())
        self._history.append(frame)
        self._current = {}
        return frame

    def reset(self) -> None:
        self._current = {}
        self._history.clear()

    @property
    def n_frames(self) -> int:
        return len(self._history)

    def percentiles(self, q: float) -> dict[str, float]:
        """The q-th percentile of each stage's ms (and total) over the kept frames."""
        if not self._history:
            return {}
        keys = list(self._history[0])
        arr = np.array([[f[k] for k in keys] for f in self._history])
        return dict(zip(keys, np.percentile(arr, q, axis=0).tolist()))
