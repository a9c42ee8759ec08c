"""Real rclpy nodes (PyPI's ROS 2 Kilted wheels, Fast DDS) that the tests run as separate processes.

    python rclpy_nodes.py listen OUT.json N_FRAMES TIMEOUT_S NAMESPACE
        subscribes to NAMESPACE/{detections,markers,vehicle,points}; prints "ready"; writes what it got
        (boxes, classes, scores, stamps, counts) to OUT.json once each topic has N_FRAMES messages
        (or N_FRAMES - 1 and 2 s more), or at TIMEOUT_S
    python rclpy_nodes.py talk FRAMES.json TOPIC TIMEOUT_S reliable|sensor
        publishes each frame of FRAMES.json (depth PNG path, K, stamp) as a 16UC1 Image on TOPIC and a
        CameraInfo on its sibling camera_info, once a subscriber has matched both, after lead-in
        copies of the first frame (stamped 10 s and more before it) until one is answered on
        /agopp/detections (agopp-run --ros2); prints "done"
    python rclpy_nodes.py decode FOLDER
        rclpy's deserialize_message over each FOLDER/INDEX__pkg__msg__Type.cdr; prints them as JSON

Run with tests/ros2/vision_msgs_build.rclpy_env (vision_msgs on the paths, the domain id set).
"""

import json
import sys
import time

import rclpy
from rclpy.duration import Duration
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data


def to_plain(msg):
    """A ROS message -> JSON-ready dicts and lists (arrays as lists)."""
    if hasattr(msg, "get_fields_and_field_types"):
        return {k: to_plain(getattr(msg, k)) for k in msg.get_fields_and_field_types()}
    if isinstance(msg, (list, tuple)):
        return [to_plain(v) for v in msg]
    if hasattr(msg, "tolist"):
        return msg.tolist()
    if isinstance(msg, (bytes, bytearray)):
        return list(msg)
    return msg


def listen(out_path, n_frames, timeout_s, namespace):
    from sensor_msgs.msg import PointCloud2
    from std_msgs.msg import String
    from vision_msgs.msg import Detection3DArray
    from visualization_msgs.msg import MarkerArray

    rclpy.init()
    node = rclpy.create_node("agopp_test_listener")
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
    got = {"detections": [], "markers": [], "vehicle": [], "points": []}

    def on_detections(m):
        got["detections"].append({
            "stamp_ns": m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec, "frame_id": m.header.frame_id,
            "boxes": [{"class": d.results[0].hypothesis.class_id, "score": d.results[0].hypothesis.score,
                       "center": [d.bbox.center.position.x, d.bbox.center.position.y, d.bbox.center.position.z],
                       "quaternion": [d.bbox.center.orientation.x, d.bbox.center.orientation.y,
                                      d.bbox.center.orientation.z, d.bbox.center.orientation.w],
                       "size": [d.bbox.size.x, d.bbox.size.y, d.bbox.size.z]} for d in m.detections]})

    def stamp(m):
        return m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec

    ns = namespace.rstrip("/")
    node.create_subscription(Detection3DArray, f"{ns}/detections", on_detections, qos)
    node.create_subscription(MarkerArray, f"{ns}/markers",
                             lambda m: got["markers"].append([(k.ns, k.type, k.action) for k in m.markers]), qos)
    node.create_subscription(String, f"{ns}/vehicle", lambda m: got["vehicle"].append(json.loads(m.data)), qos)
    node.create_subscription(PointCloud2, f"{ns}/points",
                             lambda m: got["points"].append({"stamp_ns": stamp(m), "width": m.width,
                                                             "point_step": m.point_step}), qos)
    print("ready", flush=True)
    deadline = time.monotonic() + timeout_s
    # every topic's n_frames (the cloud's first may be lost: docs/ros2.md), then a moment for the rest
    while time.monotonic() < deadline and min(len(v) for v in got.values()) < n_frames - 1:
        rclpy.spin_once(node, timeout_sec=0.05)
    settle = time.monotonic() + 2.0
    while time.monotonic() < min(deadline, settle) and min(len(v) for v in got.values()) < n_frames:
        rclpy.spin_once(node, timeout_sec=0.05)
    with open(out_path, "w") as f:
        json.dump(got, f)
    node.destroy_node()
    rclpy.shutdown()


def talk(frames_path, topic, timeout_s, qos_name):
    import cv2
    import numpy as np
    from sensor_msgs.msg import CameraInfo, Image
    from vision_msgs.msg import Detection3DArray

    frames = json.load(open(frames_path))
    rclpy.init()
    node = rclpy.create_node("agopp_test_camera")
    reliable = QoSProfile(depth=20, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
    qos = reliable if qos_name == "reliable" else qos_profile_sensor_data
    image_pub = node.create_publisher(Image, topic, qos)
    info_pub = node.create_publisher(CameraInfo, topic.rsplit("/", 1)[0] + "/camera_info", qos)
    print("ready", flush=True)
    deadline = time.monotonic() + timeout_s
    while (image_pub.get_subscription_count() == 0 or info_pub.get_subscription_count() == 0) and \
            time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)

    def send(f):
        depth = cv2.imread(f["png"], cv2.IMREAD_UNCHANGED)
        assert depth.dtype == np.uint16
        sec, nanosec = divmod(int(f["stamp_ns"]), 1_000_000_000)
        info = CameraInfo()
        info.header.stamp.sec, info.header.stamp.nanosec = sec, nanosec
        info.header.frame_id = "camera_depth_optical_frame"
        info.width, info.height = depth.shape[1], depth.shape[0]
        fx, fy, cx, cy = f["K"]
        info.k = [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0]
        info.distortion_model = "plumb_bob"
        info.d = [0.0] * 5
        img = Image()
        img.header = info.header
        img.height, img.width = depth.shape
        img.encoding, img.is_bigendian, img.step = "16UC1", 0, 2 * depth.shape[1]
        img.data = np.ascontiguousarray(depth, dtype="<u2").tobytes()
        info_pub.publish(info)
        image_pub.publish(img)

    # The first large (fragmented) samples of a Fast DDS writer do not reach a cyclonedds reader
    # here, whatever the wait after matching (one, sometimes two): lead-in copies of the first frame,
    # stamped 10 s and more before it, go first until agopp-run answers one on /agopp/detections.
    answered = []
    node.create_subscription(Detection3DArray, "/agopp/detections", answered.append, reliable)
    for k in range(100):
        send(dict(frames[0], stamp_ns=frames[0]["stamp_ns"] - 10_000_000_000 + k * 100_000_000))
        t_sent = time.monotonic()
        while not answered and time.monotonic() - t_sent < 1.0:
            rclpy.spin_once(node, timeout_sec=0.05)
        if answered:
            break
    for f in frames:
        send(f)
        rclpy.spin_once(node, timeout_sec=0.15)
    if qos_name == "reliable":
        for pub in (image_pub, info_pub):  # every sample delivered before the writers go
            pub.wait_for_all_acked(Duration(seconds=timeout_s / 4))
    else:
        for _ in range(20):
            rclpy.spin_once(node, timeout_sec=0.05)
    print("done", flush=True)
    node.destroy_node()
    rclpy.shutdown()


def decode(folder):
    """Every FOLDER/NAME.cdr, NAME = INDEX__pkg__msg__Type: [[NAME, the message as JSON], ...];
    a uint8 `data` field as {"n_bytes", "sha256"}."""
    import hashlib
    import importlib
    from pathlib import Path

    from rclpy.serialization import deserialize_message

    out = []
    for path in sorted(Path(folder).glob("*.cdr")):
        _, pkg, kind, name = path.stem.split("__")
        msg = deserialize_message(path.read_bytes(), getattr(importlib.import_module(f"{pkg}.{kind}"), name))
        plain = to_plain(msg)
        if isinstance(plain.get("data"), list):
            raw = bytes(plain["data"])
            plain["data"] = {"n_bytes": len(raw), "sha256": hashlib.sha256(raw).hexdigest()}
        out.append([path.stem, plain])
    print(json.dumps(out))


if __name__ == "__main__":
    cmd = sys.argv[1]
    if cmd == "listen":
        listen(sys.argv[2], int(sys.argv[3]), float(sys.argv[4]), sys.argv[5])
    elif cmd == "talk":
        talk(sys.argv[2], sys.argv[3], float(sys.argv[4]), sys.argv[5])
    elif cmd == "decode":
        decode(sys.argv[2])
