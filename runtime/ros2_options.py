"""agopp-run's ROS 2 and Foxglove options: added to its parser, checked before anything opens, and
turned into the ROS 2 source and the sinks (runtime/cli.py calls the four functions below).

    --camera ros2 --depth-topic T [--info-topic T] [--ros2-input-qos sensor|reliable] [--ros2-idle S]
    --ros2 [--ros2-wait S]   --ros2-bag DIR [--ros2-bag-points]
    [--ros2-namespace /agopp] [--ros2-frame-id base_link] [--ros2-domain N]
    [--ros2-qos reliable|sensor]
    --foxglove [HOST:]PORT   --foxglove-mcap FILE

The extras are checked with the options: a missing one is one `error:` line naming
`pip install 'agopp[ros2]'` or `'agopp[foxglove]'`, before a model loads or any output is made.
"""

from __future__ import annotations

import argparse
import os
import sys

from .console import check_ranges
from .errors import AgoppError

RANGES = (
    ("--ros2-wait", 0.0, True, None),
    ("--ros2-idle", 0.0, True, None),
)
EPILOG = """ROS 2 and Foxglove (docs/ros2.md; extras agopp[ros2], agopp[foxglove]):
  --ros2-domain within 0..232 (default $ROS_DOMAIN_ID, else 0); --ros2-wait, --ros2-idle >= 0;
  topic names and --ros2-namespace fully qualified (/a/b); --foxglove PORT within 0..65535
  (0: any free port, printed); --ros2-bag DIR must not exist."""


def add_ros2_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("ROS 2 and Foxglove (docs/ros2.md)")
    g.add_argument("--info-topic", help="--camera ros2: the CameraInfo topic (default: the depth topic's sibling "
                                        "camera_info)")
    g.add_argument("--ros2-input-qos", choices=("sensor", "reliable"), default=None,
                   help="--camera ros2: QoS of the subscriptions (default sensor: best effort, as drivers publish)")
    g.add_argument("--ros2-idle", type=float, default=None, metavar="S",
                   help="--camera ros2: end the run once no image has come for S seconds (default: wait for ever)")
    g.add_argument("--ros2", action="store_true", help="publish detections, markers, the vehicle report and the "
                                                       "cloud on ROS 2 topics (DDS)")
    g.add_argument("--ros2-wait", type=float, default=None, metavar="S",
                   help="--ros2: wait up to S seconds for a subscriber on every topic before the first frame")
    g.add_argument("--ros2-bag", metavar="DIR", help="write the ROS 2 topics as a rosbag2 (MCAP) into the new folder DIR")
    g.add_argument("--ros2-bag-points", action="store_true", help="--ros2-bag: record the cloud too")
    g.add_argument("--ros2-namespace", default=None, metavar="NS", help="the topics' namespace (default /agopp)")
    g.add_argument("--ros2-frame-id", default=None, metavar="ID", help="header frame_id of the outputs, the vehicle frame "
                                                         "(default base_link)")
    g.add_argument("--ros2-domain", type=int, default=None, metavar="N", help="ROS domain id (default $ROS_DOMAIN_ID, else 0)")
    g.add_argument("--ros2-qos", choices=("reliable", "sensor"), default=None,
                   help="--ros2: QoS of the publishers (default reliable)")
    g.add_argument("--foxglove", metavar="[HOST:]PORT", help="serve the live view to the Foxglove app "
                                                             "(ws://HOST:PORT; HOST default 127.0.0.1)")
    g.add_argument("--foxglove-mcap", metavar="FILE", help="record the Foxglove channels as an MCAP file")


def domain_id(args: argparse.Namespace) -> int:
    if args.ros2_domain is not None:
        return args.ros2_domain
    env = os.environ.get("ROS_DOMAIN_ID", "").strip()
    if not env:
        return 0
    if not env.isdigit():
        raise AgoppError(f"ROS_DOMAIN_ID={env!r}: expected a number within 0..232")
    return int(env)


def uses_dds(args: argparse.Namespace) -> bool:
    return bool(args.ros2 or args.camera == "ros2")


def check_ros2_options(args: argparse.Namespace) -> None:
    """Ranges, names and extras, before anything opens (module docstring)."""
    from .ros2.dds import MAX_DOMAIN_ID, check_topic_name

    check_ranges(args, RANGES)
    is_ros2_camera = args.camera == "ros2"
    has_ros2_out = bool(args.ros2 or args.ros2_bag)
    for flag, value, needs, what in (
            ("--info-topic", args.info_topic, is_ros2_camera, "--camera ros2"),
            ("--ros2-input-qos", args.ros2_input_qos, is_ros2_camera, "--camera ros2"),
            ("--ros2-idle", args.ros2_idle, is_ros2_camera, "--camera ros2"),
            ("--ros2-wait", args.ros2_wait, args.ros2, "--ros2"),
            ("--ros2-qos", args.ros2_qos, args.ros2, "--ros2"),
            ("--ros2-bag-points", args.ros2_bag_points, args.ros2_bag, "--ros2-bag"),
            ("--ros2-namespace", args.ros2_namespace, has_ros2_out, "--ros2 or --ros2-bag"),
            ("--ros2-domain", args.ros2_domain, uses_dds(args), "--ros2 or --camera ros2")):
        if value not in (None, False) and not needs:
            raise AgoppError(f"{flag} applies to {what} only")
    if is_ros2_camera:
        if not args.depth_topic:
            raise AgoppError("--camera ros2 needs --depth-topic, the depth Image topic (like /camera/depth/image_raw)")
        check_topic_name(args.depth_topic, "--depth-topic")
        if args.info_topic:
            check_topic_name(args.info_topic, "--info-topic")
        if args.color_topic:
            raise AgoppError("--color-topic does not apply to --camera ros2 (depth only)")
    if args.ros2_namespace is not None:
        check_topic_name(args.ros2_namespace, "--ros2-namespace")
    if args.ros2_frame_id is not None and not args.ros2_frame_id.strip():
        raise AgoppError("--ros2-frame-id must not be empty")
    if uses_dds(args):
        d = domain_id(args)
        if not 0 <= d <= MAX_DOMAIN_ID:
            raise AgoppError(f"--ros2-domain must be within [0, {MAX_DOMAIN_ID}], got {d}")
    if args.ros2_bag:
        from .sinks.ros2_bag import check_bag_path, import_rosbag2_writer

        check_bag_path(args.ros2_bag)
        import_rosbag2_writer()
    if args.foxglove or args.foxglove_mcap:
        from .sinks.foxglove import import_foxglove, parse_host_port

        if args.foxglove:
            parse_host_port(args.foxglove)
        import_foxglove()
    if has_ros2_out or is_ros2_camera:
        from .ros2.messages import import_rosbags_typesys

        import_rosbags_typesys()
    if uses_dds(args):
        from .ros2.dds import import_cyclonedds

        import_cyclonedds()


class Ros2Session:
    """What the ROS 2 source and the ROS 2 and Foxglove sinks of one run share: the frame stamps,
    the type store and one DDS participant (each made when first used)."""

    def __init__(self, args: argparse.Namespace):
        from .ros2.messages import FrameStamps

        self.args = args
        self.stamps = FrameStamps()
        self._store = None
        self._transport = None

    def follow(self, source) -> None:
        """Stamp the outputs from this source's stamps (ros2.messages.FrameStamps): a bag's
        frames get their own header stamps back, so its outputs play in step with it."""
        self.stamps.source = source
        if source.kind == "bag":
            self.stamps.origin_ns = bag_first_stamp_ns(source)

    @property
    def store(self):
        if self._store is None:
            from .ros2.messages import MessageStore

            self._store = MessageStore()
        return self._store

    @property
    def transport(self):
        if self._transport is None:
            from .ros2.dds import DdsTransport

            self._transport = DdsTransport(domain_id(self.args), self.store)
        return self._transport


def needs_session(args: argparse.Namespace) -> bool:
    return bool(args.ros2 or args.ros2_bag or args.camera == "ros2" or args.foxglove or args.foxglove_mcap)


def bag_first_stamp_ns(source) -> int:
    """The header stamp of a BagReplay's first depth message: the origin of its frames' stamp_s."""
    from .sources.bag import header_stamp_ns, import_anyreader

    AnyReader, typestore = import_anyreader()
    with AnyReader([source.path], default_typestore=typestore) as reader:
        conns = [c for c in reader.connections if c.topic == source.depth_topic]
        for conn, _, raw in reader.messages(connections=conns):
            return header_stamp_ns(reader.deserialize(raw, conn.msgtype))
    raise AgoppError(f"{source.path}: depth topic {source.depth_topic} has no messages")


def open_ros2_source(args: argparse.Namespace, session: Ros2Session, mount):
    from .sources.ros2 import Ros2Source

    return Ros2Source.open(session.transport, session.store, args.depth_topic, mount, args.info_topic,
                           args.ros2_input_qos or "sensor", args.ros2_idle or 0.0)


def ros2_sinks(args: argparse.Namespace, session: Ros2Session | None, class_names) -> list:
    """The sinks of --foxglove / --foxglove-mcap, --ros2 and --ros2-bag, in that order: the server,
    whose port may be taken, before anything that makes a file."""
    if session is None and needs_session(args):  # a caller that opened no ROS 2 source
        session = Ros2Session(args)
    out = []
    try:
        if args.foxglove or args.foxglove_mcap:
            from .sinks.foxglove import FoxgloveSink, parse_host_port

            server = parse_host_port(args.foxglove) if args.foxglove else None
            sink = FoxgloveSink(server, args.foxglove_mcap, class_names, session.stamps, args.ros2_frame_id or "base_link")
            out.append(sink)
            if server is not None:
                print(f"foxglove: ws://{server[0]}:{sink.port}", file=sys.stderr)
        if args.ros2 or args.ros2_bag:
            from .sinks.ros2 import Ros2Topics

            namespace = args.ros2_namespace or "/agopp"
            frame_id = args.ros2_frame_id or "base_link"
        if args.ros2:
            from .sinks.ros2 import Ros2Sink

            out.append(Ros2Sink(Ros2Topics(namespace, frame_id), session.transport, session.store, session.stamps,
                                args.ros2_qos or "reliable", args.ros2_wait or 0.0))
        if args.ros2_bag:
            from .sinks.ros2_bag import Ros2BagSink

            out.append(Ros2BagSink(args.ros2_bag, Ros2Topics(namespace, frame_id, args.ros2_bag_points),
                                   session.store, session.stamps))
    except BaseException:
        for sink in out:
            sink.close()
        raise
    return out
