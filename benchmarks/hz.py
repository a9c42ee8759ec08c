"""Frames per second on this CPU, end to end and per stage, fp32 and int8, against the
eager-PyTorch baseline on the same frames in the same run.

    python -m benchmarks.hz --data ROOT [--split test] [--model MODEL_DIR] [--frames 200]
                            [--threads N] [--mirror-pass] [--one-pass] [--onnx-pfn] [--two-calls]
                            [--engines onnxruntime,openvino] [--save-detections NPZ]
                            [--compare-detections NPZ] [--json OUT]

Depth frames are read into memory first; each detector gets warm-up frames, then every
frame's wall time (depth in memory -> detections out) and its stage times are kept.
Hz is 1000 / the median frame time; latency p50/p95 are over the same frames. "fp32" and "int8" run
the model as its config says (post.mirror_pass: whether the network makes a second pass over the
mirrored cloud, runtime/post/mirror_pass.py; on in the shipped model); --mirror-pass also times each precision with the
mirror pass on ("fp32 mirror pass", "int8 mirror pass"), --one-pass with it off ("fp32 one pass", ...);
"mirror_pass" says per setup whether it ran. The baseline runs one pass, so its ratio is taken
against the default precision's one-pass setup. The PFN runs in numba (runtime/pipeline/pillar_net.py;
"pfn_backend" says so per setup); --onnx-pfn also times every setup with it in onnxruntime, as
"int8 onnxruntime pfn" and so on, for the ratio of the two on the same frames in the same run.
With the mirror pass, both passes go through backbone_head in one call of batch 2 when the graph
takes it ("batched" per setup); --two-calls also times each mirror-pass setup as two calls of batch 1
("int8 two calls", ...), the reference. --interleave runs each frame through every setup in turn
(all detectors open at once), so that another program's load falls on every setup alike. "cpu_ms"
is the median CPU time of the process per frame, all its threads (a thread that spins shows here, and
less of it is left to other programs on the vehicle's computer). --engines times every setup with each engine named (the first
is the reference and keeps the plain names; the others add theirs: "int8 openvino").

--save-detections writes every setup's boxes, labels and scores per frame; --compare-detections reads
such a file (of another run, another commit: the same --data) and says per setup whether every box,
label and score is the same bit for bit ("same_detections_as_saved"), the exact check that a change
of speed changed no output.

"machine" logs the CPU, its vector ISA from /proc/cpuinfo's flags (AVX2, FMA, AVX-512, VNNI, AMX)
and the versions. "roofline" (with the train extra: torch and onnx) gives the GFLOP/s onnxruntime
reaches on a plain 3x3 convolution here (benchmarks/scaling.py's) and, per setup, the backbone's
GFLOP/s in the pipeline (its passes' FLOPs over its stage time) as a share of that.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from agopp.runtime.post_switches import post_from_flags
from agopp.runtime.model_files import DEFAULT_MODEL_DIR, SAMPLE_DIR, SHIPPED_CHECKPOINT, default_precision, model_files
from agopp.runtime.pipeline.detector import Detector
from agopp.runtime.pipeline.engines import DEFAULT_ENGINE, ENGINES, require_engine
from agopp.runtime.pipeline.sessions import read_model_config
from agopp.runtime.sources.replay import DatasetReplay
from agopp.runtime.timing import STAGES

from agopp.runtime.formats.atomic import atomic_path

from .report import emit_json


def load_frames(root: Path, split: str | None, n_frames: int) -> list:
    source = DatasetReplay.open(root, split)
    frames = list(source)
    return [frames[i % len(frames)] for i in range(max(n_frames, len(frames)))]


# /proc/cpuinfo flags -> the names the report uses; a name is present when any of its flags is
ISA_FLAGS = {"AVX2": ("avx2",), "FMA": ("fma",), "AVX-512": ("avx512f",), "VNNI": ("avx512_vnni", "avx_vnni"),
             "AMX": ("amx_tile",)}


def cpu_isa(cpuinfo: str) -> dict[str, bool]:
    """Which of ISA_FLAGS the first processor's flags line lists."""
    flags: set[str] = set()
    for line in cpuinfo.splitlines():
        if line.startswith("flags"):
            flags = set(line.split(":", 1)[1].split())
            break
    return {name: any(f in flags for f in wanted) for name, wanted in ISA_FLAGS.items()}


def warm_detector(model_dir: Path, precision: str, frames: list, threads: int, warmup: int,
                  mirror_pass: bool | None = None, numba_pfn: bool = True, engine: str = DEFAULT_ENGINE,
                  batch_passes: bool = True) -> Detector:
    post = None if mirror_pass is None else post_from_flags(read_model_config(model_dir, precision).post,
                                                            mirror_pass=mirror_pass)
    det = Detector(model_dir, precision=precision, threads=threads, post=post, numba_pfn=numba_pfn, engine=engine,
                   batch_passes=batch_passes)
    det.warm_up()
    for f in frames[:warmup]:
        det.detect(f)
    det.timer.reset()
    return det


def timed_frames(detectors: list[Detector], frames: list) -> list[dict]:
    """Every frame through each detector in turn (one detector: one after the other): on a machine
    that others share, a load that comes and goes then falls on every setup alike."""
    wall: list[list[float]] = [[] for _ in detectors]
    cpu: list[list[float]] = [[] for _ in detectors]
    counts: list[list[int]] = [[] for _ in detectors]
    boxes: list[list] = [[] for _ in detectors]  # (boxes, labels, scores) per frame, for the exact check
    for f in frames:
        for i, det in enumerate(detectors):
            c0, t0 = time.process_time(), time.perf_counter()
            d = det.detect(f)
            wall[i].append((time.perf_counter() - t0) * 1e3)
            cpu[i].append((time.process_time() - c0) * 1e3)
            counts[i].append(len(d))
            boxes[i].append((d.boxes, d.labels, d.scores))
    out = []
    for det, w, c_ms, c, b in zip(detectors, wall, cpu, counts, boxes):
        p50 = det.timer.percentiles(50)
        out.append({"wall_ms": w, "cpu_ms": float(np.median(c_ms)), "stages_p50": {s: p50[s] for s in STAGES},
                    "detections": c, "boxes": b,
                    "mirror_pass": det.mirror_pass, "pfn_backend": det.pfn_backend, "batched": det.is_batched})
    return out


def run_runtime(model_dir: Path, precision: str, frames: list, threads: int, warmup: int,
                mirror_pass: bool | None = None, numba_pfn: bool = True, engine: str = DEFAULT_ENGINE,
                batch_passes: bool = True) -> dict:
    det = warm_detector(model_dir, precision, frames, threads, warmup, mirror_pass, numba_pfn, engine, batch_passes)
    return timed_frames([det], frames)[0]


def run_baseline(checkpoint: Path, frames: list, threads: int, warmup: int) -> dict:
    from .baseline import BaselineDetector

    base = BaselineDetector(checkpoint, threads)
    for f in frames[: min(warmup, 3)]:
        base.detect(f)
    wall, counts = [], []
    for f in frames:
        t0 = time.perf_counter()
        boxes, _, _, _ = base.detect(f)
        wall.append((time.perf_counter() - t0) * 1e3)
        counts.append(len(boxes))
    return {"wall_ms": wall, "detections": counts}


def save_detections(path: Path, frames: list, runs: dict) -> None:
    """Every setup's boxes, labels and scores on each distinct frame (its first time through), as a
    .npz with keys "SETUP|FRAME_ID|boxes" (labels, scores likewise), for a later run's exact check."""
    arrays = {}
    for name, r in runs.items():
        for f, (boxes, labels, scores) in zip(frames, r["boxes"]):
            key = f"{name}|{f.frame_id}|"
            if key + "boxes" not in arrays:
                arrays[key + "boxes"], arrays[key + "labels"], arrays[key + "scores"] = boxes, labels, scores
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)


def load_saved_detections(path: Path, frames: list) -> dict:
    """A save_detections file that holds every frame of this run, else ValueError (read before any
    frame is timed). -> {key: array}."""
    try:
        with np.load(path) as z:
            saved = {k: z[k] for k in z.files}
    except (OSError, ValueError) as err:
        raise ValueError(f"{path}: not a file of --save-detections ({err})") from None
    have = {k.split("|")[1] for k in saved}
    missing = sorted({f.frame_id for f in frames} - have)
    if missing:
        raise ValueError(f"{path}: holds no detections of frame {missing[0]} (saved from other --data or --split)")
    return saved


def compare_detections(saved: dict, frames: list, runs: dict) -> dict:
    """Per setup that the saved run also has: whether its boxes, labels and scores are the saved ones
    bit for bit on every frame (each repeat of a frame too), and the largest difference where they
    are not (inf: another box count)."""
    out = {}
    for name, r in runs.items():
        if not any(k.startswith(name + "|") for k in saved):
            continue
        same, max_diff = True, 0.0
        for f, got in zip(frames, r["boxes"]):
            want = tuple(saved[f"{name}|{f.frame_id}|{k}"] for k in ("boxes", "labels", "scores"))
            if any(g.shape != w.shape for g, w in zip(got, want)):
                same, max_diff = False, float("inf")
            elif not all(np.array_equal(g, w) for g, w in zip(got, want)):
                same = False
                max_diff = max(max_diff, *(float(np.abs(g.astype(np.float64) - w).max(initial=0.0))
                                          for g, w in zip(got, want)))
        out[name] = {"identical": same, "max_abs_diff": max_diff}
    return out


def summarize(wall_ms: list[float]) -> dict:
    w = np.asarray(wall_ms)
    return {"hz": round(1e3 / float(np.median(w)), 1), "p50": round(float(np.median(w)), 2),
            "p95": round(float(np.percentile(w, 95)), 2)}


def machine() -> dict:
    import numba
    import onnxruntime

    cpu = platform.processor() or ""
    try:
        cpuinfo = Path("/proc/cpuinfo").read_text()
    except OSError:
        cpuinfo = ""
    for line in cpuinfo.splitlines():
        if line.startswith("model name"):
            cpu = line.split(":", 1)[1].strip()
            break
    try:
        import openvino
        openvino_version = openvino.__version__
    except ImportError:
        openvino_version = None
    return {"cpu": cpu, "isa": cpu_isa(cpuinfo), "cores": os.cpu_count(), "python": platform.python_version(),
            "onnxruntime": onnxruntime.__version__, "openvino": openvino_version, "numba": numba.__version__,
            "numpy": np.__version__}


def roofline(model_dir: Path, threads: int, stages_ms: dict, runs: dict) -> dict | None:
    """The backbone's GFLOP/s per setup against a plain convolution's here; None without torch and onnx."""
    try:
        from agopp.trainer.model import backbone_head_macs

        from .scaling import conv_gflops_per_s
    except ImportError:
        return None
    gflop = 2 * backbone_head_macs(read_model_config(model_dir)) / 1e9
    peak = conv_gflops_per_s(threads)
    out = {"conv_gflop_per_s": round(peak, 1), "backbone_gflop_per_pass": round(gflop, 6), "setups": {}}
    for name, ms in stages_ms.items():
        passes = 2 if runs[name]["mirror_pass"] else 1
        achieved = passes * gflop / (ms["backbone_head"] / 1e3)
        out["setups"][name] = {"backbone_gflop_per_s": round(achieved, 1), "fraction_of_conv": round(achieved / peak, 3)}
    return out


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m benchmarks.hz", description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, default=SAMPLE_DIR, help="dataset root (default: the shipped sample)")
    p.add_argument("--split", default=None)
    p.add_argument("--model", type=Path, default=DEFAULT_MODEL_DIR)
    p.add_argument("--checkpoint", type=Path, default=None, help="weights for the baseline (default: MODEL/model.pth; for the shipped model, "
                   "models/shipped.pth in the repository)")
    p.add_argument("--frames", type=int, default=200)
    p.add_argument("--warmup", type=int, default=20)
    p.add_argument("--threads", type=int, default=os.cpu_count())
    p.add_argument("--no-baseline", action="store_true")
    p.add_argument("--mirror-pass", action="store_true", help="also time each precision with the mirror pass")
    p.add_argument("--one-pass", action="store_true", help="also time each precision without the mirror pass")
    p.add_argument("--onnx-pfn", action="store_true", help="also time each setup with the PFN in onnxruntime")
    p.add_argument("--two-calls", action="store_true",
                   help="also time each mirror-pass setup with the passes as two backbone calls, not one batch of 2")
    p.add_argument("--engines", default=DEFAULT_ENGINE,
                   help=f"comma-separated engines to time each setup with, the first the reference ({', '.join(ENGINES)}; "
                        f"default {DEFAULT_ENGINE})")
    p.add_argument("--no-roofline", action="store_true", help="skip the convolution-throughput measurement")
    p.add_argument("--interleave", action="store_true",
                   help="run every frame through each setup in turn, not one setup after another (a shared machine)")
    p.add_argument("--save-detections", type=Path, default=None, metavar="NPZ",
                   help="write every setup's detections on every frame, for a later run's --compare-detections")
    p.add_argument("--compare-detections", type=Path, default=None, metavar="NPZ",
                   help="check each setup's detections bit for bit against a saved run's (same frames)")
    p.add_argument("--json", type=Path, default=None)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    engines = [e.strip() for e in args.engines.split(",") if e.strip()]
    for e in engines:
        require_engine(e)  # an unknown or missing engine before any frame is read
    frames = load_frames(args.data, args.split, args.frames)
    try:
        saved = load_saved_detections(args.compare_detections, frames) if args.compare_detections else None
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    precisions = [p for p in ("fp32", "int8") if all(f.is_file() for f in model_files(args.model, p))]
    out: dict = {"hz": {}, "default": default_precision(args.model), "latency_ms": {}, "cpu_ms": {}, "stages_ms": {},
                 "mirror_pass": {}, "pfn_backend": {}, "batched": {}, "engine": {}, "threads": args.threads,
                 "frames": len(frames), "machine": machine()}
    isa = out["machine"]["isa"]
    print(f"{out['machine']['cpu']}, {os.cpu_count()} cores: "
          + ", ".join(f"{k} {'yes' if v else 'no'}" for k, v in isa.items()), file=sys.stderr)
    runs = {}
    setups = [(prec, None) for prec in precisions]
    if args.mirror_pass:
        setups += [(prec, True) for prec in precisions]
    if args.one_pass:
        setups += [(prec, False) for prec in precisions]
    setups = [(prec, mirror, True, True) for prec, mirror in setups]
    if args.onnx_pfn:
        setups += [(prec, mirror, False, True) for prec, mirror, _, _ in setups]
    if args.two_calls:
        setups += [(prec, mirror, pfn, False) for prec, mirror, pfn, _ in setups if mirror is not False]
    setups = [(*s, engine) for engine in engines for s in setups]
    reference: dict[str, str] = {}  # setup -> the first engine's batched setup of the same kind
    if args.interleave:
        dets = [warm_detector(args.model, prec, frames, args.threads, args.warmup, mirror, pfn, engine, batch)
                for prec, mirror, pfn, batch, engine in setups]
        results = iter(timed_frames(dets, frames))
    for prec, mirror, numba_pfn, batch_passes, engine in setups:
        name = prec + {None: "", True: " mirror pass", False: " one pass"}[mirror] \
            + ("" if numba_pfn else " onnxruntime pfn") + ("" if batch_passes else " two calls") \
            + ("" if engine == engines[0] else f" {engine}")
        r = next(results) if args.interleave else \
            run_runtime(args.model, prec, frames, args.threads, args.warmup, mirror, numba_pfn, engine, batch_passes)
        if not r["mirror_pass"] and not batch_passes:
            continue  # the model's default runs one pass: nothing to split into two calls
        runs[name] = r
        out["mirror_pass"][name] = r["mirror_pass"]
        out["pfn_backend"][name] = r["pfn_backend"]
        out["batched"][name] = r["batched"]
        out["engine"][name] = engine
        reference[name] = prec + {None: "", True: " mirror pass", False: " one pass"}[mirror] \
            + ("" if numba_pfn else " onnxruntime pfn")
        s = summarize(r["wall_ms"])
        out["hz"][name] = s["hz"]
        out["latency_ms"][name] = {"p50": s["p50"], "p95": s["p95"]}
        out["cpu_ms"][name] = round(r["cpu_ms"], 2)
        out["stages_ms"][name] = {k: round(v, 3) for k, v in r["stages_p50"].items()}
        print(f"{name}: {s['hz']} Hz, p50 {s['p50']} ms, p95 {s['p95']} ms, CPU {out['cpu_ms'][name]} ms a frame",
              file=sys.stderr)
    checkpoint = args.checkpoint or (SHIPPED_CHECKPOINT if Path(args.model) == DEFAULT_MODEL_DIR else args.model / "model.pth")
    # the baseline runs one pass: compare it with the runtime's one-pass setups
    one_pass = {prec: next((n for n in (prec, f"{prec} one pass") if n in runs and not runs[n]["mirror_pass"]), None)
                for prec in ("fp32", out["default"])}
    if not args.no_baseline and checkpoint.is_file():
        b = run_baseline(checkpoint, frames, args.threads, args.warmup)
        s = summarize(b["wall_ms"])
        out["baseline_hz"] = s["hz"]
        out["baseline_latency_ms"] = {"p50": s["p50"], "p95": s["p95"]}
        ours_name = one_pass[out["default"]]
        if ours_name is not None:
            # frame for frame: the median of per-frame speed-ups on the same frames
            ours = np.asarray(runs[ours_name]["wall_ms"])
            out["ratio_vs_baseline"] = round(float(np.median(np.asarray(b["wall_ms"]) / ours)), 2)
            out["ratio_of"] = ours_name
            print(f"baseline: {s['hz']} Hz; ours ({ours_name}) / baseline = {out['ratio_vs_baseline']}x",
                  file=sys.stderr)
        else:
            print(f"baseline: {s['hz']} Hz (add --one-pass for the ratio: the model's default runs the mirror pass)",
                  file=sys.stderr)
        out["baseline_same_counts"] = runs[one_pass["fp32"]]["detections"] == b["detections"] \
            if one_pass["fp32"] else None
    # another engine, or two calls, against the reference on the same frames: the same box count on each
    out["same_counts_as_reference"] = {n: runs[n]["detections"] == runs[ref]["detections"]
                                       for n, ref in reference.items() if n != ref and ref in runs}
    if args.save_detections:
        save_detections(args.save_detections, frames, runs)
    if args.compare_detections:
        out["same_detections_as_saved"] = compare_detections(saved, frames, runs)
        for name, c in out["same_detections_as_saved"].items():
            print(f"{name}: {'identical to' if c['identical'] else 'DIFFERENT from'} {args.compare_detections}"
                  + ("" if c["identical"] else f" (max abs diff {c['max_abs_diff']:.3g})"), file=sys.stderr)
    if not args.no_roofline:
        out["roofline"] = roofline(args.model, args.threads, out["stages_ms"], runs)
        for name, r in (out["roofline"] or {}).get("setups", {}).items():
            print(f"{name}: backbone {r['backbone_gflop_per_s']} GFLOP/s, {100 * r['fraction_of_conv']:.0f} % of a "
                  f"plain 3x3 conv's {out['roofline']['conv_gflop_per_s']}", file=sys.stderr)
    for prec in out["stages_ms"]:
        total = sum(out["stages_ms"][prec].values())
        print(f"\n{prec} stage p50 ms (share):", file=sys.stderr)
        for k, v in out["stages_ms"][prec].items():
            print(f"  {k:<14}{v:8.3f}  {100 * v / total:5.1f}%", file=sys.stderr)
    emit_json(out, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
