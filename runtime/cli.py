"""agopp-run: frames from a source through the Detector into the sinks.

    agopp-run --replay PATH [--split test] | --camera oak|orbbec [--resolution 640x400] [--fps 30]
              | --camera ros2 --depth-topic T [--info-topic T]               (ROS 2 over DDS)
              [--mount height=1.2,pitch=18 | FILE.yaml | auto] [--mount-frames 10]
              [--depth-topic T] [--color-topic T] [--rate recorded|full]      (bags)
              [--model DIR] [--precision fp32|int8] [--loop] [--max-frames N]
              [--jsonl FILE|-] [--kitti-out DIR] [--record DIR]
              [--video FILE.mp4] [--video-fps F] [--rerun FILE.rrd] [--snapshot DIR [--snapshot-frames 0,10]]
              [--ros2] [--ros2-bag DIR] [--foxglove [HOST:]PORT] [--foxglove-mcap FILE]   (runtime/ros2_options.py)

PATH is a dataset root, a depth folder, a ROS 1 .bag, a ROS 2 bag folder (or its .db3 /
.mcap file), or `sample` (the shipped sample). Every sink is closed in a `finally`, so a run
that ends early (an unplugged camera, SIGINT/SIGTERM/SIGHUP, an error) leaves each output whole
(runtime/stop_signals.py: a signal ends the run between two frames' writes, exit 128 + signum).
stdout carries only data (`--jsonl -`); the progress bar, the summary and messages go to stderr.
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from pathlib import Path

import numpy as np

from .post_switches import add_post_switches, post_from_args
from .console import add_version, check_ranges, notice_first_compile, progress
from .errors import AgoppError
from .model_files import DEFAULT_MODEL_DIR, default_precision
from .pipeline.engines import DEFAULT_ENGINE, ENGINES
from .ros2_options import EPILOG as ROS2_EPILOG
from .ros2_options import Ros2Session, add_ros2_arguments, check_ros2_options, needs_session
from .sinks.context import SinkContext
from .sinks.jsonl import JSONL_RULE
from .sinks.run_sinks import DEFAULT_VIDEO_FPS, Sinks, check_snapshot_frames, parse_snapshot_frames
from .sources.from_args import frames_of, open_source, with_auto_mount
from .sources.live import CameraDisconnected, parse_resolution
from .sources.mount_file import AUTO, parse_mount_argument
from .stop_signals import RunStopped, StopSignals, ignore_stop_signals
from .vehicle.outputs import VehicleOutputs
from .vehicle.potholes import parse_vehicle
from .vehicle.row_tracker import RowTracker

STAMPED_KINDS = ("bag", "camera")  # sources whose frames carry the sensor's stamp (the JSON lines' t)

EPILOG = """exit status:
  0    the source ended (or --max-frames was reached)
  2    bad input, an output that could not be written, an unplugged camera (one `error:` line
       on stderr; the frames done until then are in every output, whole)
  129  stopped by SIGHUP     130  stopped by SIGINT (Ctrl-C)     143  stopped by SIGTERM
       (128 + the signal's number, as a shell reports it). On each of the three the run stops
       between two frames, closes every output whole (JSON lines, KITTI files, the mp4
       finalised), prints the summary and a `stopped by SIG...` line on stderr.
  141  the same stop when the reader of --jsonl - or of a FIFO closes it (`| head`): SIGPIPE

ranges (checked before anything opens; outside: one `error:` line naming the option, exit 2):
  --score-threshold within [0, 1]; --threads, --pixel-stride, --max-frames, --mount-frames >= 1;
  --fps, --video-fps > 0; --resolution at most 4096 a side; --mount height in (0, 10] m, pitch,
  roll, yaw within +-90 degrees, each key once; --snapshot-frames within the run's frames where
  its length is known (a replay, or --max-frames).

""" + ROS2_EPILOG


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="agopp-run", description="Detect potholes and trees in depth frames.",
                                epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--replay", metavar="PATH", help="a dataset root, a depth folder, a ROS 1 .bag or ROS 2 bag "
                                                      "('sample': the shipped sample)")
    src.add_argument("--camera", choices=("oak", "orbbec", "ros2"),
                     help="a live camera: Luxonis OAK (depthai), Orbbec, or a ROS 2 depth topic (--depth-topic)")
    p.add_argument("--split", help="dataset split to replay (ImageSets/SPLIT.txt); default: every frame")
    p.add_argument("--mount", help="camera mount: height=H,pitch=P,roll=R,yaw=Y (metres, degrees), a YAML/JSON "
                                   "file with those keys, or 'auto' (estimated from the ground); overrides the "
                                   "recording's")
    p.add_argument("--mount-frames", type=int, default=10, help="frames --mount auto fits the ground in (default 10)")
    p.add_argument("--resolution", default="640x400", help="camera resolution WxH (default 640x400)")
    p.add_argument("--fps", type=float, default=30.0, help="camera frame rate (default 30)")
    p.add_argument("--depth-topic", help="bag: the depth Image topic (default: the one in 16UC1/32FC1); "
                                         "--camera ros2: the topic to subscribe to")
    p.add_argument("--color-topic", help="bag: a colour Image topic registered to the depth, for intensity")
    p.add_argument("--rate", choices=("recorded", "full"), default="full",
                   help="bag: sleep to the recorded stamps, or run flat out (default)")
    p.add_argument("--model", default=None, help=f"model directory (default: the shipped model, {DEFAULT_MODEL_DIR})")
    p.add_argument("--precision", choices=("fp32", "int8"), default=None,
                   help="default: int8 when the model directory has it, else fp32")
    p.add_argument("--threads", type=int, default=None, help="inference threads (default: all cores)")
    p.add_argument("--engine", choices=ENGINES, default=DEFAULT_ENGINE,
                   help=f"what runs the ONNX files (default {DEFAULT_ENGINE}; openvino: pip install 'agopp[openvino]')")
    p.add_argument("--pixel-stride", type=int, default=None, metavar="S",
                   help="back-project every S-th pixel (default: the model's grid.pixel_stride, coarser for an "
                        "image whose points would not fit grid.max_points)")
    p.add_argument("--score-threshold", type=float, default=None,
                   help="keep boxes scoring above this (default: the model's post.score_threshold; "
                        "use 0.1 for --kitti-out files that agopp-eval scores, as agopp-eval --model does)")
    add_post_switches(p)
    p.add_argument("--loop", action="store_true", help="replay again from the start when the source ends")
    p.add_argument("--max-frames", type=int, default=None, help="stop after this many frames")
    p.add_argument("--jsonl", metavar="FILE", help=f"write one JSON line per frame: {JSONL_RULE}")
    p.add_argument("--kitti-out", metavar="DIR", help="write KITTI prediction files, one per frame")
    p.add_argument("--record", metavar="DIR", help="save the depth frames as a depth folder that --replay reads")
    p.add_argument("--video", metavar="FILE.mp4", help="write the overlay video (depth, boxes, bird's-eye inset)")
    p.add_argument("--video-fps", type=float, default=None,
                   help=f"video frame rate (default: the camera's --fps, else {DEFAULT_VIDEO_FPS:g})")
    p.add_argument("--rerun", metavar="FILE.rrd", help="write points, boxes and depth per frame for the Rerun viewer")
    p.add_argument("--snapshot", metavar="DIR", help="write overlay PNGs of chosen frames")
    p.add_argument("--snapshot-frames", default="0", help="frame indices for --snapshot, from 0 (default 0; "
                                                          "'all' for every frame)")
    p.add_argument("--vehicle", default="track=1.2,wheel=0.25",
                   help="wheel geometry for the pothole report: track=M,wheel=M[,wheelbase=M][,diameter=M] "
                        "(default track=1.2,wheel=0.25)")
    p.add_argument("--quiet", action="store_true", help="no progress bar (or progress lines, where stderr is not a "
                                                        "terminal) and no compile notice")
    add_ros2_arguments(p)
    add_version(p)
    return p


# Each numeric option's range: (option, lowest, lowest allowed itself?, highest). A value outside,
# or not finite, is refused with one error naming the option before any source or model opens.
NUMERIC_RANGES = (
    ("--score-threshold", 0.0, True, 1.0),
    ("--threads", 1, True, None),
    ("--pixel-stride", 1, True, None),
    ("--max-frames", 1, True, None),
    ("--mount-frames", 1, True, None),
    ("--fps", 0.0, False, None),
    ("--video-fps", 0.0, False, None),
)


def check_options(args: argparse.Namespace) -> None:
    """Every numeric option within NUMERIC_RANGES, and the option strings that parse alone
    (--vehicle, --snapshot-frames) parsed once here, so a typo costs no model load."""
    check_ranges(args, NUMERIC_RANGES)
    parse_vehicle(args.vehicle)
    parse_resolution(args.resolution)
    if args.snapshot:
        parse_snapshot_frames(args.snapshot_frames)
    check_ros2_options(args)


def make_detector(args: argparse.Namespace):
    """The Detector the arguments name (a separate function so tests can stand in for it), with the
    post-processing built here once: the model's, with the command line's switches."""
    from .pipeline.detector import Detector
    from .pipeline.sessions import read_model_config

    model_dir = Path(args.model) if args.model else DEFAULT_MODEL_DIR
    precision = args.precision or default_precision(model_dir)
    post = post_from_args(read_model_config(model_dir, precision).post, args, args.score_threshold)
    return Detector(model_dir, precision=precision, threads=args.threads, pixel_stride=args.pixel_stride, post=post,
                    engine=args.engine)


def run(args: argparse.Namespace, stop: StopSignals | None = None) -> int:
    """One run; `stop` (installed by main) ends it on a signal, between two frames' writes."""
    stop = stop or StopSignals()  # not entered: no handlers, and deferred() only counts
    check_options(args)
    mount = parse_mount_argument(args.mount)
    session = Ros2Session(args) if needs_session(args) else None
    source = open_source(args, mount, session)
    try:
        if session is not None:
            session.follow(source)  # the ROS 2 and Foxglove outputs' stamps
        return _run(args, source, mount, stop, session)
    finally:
        close = getattr(source, "close", None)
        if close is not None:
            close()


def _run(args, source, mount, stop: StopSignals, session: Ros2Session | None = None) -> int:
    if args.kitti_out and source.kind != "dataset":
        raise AgoppError("--kitti-out needs a dataset replay (frame ids and calibs to write per frame)")
    check_snapshot_frames(args, source)
    detector = make_detector(args)
    names = detector.config.classes
    g = detector.config.grid
    # A dataset's frames are independent snapshots: no row history across them.
    tracker = RowTracker(n_frames=1) if source.kind == "dataset" else RowTracker()
    vehicle = VehicleOutputs(names, parse_vehicle(args.vehicle), tracker)
    live = source.kind == "camera"
    total = None if live or (args.loop and args.max_frames is None) else \
        min(len(source) if not args.loop else 10**9, args.max_frames or 10**9)
    frames = frames_of(source, args.loop, args.max_frames)
    if mount == AUTO:
        frames = with_auto_mount(frames, args.mount_frames)
    has_stamp = source.kind in STAMPED_KINDS
    t_start = time.perf_counter()
    n_frames = n_detections = 0
    wall_ms = []
    disconnected = stopped = sinks = None
    try:
        sinks = Sinks(args, names, session)  # in here: a stop while a FIFO waits for its reader is a stop too
        from .pipeline.backproject import kernel_is_cached

        notice_first_compile(kernel_is_cached(), args.quiet)
        detector.warm_up()
        for index, (n_pass, frame) in enumerate(progress(frames, total=total, desc="agopp-run", unit="frame",
                                                         disable=args.quiet)):
            t0 = time.perf_counter()
            det = detector.detect(frame)
            vehicle.update(det)
            # a signal here waits until every sink has this frame whole, and the frame is counted
            with stop.deferred():
                sinks.write(frame, det, SinkContext(index, time.perf_counter() - t_start, detector.last_points, names,
                                                    g, vehicle.last, n_pass, has_stamp))
                wall_ms.append((time.perf_counter() - t0) * 1e3)
                n_frames += 1
                n_detections += len(det)
    except CameraDisconnected as e:
        disconnected = e
    except RunStopped as e:
        stopped = e
    except BrokenPipeError as e:
        # the reader of --jsonl - or of a FIFO closed its end (`agopp-run --jsonl - | head`):
        # a stop like the signals', as SIGPIPE ends a shell tool (Python ignores SIGPIPE itself)
        stopped = RunStopped(signal.SIGPIPE, f"the reader of {e.filename or 'the JSON lines'} closed it")
    finally:
        if sinks is not None:
            with stop.deferred():
                sinks.close()
    print_summary(detector, n_frames, n_detections, wall_ms, detector.precision)
    if disconnected is not None:
        raise disconnected
    if stopped is not None:
        raise stopped
    return 0


def print_summary(detector, n_frames: int, n_detections: int, wall_ms: list[float], precision: str) -> None:
    if n_frames == 0:
        print("no frames processed", file=sys.stderr)
        return
    p50 = detector.timer.percentiles(50)
    p95 = detector.timer.percentiles(95)
    hz = 1e3 / float(np.median(wall_ms))
    print(f"{n_frames} frames, {n_detections} detections, {precision}, {hz:.1f} Hz (median frame incl. sinks)",
          file=sys.stderr)
    print(f"{'stage':<14}{'p50 ms':>9}{'p95 ms':>9}", file=sys.stderr)
    for k in p50:
        print(f"{k:<14}{p50[k]:>9.2f}{p95[k]:>9.2f}", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        with StopSignals() as stop:
            return run(args, stop)
    except RunStopped as e:
        print(f"stopped by {e}", file=sys.stderr)
        return e.exit_code
    except AgoppError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        # a full disk, a file-size limit, a folder we may not write: the outputs closed so far are whole
        print(f"error: {e.strerror or e} writing {e.filename or 'an output'}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # outside the main thread, where no handler could be installed
        print("interrupted", file=sys.stderr)
        return 130


def entry() -> None:
    """The agopp-run command: main(), then exit with its code; after a stop by a signal the stop
    signals are ignored while the process exits (stop_signals.ignore_stop_signals)."""
    code = main()
    if code > 128:
        ignore_stop_signals()
    sys.exit(code)


if __name__ == "__main__":
    entry()
