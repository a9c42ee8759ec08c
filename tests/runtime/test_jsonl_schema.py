"""Every JSON line agopp-run writes follows runtime/data/jsonl.schema.json, checked with jsonschema
on real runs: the shipped sample under --loop (pass and index), a depth folder whose trees vanish
(rows from history carry their age and fade, then null), and a bag (t is the sensor stamp)."""

import json
import math

import numpy as np
import pytest

jsonschema = pytest.importorskip("jsonschema")

from agopp.runtime.cli import main  # noqa: E402
from agopp.runtime.formats.kitti import (  # noqa: E402
    DepthFolderInfo,
    read_calib,
    read_depth_png,
    write_depth_png,
    write_intrinsics_json,
)
from agopp.runtime.model_files import SAMPLE_DIR  # noqa: E402
from agopp.runtime.sinks.jsonl import JSON_LINES_SCHEMA, SCHEMA_VERSION  # noqa: E402

SCHEMA = json.loads(JSON_LINES_SCHEMA.read_text())


def validated_lines(path):
    """Each line of a JSONL file, checked against the schema; every key the runtime writes must be
    one the schema documents (the schema itself allows readers' unknown keys)."""
    jsonschema.Draft202012Validator.check_schema(SCHEMA)
    validator = jsonschema.Draft202012Validator(SCHEMA)
    records = [json.loads(line) for line in path.read_text().splitlines()]
    props = SCHEMA["properties"]
    rows_props = props["rows"]["oneOf"][1]["properties"]
    for r in records:
        validator.validate(r)
        assert set(r) == set(props)
        assert all(set(d) == set(props["detections"]["items"]["properties"]) for d in r["detections"])
        assert all(set(p) == set(props["potholes"]["items"]["properties"]) for p in r["potholes"])
        assert r["rows"] is None or set(r["rows"]) == set(rows_props)
    return records


def test_schema_rejects_what_it_should():
    v = jsonschema.Draft202012Validator(SCHEMA)
    good = {"schema": 1, "frame": "000000", "pass": 0, "index": 0, "t": None, "elapsed_s": 0.1, "unix_s": 1.0,
            "detections": [], "timings_ms": {"total": 1.0}, "rows": None, "potholes": []}
    assert v.is_valid(good)
    for bad in ({"schema": 2}, {"pass": -1}, {"t": "0"}, {"rows": {"heading_deg": 1.0}},
                {"detections": [{"class": "Tree", "score": 1.2, "box": [0] * 7}]},
                {"detections": [{"class": "Tree", "score": 0.5, "box": [0] * 6}]}):
        assert not v.is_valid({**good, **bad}), bad


def test_sample_replay_under_loop_follows_the_schema(tmp_path):
    out = tmp_path / "s.jsonl"
    assert main(["--replay", "sample", "--loop", "--max-frames", "12", "--quiet", "--jsonl", str(out)]) == 0
    records = validated_lines(out)
    ids = sorted(p.stem for p in (SAMPLE_DIR / "training" / "depth").glob("*.png"))
    assert [r["frame"] for r in records] == ids + ids[:4]
    assert [r["pass"] for r in records] == [0] * 8 + [1] * 4
    assert [r["index"] for r in records] == list(range(12))
    assert len({(r["pass"], r["frame"]) for r in records}) == 12
    assert all(r["schema"] == SCHEMA_VERSION == 1 and r["t"] is None for r in records)  # a dataset: no stamps
    elapsed = [r["elapsed_s"] for r in records]
    assert elapsed == sorted(elapsed) and records[-1]["unix_s"] >= records[0]["unix_s"]
    boxes = [d["box"] for r in records for d in r["detections"]]
    assert len(boxes) > 20 and all(-math.pi - 1e-4 <= b[6] <= math.pi + 1e-4 for b in boxes)  # radians
    assert all(r["rows"] is None or r["rows"]["age_frames"] == 0 for r in records)  # a dataset keeps no history


def test_rows_from_history_carry_their_age_then_go(tmp_path):
    """Frame 000000 of the sample twice, then six all-zero depth frames (a covered lens): the rows of
    the two frames are carried on, age 1..4 with confidence x (1 - age/5), then null."""
    calib = read_calib(SAMPLE_DIR / "training" / "calib" / "000000.txt")
    depth = read_depth_png(SAMPLE_DIR / "training" / "depth" / "000000.png")
    folder = tmp_path / "drive"
    h, w = depth.shape
    write_intrinsics_json(folder / "intrinsics.json", DepthFolderInfo(calib.intrinsics, calib.depth_scale, w, h,
                                                                      calib.mount))
    for i in range(8):
        write_depth_png(folder / f"{i:06d}.png", depth if i < 2 else np.zeros_like(depth))
    out = tmp_path / "d.jsonl"
    assert main(["--replay", str(folder), "--quiet", "--jsonl", str(out)]) == 0
    records = validated_lines(out)
    assert [len(r["detections"]) > 0 for r in records] == [True] * 2 + [False] * 6
    rows = [r["rows"] for r in records]
    assert rows[0] is not None and rows[1] is not None and rows[1]["age_frames"] == 0
    fresh = rows[1]
    assert [r["age_frames"] for r in rows[2:6]] == [1, 2, 3, 4]
    for age, r in zip((1, 2, 3, 4), rows[2:6]):
        assert r["confidence"] == pytest.approx(fresh["confidence"] * (1 - age / 5), abs=1.5e-3)  # 3 decimals
        assert (r["heading_deg"], r["offset_m"], r["spacing_m"]) == \
            (fresh["heading_deg"], fresh["offset_m"], fresh["spacing_m"])  # still, no motion: the same rows
    assert rows[6] is None and rows[7] is None


def test_bag_t_is_the_sensor_stamp(tmp_path):
    pytest.importorskip("rosbags")
    from reference.bagwriter import BagFrame, write_bag

    calib = read_calib(SAMPLE_DIR / "training" / "calib" / "000000.txt")
    depth = read_depth_png(SAMPLE_DIR / "training" / "depth" / "000000.png")
    t0 = 1_700_000_000_123_456_789
    stamps = [t0, t0 + 33_333_333, t0 + 100_000_000]  # a dropped frame between the last two
    path = write_bag(tmp_path / "run.bag", "ros1", [BagFrame(depth, s, None) for s in stamps], calib.intrinsics)
    out = tmp_path / "b.jsonl"
    m = calib.mount
    assert main(["--replay", str(path), "--mount", f"height={m.height_m},pitch={m.pitch_deg},roll={m.roll_deg}",
                 "--quiet", "--loop", "--max-frames", "4", "--jsonl", str(out)]) == 0
    records = validated_lines(out)
    assert [r["t"] for r in records] == [0.0, 0.033333, 0.1, 0.0]
    assert [(r["pass"], r["frame"]) for r in records] == [(0, "000000"), (0, "000001"), (0, "000002"), (1, "000000")]
