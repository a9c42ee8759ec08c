"""The runtime of another commit against this one, in one process, every frame through each in turn
(benchmarks.hz.timed_frames), so that a load on a shared machine falls on both alike.

    git archive COMMIT runtime | tar -x -C OLD_TREE      # OLD_TREE/runtime: the other commit's runtime
    python -m benchmarks.against_commit --tree OLD_TREE [--data ROOT] [--frames 100] [--json OUT]

OLD_TREE/runtime is imported as the package agopp_old.runtime (a link in a temporary folder; its
modules import each other relatively), this checkout's as agopp.runtime; both open the same model
folder (--model, default the shipped one). Per setup (int8 and fp32, with the mirror pass and one
pass): Hz and latency of each, the median over frames of old ms / new ms, the stages' p50, and
whether the two gave the same boxes, labels and scores, bit for bit, on every frame.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import tempfile
from pathlib import Path

import numpy as np

from agopp.runtime.post_switches import post_from_flags
from agopp.runtime.model_files import DEFAULT_MODEL_DIR, SAMPLE_DIR
from agopp.runtime.pipeline.detector import Detector
from agopp.runtime.pipeline.sessions import read_model_config

from .hz import load_frames, machine, summarize, timed_frames
from .report import emit_json


def import_old_detector(tree: Path, scratch: Path):
    """The Detector class of tree/runtime, imported as agopp_old.runtime."""
    package = scratch / "agopp_old"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "runtime").symlink_to(tree.resolve() / "runtime", target_is_directory=True)
    sys.path.insert(0, str(scratch))
    return importlib.import_module("agopp_old.runtime.pipeline.detector").Detector


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.against_commit", description=__doc__.splitlines()[0])
    p.add_argument("--tree", type=Path, required=True, help="a folder holding another commit's runtime/")
    p.add_argument("--data", type=Path, default=SAMPLE_DIR)
    p.add_argument("--split", default=None)
    p.add_argument("--model", type=Path, default=DEFAULT_MODEL_DIR)
    p.add_argument("--frames", type=int, default=100)
    p.add_argument("--warmup", type=int, default=20)
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    if not (args.tree / "runtime" / "pipeline" / "detector.py").is_file():
        print(f"error: {args.tree}: no runtime/pipeline/detector.py (git archive COMMIT runtime | tar -x -C DIR)",
              file=sys.stderr)
        return 2
    frames = load_frames(args.data, args.split, args.frames)
    out: dict = {"tree": str(args.tree), "frames": len(frames), "machine": machine(), "setups": {}}
    with tempfile.TemporaryDirectory() as scratch:
        OldDetector = import_old_detector(args.tree, Path(scratch))
        for precision in ("int8", "fp32"):
            for mirror in (True, False):
                post = post_from_flags(read_model_config(args.model, precision).post, mirror_pass=mirror)
                dets = []
                for cls in (OldDetector, Detector):
                    det = cls(args.model, precision=precision, threads=args.threads, post=post)
                    det.warm_up()
                    for f in frames[:args.warmup]:
                        det.detect(f)
                    det.timer.reset()
                    dets.append(det)
                old, new = timed_frames(dets, frames)
                same = all(all(np.array_equal(a, b) for a, b in zip(x, y)) for x, y in zip(old["boxes"], new["boxes"]))
                name = precision + (" mirror pass" if mirror else " one pass")
                out["setups"][name] = {
                    "old": summarize(old["wall_ms"]), "new": summarize(new["wall_ms"]),
                    "median_frame_ratio": round(float(np.median(np.asarray(old["wall_ms"]) / np.asarray(new["wall_ms"]))), 3),
                    "same_detections": bool(same),
                    "old_stages_p50": {k: round(v, 3) for k, v in old["stages_p50"].items()},
                    "new_stages_p50": {k: round(v, 3) for k, v in new["stages_p50"].items()}}
                s = out["setups"][name]
                print(f"{name}: old {s['old']['hz']} Hz, new {s['new']['hz']} Hz, old/new per frame "
                      f"{s['median_frame_ratio']}, same detections {same}", file=sys.stderr)
    emit_json(out, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
