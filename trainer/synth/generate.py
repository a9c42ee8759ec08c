"""A whole dataset: frames 0..N-1 made in a pool of worker processes, then the ImageSets.

Frame i depends only on (seed, i), so the bytes written do not depend on the number of workers
or the order they finish in. Frames are split in order: the first 8/10 train, the next 1/10
val, the rest test (every frame is an independent scene, so nothing leaks between splits).
"""

from __future__ import annotations

import multiprocessing
import os
from dataclasses import dataclass
from pathlib import Path

from agopp.runtime.console import progress as progress_bar
from agopp.runtime.errors import AgoppError
from agopp.runtime.formats.kitti import write_imageset

from .cameras import CameraModel
from .frame import VELODYNE_MODES, make_frame
from .scenario import Scenario
from .writer import frame_id, write_frame

SPLITS = ("train", "val", "test")


@dataclass(frozen=True)
class FrameSummary:
    index: int
    n_labels: dict[str, int]


def parse_split(text: str) -> tuple[float, float, float]:
    parts = text.split(":")
    try:
        ratios = tuple(float(p) for p in parts)
    except ValueError:
        raise AgoppError(f"--split {text!r}: expected three numbers like 8:1:1") from None
    if len(ratios) != 3 or any(r < 0 for r in ratios) or sum(ratios) <= 0:
        raise AgoppError(f"--split {text!r}: expected three non-negative numbers like 8:1:1")
    return ratios


def split_ids(n_frames: int, ratios: tuple[float, float, float]) -> dict[str, list[str]]:
    total = sum(ratios)
    n_val = round(n_frames * ratios[1] / total)
    n_test = round(n_frames * ratios[2] / total)
    n_train = max(n_frames - n_val - n_test, 0)
    ids = [frame_id(i) for i in range(n_frames)]
    return {"train": ids[:n_train], "val": ids[n_train:n_train + n_val], "test": ids[n_train + n_val:]}


def _init_worker(n_threads: int) -> None:
    import numba

    numba.set_num_threads(n_threads)


def _make_and_write(job: tuple) -> FrameSummary:
    root, seed, index, camera, velodyne, scenario = job
    frame = make_frame(seed, index, camera, velodyne, scenario)
    write_frame(root, frame_id(index), frame)
    counts: dict[str, int] = {}
    for label in frame.labels:
        counts[label.type] = counts.get(label.type, 0) + 1
    return FrameSummary(index, counts)


def generate_dataset(root: str | Path, n_frames: int, seed: int, camera: CameraModel,
                     split: tuple[float, float, float] = (8, 1, 1), workers: int | None = None,
                     velodyne: str = "grid", progress: bool = True,
                     scenario: Scenario = Scenario()) -> list[FrameSummary]:
    """Write n_frames frames and the ImageSets under root; returns a summary per frame."""
    if n_frames < 1:
        raise AgoppError(f"--frames must be >= 1, got {n_frames}")
    if velodyne not in VELODYNE_MODES:
        raise AgoppError(f"--velodyne must be one of {VELODYNE_MODES}, got {velodyne!r}")
    cores = os.cpu_count() or 1
    workers = cores if workers is None else workers
    if workers < 1:
        raise AgoppError(f"--workers must be >= 1, got {workers}")
    workers = min(workers, n_frames)
    root = Path(root)
    jobs = [(str(root), int(seed), i, camera, velodyne, scenario) for i in range(n_frames)]
    bar = progress_bar(total=n_frames, desc="agopp-synth", unit="frame", disable=not progress)
    summaries: list[FrameSummary] = []
    try:
        if workers == 1:
            for job in jobs:
                summaries.append(_make_and_write(job))
                bar.update(1)
        else:
            # spawn, not fork: the parent may already run numba's thread pool, which fork would break.
            ctx = multiprocessing.get_context("spawn")
            with ctx.Pool(workers, initializer=_init_worker, initargs=(max(1, cores // workers),)) as pool:
                for summary in pool.imap(_make_and_write, jobs, chunksize=1):
                    summaries.append(summary)
                    bar.update(1)
    finally:
        bar.close()
    for name, ids in split_ids(n_frames, split).items():
        write_imageset(root, name, ids)
    return summaries
