"""A live ROS 2 depth camera: subscribe to its depth Image and CameraInfo over DDS (no ROS install).

    source = Ros2Source.open(transport, store, "/camera/depth/image_raw", mount)   # info: the sibling camera_info
    for frame in source: ...                                                      # DepthFrame, until stopped
    source.close()

- Depth: `sensor_msgs/Image` in 16UC1 / mono16 millimetres or 32FC1 metres, decoded as the bag
  source decodes it (sources/bag.py: 32FC1 NaN, inf, <= 0 and over 65.535 m -> 0).
- Intrinsics: the `sensor_msgs/CameraInfo` topic (default: the depth topic's sibling
  `camera_info`, as a ROS camera driver names it). Stamps are matched as the bag source
  matches them, in arrival order: an image takes the info with its own header stamp when one
  has come, else the latest info stamped at or before it (the earliest, when all are later) once
  a later info shows none of its own is coming; an image waits for its info (up to MAX_PENDING images; no info at all within
  INFO_TIMEOUT_S is an error naming the topic).
- Frames: id = the image's index on its topic (six digits); stamp_s = its header stamp relative
  to the first image, whose stamp is `stamp0_ns`, so outputs carry the input's stamps exactly
  (ros2.messages.FrameStamps).
- QoS: sensor data (best effort) by default, what camera drivers publish with; `reliable` as an
  option. The topics are subscribed when the run asks for its first frame (the model loaded and
  warmed up), so no stale images queue up meanwhile. `idle_s` > 0 ends the source (normally) once no image has come for that long, as when
  `ros2 bag play` ends; 0 waits for ever (Ctrl-C ends the run, every output whole).
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass
from typing import Iterator

from ..arrays import DepthFrame
from ..errors import AgoppError, DataError
from ..geometry.frames import Intrinsics, Mount, depth_size_misfit
from ..ros2.dds import SENSOR_DATA
from ..ros2.messages import CAMERA_INFO, IMAGE
from .bag import DEPTH_SCALE_M, depth_mm_from_image, header_stamp_ns, intrinsics_from_camera_info

MAX_PENDING = 4  # images held for their CameraInfo; the oldest then takes the latest info there is
N_RECENT_INFO = 16  # CameraInfo messages kept to find an image's own
INFO_TIMEOUT_S = 5.0
POLL_S = 0.1


def info_topic_for(depth_topic: str) -> str:
    """`/camera/depth/image_raw` -> `/camera/depth/camera_info` (image_transport's convention)."""
    return depth_topic.rsplit("/", 1)[0] + "/camera_info"


@dataclass
class PendingImage:
    index: int
    stamp_ns: int
    msg: object


class Ros2Source:
    kind = "camera"  # live: no length, the sensor's stamps

    def __init__(self, transport, store, depth_topic: str, info_topic: str, mount: Mount, qos: str = SENSOR_DATA,
                 idle_s: float = 0.0):
        if mount is None:
            raise AgoppError("a ROS 2 camera has no mount of its own: give --mount height=...,pitch=...,roll=... "
                             "(or a mount file, or --mount auto)")
        self.transport = transport
        self.store = store
        self.depth_topic = depth_topic
        self.info_topic = info_topic
        self.mount = mount
        self.idle_s = float(idle_s)
        self.qos = qos
        self.depth_sub = self.info_sub = None  # subscribed when the frames are first asked for
        self.stamp0_ns: int | None = None
        self.n_images = 0

    @classmethod
    def open(cls, transport, store, depth_topic: str, mount: Mount, info_topic: str | None = None,
             qos: str = SENSOR_DATA, idle_s: float = 0.0) -> "Ros2Source":
        return cls(transport, store, depth_topic, info_topic or info_topic_for(depth_topic), mount, qos, idle_s)

    def __iter__(self) -> Iterator[DepthFrame]:
        # Subscribed here, after the model has loaded and warmed up: images from before would be stale,
        # and a publisher that waits for its subscriber starts when this run can keep up.
        if self.depth_sub is None:
            self.depth_sub = self.transport.subscriber(self.depth_topic, IMAGE, self.qos)
            self.info_sub = self.transport.subscriber(self.info_topic, CAMERA_INFO, self.qos)
        infos: deque[tuple[int, tuple[Intrinsics, int, int]]] = deque(maxlen=N_RECENT_INFO)
        pending: deque[PendingImage] = deque()
        n_infos = 0
        last_image_t = time.monotonic()
        first_image_t = None
        while True:
            self.transport.wait([self.depth_sub, self.info_sub], POLL_S)
            for cdr in self.info_sub.take():
                where = f"topic {self.info_topic} message {n_infos}"
                msg = self._decode(cdr, CAMERA_INFO, where)
                infos.append((header_stamp_ns(msg), intrinsics_from_camera_info(msg, where, self.info_topic)))
                n_infos += 1
            for cdr in self.depth_sub.take():
                where = f"topic {self.depth_topic} message {self.n_images}"
                msg = self._decode(cdr, IMAGE, where)
                pending.append(PendingImage(self.n_images, header_stamp_ns(msg), msg))
                self.n_images += 1
                last_image_t = time.monotonic()
                first_image_t = first_image_t or last_image_t
            while pending:
                info = self.info_for(pending[0], infos, len(pending))
                if info is None:
                    break
                yield self._frame(pending.popleft(), info)
            now = time.monotonic()
            if pending and not infos and now - first_image_t > INFO_TIMEOUT_S:
                raise AgoppError(f"no CameraInfo on {self.info_topic} in {INFO_TIMEOUT_S:g} s while {self.n_images} "
                                 f"images came on {self.depth_topic}; name its topic with --info-topic")
            if self.idle_s > 0 and not pending and now - last_image_t > self.idle_s:
                return

    @staticmethod
    def info_for(p: PendingImage, infos, n_pending: int):
        """The CameraInfo for image p, or None while it may still come (module docstring)."""
        if not infos:
            return None
        for stamp, info in reversed(infos):
            if stamp == p.stamp_ns:
                return info
        if infos[-1][0] > p.stamp_ns or n_pending > MAX_PENDING:
            before = [info for stamp, info in infos if stamp <= p.stamp_ns]
            return before[-1] if before else infos[0][1]  # all came after it: the nearest
        return None

    def _decode(self, cdr: bytes, msgtype: str, where: str):
        try:
            return self.store.deserialize(cdr, msgtype)
        except Exception as e:  # a publisher of another type under the same name
            raise DataError(where, f"cannot decode {msgtype} ({e})") from None

    def _frame(self, p: PendingImage, info: tuple[Intrinsics, int, int]) -> DepthFrame:
        where = f"topic {self.depth_topic} message {p.index}"
        depth = depth_mm_from_image(p.msg, where, self.depth_topic)
        intrinsics, w, h = info
        # CameraInfo's width and height are 0 when the driver left them out
        misfit = depth_size_misfit(intrinsics, depth.shape[1], depth.shape[0], (w, h) if w and h else None,
                                   "its CameraInfo")
        if misfit:
            raise DataError(self.depth_topic, f"{where}: {misfit}")
        if self.stamp0_ns is None:
            self.stamp0_ns = p.stamp_ns
        return DepthFrame(depth, DEPTH_SCALE_M, intrinsics, self.mount, None, f"{p.index:06d}",
                          (p.stamp_ns - self.stamp0_ns) * 1e-9)

    def close(self) -> None:
        self.transport.close()
