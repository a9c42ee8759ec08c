"""agopp-run --ros2-bag DIR: the run's ROS 2 topics as a rosbag2 (MCAP storage) that `ros2 bag play` reads.

    sink = Ros2BagSink("run_detections", Ros2Topics(with_points=False), store, stamps)
    sink.write(frame, detections, context)
    sink.close()             # metadata.yaml written, then the folder renamed onto DIR

The topics and messages are --ros2's (runtime/sinks/ros2.py), one message a topic per frame, each
logged at its header stamp, so the bag plays back in step with the camera's own bag. The cloud
(/agopp/points) only with --ros2-bag-points: it is 16 bytes a point, the rest under 10 kB a frame.
Rosbag2 format version 8 (Jazzy, Kilted), with each type's message definition and RIHS01 hash.

The bag is written as DIR inside a hidden folder beside it (`.DIR.partial/DIR`; the storage file
takes the bag's name) and moved onto DIR when closed, so DIR is either absent or a whole bag; DIR must not exist when the run starts, as with `ros2 bag record`.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

from ..arrays import DepthFrame, Detections
from ..errors import AgoppError
from ..ros2.messages import FrameStamps, MessageStore
from .context import SinkContext
from .ros2 import Ros2Topics, frame_messages

BAG_VERSION = 8


def import_rosbag2_writer():
    try:
        from rosbags.rosbag2 import StoragePlugin, Writer
    except ImportError:
        raise AgoppError("--ros2-bag needs the rosbags package, which is not installed: "
                         "pip install 'agopp[ros2]'") from None
    return Writer, StoragePlugin


def check_bag_path(path: str | Path) -> Path:
    path = Path(path)
    if path.exists():
        raise AgoppError(f"--ros2-bag {path}: exists already; a rosbag2 is written into a new folder")
    return path


class Ros2BagSink:
    def __init__(self, path: str | Path, topics: Ros2Topics, store: MessageStore, stamps: FrameStamps):
        Writer, StoragePlugin = import_rosbag2_writer()
        self.path = check_bag_path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.partial_root = self.path.with_name(f".{self.path.name}.partial")
        if self.partial_root.exists():  # left by a run that was killed: never a bag anyone reads
            shutil.rmtree(self.partial_root)
        self.partial_root.mkdir()
        self.partial_path = self.partial_root / self.path.name
        self.topics = topics
        self.store = store
        self.stamps = stamps
        self.writer = Writer(self.partial_path, version=BAG_VERSION, storage_plugin=StoragePlugin.MCAP)
        self.writer.open()
        self.connections = {}
        for msgtype, topic in topics.names().items():
            self.connections[msgtype] = self.writer.add_connection(
                topic, msgtype, typestore=store.store)
        self.n_frames = 0
        self._closed = False

    def write(self, frame: DepthFrame, detections: Detections, context: SinkContext) -> None:
        stamp_ns = self.stamps.stamp_ns(frame, context.has_stamp)
        for msgtype, cdr in frame_messages(self.store, self.topics, frame, detections, context, stamp_ns).items():
            self.writer.write(self.connections[msgtype], stamp_ns, cdr)
        self.n_frames += 1

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self.writer.close()
        os.replace(self.partial_path, self.path)
        self.partial_root.rmdir()
