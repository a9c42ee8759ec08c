"""PyTorch speed of the voxel baselines beside PointPillars, one frame at the shipped grid.

    python -m benchmarks.voxel_speed [--data ROOT] [--frame ID] [--repeats 10] [--warmup 2]
                                     [--threads N] [--variants pointpillars,second,voxelnet] [--json OUT]

Each variant's model with random weights (the cost does not depend on the values), in eval mode
under torch.no_grad, on the same frame (the shipped sample's first val frame unless --frame):
`prepare` is the numba pillarization or voxelization of the frame's cropped cloud, `network`
the model's forward from those arrays to the head maps (for SECOND its rule books included;
decode and NMS, the same for every variant, are left out). Warm-up runs are dropped; median and
p95 ms over the repeats, and Hz from the median total. The runtime's figures for the pillar
models (onnxruntime, docs/benchmarks.md) are a different path and are not repeated here.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

from agopp.runtime.config import ModelConfig, with_overrides
from agopp.runtime.errors import DataError
from agopp.runtime.formats.kitti import read_imageset
from agopp.runtime.model_files import SAMPLE_DIR
from agopp.runtime.pipeline.pillars import PillarBuffers, pillarize
from agopp.trainer.data import FrameDataset, collate
from agopp.trainer.detectors import build_model
from agopp.trainer.voxel_model import dense_middle_macs
from agopp.trainer.voxels import VoxelBuffers, voxelize

from .report import emit_json

VARIANTS = ("pointpillars", "second", "voxelnet")


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def stats_ms(samples_ns: list[int]) -> dict:
    ms = np.array(samples_ns, np.float64) / 1e6
    return {"median_ms": round(float(np.median(ms)), 2), "p95_ms": round(float(np.percentile(ms, 95)), 2)}


def time_variant(variant: str, root: Path, frame_id: str, repeats: int, warmup: int) -> dict:
    cfg = with_overrides(ModelConfig(), [f"network.variant={variant}"])
    torch.manual_seed(0)
    model = build_model(cfg).eval()
    ds = FrameDataset(root, _split_of(root, frame_id), cfg)
    i = ds.frame_ids.index(frame_id)
    points = ds.frame(i).points
    batch = collate([ds[i]])
    net = cfg.network
    if net.is_voxel:
        buffers = VoxelBuffers.allocate(cfg.grid, net.voxel)

        def prepare():
            return voxelize(points, cfg.grid, net.voxel, buffers)
    else:
        buffers = PillarBuffers.allocate(cfg.grid, net.n_point_features)

        def prepare():
            return pillarize(points, cfg.grid, buffers, net.use_pillar_z_offset)

    times = {"prepare": [], "network": [], "total": []}
    with torch.no_grad():
        for k in range(warmup + repeats):
            t0 = time.perf_counter_ns()
            prepared = prepare()
            t1 = time.perf_counter_ns()
            model(batch)
            t2 = time.perf_counter_ns()
            if k >= warmup:
                times["prepare"].append(t1 - t0)
                times["network"].append(t2 - t1)
                times["total"].append(t2 - t0)
    n_cells = len(prepared.n_points)
    row = {"variant": variant, "n_points": int(len(points)),
           ("n_voxels" if net.is_voxel else "n_pillars"): n_cells,
           "parameters": sum(p.numel() for p in model.parameters()),
           **{name: stats_ms(v) for name, v in times.items()}}
    row["hz"] = round(1000.0 / row["total"]["median_ms"], 2)
    if variant == "voxelnet":
        row["dense_middle_gmac"] = round(dense_middle_macs(cfg) / 1e9, 2)
    return row


def _split_of(root: Path, frame_id: str) -> str:
    for split in ("val", "test", "train"):
        try:
            if frame_id in read_imageset(root, split):
                return split
        except DataError:
            continue
    raise SystemExit(f"error: frame {frame_id} is in no split of {root}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.voxel_speed", description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, default=SAMPLE_DIR, help="dataset ROOT (default: the shipped sample)")
    p.add_argument("--frame", help="frame id (default: the first of the val split)")
    p.add_argument("--repeats", type=int, default=10)
    p.add_argument("--warmup", type=int, default=2)
    p.add_argument("--threads", type=int, help="torch threads (default: torch's)")
    p.add_argument("--variants", default=",".join(VARIANTS))
    p.add_argument("--json", type=Path)
    args = p.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    frame_id = args.frame or read_imageset(args.data, "val")[0]
    rows = []
    for variant in args.variants.split(","):
        rows.append(time_variant(variant, args.data, frame_id, args.repeats, args.warmup))
        print(f"{variant}: {rows[-1]['total']['median_ms']} ms", file=sys.stderr, flush=True)
    emit_json({"benchmark": "voxel_speed", "frame": frame_id, "data": str(args.data), "repeats": args.repeats,
               "warmup": args.warmup, "torch": torch.__version__, "threads": torch.get_num_threads(),
               "cpu": cpu_name(), "cpus": os.cpu_count(), "results": rows}, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
