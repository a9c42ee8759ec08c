"""agopp's outputs as ROS 2 messages, on the rosbags type store and its CDR (no ROS install).

    store = MessageStore()                                         # vision_msgs registered
    msg = store.detection_array(detections, stamp_ns, "base_link", class_names)
    data = store.serialize(msg)                                    # CDR bytes, as rmw sends them

What a frame becomes (every message's header: stamp = FrameStamps.stamp_ns, frame_id = the
vehicle frame's name, `base_link` by default; boxes and points in the vehicle frame, DATASET.md):

- `vision_msgs/msg/Detection3DArray` (DETECTIONS): one Detection3D a box, `results[0]` holding
  the class name as `hypothesis.class_id`, the score, and the box centre as its pose; `bbox` the
  centre (z at the box centre), the heading as a rotation about z, and the size (dx, dy, dz);
  `id` is the box's index in the frame.
- `visualization_msgs/msg/MarkerArray` (MARKERS): a DELETEALL first, then per box a CUBE
  (namespace `boxes`, coloured by class as the overlay is) and a TEXT_VIEW_FACING label
  (`labels`, "Tree 0.87"); the two rows and their centre as LINE_STRIPs on the ground (`rows`);
  per pothole its outline (`potholes`, coloured by tilt) and a text with tilt and wheel (`pothole_labels`).
- `sensor_msgs/msg/PointCloud2` (POINT_CLOUD): x, y, z, intensity float32, 16 bytes a point.
- `std_msgs/msg/String` (VEHICLE): a JSON object `{"frame", "stamp_ns", "rows", "potholes"}`,
  with the "rows" and "potholes" of the agopp-run JSON line (docs/runtime.md, docs/ros2.md).

The type store is rosbags' Jazzy one: for every type here its definitions (and so the bytes and
RIHS01 hashes) are those of Humble and Kilted too, in rosbags 0.11.
rosbags is imported only in this module and in the bag source.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from ..arrays import DepthFrame, Detections
from ..errors import AgoppError
from ..vehicle.draw import tilt_colour_bgr
from ..vehicle.outputs import VehicleFrameOutputs

DETECTIONS = "vision_msgs/msg/Detection3DArray"
MARKERS = "visualization_msgs/msg/MarkerArray"
POINT_CLOUD = "sensor_msgs/msg/PointCloud2"
VEHICLE = "std_msgs/msg/String"
IMAGE = "sensor_msgs/msg/Image"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
VISION_MSGS_DIR = Path(__file__).parent / "vision_msgs"
VISION_MSGS = ("ObjectHypothesis", "ObjectHypothesisWithPose", "BoundingBox3D", "Detection3D", "Detection3DArray")

# visualization_msgs/Marker constants
CUBE, LINE_STRIP, TEXT_VIEW_FACING = 1, 4, 9
ADD, DELETEALL = 0, 3
# sensor_msgs/PointField.FLOAT32
FLOAT32 = 7
ROW_RGBA = (0.1, 0.85, 0.2, 1.0)
CENTRE_RGBA = (1.0, 1.0, 1.0, 0.8)
FALLBACK_RGBA = (0.8, 0.8, 0.8, 1.0)
BOX_ALPHA = 0.6


def import_rosbags_typesys():
    try:
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    except ImportError:
        raise AgoppError("ROS 2 messages need the rosbags package, which is not installed: "
                         "pip install 'agopp[ros2]'") from None
    return Stores, get_types_from_msg, get_typestore


def heading_quaternion(heading_rad: float) -> tuple[float, float, float, float]:
    """A rotation by heading about the vehicle's z axis as (x, y, z, w)."""
    h = 0.5 * float(heading_rad)
    return 0.0, 0.0, float(np.sin(h)), float(np.cos(h))


class FrameStamps:
    """The header stamp of a frame's messages, in integer nanoseconds since 1970.

    Stamped sources give frame.stamp_s relative to their first frame; the origin added back is
    - the ROS 2 source's `stamp0_ns` (its first image's header stamp), or a bag's first depth
      message's header stamp (`origin_ns`, set by the caller): the input's stamps come back exactly;
    - else (a camera) the run's start on the wall clock, so the spacing of the frames is kept.
    A source without stamps (a dataset replay) gives the wall clock when the frame was written.
    """

    def __init__(self, source=None, origin_ns: int | None = None):
        self.source = source
        self.origin_ns = origin_ns
        self.wall0_ns = time.time_ns()

    def stamp_ns(self, frame: DepthFrame, has_stamp: bool) -> int:
        if not has_stamp:
            return time.time_ns()
        origin = self.origin_ns if self.origin_ns is not None else getattr(self.source, "stamp0_ns", None)
        return (self.wall0_ns if origin is None else int(origin)) + int(round(float(frame.stamp_s) * 1e9))


class MessageStore:
    """The rosbags type store (Jazzy's), with vision_msgs, and the builders."""

    def __init__(self):
        Stores, get_types_from_msg, get_typestore = import_rosbags_typesys()
        self.store = get_typestore(Stores.ROS2_JAZZY)
        types = {}
        for name in VISION_MSGS:
            text = (VISION_MSGS_DIR / f"{name}.msg").read_text()
            types.update(get_types_from_msg(text, f"vision_msgs/msg/{name}"))
        self.store.register(types)
        self.types = self.store.types

    # -- bytes -----------------------------------------------------------------------------
    def serialize(self, msg) -> bytes:
        """CDR little-endian with its 4-byte encapsulation header, as rmw and rosbag2 carry it."""
        return bytes(self.store.serialize_cdr(msg, msg.__msgtype__))

    def deserialize(self, data: bytes, msgtype: str):
        return self.store.deserialize_cdr(data, msgtype)

    def type_hash(self, msgtype: str) -> str:
        """The RIHS01 type hash ROS 2 (Iron and later) announces and rosbag2 records."""
        return self.store.hash_rihs01(msgtype)

    def msgdef(self, msgtype: str) -> str:
        """The full .msg text with its dependencies, as rosbag2 MCAP stores it (ros2msg schema)."""
        return self.store.generate_msgdef(msgtype, ros_version=2)[0]

    # -- pieces ----------------------------------------------------------------------------
    def header(self, stamp_ns: int, frame_id: str):
        t = self.types
        return t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](
            sec=int(stamp_ns // 1_000_000_000), nanosec=int(stamp_ns % 1_000_000_000)), frame_id=frame_id)

    def pose(self, x: float, y: float, z: float, heading_rad: float = 0.0):
        t = self.types
        qx, qy, qz, qw = heading_quaternion(heading_rad)
        return t["geometry_msgs/msg/Pose"](position=t["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=float(z)),
                                           orientation=t["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw))

    def vector3(self, x: float, y: float, z: float):
        return self.types["geometry_msgs/msg/Vector3"](x=float(x), y=float(y), z=float(z))

    def colour(self, rgba):
        r, g, b, a = rgba
        return self.types["std_msgs/msg/ColorRGBA"](r=float(r), g=float(g), b=float(b), a=float(a))

    # -- messages --------------------------------------------------------------------------
    def detection_array(self, detections: Detections, stamp_ns: int, frame_id: str, class_names):
        t = self.types
        header = self.header(stamp_ns, frame_id)
        boxes = np.asarray(detections.boxes, dtype=np.float64).reshape(-1, 7)
        out = []
        for i, (b, label, score) in enumerate(zip(boxes, detections.labels, detections.scores)):
            pose = self.pose(b[0], b[1], b[2], b[6])
            hypothesis = t["vision_msgs/msg/ObjectHypothesisWithPose"](
                hypothesis=t["vision_msgs/msg/ObjectHypothesis"](class_id=class_name(class_names, label),
                                                                 score=float(score)),
                pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36, np.float64)))
            bbox = t["vision_msgs/msg/BoundingBox3D"](center=pose, size=self.vector3(b[3], b[4], b[5]))
            out.append(t["vision_msgs/msg/Detection3D"](header=header, results=[hypothesis], bbox=bbox, id=str(i)))
        return t[DETECTIONS](header=header, detections=out)

    def marker(self, header, ns: str, marker_id: int, kind: int, **fields):
        """A visualization_msgs/Marker with the given fields set and every other one at its zero."""
        t = self.types
        values = {"header": header, "ns": ns, "id": int(marker_id), "type": kind, "action": ADD,
                  "pose": self.pose(0, 0, 0), "scale": self.vector3(1, 1, 1), "color": self.colour(FALLBACK_RGBA),
                  "lifetime": t["builtin_interfaces/msg/Duration"](sec=0, nanosec=0), "frame_locked": False,
                  "points": [], "colors": [], "text": "", "mesh_resource": "", "mesh_use_embedded_materials": False}
        values.update(texture_resource="", uv_coordinates=[],
                      texture=t["sensor_msgs/msg/CompressedImage"](header=header, format="", data=np.zeros(0, np.uint8)),
                      mesh_file=t["visualization_msgs/msg/MeshFile"](filename="", data=np.zeros(0, np.uint8)))
        values.update(fields)
        return t["visualization_msgs/msg/Marker"](**values)

    def marker_array(self, detections: Detections, vehicle: VehicleFrameOutputs, stamp_ns: int, frame_id: str,
                     class_names, class_bgr=None):
        """class_bgr: name -> (b, g, r) uint8 colour (the sinks pass the overlay's), else grey."""
        t = self.types
        header = self.header(stamp_ns, frame_id)
        markers = [self.marker(header, "", 0, CUBE, action=DELETEALL)]
        boxes = np.asarray(detections.boxes, dtype=np.float64).reshape(-1, 7)
        for i, (b, label, score) in enumerate(zip(boxes, detections.labels, detections.scores)):
            name = class_name(class_names, label)
            b_, g_, r_ = class_bgr(name) if class_bgr is not None else (204, 204, 204)
            markers.append(self.marker(header, "boxes", i, CUBE, pose=self.pose(b[0], b[1], b[2], b[6]),
                                       scale=self.vector3(b[3], b[4], b[5]), color=self.colour((r_ / 255, g_ / 255, b_ / 255, BOX_ALPHA))))
            markers.append(self.marker(header, "labels", i, TEXT_VIEW_FACING,
                                       pose=self.pose(b[0], b[1], b[2] + 0.5 * b[5] + 0.15),
                                       scale=self.vector3(0, 0, 0.15), color=self.colour((1, 1, 1, 1)),
                                       text=f"{name} {float(score):.2f}"))
        rows = vehicle.rows
        if rows is not None:
            for k, which in enumerate(("left", "right", "centre")):
                xy = rows.row_points(which)
                if xy is None:
                    continue
                points = [t["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=0.0) for x, y in xy]
                markers.append(self.marker(header, "rows", k, LINE_STRIP, points=points,
                                           scale=self.vector3(0.05 if which != "centre" else 0.02, 0, 0),
                                           color=self.colour(CENTRE_RGBA if which == "centre" else ROW_RGBA)))
        for k, p in enumerate(vehicle.potholes):
            x0, x1 = p.distance_m, p.distance_m + p.length_m
            y0, y1 = p.y_m - 0.5 * p.width_m, p.y_m + 0.5 * p.width_m
            ring = [(x0, y0), (x1, y0), (x1, y1), (x0, y1), (x0, y0)]
            b, g, r = tilt_colour_bgr(p.tilt_deg)
            rgba = (r / 255, g / 255, b / 255, 1.0)
            markers.append(self.marker(header, "potholes", k, LINE_STRIP, scale=self.vector3(0.03, 0, 0),
                                       points=[t["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=float(p.ground_z_m))
                                               for x, y in ring], color=self.colour(rgba)))
            markers.append(self.marker(header, "pothole_labels", k, TEXT_VIEW_FACING,
                                       pose=self.pose(x0, p.y_m, p.ground_z_m + 0.2), scale=self.vector3(0, 0, 0.12),
                                       color=self.colour(rgba), text=f"tilt {p.tilt_deg:.1f} deg, {p.track}"))
        return t[MARKERS](markers=markers)

    def point_cloud(self, points: np.ndarray, stamp_ns: int, frame_id: str):
        """(N, 4) float32 x, y, z, r (vehicle frame) -> PointCloud2, one row of N points."""
        t = self.types
        p = np.ascontiguousarray(np.asarray(points, dtype="<f4").reshape(-1, 4))
        fields = [t["sensor_msgs/msg/PointField"](name=n, offset=4 * k, datatype=FLOAT32, count=1)
                  for k, n in enumerate(("x", "y", "z", "intensity"))]
        return t[POINT_CLOUD](header=self.header(stamp_ns, frame_id), height=1, width=len(p), fields=fields,
                              is_bigendian=False, point_step=16, row_step=16 * len(p),
                              data=p.view(np.uint8).reshape(-1), is_dense=True)

    def vehicle_string(self, vehicle: VehicleFrameOutputs, frame: DepthFrame, stamp_ns: int):
        return self.types[VEHICLE](data=vehicle_json(vehicle, frame, stamp_ns))

    def depth_image(self, depth_mm: np.ndarray, stamp_ns: int, frame_id: str):
        """(H, W) uint16 millimetres -> a 16UC1 Image (what a depth camera driver publishes)."""
        d = np.ascontiguousarray(depth_mm, dtype="<u2")
        return self.types[IMAGE](header=self.header(stamp_ns, frame_id), height=d.shape[0], width=d.shape[1],
                                 encoding="16UC1", is_bigendian=0, step=2 * d.shape[1], data=d.view(np.uint8).reshape(-1))

    def camera_info(self, fx: float, fy: float, cx: float, cy: float, width: int, height: int, stamp_ns: int,
                    frame_id: str):
        t = self.types
        k = np.array([fx, 0, cx, 0, fy, cy, 0, 0, 1], np.float64)
        p = np.array([fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1, 0], np.float64)
        return t[CAMERA_INFO](header=self.header(stamp_ns, frame_id), height=int(height), width=int(width),
                              distortion_model="plumb_bob", d=np.zeros(5, np.float64), k=k,
                              r=np.eye(3).reshape(-1), p=p, binning_x=0, binning_y=0,
                              roi=t["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0,
                                                                       do_rectify=False))


def class_name(class_names, label) -> str:
    label = int(label)
    return class_names[label] if 0 <= label < len(class_names) else str(label)


def vehicle_json(vehicle: VehicleFrameOutputs, frame: DepthFrame, stamp_ns: int) -> str:
    """The VEHICLE message's text: {"frame", "stamp_ns", "rows", "potholes"} (docs/ros2.md)."""
    return json.dumps({"frame": frame.frame_id, "stamp_ns": int(stamp_ns), **vehicle.to_json()},
                      separators=(",", ":"))
