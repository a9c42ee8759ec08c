"""Write small ROS 1 / ROS 2 (sqlite3, mcap) bags of depth frames with rosbags' own writers.

Used by the bag and CLI tests: the bag holds sensor_msgs/Image depth (16UC1 millimetres or
32FC1 metres), a sensor_msgs/CameraInfo and optionally a bgr8 colour topic.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

DEPTH_TOPIC = "/camera/depth/image_rect_raw"
INFO_TOPIC = "/camera/depth/camera_info"
COLOR_TOPIC = "/camera/color/image_raw"


@dataclass
class BagFrame:
    depth_mm: np.ndarray  # (H, W) uint16
    stamp_ns: int
    bgr: np.ndarray | None = None  # (H, W, 3) uint8


def _typestore(ros: int):
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS1_NOETIC if ros == 1 else Stores.ROS2_HUMBLE)


def _header(ts, ros: int, stamp_ns: int, frame_id: str, seq: int):
    Header = ts.types["std_msgs/msg/Header"]
    Time = ts.types["builtin_interfaces/msg/Time"]
    stamp = Time(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)
    return Header(seq=seq, stamp=stamp, frame_id=frame_id) if ros == 1 else Header(stamp=stamp, frame_id=frame_id)


def image_msg(ts, ros: int, stamp_ns: int, seq: int, encoding: str, pixels: np.ndarray, step_pad: int = 0,
              bigendian: bool = False):
    """An Image of `pixels` (H, W[, C]) in `encoding`, rows padded by step_pad bytes."""
    Image = ts.types["sensor_msgs/msg/Image"]
    H, W = pixels.shape[:2]
    arr = pixels.astype(pixels.dtype.newbyteorder(">" if bigendian else "<"))
    rows = arr.reshape(H, -1).view(np.uint8).reshape(H, -1)
    if step_pad:
        rows = np.concatenate([rows, np.zeros((H, step_pad), np.uint8)], axis=1)
    return Image(header=_header(ts, ros, stamp_ns, "camera_depth_optical_frame", seq), height=H, width=W,
                 encoding=encoding, is_bigendian=int(bigendian), step=rows.shape[1],
                 data=np.ascontiguousarray(rows).reshape(-1))


def camera_info_msg(ts, ros: int, stamp_ns: int, width: int, height: int, fx, fy, cx, cy):
    Info = ts.types["sensor_msgs/msg/CameraInfo"]
    Roi = ts.types["sensor_msgs/msg/RegionOfInterest"]
    K = np.array([fx, 0, cx, 0, fy, cy, 0, 0, 1], dtype=np.float64)
    R = np.eye(3).reshape(-1)
    P = np.array([fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1, 0], dtype=np.float64)
    roi = Roi(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    fields = dict(header=_header(ts, ros, stamp_ns, "camera_depth_optical_frame", 0), height=height, width=width,
                  distortion_model="plumb_bob", binning_x=0, binning_y=0, roi=roi)
    if ros == 1:
        return Info(D=np.zeros(5), K=K, R=R, P=P, **fields)
    return Info(d=np.zeros(5), k=K, r=R, p=P, **fields)


def write_bag(path: Path, kind: str, frames: list[BagFrame], intrinsics, encoding: str = "16UC1",
              depth_msgs=None, info_size: tuple[int, int] | None = None) -> Path:
    """kind: 'ros1' (path ends .bag), 'sqlite3' or 'mcap' (path is the bag folder).
    `depth_msgs` replaces the depth messages (for malformed-message tests); `info_size` the
    CameraInfo's (width, height), default the first frame's ((0, 0): a driver that leaves it out)."""
    ros = 1 if kind == "ros1" else 2
    ts = _typestore(ros)
    H, W = frames[0].depth_mm.shape
    if info_size is not None:
        W, H = info_size
    if ros == 1:
        from rosbags.rosbag1 import Writer

        writer = Writer(path)
        serialize = ts.serialize_ros1
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        plugin = StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3
        writer = Writer(path, version=9, storage_plugin=plugin)
        serialize = ts.serialize_cdr
    with writer:
        image_type = "sensor_msgs/msg/Image"
        info_type = "sensor_msgs/msg/CameraInfo"
        c_depth = writer.add_connection(DEPTH_TOPIC, image_type, typestore=ts)
        c_info = writer.add_connection(INFO_TOPIC, info_type, typestore=ts)
        c_color = writer.add_connection(COLOR_TOPIC, image_type, typestore=ts) if frames[0].bgr is not None else None
        i = intrinsics
        for n, f in enumerate(frames):
            writer.write(c_info, f.stamp_ns, serialize(camera_info_msg(ts, ros, f.stamp_ns, W, H, i.fx, i.fy, i.cx, i.cy),
                                                       info_type))
            if depth_msgs is not None:
                msg = depth_msgs[n]
            elif encoding == "32FC1":
                metres = np.where(f.depth_mm > 0, f.depth_mm.astype(np.float32) / np.float32(1000), np.nan)
                msg = image_msg(ts, ros, f.stamp_ns, n, "32FC1", metres.astype(np.float32))
            else:
                msg = image_msg(ts, ros, f.stamp_ns, n, encoding, f.depth_mm)
            writer.write(c_depth, f.stamp_ns, serialize(msg, image_type))
            if c_color is not None:
                # colour stamped 3 ms after its depth frame, written after it: the nearest is still its own
                t = f.stamp_ns + 3_000_000
                writer.write(c_color, t, serialize(image_msg(ts, ros, t, n, "bgr8", f.bgr), image_type))
    return path
