"""agopp-run --foxglove [HOST:]PORT / --foxglove-mcap FILE: the live view for the Foxglove app, and
the same channels recorded as an MCAP file.

    sink = FoxgloveSink(("127.0.0.1", 8765), "run.mcap", class_names, stamps)
    sink.write(frame, detections, context)
    sink.close()           # the server stopped; the MCAP finished, then renamed onto run.mcap

Channels (Foxglove's own schemas, protobuf-encoded; every stamp is the frame's, messages.FrameStamps):

    /agopp/boxes          foxglove.SceneUpdate        a cube and a label per box, coloured by class
    /agopp/vehicle_scene  foxglove.SceneUpdate        the row lines and centre line, pothole outlines
    /agopp/points         foxglove.PointCloud         x, y, z, intensity float32, vehicle frame
    /agopp/depth          foxglove.RawImage           the depth image, 16UC1 millimetres
    /agopp/image          foxglove.RawImage           the colour image, bgr8 (only from a source with colour)
    /agopp/image_boxes    foxglove.ImageAnnotations   the boxes' edges projected into the image
    /agopp/calibration    foxglove.CameraCalibration  the depth camera's K, frame `camera_optical`
    /tf                   foxglove.FrameTransforms    base_link -> camera_optical, from the mount
    /agopp/vehicle        JSON                        {"frame", "stamp_ns", "rows", "potholes"}

docs/foxglove_layout.json opens these in a 3D panel, an image panel and a raw-messages panel.
foxglove-sdk is an optional extra (`pip install 'agopp[foxglove]'`), imported only here.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..arrays import DepthFrame, Detections
from ..errors import AgoppError
from ..geometry.frames import A_RECT_FROM_VEHICLE, R_tilt, optical_centre_vehicle
from ..ros2.messages import class_name
from ..vehicle.draw import tilt_colour_bgr
from .context import SinkContext
from .overlay import box_edge_segments, class_colour

CAMERA_FRAME = "camera_optical"
TOPICS = ("/agopp/boxes", "/agopp/vehicle_scene", "/agopp/points", "/agopp/depth", "/agopp/image",
          "/agopp/image_boxes", "/agopp/calibration", "/tf", "/agopp/vehicle")
VEHICLE_SCHEMA = {
    "type": "object", "title": "agopp.Vehicle",
    "properties": {"frame": {"type": "string"}, "stamp_ns": {"type": "integer"},
                   "rows": {"type": ["object", "null"]}, "potholes": {"type": "array"}},
}


def import_foxglove():
    try:
        import foxglove
        import foxglove.channels
        import foxglove.mcap
        import foxglove.messages
    except ImportError:
        raise AgoppError("--foxglove and --foxglove-mcap need foxglove-sdk, which is not installed: "
                         "pip install 'agopp[foxglove]'") from None
    return foxglove


def parse_host_port(text: str, option: str = "--foxglove") -> tuple[str, int]:
    """`8765` -> ("127.0.0.1", 8765); `0.0.0.0:8765` -> ("0.0.0.0", 8765). Port 0 lets the system
    choose one (printed at the start)."""
    host, sep, port = text.rpartition(":")
    host = host if sep else "127.0.0.1"
    if not port.isdigit() or not 0 <= int(port) <= 65535 or (sep and not host):
        raise AgoppError(f"{option} {text!r}: expected [HOST:]PORT with PORT in 0..65535, like 8765 or 0.0.0.0:8765")
    return host.strip("[]"), int(port)


def quaternion_xyzw(R: np.ndarray) -> tuple[float, float, float, float]:
    """A rotation matrix -> unit quaternion (x, y, z, w), w >= 0 (Shepperd's method)."""
    R = np.asarray(R, dtype=np.float64)
    t = np.trace(R)
    if t > 0:
        s = 2.0 * np.sqrt(1.0 + t)
        q = ((R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, 0.25 * s)
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + R[i, i] - R[j, j] - R[k, k])
        v = [0.0, 0.0, 0.0]
        v[i] = 0.25 * s
        v[j] = (R[j, i] + R[i, j]) / s
        v[k] = (R[k, i] + R[i, k]) / s
        q = (v[0], v[1], v[2], (R[k, j] - R[j, k]) / s)
    q = np.array(q) / np.linalg.norm(q)
    return tuple(float(x) for x in (q if q[3] >= 0 else -q))


def camera_in_vehicle(mount) -> tuple[np.ndarray, np.ndarray]:
    """(translation (3,), rotation (3, 3)) of the camera's optical frame in the vehicle frame:
    p_vehicle = rotation @ p_optical + translation (DATASET.md: optical = R_tilt . A . (p - C))."""
    R_optical_from_vehicle = R_tilt(mount) @ A_RECT_FROM_VEHICLE
    return optical_centre_vehicle(mount), R_optical_from_vehicle.T


class FoxgloveSink:
    def __init__(self, server: tuple[str, int] | None, mcap_path: str | Path | None, class_names, stamps,
                 frame_id: str = "base_link"):
        fg = import_foxglove()
        self.fg, self.m = fg, fg.messages
        self.class_names = tuple(class_names)
        self.stamps = stamps
        self.frame_id = frame_id
        self.context = fg.Context()
        self.server = self.writer = None
        self.mcap_path = None if mcap_path is None else Path(mcap_path)
        ch, ctx = fg.channels, self.context
        self.boxes = ch.SceneUpdateChannel("/agopp/boxes", context=ctx)
        self.vehicle_scene = ch.SceneUpdateChannel("/agopp/vehicle_scene", context=ctx)
        self.points = ch.PointCloudChannel("/agopp/points", context=ctx)
        self.depth = ch.RawImageChannel("/agopp/depth", context=ctx)
        self.image = None  # made at the first colour frame: a source without colour advertises no /agopp/image
        self.image_boxes = ch.ImageAnnotationsChannel("/agopp/image_boxes", context=ctx)
        self.calibration = ch.CameraCalibrationChannel("/agopp/calibration", context=ctx)
        self.tf = ch.FrameTransformsChannel("/tf", context=ctx)
        self.vehicle = fg.Channel("/agopp/vehicle", schema=VEHICLE_SCHEMA, context=ctx)
        if server is not None:
            host, port = server
            try:
                self.server = fg.start_server(name="agopp", host=host, port=port, context=ctx)
            except Exception as e:  # the SDK raises its own error when the port is taken
                raise AgoppError(f"--foxglove {host}:{port}: cannot serve ({e})") from None
        if self.mcap_path is not None:  # after the server: a port taken leaves no file
            self.mcap_path.parent.mkdir(parents=True, exist_ok=True)
            self.partial_path = self.mcap_path.with_name(f".{self.mcap_path.stem}.partial.mcap")
            # lz4, not the SDK's default zstd: zstd of a frame's cloud and images costs about 30 ms
            options = fg.mcap.MCAPWriteOptions(compression=fg.mcap.MCAPCompression.Lz4)
            self.writer = fg.open_mcap(self.partial_path, allow_overwrite=True, context=ctx, writer_options=options)
        self.n_frames = 0
        self._closed = False

    @property
    def port(self) -> int | None:
        return None if self.server is None else int(self.server.port)

    def write(self, frame: DepthFrame, detections: Detections, context: SinkContext) -> None:
        m = self.m
        stamp_ns = self.stamps.stamp_ns(frame, context.has_stamp)
        ts = m.Timestamp(sec=stamp_ns // 1_000_000_000, nsec=stamp_ns % 1_000_000_000)
        log = dict(log_time=stamp_ns)
        boxes = np.asarray(detections.boxes, dtype=np.float64).reshape(-1, 7)
        names = [class_name(self.class_names, label) for label in detections.labels]
        self.tf.log(self._transforms(frame, ts), **log)
        self.boxes.log(self._box_scene(boxes, names, detections.scores, ts), **log)
        self.vehicle_scene.log(self._vehicle_scene(context, ts), **log)
        self.points.log(self._cloud(context.points, ts), **log)
        d = np.ascontiguousarray(frame.depth, dtype="<u2")
        self.depth.log(m.RawImage(timestamp=ts, frame_id=CAMERA_FRAME, width=d.shape[1], height=d.shape[0],
                                  encoding="16UC1", step=2 * d.shape[1], data=d.tobytes()), **log)
        if frame.image is not None:
            if self.image is None:
                self.image = self.fg.channels.RawImageChannel("/agopp/image", context=self.context)
            im = np.ascontiguousarray(frame.image, dtype=np.uint8)
            self.image.log(m.RawImage(timestamp=ts, frame_id=CAMERA_FRAME, width=im.shape[1], height=im.shape[0],
                                      encoding="bgr8", step=3 * im.shape[1], data=im.tobytes()), **log)
        k = frame.intrinsics
        h, w = frame.depth.shape
        self.calibration.log(m.CameraCalibration(
            timestamp=ts, frame_id=CAMERA_FRAME, width=w, height=h, distortion_model="plumb_bob", D=[0.0] * 5,
            K=[k.fx, 0, k.cx, 0, k.fy, k.cy, 0, 0, 1], R=[1.0, 0, 0, 0, 1, 0, 0, 0, 1],
            P=[k.fx, 0, k.cx, 0, 0, k.fy, k.cy, 0, 0, 0, 1, 0]), **log)
        self.image_boxes.log(self._image_boxes(frame, boxes, names, ts), **log)
        self.vehicle.log({"frame": frame.frame_id, "stamp_ns": int(stamp_ns), **context.vehicle.to_json()}, **log)
        self.n_frames += 1

    # -- the messages -------------------------------------------------------------------------
    def _colour(self, bgr, alpha=1.0):
        b, g, r = bgr
        return self.m.Color(r=r / 255, g=g / 255, b=b / 255, a=alpha)

    def _pose(self, x, y, z, heading=0.0):
        m = self.m
        return m.Pose(position=m.Vector3(x=float(x), y=float(y), z=float(z)),
                      orientation=m.Quaternion(x=0.0, y=0.0, z=float(np.sin(heading / 2)), w=float(np.cos(heading / 2))))

    def _transforms(self, frame: DepthFrame, ts):
        m = self.m
        t, R = camera_in_vehicle(frame.mount)
        qx, qy, qz, qw = quaternion_xyzw(R)
        return m.FrameTransforms(transforms=[m.FrameTransform(
            timestamp=ts, parent_frame_id=self.frame_id, child_frame_id=CAMERA_FRAME,
            translation=m.Vector3(x=float(t[0]), y=float(t[1]), z=float(t[2])),
            rotation=m.Quaternion(x=qx, y=qy, z=qz, w=qw))])

    def _box_scene(self, boxes, names, scores, ts):
        m = self.m
        cubes, texts = [], []
        for b, name, score in zip(boxes, names, scores):
            cubes.append(m.CubePrimitive(pose=self._pose(b[0], b[1], b[2], b[6]),
                                         size=m.Vector3(x=float(b[3]), y=float(b[4]), z=float(b[5])),
                                         color=self._colour(class_colour(name), 0.5)))
            texts.append(m.TextPrimitive(pose=self._pose(b[0], b[1], b[2] + 0.5 * b[5] + 0.15), billboard=True,
                                         font_size=14.0, scale_invariant=True, color=self._colour((255, 255, 255)),
                                         text=f"{name} {float(score):.2f}"))
        entity = m.SceneEntity(timestamp=ts, frame_id=self.frame_id, id="boxes", cubes=cubes, texts=texts)
        return m.SceneUpdate(entities=[entity])

    def _vehicle_scene(self, context: SinkContext, ts):
        m = self.m
        lines = []
        rows = context.vehicle.rows
        if rows is not None:
            for which, bgr, width in (("left", (50, 220, 30), 0.05), ("right", (50, 220, 30), 0.05),
                                      ("centre", (0, 255, 255), 0.02)):
                xy = rows.row_points(which)
                if xy is not None:
                    lines.append(m.LinePrimitive(type=m.LinePrimitiveLineType.LineStrip, thickness=width,
                                                 points=[m.Point3(x=float(x), y=float(y), z=0.0) for x, y in xy],
                                                 color=self._colour(bgr)))
        texts = []
        for p in context.vehicle.potholes:
            x0, x1 = p.distance_m, p.distance_m + p.length_m
            y0, y1 = p.y_m - 0.5 * p.width_m, p.y_m + 0.5 * p.width_m
            z = float(p.ground_z_m)
            colour = self._colour(tilt_colour_bgr(p.tilt_deg))
            lines.append(m.LinePrimitive(type=m.LinePrimitiveLineType.LineLoop, thickness=0.03, color=colour,
                                         points=[m.Point3(x=float(x), y=float(y), z=z)
                                                 for x, y in ((x0, y0), (x1, y0), (x1, y1), (x0, y1))]))
            texts.append(m.TextPrimitive(pose=self._pose(x0, p.y_m, z + 0.2), billboard=True, font_size=12.0,
                                         scale_invariant=True, color=colour,
                                         text=f"tilt {p.tilt_deg:.1f} deg, {p.track}"))
        entity = m.SceneEntity(timestamp=ts, frame_id=self.frame_id, id="vehicle", lines=lines, texts=texts)
        return m.SceneUpdate(entities=[entity])

    def _cloud(self, points, ts):
        m = self.m
        p = np.ascontiguousarray(np.asarray(points, dtype="<f4").reshape(-1, 4))
        f32 = m.PackedElementFieldNumericType.Float32
        fields = [m.PackedElementField(name=n, offset=4 * i, type=f32) for i, n in enumerate(("x", "y", "z", "intensity"))]
        return m.PointCloud(timestamp=ts, frame_id=self.frame_id, pose=self._pose(0, 0, 0), point_stride=16,
                            fields=fields, data=p.tobytes())

    def _image_boxes(self, frame: DepthFrame, boxes, names, ts):
        m = self.m
        annotations = []
        for segments, name in zip(box_edge_segments(boxes, frame.intrinsics, frame.mount), names):
            if len(segments) == 0:
                continue
            pts = [m.Point2(x=float(u), y=float(v)) for seg in segments for u, v in seg]
            annotations.append(m.PointsAnnotation(timestamp=ts, type=m.PointsAnnotationType.LineList, points=pts,
                                                  outline_color=self._colour(class_colour(name)), thickness=2.0))
        return m.ImageAnnotations(points=annotations)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self.server is not None:
            self.server.stop()
        if self.writer is not None:
            self.writer.close()
            os.replace(self.partial_path, self.mcap_path)
