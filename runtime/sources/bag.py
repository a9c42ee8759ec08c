"""Replay ROS bags (ROS 1 `.bag`, ROS 2 sqlite3 `.db3` and mcap) through rosbags, no ROS needed.

    source = BagReplay.open("run.bag", mount)                 # topics found by their encodings
    source = BagReplay.open("run_ros2/", mount, depth_topic="/camera/depth/image_raw",
                            color_topic="/camera/color/image_raw", rate="recorded")

- Depth: a `sensor_msgs/Image` topic in 16UC1 (or mono16) millimetres, or 32FC1 metres; found
  as the one Image topic with such an encoding unless `depth_topic` names it. 32FC1 becomes
  uint16 millimetres (NaN, inf, <= 0 and over 65.535 m -> 0, no measurement).
- Intrinsics: the depth topic's `sensor_msgs/CameraInfo` (its sibling `camera_info` topic, or
  the bag's only CameraInfo topic); ROS 1 names the matrix `K`, ROS 2 `k`. The latest info
  message before a frame applies to it.
- Colour (optional, `color_topic`): registered to the depth (same size), bgr8 / rgb8 / bgra8 /
  rgba8 / mono8, matched to each depth frame by nearest header stamp.
- `rate="recorded"` sleeps to the header stamps; `"full"` runs flat out.
- A bag holds no mount: the caller gives one.

Frame ids are the depth message's index in its topic (six digits); stamps are header stamps
relative to the first depth frame. rosbags is imported only in this module.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import numpy as np

from ..arrays import DepthFrame
from ..errors import AgoppError, DataError
from ..geometry.frames import Intrinsics, Mount, depth_size_misfit

IMAGE = "sensor_msgs/msg/Image"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
DEPTH_ENCODINGS = ("16UC1", "mono16", "32FC1")
COLOUR_ENCODINGS = {"bgr8": 3, "rgb8": 3, "bgra8": 4, "rgba8": 4, "mono8": 1}
MAX_DEPTH_MM = 65535  # the largest millimetre count a uint16 holds: 65.535 m
DEPTH_SCALE_M = 0.001
N_RECENT_COLOUR = 4  # colour frames kept to find each depth frame's nearest


def import_anyreader():
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise AgoppError("replaying a ROS bag needs the rosbags package, which is not installed: "
                         "pip install 'agopp[bag]'") from None
    return AnyReader, get_typestore(Stores.ROS2_HUMBLE)


def is_bag(path: Path) -> bool:
    """A ROS 1 .bag file, a ROS 2 bag folder (metadata.yaml), or a bare .db3 / .mcap file."""
    if path.is_file():
        return path.suffix in (".bag", ".db3", ".mcap")
    return path.is_dir() and (path / "metadata.yaml").is_file()


def header_stamp_ns(msg) -> int:
    """Integer nanoseconds: a float of seconds since 1970 keeps only about 0.2 us."""
    s = msg.header.stamp
    return int(s.sec) * 1_000_000_000 + int(s.nanosec)


def image_rows(msg, bytes_per_pixel: int, where: str, bag: Path) -> np.ndarray:
    """An Image's data as (height, width * bytes_per_pixel) uint8 rows, step and size checked."""
    w, h, step = int(msg.width), int(msg.height), int(msg.step)
    data = np.frombuffer(msg.data, dtype=np.uint8)
    if w <= 0 or h <= 0:
        raise DataError(bag, f"{where}: image of {w}x{h} pixels")
    if step < w * bytes_per_pixel:
        raise DataError(bag, f"{where}: step {step} is less than width {w} x {bytes_per_pixel} bytes")
    if data.size != step * h:
        raise DataError(bag, f"{where}: {data.size} data bytes, step {step} x height {h} = {step * h}")
    return data.reshape(h, step)[:, : w * bytes_per_pixel]


def depth_mm_from_image(msg, where: str, bag: Path) -> np.ndarray:
    """A 16UC1 / mono16 (mm) or 32FC1 (m) Image -> (H, W) uint16 millimetres, 0 = none."""
    enc = msg.encoding
    if enc not in DEPTH_ENCODINGS:
        raise DataError(bag, f"{where}: depth encoding {enc!r}; expected one of {', '.join(DEPTH_ENCODINGS)}")
    order = ">" if msg.is_bigendian else "<"
    if enc == "32FC1":
        rows = image_rows(msg, 4, where, bag)
        metres = np.ascontiguousarray(rows).view(f"{order}f4").astype(np.float64)
        finite = np.isfinite(metres)
        mm = np.rint(np.where(finite, metres, 0.0) * 1000.0)
        # Judged after rounding: float32 65.535 is 65.5350037, and still 65535 mm.
        valid = finite & (metres > 0) & (mm <= MAX_DEPTH_MM)
        return np.where(valid, mm, 0).astype(np.uint16)
    rows = image_rows(msg, 2, where, bag)
    return np.ascontiguousarray(rows).view(f"{order}u2").astype(np.uint16)


def bgr_from_image(msg, where: str, bag: Path) -> np.ndarray:
    """A colour Image -> (H, W, 3) uint8 BGR."""
    enc = msg.encoding
    if enc not in COLOUR_ENCODINGS:
        raise DataError(bag, f"{where}: colour encoding {enc!r}; expected one of {', '.join(COLOUR_ENCODINGS)}")
    c = COLOUR_ENCODINGS[enc]
    px = np.ascontiguousarray(image_rows(msg, c, where, bag)).reshape(int(msg.height), int(msg.width), c)
    if enc == "mono8":
        return np.repeat(px, 3, axis=2)
    bgr = px[:, :, :3] if enc.startswith("bgr") else px[:, :, 2::-1]
    return np.ascontiguousarray(bgr)


def intrinsics_from_camera_info(msg, where: str, bag: Path) -> tuple[Intrinsics, int, int]:
    """CameraInfo -> (intrinsics, width, height). ROS 1 calls the matrix K, ROS 2 k."""
    K = getattr(msg, "k", None)
    if K is None:
        K = getattr(msg, "K", None)
    K = np.asarray(K, dtype=np.float64).reshape(-1)
    if K.size != 9:
        raise DataError(bag, f"{where}: camera matrix has {K.size} numbers, expected 9")
    try:
        intr = Intrinsics(float(K[0]), float(K[4]), float(K[2]), float(K[5])).validate(where)
    except AgoppError as e:
        raise DataError(bag, str(e)) from None
    return intr, int(msg.width), int(msg.height)


@dataclass
class _Pending:
    index: int
    stamp_ns: int
    depth: np.ndarray
    intrinsics: Intrinsics


@dataclass
class BagReplay:
    path: Path
    depth_topic: str
    info_topic: str
    color_topic: str | None
    mount: Mount
    rate: str
    n_frames: int
    _first_info: tuple[Intrinsics, int, int] = field(repr=False, default=None)

    kind = "bag"

    @classmethod
    def open(cls, path: str | Path, mount: Mount | None, depth_topic: str | None = None,
             color_topic: str | None = None, rate: str = "full") -> "BagReplay":
        path = Path(path)
        if mount is None:
            raise AgoppError(f"{path}: a bag holds no camera mount: give --mount height=...,pitch=...,roll=... "
                             f"(or --mount auto)")
        if rate not in ("recorded", "full"):
            raise AgoppError(f"rate {rate!r}: expected 'recorded' or 'full'")
        AnyReader, typestore = import_anyreader()
        with _open_reader(AnyReader, typestore, path) as reader:
            topics = {name: info.msgtype for name, info in reader.topics.items()}
            depth_topic = depth_topic or _find_depth_topic(reader, topics, path)
            _require_topic(topics, depth_topic, IMAGE, path, "--depth-topic")
            if color_topic is not None:
                _require_topic(topics, color_topic, IMAGE, path, "--color-topic")
            info_topic = _find_info_topic(topics, depth_topic, path)
            n_frames = reader.topics[depth_topic].msgcount
            first_info = _first_camera_info(reader, info_topic, path)
        if n_frames == 0:
            raise AgoppError(f"{path}: depth topic {depth_topic} has no messages")
        return cls(path, depth_topic, info_topic, color_topic, mount, rate, n_frames, first_info)

    @property
    def intrinsics(self) -> Intrinsics:
        return self._first_info[0]

    def __len__(self) -> int:
        return self.n_frames

    def __iter__(self) -> Iterator[DepthFrame]:
        frames = self._frames()
        if self.rate == "full":
            yield from frames
            return
        wall0 = None
        for frame in frames:
            if wall0 is None:
                wall0 = time.monotonic() - frame.stamp_s
            wait = wall0 + frame.stamp_s - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            yield frame

    def _frames(self) -> Iterator[DepthFrame]:
        AnyReader, typestore = import_anyreader()
        info = self._first_info
        recent = deque(maxlen=N_RECENT_COLOUR)  # (stamp_ns, bgr)
        pending: deque[_Pending] = deque()
        counts = {self.depth_topic: 0, self.color_topic: 0, self.info_topic: 0}
        stamp0 = None
        with _open_reader(AnyReader, typestore, self.path) as reader:
            wanted = {self.depth_topic, self.info_topic} | ({self.color_topic} if self.color_topic else set())
            conns = [c for c in reader.connections if c.topic in wanted]
            for conn, _, raw in reader.messages(connections=conns):
                i = counts[conn.topic]
                counts[conn.topic] += 1
                where = f"topic {conn.topic} message {i}"
                msg = _deserialize(reader, raw, conn.msgtype, where, self.path)
                if conn.topic == self.info_topic:
                    info = intrinsics_from_camera_info(msg, where, self.path)
                    continue
                if conn.topic == self.depth_topic:
                    depth = depth_mm_from_image(msg, where, self.path)
                    _check_info_size(depth, info, where, self.path)
                    pending.append(_Pending(i, header_stamp_ns(msg), depth, info[0]))
                else:
                    recent.append((header_stamp_ns(msg), bgr_from_image(msg, where, self.path)))
                # A depth frame is settled once a colour frame at or after its stamp has come
                # (its nearest colour is then among the recent ones), or at once without colour.
                while pending and (self.color_topic is None or (recent and recent[-1][0] >= pending[0].stamp_ns)):
                    p = pending.popleft()
                    stamp0 = p.stamp_ns if stamp0 is None else stamp0
                    yield self._frame(p, recent, stamp0)
        while pending:
            p = pending.popleft()
            stamp0 = p.stamp_ns if stamp0 is None else stamp0
            yield self._frame(p, recent, stamp0)

    def _frame(self, p: _Pending, recent: deque, stamp0_ns: int) -> DepthFrame:
        image = None
        if recent:
            _, image = min(recent, key=lambda sc: abs(sc[0] - p.stamp_ns))
            if image.shape[:2] != p.depth.shape:
                raise DataError(self.path, f"topic {self.color_topic}: colour is {image.shape[1]}x{image.shape[0]}, "
                                           f"depth is {p.depth.shape[1]}x{p.depth.shape[0]}: not registered")
        return DepthFrame(p.depth, DEPTH_SCALE_M, p.intrinsics, self.mount, image, f"{p.index:06d}",
                          (p.stamp_ns - stamp0_ns) * 1e-9)


class _open_reader:
    """AnyReader as a context manager whose errors say which bag."""

    def __init__(self, AnyReader, typestore, path: Path):
        if not path.exists():
            raise AgoppError(f"{path}: no such bag")
        self.reader = AnyReader([path], default_typestore=typestore)

    def __enter__(self):
        try:
            self.reader.open()
        except Exception as e:  # rosbags raises its own error types per format
            raise DataError(self.reader.paths[0], f"not a readable ROS bag ({type(e).__name__}: {e})") from None
        return self.reader

    def __exit__(self, *exc):
        self.reader.close()
        return False


def _deserialize(reader, raw: bytes, msgtype: str, where: str, bag: Path):
    try:
        return reader.deserialize(raw, msgtype)
    except Exception as e:
        raise DataError(bag, f"{where}: cannot decode {msgtype} ({e})") from None


def _require_topic(topics: dict[str, str], topic: str, msgtype: str, bag: Path, option: str) -> None:
    if topic not in topics:
        raise AgoppError(f"{bag}: no topic {topic} ({option}); the bag has {', '.join(sorted(topics)) or 'none'}")
    if topics[topic] != msgtype:
        raise AgoppError(f"{bag}: topic {topic} is {topics[topic]}, not {msgtype}")


def _find_depth_topic(reader, topics: dict[str, str], bag: Path) -> str:
    """The one Image topic whose first message has a depth encoding."""
    found = []
    for topic in sorted(t for t, ty in topics.items() if ty == IMAGE):
        conns = [c for c in reader.connections if c.topic == topic]
        for conn, _, raw in reader.messages(connections=conns):
            msg = _deserialize(reader, raw, conn.msgtype, f"topic {topic} message 0", bag)
            if msg.encoding in DEPTH_ENCODINGS:
                found.append(topic)
            break
    if len(found) != 1:
        what = "no Image topic" if not found else f"{len(found)} Image topics ({', '.join(found)})"
        raise AgoppError(f"{bag}: {what} in 16UC1/32FC1 depth; name one with --depth-topic")
    return found[0]


def _find_info_topic(topics: dict[str, str], depth_topic: str, bag: Path) -> str:
    """The depth topic's sibling camera_info, else the bag's only CameraInfo topic."""
    infos = sorted(t for t, ty in topics.items() if ty == CAMERA_INFO)
    sibling = depth_topic.rsplit("/", 1)[0] + "/camera_info"
    if sibling in infos:
        return sibling
    if len(infos) == 1:
        return infos[0]
    raise AgoppError(f"{bag}: cannot tell which CameraInfo belongs to {depth_topic}: "
                     f"{'none in the bag' if not infos else ', '.join(infos)} (expected {sibling})")


def _first_camera_info(reader, topic: str, bag: Path) -> tuple[Intrinsics, int, int]:
    conns = [c for c in reader.connections if c.topic == topic]
    for conn, _, raw in reader.messages(connections=conns):
        where = f"topic {topic} message 0"
        return intrinsics_from_camera_info(_deserialize(reader, raw, conn.msgtype, where, bag), where, bag)
    raise AgoppError(f"{bag}: CameraInfo topic {topic} has no messages")


def _check_info_size(depth: np.ndarray, info: tuple[Intrinsics, int, int], where: str, bag: Path) -> None:
    intrinsics, w, h = info
    # CameraInfo's width and height are 0 when the driver left them out: then the principal point
    misfit = depth_size_misfit(intrinsics, depth.shape[1], depth.shape[0], (w, h) if w and h else None,
                               "its CameraInfo")
    if misfit:
        raise DataError(bag, f"{where}: {misfit}")
