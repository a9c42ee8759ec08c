"""agopp-run --ros2: each frame's outputs published on ROS 2 topics over DDS.

    sink = Ros2Sink(Ros2Topics("/agopp", "base_link"), transport, store, stamps, "reliable")
    sink.write(frame, detections, context)
    sink.close()

Topics under the namespace (`/agopp` by default; the types and their fields: runtime/ros2/messages.py):

    /agopp/detections   vision_msgs/msg/Detection3DArray
    /agopp/markers      visualization_msgs/msg/MarkerArray   boxes, labels, rows, potholes
    /agopp/vehicle      std_msgs/msg/String                  JSON: rows and pothole report
    /agopp/points       sensor_msgs/msg/PointCloud2          the points the detector saw

every message stamped with the frame's sensor stamp (messages.FrameStamps), in the vehicle frame
(`--ros2-frame-id`, default base_link). The same topic names go into --ros2-bag.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from ..arrays import DepthFrame, Detections
from ..ros2.messages import DETECTIONS, MARKERS, POINT_CLOUD, VEHICLE, FrameStamps, MessageStore
from .context import SinkContext
from .overlay import class_colour


@dataclass(frozen=True)
class Ros2Topics:
    namespace: str = "/agopp"
    frame_id: str = "base_link"
    with_points: bool = True

    def names(self) -> dict[str, str]:
        """msgtype -> topic, in the order they are written."""
        ns = self.namespace.rstrip("/")
        out = {DETECTIONS: f"{ns}/detections", MARKERS: f"{ns}/markers", VEHICLE: f"{ns}/vehicle"}
        if self.with_points:
            out[POINT_CLOUD] = f"{ns}/points"
        return out


def frame_messages(store: MessageStore, topics: Ros2Topics, frame: DepthFrame, detections: Detections,
                   context: SinkContext, stamp_ns: int) -> dict[str, bytes]:
    """msgtype -> the frame's message as CDR bytes, for every topic in `topics`."""
    names, fid = context.class_names, topics.frame_id
    out = {DETECTIONS: store.serialize(store.detection_array(detections, stamp_ns, fid, names)),
           MARKERS: store.serialize(store.marker_array(detections, context.vehicle, stamp_ns, fid, names,
                                                       class_colour)),
           VEHICLE: store.serialize(store.vehicle_string(context.vehicle, frame, stamp_ns))}
    if topics.with_points:
        out[POINT_CLOUD] = store.serialize(store.point_cloud(context.points, stamp_ns, fid))
    return out


class Ros2Sink:
    """Publishes through a ros2.dds.DdsTransport; the transport is closed with the sink."""

    def __init__(self, topics: Ros2Topics, transport, store: MessageStore, stamps: FrameStamps, qos: str,
                 wait_s: float = 0.0):
        """wait_s: before the first frame, wait up to this long for a subscriber on every topic
        (a volatile topic drops what is published before its subscribers are found)."""
        self.topics = topics
        self.wait_s = wait_s
        self.transport = transport
        self.store = store
        self.stamps = stamps
        self.publishers = {msgtype: transport.publisher(topic, msgtype, qos)
                           for msgtype, topic in topics.names().items()}
        self.n_frames = 0

    def write(self, frame: DepthFrame, detections: Detections, context: SinkContext) -> None:
        if self.n_frames == 0 and self.wait_s > 0:
            deadline = time.monotonic() + self.wait_s
            while any(p.n_matched() == 0 for p in self.publishers.values()) and time.monotonic() < deadline:
                time.sleep(0.02)
        stamp_ns = self.stamps.stamp_ns(frame, context.has_stamp)
        for msgtype, cdr in frame_messages(self.store, self.topics, frame, detections, context, stamp_ns).items():
            self.publishers[msgtype].write(cdr)
        self.n_frames += 1

    def close(self) -> None:
        self.transport.close()
