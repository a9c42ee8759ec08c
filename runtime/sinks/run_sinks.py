"""The outputs of one agopp-run: every sink its arguments name, opened together and closed together
(each written the same way, runtime/sinks/context.py), and the --snapshot-frames checks."""

from __future__ import annotations

import argparse
import contextlib

from ..errors import AgoppError
from ..ros2_options import Ros2Session, ros2_sinks
from .context import SinkContext
from .jsonl import JsonlSink
from .kitti import KittiSink

DEFAULT_VIDEO_FPS = 10.0  # for replays, whose frames carry no rate


def parse_snapshot_frames(text: str) -> set[int] | None:
    if text.strip().lower() == "all":
        return None
    try:
        indices = {int(t) for t in text.split(",") if t.strip()}
    except ValueError:
        raise AgoppError(f"--snapshot-frames {text!r}: expected frame indices like 0,10,20 or 'all'") from None
    if not indices or min(indices) < 0:
        raise AgoppError(f"--snapshot-frames {text!r}: expected frame indices >= 0")
    return indices


def check_snapshot_frames(args: argparse.Namespace, source) -> None:
    """--snapshot-frames past the run's last frame would write nothing without a word: refused where
    the run's length is known (a replay without --loop, or with --max-frames)."""
    if not args.snapshot:
        return
    indices = parse_snapshot_frames(args.snapshot_frames)
    n = args.max_frames if args.loop or source.kind == "camera" else \
        min(len(source), args.max_frames or len(source))
    if indices is not None and n is not None and max(indices) >= n:
        raise AgoppError(f"--snapshot-frames {args.snapshot_frames!r}: frame {max(indices)} is past the run's last "
                         f"frame ({n} frames, from 0)")


class Sinks:
    """Every output of a run, each written the same way (runtime/sinks/context.py); close() closes
    each, even when one of them fails."""

    def __init__(self, args: argparse.Namespace, class_names, session: Ros2Session | None = None):
        self.items = []
        try:
            self._open(args, class_names, session)
        except BaseException:  # a sink refused, or a stop while a FIFO waits for its reader
            with contextlib.suppress(Exception):
                self.close()  # those opened so far; the first error is the one to report
            raise

    def _open(self, args: argparse.Namespace, class_names, session: Ros2Session | None) -> None:
        if args.kitti_out:
            self.items.append(KittiSink(args.kitti_out))
        if args.record:
            from .record import RecordSink

            self.items.append(RecordSink(args.record))
        if args.video or args.snapshot:
            from .overlay import OverlaySink, SnapshotFolder, VideoFile

            fps = args.video_fps if args.video_fps is not None else (args.fps if args.camera else DEFAULT_VIDEO_FPS)
            indices = parse_snapshot_frames(args.snapshot_frames) if args.snapshot else None
            video = VideoFile(args.video, fps) if args.video else None
            snapshots = SnapshotFolder(args.snapshot, indices) if args.snapshot else None
            self.items.append(OverlaySink(video, snapshots))
        if args.rerun:
            from .rerun import RerunSink

            self.items.append(RerunSink(args.rerun, class_names))
        self.items.extend(ros2_sinks(args, session, class_names))
        if args.jsonl:  # made last (written first): a sink refused above leaves no JSON lines file
            self.items.insert(0, JsonlSink(args.jsonl))

    def write(self, frame, detections, context: SinkContext) -> None:
        for sink in self.items:
            sink.write(frame, detections, context)

    def close(self) -> None:
        first_error = None
        for sink in self.items:
            try:
                sink.close()
            except Exception as e:  # close the others first, then report
                first_error = first_error or e
        if first_error is not None:
            raise first_error
