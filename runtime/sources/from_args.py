"""The frames of one agopp-run: the source its arguments name (a camera, ROS 2, a bag or a replay), its
frames under --loop and --max-frames, and --mount auto's estimate put on every frame."""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import sys
from pathlib import Path

from ..errors import AgoppError
from ..model_files import SAMPLE_DIR
from ..ros2_options import Ros2Session, open_ros2_source
from .live import parse_resolution
from .mount_file import AUTO
from .replay import open_replay


def frames_of(source, loop: bool, max_frames: int | None):
    """(pass, frame) pairs: the source's frames, again from the start under --loop (pass 1, 2, ...)."""
    n = n_pass = 0
    while True:
        n_this_pass = 0
        for frame in source:
            if max_frames is not None and n >= max_frames:
                return
            yield n_pass, frame
            n += 1
            n_this_pass += 1
        if not loop or n_this_pass == 0:
            return
        n_pass += 1


def with_auto_mount(frames, n_frames: int):
    """Estimate the mount from the first n_frames of (pass, frame) pairs, print it, and give every
    frame that mount."""
    from .mount_estimate import estimate_mount

    frames = iter(frames)
    first = list(itertools.islice(frames, n_frames))
    estimate = estimate_mount([frame for _, frame in first])
    print(f"mount auto: {estimate.describe()}", file=sys.stderr)
    for n_pass, frame in itertools.chain(first, frames):
        yield n_pass, dataclasses.replace(frame, mount=estimate.mount)


def open_source(args: argparse.Namespace, mount, session: Ros2Session | None = None):
    """The source the arguments name; a camera is opened (and fails) before any model loads."""
    from ..geometry.frames import Mount

    # With --mount auto a source gets a stand-in mount: every frame's is replaced by the
    # estimate before anything uses it.
    given = Mount(1.0) if mount == AUTO else mount
    if args.camera:
        is_ros2 = args.camera == "ros2"
        for flag, bad in (("--split", args.split), ("--loop", args.loop), ("--kitti-out", args.kitti_out),
                          ("--depth-topic", args.depth_topic and not is_ros2), ("--color-topic", args.color_topic)):
            if bad:
                raise AgoppError(f"{flag} does not apply to a live camera")
        if mount is None:
            raise AgoppError("a camera has no mount of its own: give --mount height=...,pitch=...,roll=... "
                             "(or a mount file, or --mount auto)")
        if is_ros2:
            return open_ros2_source(args, session, given)
        size = parse_resolution(args.resolution)
        if args.camera == "oak":
            from .camera_oak import OakCamera

            return OakCamera.open(size, args.fps, given)
        from .camera_orbbec import OrbbecCamera

        return OrbbecCamera.open(size, args.fps, given)
    from .bag import BagReplay, is_bag

    path = SAMPLE_DIR if args.replay == "sample" else Path(args.replay)
    if path.exists() and is_bag(path):
        if args.split:
            raise AgoppError("--split applies to dataset roots only, not to a bag")
        return BagReplay.open(path, given, args.depth_topic, args.color_topic, args.rate)
    for flag, bad in (("--depth-topic", args.depth_topic), ("--color-topic", args.color_topic),
                      ("--rate recorded", args.rate == "recorded")):
        if bad:
            raise AgoppError(f"{flag} applies to bags only; {path} is not a bag")
    return open_replay(path, args.split, given)
