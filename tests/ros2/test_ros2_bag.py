"""--ros2-bag: the rosbag2 read back by rosbags and by mcap (two readers, one message a topic per frame,
logged at its header stamp), and every message's CDR bytes decoded by rclpy's own deserialize_message."""

import json
import struct
import subprocess
import sys

import numpy as np
import pytest

from conftest import NODES, jsonl, run_agopp

pytest.importorskip("rosbags", reason="rosbags (the ros2 extra) is not installed")
TOPICS = {"/agopp/detections": "vision_msgs/msg/Detection3DArray", "/agopp/markers": "visualization_msgs/msg/MarkerArray",
          "/agopp/vehicle": "std_msgs/msg/String", "/agopp/points": "sensor_msgs/msg/PointCloud2"}


@pytest.fixture(scope="module")
def bag_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("bag_run")
    r = run_agopp(["--replay", "sample", "--ros2-bag", out / "bag", "--ros2-bag-points", "--ros2-frame-id", "odom_test",
                   "--jsonl", out / "run.jsonl", "--quiet"])
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in out.iterdir()) == ["bag", "run.jsonl"]  # the partial folder is gone
    return out / "bag", jsonl(out / "run.jsonl")


def cdr_stamp_ns(data: bytes) -> int:
    """A stamped message's header stamp straight from its CDR bytes: the 4-byte encapsulation
    header, then builtin_interfaces/Time (int32 sec, uint32 nanosec), little-endian."""
    assert data[:4] == b"\x00\x01\x00\x00"  # CDR_LE
    sec, nanosec = struct.unpack_from("<iI", data, 4)
    return sec * 1_000_000_000 + nanosec


def test_rosbags_reads_one_message_per_frame_at_its_stamp(bag_run):
    from rosbags.highlevel import AnyReader

    from agopp.runtime.ros2.messages import MessageStore

    bag, lines = bag_run
    with AnyReader([bag], default_typestore=MessageStore().store) as reader:
        assert {c.topic: c.msgtype for c in reader.connections} == TOPICS
        by_topic = {t: [] for t in TOPICS}
        for c, t, raw in reader.messages():
            by_topic[c.topic].append((t, reader.deserialize(raw, c.msgtype)))
    assert {t: len(v) for t, v in by_topic.items()} == {t: len(lines) for t in TOPICS} and len(lines) == 8
    stamps = [t for t, _ in by_topic["/agopp/detections"]]
    assert stamps == sorted(set(stamps))
    # a replay without stamps: each frame is stamped with the wall clock when it was written
    assert [s * 1e-9 for s in stamps] == pytest.approx([line["unix_s"] for line in lines], abs=0.5)
    for topic, msgs in by_topic.items():
        assert [t for t, _ in msgs] == stamps
        if topic == "/agopp/markers":  # a MarkerArray has no header of its own; its markers do
            headers = [m.markers[-1].header for _, m in msgs]
        elif topic == "/agopp/vehicle":  # a String: the stamp is in the JSON
            assert [json.loads(m.data)["stamp_ns"] for _, m in msgs] == stamps
            continue
        else:
            headers = [m.header for _, m in msgs]
        assert [h.stamp.sec * 1_000_000_000 + h.stamp.nanosec for h in headers] == stamps
        assert {h.frame_id for h in headers} == {"odom_test"}
    for (_, det), (_, veh), line in zip(by_topic["/agopp/detections"], by_topic["/agopp/vehicle"], lines):
        assert [d.results[0].hypothesis.class_id for d in det.detections] == [w["class"] for w in line["detections"]]
        got = [[d.bbox.center.position.x, d.bbox.center.position.y, d.bbox.center.position.z,
                d.bbox.size.x, d.bbox.size.y, d.bbox.size.z] for d in det.detections]
        np.testing.assert_allclose(np.array(got).reshape(-1, 6),
                                   np.array([w["box"][:6] for w in line["detections"]]).reshape(-1, 6), atol=5e-5)
        v = json.loads(veh.data)
        assert (v["frame"], v["rows"], v["potholes"]) == (line["frame"], line["rows"], line["potholes"])


def test_mcap_reads_the_same_bag(bag_run):
    from mcap.reader import make_reader

    bag, lines = bag_run
    (path,) = bag.glob("*.mcap")
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        channels = {c.topic: (c.message_encoding, summary.schemas[c.schema_id].name,
                              summary.schemas[c.schema_id].encoding) for c in summary.channels.values()}
        assert channels == {t: ("cdr", ty, "ros2msg") for t, ty in TOPICS.items()}
        counts = {t: 0 for t in TOPICS}
        for _, channel, message in reader.iter_messages():
            counts[channel.topic] += 1
            assert message.log_time == message.publish_time
            if channel.topic in ("/agopp/detections", "/agopp/points"):
                assert cdr_stamp_ns(message.data) == message.log_time
    assert counts == {t: 8 for t in TOPICS}
    # the schema is the full .msg text, dependencies included, as rosbag2 stores it
    (schema,) = [s for s in summary.schemas.values() if s.name == TOPICS["/agopp/detections"]]
    assert b"MSG: vision_msgs/ObjectHypothesisWithPose" in schema.data


def test_rclpy_decodes_every_message(bag_run, tmp_path, rclpy_env):
    """The bag's CDR bytes (what --ros2 publishes, too) through rclpy's deserialize_message, and
    the result against rosbags' reading of the same bytes."""
    from rosbags.highlevel import AnyReader

    from agopp.runtime.ros2.messages import MessageStore

    bag, lines = bag_run
    folder = tmp_path / "cdr"
    folder.mkdir()
    ours = {}
    with AnyReader([bag], default_typestore=MessageStore().store) as reader:
        for i, (c, _, raw) in enumerate(reader.messages()):
            name = f"{i:03d}__{c.msgtype.replace('/', '__')}"
            (folder / f"{name}.cdr").write_bytes(raw)
            ours[name] = reader.deserialize(raw, c.msgtype)
    r = subprocess.run([sys.executable, str(NODES), "decode", str(folder)], env=rclpy_env(0), capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-3000:]
    decoded = json.loads(r.stdout)
    assert len(decoded) == len(ours) == 4 * 8
    n_boxes = 0
    for name, msg in decoded:
        mine = ours[name]
        if name.endswith("Detection3DArray"):
            assert len(msg["detections"]) == len(mine.detections)
            for d, m in zip(msg["detections"], mine.detections):
                hyp = d["results"][0]["hypothesis"]
                assert (hyp["class_id"], hyp["score"]) == (m.results[0].hypothesis.class_id, m.results[0].hypothesis.score)
                p, q, s = d["bbox"]["center"]["position"], d["bbox"]["center"]["orientation"], d["bbox"]["size"]
                assert [p["x"], p["y"], p["z"], q["z"], q["w"], s["x"], s["y"], s["z"]] == [
                    m.bbox.center.position.x, m.bbox.center.position.y, m.bbox.center.position.z,
                    m.bbox.center.orientation.z, m.bbox.center.orientation.w, m.bbox.size.x, m.bbox.size.y, m.bbox.size.z]
                n_boxes += 1
        elif name.endswith("MarkerArray"):
            assert [(k["ns"], k["id"], k["type"], k["action"], k["text"]) for k in msg["markers"]] == \
                [(k.ns, k.id, k.type, k.action, k.text) for k in mine.markers]
            for k, m in zip(msg["markers"], mine.markers):
                assert [(p["x"], p["y"], p["z"]) for p in k["points"]] == [(p.x, p.y, p.z) for p in m.points]
                assert [k["scale"]["x"], k["color"]["r"], k["color"]["a"]] == [m.scale.x, m.color.r, m.color.a]
        elif name.endswith("String"):
            assert msg["data"] == mine.data
        else:
            assert (msg["width"], msg["point_step"], [f["name"] for f in msg["fields"]], msg["data"]["n_bytes"]) == \
                (mine.width, 16, ["x", "y", "z", "intensity"], mine.width * 16)
    assert n_boxes == sum(len(line["detections"]) for line in lines)


def test_an_existing_bag_folder_is_refused(tmp_path):
    (tmp_path / "bag").mkdir()
    r = run_agopp(["--replay", "sample", "--ros2-bag", tmp_path / "bag", "--jsonl", tmp_path / "run.jsonl"])
    assert r.returncode == 2
    assert r.stderr.splitlines() == [f"error: --ros2-bag {tmp_path / 'bag'}: exists already; a rosbag2 is written into "
                                     f"a new folder"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bag"]


def test_a_replayed_bag_gives_its_own_stamps_back(tmp_path, sample_depth_folder):
    """--replay BAG --ros2-bag OUT: OUT's messages carry the camera bag's header stamps, so
    `ros2 bag play` plays the two in step."""
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag2 import StoragePlugin, Writer

    from agopp.runtime.formats.kitti import read_depth_png
    from agopp.runtime.ros2.messages import CAMERA_INFO, IMAGE, MessageStore

    from conftest import MOUNT

    _, _, frames = sample_depth_folder
    store = MessageStore()
    stamps = [1_797_000_123_000_000_000 + i * 33_366_667 + 11 for i in range(3)]
    with Writer(tmp_path / "camera", version=8, storage_plugin=StoragePlugin.MCAP) as w:
        image = w.add_connection("/cam/depth/image_raw", IMAGE, typestore=store.store)
        info = w.add_connection("/cam/depth/camera_info", CAMERA_INFO, typestore=store.store)
        for f, stamp in zip(frames, stamps):
            depth = read_depth_png(f["png"])
            fx, fy, cx, cy = f["K"]
            w.write(info, stamp, store.serialize(store.camera_info(fx, fy, cx, cy, depth.shape[1], depth.shape[0],
                                                                   stamp, "cam")))
            w.write(image, stamp + 1000, store.serialize(store.depth_image(depth, stamp, "cam")))
    r = run_agopp(["--replay", tmp_path / "camera", "--mount", MOUNT, "--ros2-bag", tmp_path / "out",
                   "--jsonl", tmp_path / "run.jsonl", "--quiet"])
    assert r.returncode == 0, r.stderr
    with AnyReader([tmp_path / "out"], default_typestore=store.store) as reader:
        conns = [c for c in reader.connections if c.topic == "/agopp/detections"]
        got = [(t, m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec)
               for t, m in ((t, reader.deserialize(raw, c.msgtype)) for c, t, raw in reader.messages(connections=conns))]
    assert got == [(s, s) for s in stamps]
    assert [line["t"] for line in jsonl(tmp_path / "run.jsonl")] == [round((s - stamps[0]) * 1e-9, 6) for s in stamps]
