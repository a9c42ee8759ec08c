"""Frames in flight: does reading frame t+1 into points and pillars while frame t is in the network
raise the rate, and by how much does it raise the latency? Against one frame after another, in
alternating blocks of the same frames in one process.

    python -m benchmarks.in_flight [--data ROOT] [--split S] [--model MODEL_DIR] [--precision int8]
                                   [--one-pass] [--frames 150] [--blocks 3] [--json OUT]

"one after another" is Detector.detect, frame by frame. "two in flight" uses two Detectors (two sets
of buffers): a second thread runs Detector.front (back-projection, pillarization: numba kernels that
release the GIL) for frame t+1 while the main thread runs Detector.detect_pillars (PFN .. post) for
frame t. Hz is frames over a block's wall time; latency is from the start of a frame's front to the
end of its detections. Detections are checked equal, box for box, between the two ways.
"""

from __future__ import annotations

import argparse
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from agopp.runtime.post_switches import post_from_flags
from agopp.runtime.model_files import DEFAULT_MODEL_DIR, SAMPLE_DIR, default_precision
from agopp.runtime.pipeline.detector import Detector
from agopp.runtime.pipeline.sessions import read_model_config

from .hz import load_frames, machine
from .report import emit_json


def one_after_another(det: Detector, frames: list) -> tuple[float, list[float], list]:
    latency_ms, out = [], []
    t0 = time.perf_counter()
    for f in frames:
        t = time.perf_counter()
        out.append(det.detect(f))
        latency_ms.append((time.perf_counter() - t) * 1e3)
    return time.perf_counter() - t0, latency_ms, out


def two_in_flight(pair: list[Detector], frames: list, pool: ThreadPoolExecutor) -> tuple[float, list[float], list]:
    latency_ms, out = [], []
    t0 = time.perf_counter()
    started = [time.perf_counter()]
    pending = pool.submit(pair[0].front, frames[0])
    for i, f in enumerate(frames):
        points, pillars = pending.result()
        if i + 1 < len(frames):
            started.append(time.perf_counter())
            pending = pool.submit(pair[(i + 1) % 2].front, frames[i + 1])
        out.append(pair[i % 2].detect_pillars(f, points, pillars))
        latency_ms.append((time.perf_counter() - started[i]) * 1e3)
    return time.perf_counter() - t0, latency_ms, out


def summary(blocks: list, n_frames: int) -> dict:
    hz = [n_frames / wall_s for wall_s, _, _ in blocks]
    lat = np.concatenate([b[1] for b in blocks])
    return {"hz_per_block": [round(h, 1) for h in hz], "hz": round(float(np.median(hz)), 1),
            "latency_ms": {"p50": round(float(np.median(lat)), 2), "p95": round(float(np.percentile(lat, 95)), 2)}}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.in_flight", description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, default=SAMPLE_DIR)
    p.add_argument("--split", default=None)
    p.add_argument("--model", type=Path, default=DEFAULT_MODEL_DIR)
    p.add_argument("--precision", default=None, help="fp32 or int8 (default: the model folder's)")
    p.add_argument("--one-pass", action="store_true", help="without the mirror pass")
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--frames", type=int, default=150)
    p.add_argument("--blocks", type=int, default=3, help="blocks of --frames, each way in turn")
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    if args.frames < 1 or args.blocks < 1:
        print("error: --frames and --blocks must be >= 1", file=sys.stderr)
        return 2
    precision = args.precision or default_precision(args.model)
    post = post_from_flags(read_model_config(args.model, precision).post, mirror_pass=False) if args.one_pass \
        else None
    frames = load_frames(args.data, args.split, args.frames)[:args.frames]
    dets = []
    for _ in range(3):
        det = Detector(args.model, precision=precision, threads=args.threads, post=post)
        det.warm_up()
        for f in frames[:10]:
            det.detect(f)
        dets.append(det)
    single, pair = dets[0], dets[1:]
    runs: dict[str, list] = {"one after another": [], "two in flight": []}
    same = True
    with ThreadPoolExecutor(1) as pool:
        for _ in range(args.blocks):
            a = one_after_another(single, frames)
            b = two_in_flight(pair, frames, pool)
            runs["one after another"].append(a)
            runs["two in flight"].append(b)
            same &= all(np.array_equal(x.boxes, y.boxes) and np.array_equal(x.labels, y.labels)
                        and np.array_equal(x.scores, y.scores) for x, y in zip(a[2], b[2]))
    out = {"precision": precision, "mirror_pass": single.mirror_pass, "frames": len(frames), "blocks": args.blocks,
           "same_detections": bool(same), "machine": machine()}
    for name, blocks in runs.items():
        out[name] = summary(blocks, len(frames))
        print(f"{name}: {out[name]['hz']} Hz (blocks {out[name]['hz_per_block']}), latency p50 "
              f"{out[name]['latency_ms']['p50']} ms, p95 {out[name]['latency_ms']['p95']} ms", file=sys.stderr)
    emit_json(out, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
