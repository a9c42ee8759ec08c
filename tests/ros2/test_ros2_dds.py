"""agopp-run and real rclpy nodes over DDS, each in its own process, on a domain of their own.

- `--replay sample --ros2`: an rclpy node receives one Detection3DArray per frame with the JSON
  lines' boxes, and the markers, vehicle report and cloud of each frame.
- `--camera ros2`: an rclpy node publishes the sample's depth and CameraInfo; agopp-run gives the
  same detections as replaying the same frames from a depth folder, and its outputs carry the
  input images' stamps exactly (--ros2-bag read back). The node sends lead-in frames first, until
  agopp-run answers one (docs/ros2.md: Fast DDS's first large samples do not reach cyclonedds).
"""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from conftest import MOUNT, N_FRAMES, NODES, jsonl, new_domain_id, run_agopp

pytest.importorskip("cyclonedds", reason="cyclonedds (the ros2 extra) is not installed")


def start_node(args, env):
    p = subprocess.Popen([sys.executable, str(NODES), *map(str, args)], env=env, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    line = p.stdout.readline().strip()
    if line != "ready":
        p.kill()
        raise AssertionError(f"rclpy node did not start: {line!r} {p.stderr.read()[-2000:]}")
    return p


def test_rclpy_receives_a_detection_array_per_frame(tmp_path, rclpy_env):
    domain = new_domain_id()
    got_path, lines_path = tmp_path / "got.json", tmp_path / "run.jsonl"
    listener = start_node(["listen", got_path, 8, 20, "/agopp"], rclpy_env(domain))
    try:
        r = run_agopp(["--replay", "sample", "--ros2", "--ros2-domain", domain, "--ros2-wait", 30,
                       "--jsonl", lines_path, "--quiet"])
        assert r.returncode == 0, r.stderr
        listener.wait(timeout=60)
    finally:
        listener.kill()
    got, lines = json.loads(got_path.read_text()), jsonl(lines_path)
    assert len(lines) == 8
    assert [len(got[k]) for k in ("detections", "markers", "vehicle")] == [8, 8, 8]
    stamps = [m["stamp_ns"] for m in got["detections"]]
    assert stamps == sorted(set(stamps))  # one message per frame, in order
    # The first cloud (1.3 MB, the only message sent in fragments) may not reach a Fast DDS reader:
    # the first large sample of a new writer is lost between the two DDS implementations (docs/ros2.md).
    points_stamps = [p["stamp_ns"] for p in got["points"]]
    assert points_stamps in (stamps, stamps[1:])
    n_boxes = 0
    for msg, line, markers, vehicle in zip(got["detections"], lines, got["markers"], got["vehicle"]):
        assert msg["frame_id"] == "base_link"
        want = line["detections"]
        assert [b["class"] for b in msg["boxes"]] == [w["class"] for w in want]
        for b, w in zip(msg["boxes"], want):
            x, y, z, dx, dy, dz, heading = w["box"]
            # the JSON lines round to 4 decimals; the message carries the float32 values
            assert b["score"] == pytest.approx(w["score"], abs=5e-5)
            np.testing.assert_allclose(b["center"], [x, y, z], atol=5e-5)
            np.testing.assert_allclose(b["size"], [dx, dy, dz], atol=5e-5)
            np.testing.assert_allclose(b["quaternion"], [0, 0, math.sin(heading / 2), math.cos(heading / 2)],
                                       atol=5e-5)
        n_boxes += len(want)
        # DELETEALL (3), then a CUBE (1) and a TEXT_VIEW_FACING (9) per box, then rows / potholes
        assert markers[0][2] == 3
        assert sum(1 for ns, kind, _ in markers if ns == "boxes" and kind == 1) == len(want)
        assert sum(1 for ns, kind, _ in markers if ns == "labels" and kind == 9) == len(want)
        assert sum(1 for ns, kind, _ in markers if ns == "potholes" and kind == 4) == len(line["potholes"])
        assert sum(1 for ns, kind, _ in markers if ns == "pothole_labels" and kind == 9) == len(line["potholes"])
        n_rows = sum(1 for ns, kind, _ in markers if ns == "rows" and kind == 4)  # LINE_STRIP: left, right, centre
        assert (n_rows > 0) == (line["rows"] is not None) and n_rows <= 3
        assert vehicle["frame"] == line["frame"] and vehicle["stamp_ns"] == msg["stamp_ns"]
        assert (vehicle["rows"], vehicle["potholes"]) == (line["rows"], line["potholes"])
    assert n_boxes > 20  # the sample has boxes, rows and potholes to compare
    assert all(line["rows"] is not None and line["potholes"] for line in lines)
    assert all(p["point_step"] == 16 and p["width"] > 1000 for p in got["points"])


@pytest.fixture(scope="module")
def replayed(sample_depth_folder, tmp_path_factory):
    """The JSON lines of the depth folder replayed: what the ROS 2 source must match."""
    path = tmp_path_factory.mktemp("replayed") / "replay.jsonl"
    r = run_agopp(["--replay", sample_depth_folder[0], "--mount", MOUNT, "--jsonl", path, "--quiet"])
    assert r.returncode == 0, r.stderr
    return jsonl(path)


@pytest.mark.parametrize("qos", ["reliable", "sensor"])
def test_ros2_source_gives_the_replays_detections_and_stamps(qos, tmp_path, rclpy_env, sample_depth_folder,
                                                             replayed):
    """reliable: every frame; sensor (best effort both sides, agopp-run's default): the frames that
    came, each with its replay's detections."""
    folder, frames_json, frames = sample_depth_folder
    got_path, bag = tmp_path / "ros2.jsonl", tmp_path / "bag"
    domain = new_domain_id()
    talker = start_node(["talk", frames_json, "/cam/depth/image_raw", 120, qos], rclpy_env(domain))
    try:
        r = run_agopp(["--camera", "ros2", "--depth-topic", "/cam/depth/image_raw",
                       *(["--ros2-input-qos", "reliable"] if qos == "reliable" else []), "--ros2-domain", domain, "--mount", MOUNT, "--ros2-idle", 4,
                       "--jsonl", got_path, "--ros2", "--ros2-bag", bag, "--quiet"])
        assert r.returncode == 0, r.stderr
    finally:
        talker.kill()  # done, or waiting for acks of frames agopp-run never took: the checks below say which

    from rosbags.highlevel import AnyReader

    from agopp.runtime.ros2.messages import MessageStore

    with AnyReader([bag], default_typestore=MessageStore().store) as reader:
        conns = [c for c in reader.connections if c.topic == "/agopp/detections"]
        msgs = [(t, reader.deserialize(raw, c.msgtype)) for c, t, raw in reader.messages(connections=conns)]
    stamps = [f["stamp_ns"] for f in frames]
    got_stamps = [t for t, _ in msgs]
    # the talker's lead-in images (rclpy_nodes.py) are stamped 10 s and more before the frames
    n_lead_in = sum(1 for t in got_stamps if t < stamps[0])
    assert n_lead_in >= 1
    assert all(stamps[0] - 10_000_000_000 <= t < stamps[0] for t in got_stamps[:n_lead_in])
    came = [stamps.index(t) for t in got_stamps[n_lead_in:]]  # the frames that came, by their stamps
    assert came == sorted(set(came))
    assert len(came) == N_FRAMES if qos == "reliable" else len(came) >= N_FRAMES // 2
    # the outputs carry each input image's header stamp, to the nanosecond
    assert [m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec for _, m in msgs] == got_stamps
    want, got = replayed, jsonl(got_path)[n_lead_in:]
    assert len(want) == N_FRAMES and len(got) == len(came)
    assert [g["detections"] for g in got] == [want[i]["detections"] for i in came]
    assert sum(len(want[i]["detections"]) for i in came) > 5
    t0 = got_stamps[0]
    assert [g["t"] for g in got] == [round((stamps[i] - t0) * 1e-9, 6) for i in came]
