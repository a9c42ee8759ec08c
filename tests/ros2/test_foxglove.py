"""--foxglove: a WebSocket client (the Foxglove app's protocol, subprotocol foxglove.sdk.v1) subscribes to
every channel agopp-run advertises and receives each; --foxglove-mcap holds the same channels, one
message a channel per frame, the boxes as the JSON lines' (decoded with the schemas the file carries)."""

import asyncio
import json
import os
import signal
import struct
import subprocess

import pytest

from conftest import AGOPP_RUN, jsonl

pytest.importorskip("foxglove", reason="foxglove-sdk (the foxglove extra) is not installed")
websockets = pytest.importorskip("websockets")

from agopp.runtime.sinks.foxglove import TOPICS  # noqa: E402


async def receive_every_channel(url: str, timeout_s: float) -> dict[str, list[bytes]]:
    """Subscribe to each advertised channel (also those advertised later); return topic -> payloads
    once every one of TOPICS has sent a message, or at timeout_s."""
    got: dict[str, list[bytes]] = {}
    sub_topic: dict[int, str] = {}
    async with websockets.connect(url, subprotocols=["foxglove.sdk.v1"], max_size=None) as ws:
        async def loop():
            while not all(got.get(t) for t in TOPICS):
                msg = await ws.recv()
                if isinstance(msg, str):
                    op = json.loads(msg)
                    if op["op"] == "advertise":
                        subs = []
                        for ch in op["channels"]:
                            sub_id = len(sub_topic) + 1
                            sub_topic[sub_id] = ch["topic"]
                            subs.append({"id": sub_id, "channelId": ch["id"]})
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                elif msg[0] == 1:  # message data: opcode, subscription id (u32), log time (u64), payload
                    sub_id, _ = struct.unpack_from("<IQ", msg, 1)
                    got.setdefault(sub_topic[sub_id], []).append(bytes(msg[13:]))

        try:
            await asyncio.wait_for(loop(), timeout_s)
        except asyncio.TimeoutError:
            pass
    return got


def proto_class(schema):
    """The protobuf message class of an MCAP schema (encoding protobuf: a FileDescriptorSet)."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))


def test_a_websocket_client_gets_every_channel_and_the_mcap_has_them(tmp_path):
    mcap_path, lines_path = tmp_path / "run.mcap", tmp_path / "run.jsonl"
    p = subprocess.Popen([*AGOPP_RUN, "--replay", "sample", "--loop", "--foxglove", "127.0.0.1:0",
                          "--foxglove-mcap", str(mcap_path), "--jsonl", str(lines_path), "--quiet"],
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=dict(os.environ))
    try:
        line = p.stderr.readline()
        assert line.startswith("foxglove: ws://127.0.0.1:"), line + p.stderr.read()[-2000:]
        got = asyncio.run(receive_every_channel(line.split()[1], 120))
        p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=60)
    finally:
        p.kill()
    assert p.returncode == 143, err
    assert sorted(t for t in TOPICS if got.get(t)) == sorted(TOPICS)
    vehicle = json.loads(got["/agopp/vehicle"][0])
    assert set(vehicle) == {"frame", "stamp_ns", "rows", "potholes"}

    from mcap.reader import make_reader

    lines = jsonl(lines_path)
    assert len(lines) >= 1
    with open(mcap_path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        counts = {summary.channels[k].topic: n for k, n in summary.statistics.channel_message_counts.items()}
        assert counts == {t: len(lines) for t in TOPICS}  # one message a channel per frame, every frame
        schemas = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        assert schemas["/agopp/boxes"] == "foxglove.SceneUpdate" and schemas["/agopp/points"] == "foxglove.PointCloud"
        scene_class = None
        boxes = []
        for schema, channel, message in reader.iter_messages(topics=["/agopp/boxes"]):
            scene_class = scene_class or proto_class(schema)
            scene = scene_class.FromString(message.data)
            (entity,) = scene.entities
            boxes.append([[c.pose.position.x, c.pose.position.y, c.pose.position.z, c.size.x, c.size.y, c.size.z]
                          for c in entity.cubes])
    assert len(boxes) == len(lines)
    for frame_boxes, line in zip(boxes, lines):
        want = [d["box"][:6] for d in line["detections"]]
        assert len(frame_boxes) == len(want)
        for b, w in zip(frame_boxes, want):
            assert b == pytest.approx(w, abs=5e-5)


def test_the_layout_in_docs_is_the_generated_one_and_names_only_our_channels():
    from pathlib import Path

    from agopp.runtime.sinks.foxglove_layout import layout_json

    path = Path(__file__).resolve().parents[2] / "docs" / "foxglove_layout.json"
    assert path.read_text() == layout_json() + "\n"  # python -m agopp.runtime.sinks.foxglove_layout docs/foxglove_layout.json
    topics = set()

    def walk(node):
        if isinstance(node, dict):
            for k, v in node.items():
                if k in ("topics", "annotations"):
                    topics.update(v)
                elif k in ("imageTopic", "calibrationTopic", "topicPath"):
                    topics.add(v)
                walk(v)
        elif isinstance(node, list):
            for v in node:
                walk(v)

    walk(json.loads(path.read_text()))
    assert topics and topics <= set(TOPICS)
